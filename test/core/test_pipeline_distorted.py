"""A can seen through a plumb_bob lens (k1 about 0.09), written as a bag and read back as replay reads it: every view
is right (< 2 deg, the trust benchmark's "right") or refused with a reason, never registered wrong; the lens reaches
the pipeline (issue 22, items 5 and 7). Whether its pinhole twin agrees within 0.1 deg is benchmarks/distortion_twins.py's
question (BENCHMARKS.md: missed)."""
from __future__ import annotations

from poseprobe_ros.bagio.reader import read_capture_bag
from poseprobe_ros.core.config import PipelineConfig
from poseprobe_ros.core.pipeline import estimate_capture
from poseprobe_ros.synth.capture import CaptureConfig, make_capture, write_capture_bag
from poseprobe_ros.synth.scene import SceneConfig
from poseprobe_ros.synth.views import ViewConfig
from per_view_verdicts import assert_right_or_refused


def test_a_distorted_can_is_right_or_refused_per_view(tmp_path):
    config = CaptureConfig(seed=7031, probe_kind="can", n_views=3, n_eval=0, scene=SceneConfig(probe_kind="can"),
                           views=ViewConfig(distortion=True, k1_range=(0.08, 0.1)))
    bag = read_capture_bag(write_capture_bag(make_capture(config), tmp_path / "can_distorted.mcap"))
    assert all(abs(f.camera.D[0]) >= 0.08 for f in bag.frames)  # the lens travels with the frames
    run = estimate_capture(bag.frames, PipelineConfig(), max_steps=0)
    # measured when written: 3 of 3 reported, 0.48 and 0.53 deg; a change that refuses this capture must say why
    assert_right_or_refused(run.estimates, bag.ground_truth, min_reported=2)
