"""Probe-region matching: SIFT recovers a known image warp, only inside the masks."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from poseprobe_ros.core.errors import ConfigError
from poseprobe_ros.core.init.matching import Matcher, MatcherConfig, unrotate_uv


def _textured(seed=0, shape=(360, 480)):
    rng = np.random.default_rng(seed)
    img = cv2.resize(rng.integers(0, 255, (shape[0] // 8, shape[1] // 8, 3), dtype=np.uint8), shape[::-1],
                     interpolation=cv2.INTER_CUBIC)
    return cv2.GaussianBlur(img, (3, 3), 0)


@pytest.mark.parametrize("crop", [0, 400])
def test_sift_matches_follow_the_warp_and_stay_in_mask(crop):
    a = _textured()
    H = np.array([[0.95, 0.08, 12.0], [-0.06, 0.97, 5.0], [0, 0, 1]])
    b = cv2.warpPerspective(a, H, (480, 360))
    mask_a = np.zeros((360, 480), bool)
    mask_a[80:280, 120:360] = True
    mask_b = cv2.warpPerspective(mask_a.astype(np.uint8), H, (480, 360)) > 0
    m = Matcher(MatcherConfig(backend="sift", probe_crop_px=crop))
    mt = m.match(0, a, mask_a, 1, b, mask_b)
    assert len(mt) > 30
    proj = cv2.perspectiveTransform(mt.uv_a.reshape(-1, 1, 2), H).reshape(-1, 2)
    err = np.linalg.norm(proj - mt.uv_b, axis=1)
    assert np.median(err) < 1.0
    r, c = np.round(mt.uv_a[:, 1]).astype(int), np.round(mt.uv_a[:, 0]).astype(int)
    dil = cv2.dilate(mask_a.astype(np.uint8), np.ones((11, 11), np.uint8)) > 0
    assert dil[r, c].all()
    assert ((mt.confidence >= 0) & (mt.confidence <= 1)).all()
    # scene region finds at least as many
    assert len(m.match(0, a, mask_a, 1, b, mask_b, region="scene")) >= len(mt)


def test_unknown_backend_refused():
    with pytest.raises(ConfigError):
        Matcher(MatcherConfig(backend="orb"))


@pytest.mark.parametrize("k", [0, 1, 2, 3])
def test_unrotate_uv_inverts_rot90(k):
    rng = np.random.default_rng(k)
    img = rng.integers(0, 255, (7, 11), dtype=np.uint8)
    rot = np.rot90(img, k)
    uv = np.stack(np.meshgrid(np.arange(rot.shape[1]), np.arange(rot.shape[0])), -1).reshape(-1, 2)
    back = unrotate_uv(uv.astype(float), k, img.shape[1], img.shape[0]).astype(int)
    assert (rot[uv[:, 1], uv[:, 0]] == img[back[:, 1], back[:, 0]]).all()


def test_learned_matcher_finds_a_quarter_turned_view():
    """ALIKED + LightGlue are not rotation invariant: the search over quarter turns recovers a view rolled by ~100 deg."""
    a = _textured(seed=3)
    mask_a = np.zeros((360, 480), bool)
    mask_a[60:300, 120:360] = True
    # b: a turned by 100 deg about the image centre (a quarter turn plus 10 deg), slightly foreshortened
    R = cv2.getRotationMatrix2D((240.0, 180.0), 100.0, 0.95)
    H = np.vstack([R, [0.0, 0.0, 1.0]]) @ np.array([[1.0, 0.05, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    b = cv2.warpPerspective(a, H, (480, 360))
    mask_b = cv2.warpPerspective(mask_a.astype(np.uint8), H, (480, 360)) > 0

    def right(m):
        if len(m) == 0:
            return 0
        proj = cv2.perspectiveTransform(m.uv_a.reshape(-1, 1, 2), H).reshape(-1, 2)
        return int((np.linalg.norm(proj - m.uv_b, axis=1) < 2.0).sum())

    matcher = Matcher(MatcherConfig(backend="aliked", probe_crop_px=480))
    fixed = matcher.match(0, a, mask_a, 1, b, mask_b, quarter_turns=(0,))
    searched = matcher.match(0, a, mask_a, 1, b, mask_b)
    # b is a turned 100 deg counter-clockwise (as displayed); three counter-clockwise quarter turns undo most of it
    assert searched.quarter_turns == 3
    assert right(searched) >= 100 and right(searched) > 3 * right(fixed)
    assert right(searched) >= 0.9 * len(searched)
