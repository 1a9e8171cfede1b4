"""Six views of a box through the default pipeline (issue 22, item 7): per view, right (< 2 deg, the trust
benchmark's "right") or refused with a reason, never registered wrong, and most of them reported. The capture is
rendered at 320x240 to keep matching near two minutes on two cores (the probe crop is matched at the same size
whatever the image's); the bundled 6-view bags are benchmarked in BENCHMARKS.md, not here."""
from __future__ import annotations

from poseprobe_ros.bagio.reader import read_capture_bag
from poseprobe_ros.core.config import PipelineConfig
from poseprobe_ros.core.pipeline import estimate_capture
from poseprobe_ros.synth.capture import CaptureConfig, make_capture, write_capture_bag
from poseprobe_ros.synth.scene import SceneConfig
from poseprobe_ros.synth.views import ViewConfig
from per_view_verdicts import assert_right_or_refused


def test_six_views_of_a_box_are_right_or_refused_per_view(tmp_path):
    config = CaptureConfig(seed=7101, probe_kind="box", n_views=6, n_eval=0, scene=SceneConfig(probe_kind="box"),
                           views=ViewConfig(width=320, height=240, fx_range=(270.0, 330.0)))
    bag = read_capture_bag(write_capture_bag(make_capture(config), tmp_path / "box_6view.mcap"))
    run = estimate_capture(bag.frames, PipelineConfig(), max_steps=0)
    assert len(run.estimates) == 6
    # measured when written: 6 of 6 reported, 0.18-0.35 deg; a change that refuses views here must say why
    assert_right_or_refused(run.estimates, bag.ground_truth, min_reported=5)
