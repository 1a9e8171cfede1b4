"""The four development bags load: frames, K, non-empty masks, ground truth apart, eval views."""
from __future__ import annotations

from shared_paths import SHARED_BAGS as SHARED_BAGS_DIR

from pathlib import Path

import numpy as np
import pytest

from poseprobe_ros.bagio import read_capture_bag

BAGS = SHARED_BAGS_DIR
CASES = {"dtu_scan37_3view": (3, 6), "dtu_scan37_6view": (6, 6), "synth_box_3view": (3, 5), "synth_box_6view": (6, 5)}


@pytest.mark.parametrize("name", sorted(CASES))
def test_shared_bag_loads(name):
    path = BAGS / f"{name}.mcap"
    if not path.exists():
        pytest.skip(f"{path} not present on this machine")
    n_frames, n_eval = CASES[name]
    bag = read_capture_bag(path)
    assert bag.notes == []
    assert len(bag.frames) == n_frames
    stamps = [f.stamp for f in bag.frames]
    assert stamps == sorted(stamps)
    for frame in bag.frames:
        h, w = frame.rgb.shape[:2]
        assert frame.rgb.dtype == np.uint8 and frame.rgb.shape == (h, w, 3) and frame.rgb.std() > 1
        assert frame.mask.shape == (h, w) and 0.01 < frame.mask.mean() < 0.9
        K = frame.camera.K
        assert K[0, 0] > 100 and K[1, 1] > 100 and 0 < K[0, 2] < w and 0 < K[1, 2] < h
        assert (frame.camera.width, frame.camera.height) == (w, h)
    truth = bag.ground_truth
    assert set(truth.T_world_camera) == set(stamps)
    for T in truth.T_world_camera.values():
        np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
    assert len(truth.eval_views) == n_eval
    assert not {v.stamp for v in truth.eval_views} & set(stamps)
    for view in truth.eval_views:
        assert view.rgb.shape[2] == 3 and view.T_world_camera.shape == (4, 4)
