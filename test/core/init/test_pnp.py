"""PnP-RANSAC on synthetic probe correspondences, with the failure checks."""
from __future__ import annotations

import numpy as np

from poseprobe_ros.core.geometry import se3
from poseprobe_ros.core.geometry.camera import project
from poseprobe_ros.core.init.pnp import PnPConfig, solve_pnp

K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])


def _scene(n=200, outliers=0.3, noise=0.3, seed=0):
    rng = np.random.default_rng(seed)
    T = se3.invert(se3.se3_exp(np.array([0.3, -0.5, 0.2, 0.1, -0.2, 5.0])))  # T_probe_camera
    pts = rng.uniform(-1, 1, size=(n, 3))
    uv, _ = project(pts, T, K)
    uv += rng.normal(scale=noise, size=uv.shape)
    bad = rng.random(n) < outliers
    uv[bad] = rng.uniform([0, 0], [640, 480], size=(bad.sum(), 2))
    return pts, uv, T, bad


def test_pnp_recovers_pose_with_outliers():
    pts, uv, T, bad = _scene()
    res = solve_pnp(pts, uv, K, probe_radius=1.7)
    assert res.ok, res.reason
    assert se3.rotation_angle_deg(res.T_probe_camera[:3, :3], T[:3, :3]) < 0.3
    assert np.linalg.norm(res.T_probe_camera[:3, 3] - T[:3, 3]) < 0.05
    assert (res.inliers & bad).sum() <= 3 and res.n_inliers > 0.6 * len(pts)


def test_pnp_deterministic():
    pts, uv, _, _ = _scene(seed=3)
    a = solve_pnp(pts, uv, K, 1.7, seed=1)
    b = solve_pnp(pts, uv, K, 1.7, seed=1)
    assert np.array_equal(a.T_probe_camera, b.T_probe_camera)


def test_pnp_failures_have_reasons():
    pts, uv, _, _ = _scene(n=8)
    res = solve_pnp(pts, uv, K, 1.7)
    assert not res.ok and "too few" in res.reason
    pts, uv, _, _ = _scene(n=100, outliers=1.0)
    res = solve_pnp(pts, uv, K, 1.7, PnPConfig(ransac_px=2.0))
    assert not res.ok and res.reason
    # camera inside the probe: radius larger than the camera distance
    pts, uv, _, _ = _scene(outliers=0.0)
    res = solve_pnp(pts, uv, K, probe_radius=50.0)
    assert not res.ok and "inside the probe" in res.reason
