"""Visual-hull consistency: right poses cover every mask, a pose a few degrees off leaves some uncovered."""
import numpy as np
from scipy.spatial.transform import Rotation

from poseprobe_ros.core.geometry.camera import project
from poseprobe_ros.synth.views import look_at
from poseprobe_ros.core.init.visual_hull import HullView, hull_coverages

K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
BOX = np.array([[-1.5, -1.5, -1.5], [1.5, 1.5, 1.5]])


def _mask(T, half=np.array([1.0, 0.6, 0.4])):
    """Exact silhouette of a box with half extents `half` (dense surface samples, splatted)."""
    g = np.linspace(-1, 1, 90)
    a, b = np.meshgrid(g, g)
    faces = []
    for axis in range(3):
        for sign in (-1, 1):
            p = np.zeros((a.size, 3))
            others = [k for k in range(3) if k != axis]
            p[:, axis] = sign
            p[:, others[0]], p[:, others[1]] = a.ravel(), b.ravel()
            faces.append(p * half)
    uv, _ = project(np.concatenate(faces), T, K)
    m = np.zeros((240, 320), np.uint8)
    u, v = np.round(uv).astype(int).T
    ok = (u >= 0) & (u < 320) & (v >= 0) & (v < 240)
    m[v[ok], u[ok]] = 1
    import cv2
    return cv2.morphologyEx(m, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8)) > 0


def _views():
    centres = [np.array([6.0, 0, 2]), np.array([3, 5.2, 3]), np.array([-3, 4.5, 1.5])]
    return [HullView(T, K, _mask(T)) for T in (look_at(c, np.zeros(3)) for c in centres)]


def test_right_poses_cover_every_mask():
    assert min(hull_coverages(_views(), BOX)) > 0.98


def test_a_view_tilted_by_a_few_degrees_is_exposed():
    # a tilt moves the silhouette across the epipolar lines of the other views (a pan along them, which
    # silhouettes constrain far less)
    views = _views()
    T = views[2].T_probe_camera.copy()
    T[:3, :3] = T[:3, :3] @ Rotation.from_rotvec(np.deg2rad(4.0) * np.array([1.0, 0, 0])).as_matrix()
    views[2] = HullView(T, K, views[2].mask)
    assert min(hull_coverages(views, BOX)) < 0.9


def test_empty_hull_covers_nothing():
    views = _views()
    views[1] = HullView(views[1].T_probe_camera, K, np.roll(views[1].mask, 150, axis=1))
    assert min(hull_coverages(views, BOX)) < 0.2
