"""The closed form recovers X, Z and s from exact poses; degenerate motions are refused with the fix."""
import numpy as np
from scipy.spatial.transform import Rotation
from arm_scene import arm_scene, probe_pose, rigid

from poseprobe_ros.core.arm import closed_form, motion_problem
from poseprobe_ros.core.arm.hand_eye import screw_angle_gap_deg


def _rot_deg(a, b):
    return np.degrees(np.linalg.norm(Rotation.from_matrix(a[:3, :3].T @ b[:3, :3]).as_rotvec()))


def test_exact_poses_give_exact_hand_eye_probe_and_scale():
    scene = arm_scene(n_views=4)
    B = [probe_pose(scene, k) for k in range(4)]
    start = closed_form(scene.flanges, B)
    assert _rot_deg(start.X, scene.X) < 1e-6 and np.linalg.norm(start.X[:3, 3] - scene.X[:3, 3]) < 1e-7
    assert _rot_deg(start.Z, scene.Z) < 1e-6 and np.linalg.norm(start.Z[:3, 3] - scene.Z[:3, 3]) < 1e-7
    assert abs(start.scale / scene.scale - 1) < 1e-7
    fixed = closed_form(scene.flanges, B, scale=scene.scale)
    assert np.linalg.norm(fixed.X[:3, 3] - scene.X[:3, 3]) < 1e-7


def test_enough_motion_passes():
    assert motion_problem(arm_scene(n_views=3, elevations=[25, 55, 30]).flanges) is None


def test_too_few_poses_are_refused():
    why = motion_problem(arm_scene(n_views=3).flanges[:2])
    assert "at least 3" in why and "more keyframes" in why


def test_rotation_about_one_axis_is_refused_with_the_fix():
    base = rigid([0, 0, 0], [0.5, 0, 0.4])
    flanges = [base @ rigid([0, 0, np.radians(a)], [0.1 * k, 0, 0]) for k, a in enumerate((0, 30, 60, 90))]
    why = motion_problem(flanges)
    assert "about one axis" in why and "second axis" in why


def test_too_little_rotation_is_refused():
    flanges = [rigid([0, np.radians(2 * k), 0], [0.1 * k, 0, 0.4]) for k in range(4)]
    assert "rotates at most" in motion_problem(flanges)


def test_screw_angle_is_the_same_from_flange_and_camera():
    scene = arm_scene(n_views=3)
    A01 = np.linalg.inv(scene.flanges[0]) @ scene.flanges[1]
    B01 = np.linalg.inv(probe_pose(scene, 0)) @ probe_pose(scene, 1)
    assert screw_angle_gap_deg(A01, B01) < 1e-6
    assert screw_angle_gap_deg(A01, B01 @ rigid([0.2, 0, 0], [0, 0, 0])) > 5.0
