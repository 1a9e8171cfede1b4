"""The joint refinement beats the closed form from noisy vision poses, and wrong or missing vision is handled."""
import numpy as np
from scipy.spatial.transform import Rotation
from arm_scene import arm_scene, arm_views, matches, project, rigid

from poseprobe_ros.core.arm import calibrate_arm_cell


def _gap(a, b):
    rot = np.degrees(np.linalg.norm(Rotation.from_matrix(a[:3, :3].T @ b[:3, :3]).as_rotvec()))
    return rot, 1000.0 * np.linalg.norm(a[:3, 3] - b[:3, 3])


def _fk_noise(seed=5):
    rng = np.random.default_rng(seed)
    return lambda A: A @ rigid(np.radians(0.05) * rng.normal(0, 1, 3) / np.sqrt(3), 5e-4 * rng.normal(0, 1, 3) / np.sqrt(3))


def test_refinement_recovers_the_hand_eye_from_noisy_vision():
    scene = arm_scene(n_views=4)
    views = arm_views(scene, vision_rot_deg=1.0, vision_trans_frac=0.02, flange_noise=_fk_noise())
    cal = calibrate_arm_cell(views, matches(scene), "base_link")
    assert cal.ok, cal.reason
    start_rot, start_mm = _gap(cal.start.X, scene.X)
    rot, mm = _gap(cal.X, scene.X)
    assert rot < 0.15 and mm < 2.0, (rot, mm, start_rot, start_mm)
    assert rot < start_rot and mm < start_mm  # the refinement is what reaches the target
    for k, C in enumerate(scene.cameras):
        assert _gap(cal.T_base_camera[k], C)[1] < 2.5
    assert abs(cal.scale / scene.scale - 1) < 0.03  # the probe unit is only as sure as vision: 2 % a view here
    assert cal.reprojection_px < 1.0 and cal.n_views == 4
    assert set(cal.source.values()) == {"arm+vision"}
    assert set(cal.hand_eye_json()) >= {"base_frame", "T_flange_camera", "T_base_probe", "scale_m_per_unit", "n_views",
                                        "residual_rot_deg", "residual_trans_mm"}


def test_a_wrong_vision_pose_is_flagged_and_left_out():
    scene = arm_scene(n_views=5)
    views = arm_views(scene, vision_rot_deg=0.3, vision_trans_frac=0.01)
    views[2].T_probe_camera = views[2].T_probe_camera @ rigid([0, np.radians(25), 0], [0, 0, 0])
    cal = calibrate_arm_cell(views, [m for m in matches(scene) if 2 not in (m.i, m.j)], "base_link")
    assert cal.ok and cal.n_views == 4
    assert "disagrees with the arm" in cal.source[2]
    assert _gap(cal.T_base_camera[2], scene.cameras[2])[1] < 3.0  # posed by the arm all the same


def test_a_view_vision_refused_gets_the_arms_pose():
    scene = arm_scene(n_views=4)
    views = arm_views(scene)
    views[3].T_probe_camera, views[3].vision_note = None, "too few matches"
    cal = calibrate_arm_cell(views, [m for m in matches(scene) if 3 not in (m.i, m.j)], "base_link")
    assert cal.ok and cal.source[3] == "arm only: vision refused (too few matches)"
    assert _gap(cal.T_base_camera[3], scene.cameras[3])[1] < 3.0


def test_images_the_arm_cannot_explain_are_refused_not_calibrated():
    """Matches and vision poses from cameras 2 deg off the ones the flanges carry: each view passes the per-view
    disagreement check, but the joint fit meets the matches only by moving the cameras 40 sigma off the arm."""
    from arm_scene import ArmScene

    scene = arm_scene(n_views=5)
    rng = np.random.default_rng(7)
    tilted = [C @ rigid(np.radians(2.0) * (v / np.linalg.norm(v)), [0, 0, 0])
              for C, v in zip(scene.cameras, rng.normal(0, 1, (5, 3)))]
    seen = ArmScene(scene.X, scene.Z, scene.scale, tilted, scene.flanges, scene.points_probe)
    cal = calibrate_arm_cell(arm_views(seen, vision_rot_deg=0.0, vision_trans_frac=0.0), matches(seen), "base_link")
    assert not cal.ok and "the images and the arm's poses disagree" in cal.reason, cal.reason
    assert not any(s.startswith("arm only: vision pose disagrees") for s in cal.source.values())  # not per view


