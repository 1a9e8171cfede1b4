"""The pose pipeline on the real DTU scan37 3-view bag (views 22, 25, 28): all registered, within the issue's targets."""
from __future__ import annotations

import pytest

from pipeline_bag_loader import SHARED_BAGS, load_capture
from poseprobe_ros.core.config import PipelineConfig
from poseprobe_ros.core.evaluation import evaluate_poses
from poseprobe_ros.core.pipeline import estimate_capture

BAG = SHARED_BAGS / "dtu_scan37_3view.mcap"

pytestmark = pytest.mark.skipif(not BAG.exists(), reason=f"{BAG} not present")


def test_dtu_scan37_3view_within_target():
    capture = load_capture(BAG)
    run = estimate_capture(capture.frames, PipelineConfig(), max_steps=3, steps_per_view=0)
    assert all(e.registered for e in run.estimates), [e.reason for e in run.estimates]
    ev = evaluate_poses([(e.stamp, e.T_probe_camera) for e in run.estimates], capture.ground_truth)
    # issue targets: rot < 1.0 deg, trans < 3.0 (x100, DTU units); measured 0.46-0.49 / 0.22-0.26 (Umeyama)
    assert ev.by_alignment["umeyama"].mean_rot_deg < 1.0
    assert ev.by_alignment["umeyama"].mean_trans_x100 < 3.0
    assert ev.by_alignment["pair_anchored"].mean_rot_deg < 1.0
