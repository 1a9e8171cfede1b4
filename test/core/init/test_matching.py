"""Probe-region matching: SIFT recovers a known image warp, only inside the masks."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from poseprobe_ros.core.errors import ConfigError
from poseprobe_ros.core.init.matching import Matcher, MatcherConfig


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