def test_some_wrong_matches_do_not_refuse_but_matches_unlike_the_arm_do():
    """One in twenty of every pair's matches shuffled: the median holds and the calibration stands (Huber's pull
    of the wrong matches costs accuracy: X about 1 deg off here, 0.15 deg without them).
    Every match shuffled: no camera placement on the arm meets them, and the fit is refused."""
    scene = arm_scene(n_views=4)
    views = arm_views(scene, vision_rot_deg=0.3, vision_trans_frac=0.01)
    good = matches(scene)
    rng = np.random.default_rng(4)

    def shuffled(p, share=1.0):
        order = np.arange(len(p.uv_j))
        wrong = rng.choice(len(order), int(share * len(order)), replace=False)
        order[wrong] = rng.permutation(order[wrong])
        return type(p)(p.i, p.j, p.uv_i, p.uv_j[order], p.confidence)

    cal = calibrate_arm_cell(views, [shuffled(p, 0.05) for p in good], "base_link")
    assert cal.ok, cal.reason
    assert _gap(cal.X, scene.X)[0] < 1.5 and _gap(cal.X, scene.X)[1] < 15.0, _gap(cal.X, scene.X)
    cal = calibrate_arm_cell(views, [shuffled(p) for p in good], "base_link")
    assert not cal.ok and "disagree" in cal.reason, cal.reason


def test_an_orbit_at_one_distance_is_refused_as_undetermined():
    scene = arm_scene(n_views=4, distances=[0.5] * 4)
    cal = calibrate_arm_cell(arm_views(scene, vision_rot_deg=1.0, vision_trans_frac=0.02), matches(scene), "base_link")
    assert not cal.ok and "undetermined" in cal.reason and "vary the distance" in cal.reason


def test_no_arm_pose_and_degenerate_motion_are_refusals_with_reasons():
    scene = arm_scene(n_views=3)
    views = arm_views(scene)
    views[1].T_base_flange, views[1].arm_note = None, "image stamp outside the flange poses' range"
    cal = calibrate_arm_cell(views, matches(scene), "base_link")
    assert not cal.ok and "at least 3" in cal.reason
    assert cal.source[1].startswith("no pose: image stamp outside")


def test_the_chained_jacobian_matches_central_differences_of_the_residuals():
    """The refinement's Jacobian (block differences in the views' poses, chained with the poses' in the
    parameters) against plain central differences, matches, silhouettes and priors all present."""
    from poseprobe_ros.core.arm.calibrate import ArmCalibrationConfig, _Problem
    from poseprobe_ros.core.arm.hand_eye import closed_form
    from poseprobe_ros.core.init.silhouette import silhouette_outline

    scene = arm_scene(n_views=4)
    views = arm_views(scene, vision_rot_deg=1.0, vision_trans_frac=0.02)
    for k, v in enumerate(views):
        uv = project(scene, k)
        mask = np.zeros((360, 480), bool)
        u0, v0 = np.clip(uv.min(0).astype(int), 0, None)
        u1, v1 = uv.max(0).astype(int)
        mask[v0:v1, u0:u1] = True  # the probe points' bounding box: an outline to be tangent to
        v.silhouette = silhouette_outline(mask, v.K)
    fit = list(range(len(views)))
    start = closed_form([v.T_base_flange for v in views], [v.T_probe_camera for v in views], None)
    problem = _Problem(views, fit, start, matches(scene), [], ArmCalibrationConfig(), 1.0)
    x = np.random.default_rng(3).normal(0, 1e-3, problem.n_params)
    J = problem.jacobian(x)
    h = 1e-6
    J_ref = np.stack([(problem.residuals(x + h * e) - problem.residuals(x - h * e)) / (2 * h)
                      for e in np.eye(problem.n_params)], axis=1)
    assert J.shape == J_ref.shape
    err = np.abs(J - J_ref).max(axis=0) / (np.abs(J_ref).max(axis=0) + 1e-9)
    assert err.max() < 1e-4, err.max()
