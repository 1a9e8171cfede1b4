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


def _rolled_100_deg():
    """(a, mask a, b, mask b): a textured square, and the image turned by 100 deg about its centre (scaled 0.95)."""
    a = _textured(seed=3)
    mask_a = np.zeros((360, 480), bool)
    mask_a[60:300, 120:360] = True
    H = np.vstack([cv2.getRotationMatrix2D((240.0, 180.0), 100.0, 0.95), [0.0, 0.0, 1.0]])
    b = cv2.warpPerspective(a, H, (480, 360))
    return a, mask_a, b, cv2.warpPerspective(mask_a.astype(np.uint8), H, (480, 360)) > 0


def test_expected_turn_is_taken_at_the_lower_support_and_a_wrong_one_is_searched_past(monkeypatch):
    """A clearly expected turn that reaches accept_expected_support ends the search at one matching; a wrong one
    (its matches far below that support) does not stop it, nor does an angle near 45 deg, where two turns match, nor
    matches that the caller's check does not confirm."""
    a, mask_a, b, mask_b = _rolled_100_deg()
    # accept_support above any set here: only the expected turn's lower threshold can stop the search early
    # and no coarse pass: each turn tried is matched in full
    matcher = Matcher(MatcherConfig(backend="aliked", probe_crop_px=480, accept_support=100000, coarse_keypoints=0))
    tried = []
    match_turned = matcher._match_turned
    monkeypatch.setattr(matcher, "_match_turned", lambda *args: tried.append(args[-1]) or match_turned(*args))
    assert matcher.match(0, a, mask_a, 1, b, mask_b, expected_angle_deg=95.0).quarter_turns == 3
    assert tried == [3]
    tried.clear()
    assert matcher.match(0, a, mask_a, 1, b, mask_b, expected_angle_deg=-85.0).quarter_turns == 3  # a wrong turn
    assert tried[0] == 1 and sorted(tried) == [0, 1, 2, 3]
    tried.clear()
    matcher.match(0, a, mask_a, 1, b, mask_b, expected_angle_deg=50.0)  # near 45 deg: first, but not taken early
    assert tried[0] == 3 and sorted(tried) == [0, 1, 2, 3]
    tried.clear()
    matcher.match(0, a, mask_a, 1, b, mask_b, expected_angle_deg=95.0, confirm=lambda m: False)  # other evidence: no
    assert tried[0] == 3 and sorted(tried) == [0, 1, 2, 3]
    tried.clear()
    matcher.match(0, a, mask_a, 1, b, mask_b, quarter_turns=(0, 2), expected_angle_deg=95.0)  # not a turn to try
    assert tried == [0, 2]


def test_coarse_pass_matches_only_the_winning_turn_in_full(monkeypatch):
    """The first turn falls short; matched on each image's 256 strongest keypoints, the turn that undoes a 100 deg
    roll stands out, and it alone of the others is matched in full: the matches the full search over every turn
    gives."""
    a, mask_a, b, mask_b = _rolled_100_deg()
    searches = {}
    for coarse in (0, 256):
        matcher = Matcher(MatcherConfig(backend="aliked", probe_crop_px=480, accept_support=100000,
                                        coarse_keypoints=coarse))
        tried = []
        match_turned = matcher._match_turned
        monkeypatch.setattr(matcher, "_match_turned", lambda *args: tried.append(args[-1]) or match_turned(*args))
        m = matcher.match(0, a, mask_a, 1, b, mask_b)
        assert matcher.features(0, a, mask_a).in_probe.sum() > coarse  # enough keypoints for the coarse pass
        searches[coarse] = (m, tried)
    (full, tried_all), (coarse, tried_coarse) = searches[0], searches[256]
    assert sorted(tried_all) == [0, 1, 2, 3] and tried_coarse == [0, 3]
    assert coarse.quarter_turns == full.quarter_turns == 3
    assert np.array_equal(coarse.uv_a, full.uv_a) and np.array_equal(coarse.uv_b, full.uv_b)


def _turned(uv: np.ndarray, k: int, width: int, height: int) -> np.ndarray:
    """Pixels of the image in np.rot90(image, k): unrotate_uv inverted (it is affine)."""
    basis = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    back = unrotate_uv(basis, k, width, height)
    A = np.c_[back[1] - back[0], back[2] - back[0]]  # original = A @ turned + back[0]
    return (np.linalg.solve(A, (uv - back[0]).T)).T


def _image_angle_deg(uv_a: np.ndarray, uv_b: np.ndarray) -> float:
    """The 2D rotation (degrees) that best maps the centred points uv_b onto uv_a (Procrustes)."""
    a, b = uv_a - uv_a.mean(0), uv_b - uv_b.mean(0)
    return float(np.degrees(np.arctan2((b[:, 0] * a[:, 1] - b[:, 1] * a[:, 0]).sum(), (b * a).sum())))


@pytest.mark.parametrize("centre_b", [(0.6, 1.4, 1.0), (-1.2, 0.9, 0.4), (1.0, -0.4, 1.5)])
@pytest.mark.parametrize("roll_b", range(-180, 180, 25))
def test_predicted_quarter_turns_aligns_the_projected_scene(roll_b, centre_b):
    """The predicted turn of image b leaves the scene within 45 deg of how image a sees it."""
    from poseprobe_ros.core.init.matching import image_angle_deg, turn_of_angle, turns_starting_with
    from poseprobe_ros.synth.views import look_at

    rng = np.random.default_rng(roll_b + 200)
    points = rng.uniform(-0.3, 0.3, (200, 3))
    K, width, height = np.array([[400.0, 0, 240], [0, 400.0, 180], [0, 0, 1]]), 480, 360

    def project(T):
        p = (points - T[:3, 3]) @ T[:3, :3]
        uv = p @ K.T
        return uv[:, :2] / uv[:, 2:]

    T_a = look_at(np.array([1.5, 0.2, 0.8]), np.zeros(3), roll_deg=5.0)
    T_b = look_at(np.array(centre_b), np.zeros(3), roll_deg=roll_b)
    uv_a, uv_b = project(T_a), project(T_b)
    k = turn_of_angle(image_angle_deg(T_a[:3, :3], T_b[:3, :3]))
    residual = _image_angle_deg(uv_a, _turned(uv_b, k, width, height))
    unturned = _image_angle_deg(uv_a, uv_b)
    if abs((unturned % 90.0) - 45.0) > 10.0:  # near 45 deg either neighbour is as good
        assert abs(residual) < 45.0, (k, residual, unturned)
    assert turns_starting_with(k, (0, 1, 3, 2))[0] == k
    assert sorted(turns_starting_with(k, (0, 1, 3, 2))) == [0, 1, 2, 3]
