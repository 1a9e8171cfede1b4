"""Trust checks: a pair never vouches for itself, the full-image relative pose is scaled by the probe, and full-image
matches that contradict a pair's poses make a conflict."""
import numpy as np

from poseprobe_ros.core.geometry.camera import project
from poseprobe_ros.synth.views import look_at
from poseprobe_ros.core.init.matching import Matches
from poseprobe_ros.core.init.registration import PosedView, scene_relative_candidate
from poseprobe_ros.core.init.trust import TrustConfig, scene_agreement, view_confidence

K = np.array([[450.0, 0, 240], [0, 450.0, 180], [0, 0, 1]])


def _scene(seed=0):
    rng = np.random.default_rng(seed)
    T_a, T_b = look_at(np.array([8.0, 0, 4]), np.zeros(3)), look_at(np.array([4.0, 6.5, 5]), np.zeros(3))
    pts = rng.uniform([-6, -6, -1.5], [6, 6, 0.0], (400, 3))  # a table and things on it
    uv_a, z_a = project(pts, T_a, K)
    uv_b, z_b = project(pts, T_b, K)
    ok = (z_a > 0) & (z_b > 0) & np.all((uv_a > 0) & (uv_a < [480, 360]), 1) & np.all((uv_b > 0) & (uv_b < [480, 360]), 1)
    return T_a, T_b, Matches(uv_a[ok], uv_b[ok], np.ones(ok.sum()))


def test_pair_is_never_trusted_whatever_its_matches():
    cfg = TrustConfig()
    assert view_confidence(2, 1.0, 10_000, cfg) < cfg.accept_confidence
    assert view_confidence(3, 1.0, 10_000, cfg) >= cfg.accept_confidence


def test_confidence_needs_both_hull_and_matches():
    cfg = TrustConfig()
    assert view_confidence(3, 0.99, 20, cfg) < cfg.accept_confidence  # few matches
    assert view_confidence(3, 0.95, 1000, cfg) < 0.5  # the hull contradicts the set
    assert view_confidence(4, 0.999, 400, cfg) > view_confidence(4, 0.98, 400, cfg)


def test_scene_relative_candidate_recovers_the_pose_with_the_probe_scale():
    T_a, T_b, m = _scene()
    centre_uv, _ = project(np.zeros((1, 3)), T_b, K)  # the probe's centre, where the mask's centre is
    T, n = scene_relative_candidate(PosedView(0, T_a, K), m, K, centre_uv[0])
    assert T is not None and n > 0.9 * len(m)
    cos = (np.trace(T[:3, :3].T @ T_b[:3, :3]) - 1) / 2
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))) < 0.05
    assert np.linalg.norm(T[:3, 3] - T_b[:3, 3]) < 0.01 * np.linalg.norm(T_b[:3, 3])


def test_full_image_matches_expose_a_wrong_pose():
    T_a, T_b, m = _scene(1)
    agree, fits = scene_agreement(T_a, K, T_b, K, m, TrustConfig())
    assert fits > 0.9 * len(m) and agree == fits
    wrong = T_b.copy()
    wrong[:3, :3] = wrong[:3, :3] @ np.array([[0, -1.0, 0], [1, 0, 0], [0, 0, 1]])  # a quarter turn
    agree, fits = scene_agreement(T_a, K, wrong, K, m, TrustConfig())
    assert agree < 0.1 * fits
