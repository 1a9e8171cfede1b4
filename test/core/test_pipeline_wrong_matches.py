"""Nothing silently wrong: on the toy bag, whose upright probe matches of pairs 0-1 and 0-2 are wrong as a set
(similar textures on the toy's parts, self-consistent), every view is refused with a reason or right (< 2 deg),
never registered wrong.
The right set of pair 0-1 is a quarter turn away, but the poses it gives are 15-17 deg off (BENCHMARKS.md, "The toy
bag's turns"): a change that registers them must make them right, not relax this test."""
from __future__ import annotations

from pathlib import Path

import pytest

from poseprobe_ros.bagio.reader import read_capture_bag
from poseprobe_ros.core.config import PipelineConfig
from poseprobe_ros.core.evaluation import evaluate_poses
from poseprobe_ros.core.pipeline import estimate_capture

BAG = Path(__file__).resolve().parents[2] / "bags" / "synth_toy_3view.mcap"


@pytest.mark.skipif(not BAG.exists(), reason=f"{BAG} not present")
def test_wrong_match_sets_are_refused_with_a_reason():
    bag = read_capture_bag(BAG)
    run = estimate_capture(bag.frames, PipelineConfig(), max_steps=0)
    assert run.pipeline.candidate_estimates()[0].registered  # mask alignment (held back while nothing confirms it)
    refused = [e for e in run.estimates if not e.registered]
    assert all(e.reason and e.T_probe_camera is None for e in refused)
    registered = [(e.stamp, e.T_probe_camera) for e in run.estimates if e.registered]
    # refused or right, per view: a lone reported view has nothing to agree with and must be held back, and every
    # reported view of two or more must be within 2 deg (the trust benchmark's "right")
    assert len(registered) != 1, [e.reason for e in run.estimates]
    if registered:
        errors = evaluate_poses(registered, bag.ground_truth).by_alignment["pair_anchored"].rot_deg
        assert max(errors.values()) < 2.0, (errors, [e.reason for e in run.estimates])
