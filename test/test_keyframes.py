"""Stream keyframe selection: probe visibility, blur (variance of Laplacian) and rotation-free baseline."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from poseprobe_ros.core.types import CameraIntrinsics
from poseprobe_ros.keyframes import KeyframeSelectionConfig, KeyframeSelector, baseline_deg, mask_fraction, sharpness

K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
CAM = CameraIntrinsics(K=K, width=320, height=240)


def _project(points, R, t):
    pc = points @ R.T + t
    uv = pc[:, :2] / pc[:, 2:3] * K[0, 0] + K[:2, 2]
    return uv


def _rot_y(deg):
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def test_baseline_of_identical_views_is_zero():
    rng = np.random.default_rng(2)
    uv = rng.uniform([0, 0], [320, 240], (100, 2))
    assert baseline_deg(K, uv, K, uv) == (0.0, 100)


def test_baseline_is_small_for_pure_rotation_and_grows_with_translation():
    rng = np.random.default_rng(0)
    pts = rng.uniform([-1, -1, 4], [1, 1, 6], (200, 3))
    uv_a = _project(pts, np.eye(3), np.zeros(3))
    uv_rot = _project(pts, _rot_y(5.0), np.zeros(3))
    angle, n = baseline_deg(K, uv_a, K, uv_rot)
    assert n > 100 and angle < 3.0  # E is ill-posed without translation: a small residual, far below 15 deg
    # Orbit by 20 deg around the points' centre (distance 5): triangulation angle about 20 deg.
    R = _rot_y(20.0)
    c = np.array([0, 0, 5.0])
    t = c - R @ c
    angle, n = baseline_deg(K, uv_a, K, _project(pts, R, t))
    assert n > 100 and 12.0 < angle < 28.0


def test_mask_fraction_and_sharpness():
    mask = np.zeros((10, 10), bool)
    mask[:5, :2] = True
    assert mask_fraction(mask) == pytest.approx(0.1)
    rng = np.random.default_rng(1)
    grey = rng.integers(0, 255, (60, 80), dtype=np.uint8)
    full = np.ones_like(grey, bool)
    assert sharpness(cv2.GaussianBlur(grey, (9, 9), 3), full) < 0.1 * sharpness(grey, full)


def _textured(seed=0):
    rng = np.random.default_rng(seed)
    img = cv2.resize(rng.integers(0, 255, (60, 80, 3), dtype=np.uint8), (320, 240), interpolation=cv2.INTER_NEAREST)
    mask = np.zeros((240, 320), bool)
    mask[60:180, 80:240] = True
    return img, mask


def test_selector_rejects_invisible_blurred_and_no_baseline_then_accepts_forced():
    sel = KeyframeSelector(KeyframeSelectionConfig())
    img, mask = _textured()
    assert not sel.consider(img, np.zeros_like(mask), CAM).accept  # probe not visible
    first = sel.consider(img, mask, CAM)
    assert first.accept and first.reason == "first keyframe"
    sel.commit(first)
    same = sel.consider(img, mask, CAM)  # identical view: no baseline
    assert not same.accept and "baseline" in same.reason
    blurred = sel.consider(cv2.GaussianBlur(img, (15, 15), 6), mask, CAM)
    assert not blurred.accept and "blurred" in blurred.reason
    assert sel.consider(img, mask, CAM, force=True).accept


def test_a_still_shot_is_kept_without_the_baseline_rule_and_a_stream_frame_is_not():
    """A frame stamped long after the previous one (an arm stopped to take it) has no closer frame to wait for."""
    sel = KeyframeSelector(KeyframeSelectionConfig(still_gap_s=0.5))
    img, mask = _textured()
    sel.commit(sel.consider(img, mask, CAM))
    assert not sel.consider(img, mask, CAM, gap_s=0.1).accept  # 10 Hz stream: wait for baseline
    still = sel.consider(img, mask, CAM, gap_s=1.2)
    assert still.accept and still.reason.startswith("still shot (1.2 s") and still.metrics["baseline_deg"] == 0.0
    blurred = sel.consider(cv2.GaussianBlur(img, (15, 15), 6), mask, CAM, gap_s=1.2)
    assert not blurred.accept and "blurred" in blurred.reason  # the other checks still apply
    assert not sel.consider(img, np.zeros_like(mask), CAM, gap_s=1.2).accept
    off = KeyframeSelector(KeyframeSelectionConfig(still_gap_s=0.0))
    off.commit(off.consider(img, mask, CAM))
    assert not off.consider(img, mask, CAM, gap_s=5.0).accept
