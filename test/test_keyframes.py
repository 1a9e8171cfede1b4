"""Stream keyframe selection: probe visibility, blur (variance of Laplacian) and rotation-free baseline."""
from __future__ import annotations

from dataclasses import replace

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


class _OnAnArc(KeyframeSelector):
    """The selection policy on a known motion: a frame's features are its position on an arc (deg, set before each
    frame); the baseline and the image motion between two frames are the arc between them (no ORB)."""

    def _features(self, grey, K):
        return (self.position,)

    def _baseline(self, last, features):
        return abs(last[0] - features[0]), 100

    def _motion_deg(self, a, b):
        return abs(a[0] - b[0])


def _sweep(selector, positions, mask, img):
    kept = {}
    for key, pos in enumerate(positions):
        selector.position = float(pos)
        decision = selector.consider(img, mask, CAM, gap_s=0.1, full=len(kept) >= selector.config.max_keyframes)
        if decision.accept:
            if decision.replaces is not None:
                del kept[decision.replaces]
            kept[key] = float(pos)
            selector.commit(decision, key)
    return kept


@pytest.mark.parametrize("arc_deg", [150.0, 210.0])
def test_stream_keyframes_replaced_for_coverage_span_the_whole_sweep(arc_deg):
    """Without replacement (the default) six keyframes 15 deg apart end half-way through a sweep; with it
    (coverage_margin 1.5) they reach its end,
    keep its start and stay at least min_baseline_deg apart, within the budget."""
    img, mask = _textured()
    positions = np.linspace(0.0, arc_deg, 41)
    budget = KeyframeSelectionConfig(max_keyframes=6)
    fixed = _sweep(_OnAnArc(budget), positions, mask, img)  # coverage_margin 0, the default
    assert len(fixed) == 6 and max(fixed.values()) < 0.6 * arc_deg
    spread = _sweep(_OnAnArc(replace(budget, coverage_margin=1.5)), positions, mask, img)
    at = sorted(spread.values())
    assert len(at) == 6 and at[0] == 0.0
    assert at[-1] - at[0] >= 0.8 * arc_deg
    assert min(np.diff(at)) >= budget.min_baseline_deg


def test_no_replacement_for_a_frame_that_adds_no_spread():
    """Full, and the camera comes back over keyframes already kept: nothing is replaced."""
    img, mask = _textured()
    sel = _OnAnArc(KeyframeSelectionConfig(max_keyframes=3, coverage_margin=1.5))
    kept = _sweep(sel, [0.0, 20.0, 40.0], mask, img)
    assert len(kept) == 3
    sel.position = 30.0
    back = sel.consider(img, mask, CAM, gap_s=0.1, full=True)
    assert not back.accept and "no more coverage" in back.reason
    sel.position = 100.0
    far = sel.consider(img, mask, CAM, gap_s=0.1, full=True)
    assert far.accept and far.replaces in (1, 2)  # never the first keyframe
