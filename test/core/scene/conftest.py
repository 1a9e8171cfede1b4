"""Shared fixtures of the scene-branch tests: a downscaled shared synthetic bag with ground-truth poses (tests only)."""
from __future__ import annotations

from shared_paths import SHARED_BAGS as SHARED_BAGS_DIR

from pathlib import Path

import numpy as np
import pytest

@pytest.fixture(autouse=True)
def _one_torch_thread():
    """One torch thread: on this shared 2-core box, 2 OpenMP threads stall 3-5x when other jobs run."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


BAG = SHARED_BAGS_DIR / "synth_box_3view.mcap"


@pytest.fixture(scope="session")
def synth_views():
    """(frames downscaled x8, ground-truth T_world_camera per frame, eval views); skips without the bag."""
    if not BAG.exists():
        pytest.skip(f"shared bag {BAG} not present")
    from poseprobe_ros.bagio.reader import read_capture_bag
    from poseprobe_ros.core.scene.train import downscale_frame

    bag = read_capture_bag(BAG)
    frames = [downscale_frame(f, 8) for f in bag.frames]
    poses = [np.asarray(bag.ground_truth.T_world_camera[f.stamp]) for f in frames]
    return frames, poses, bag
