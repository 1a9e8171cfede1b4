"""Integration: a tiny scene trained on a downscaled shared synthetic bag (ground-truth poses) fits its training views."""
from __future__ import annotations


import numpy as np
import pytest

from poseprobe_ros.core.novel_view_eval import NovelViewEvalConfig, evaluate_novel_views, identity_sim3
from poseprobe_ros.core.scene.branch import SceneBranchConfig, SceneLossConfig
from poseprobe_ros.core.scene.metrics import psnr
from poseprobe_ros.core.scene.depth_support import KeyframeDepths
from poseprobe_ros.core.scene.renders import RenderRequest, write_renders
from poseprobe_ros.core.scene.sampling import SamplingConfig
from poseprobe_ros.core.scene.train import downscale_frame, train_scene

@pytest.fixture
def fake_clock(monkeypatch):
    """train.py's clock replaced by {"t": seconds} that the test advances: exact, whatever the box's load."""
    import poseprobe_ros.core.scene.train as train_mod

    clock = {"t": 0.0}

    class FakeTime:
        @staticmethod
        def perf_counter() -> float:
            return clock["t"]

    monkeypatch.setattr(train_mod, "time", FakeTime)
    return clock


TRAIN_PSNR_DB = 22.0  # stated target on the 60x45 training views after 200 steps (grid field, 64^3)


def test_tiny_scene_reaches_training_psnr(synth_views, tmp_path):
    frames, poses, bag = synth_views
    cfg = SceneBranchConfig(n_rays=256, sampling=SamplingConfig(n_samples=32),
                            losses=SceneLossConfig(use_fea=False, use_geo=False))
    cfg.grid.resolution = 64
    branch, stats = train_scene(frames, poses, cfg, max_steps=200)
    assert stats.steps == 200
    values = [psnr(branch.render(T, f.camera)[0], f.rgb) for T, f in zip(poses, frames)]
    assert min(values) > TRAIN_PSNR_DB, values

    # Held-out views with identity Sim(3) (trained in the world frame): renders + finite metrics.
    from dataclasses import replace

    from poseprobe_ros.core.types import Frame
    ev = bag.ground_truth.eval_views[0]
    small = downscale_frame(Frame(ev.stamp, ev.rgb, np.zeros(ev.rgb.shape[:2], bool), ev.camera), 8)
    metrics, held = evaluate_novel_views(branch, [replace(ev, rgb=small.rgb, camera=small.camera)], identity_sim3(),
                                         NovelViewEvalConfig(test_time_steps=5, test_time_rays=64))
    assert np.isfinite(metrics["without_refinement"]["psnr"]) and 0 < metrics["with_refinement"]["ssim"] <= 1
    paths = write_renders(tmp_path, KeyframeDepths(branch), [RenderRequest("kf0", poses[0], frames[0].camera,
                                                                          frames[0].rgb)], held)
    names = {p.name for p in paths}
    assert {"kf0_rgb.png", "kf0_depth.png", "kf0_depth.npy", "kf0_sheet.png"} <= names
    assert any(n.endswith("_sheet.png") and n.startswith("eval_") for n in names)
    depth = np.load(tmp_path / "renders" / "kf0_depth.npy")
    assert depth.dtype == np.float32 and depth.shape == (frames[0].camera.height, frames[0].camera.width)
    # written with the depth check: NaN where no second keyframe backs the depth, the field's depth elsewhere
    # (this 200-step 60x45 field has little geometry yet: the benchmark measures the share on real fields)
    raw = branch.render(poses[0], frames[0].camera)[1]
    valid = np.isfinite(depth)
    assert 0.0 < valid.mean() < 1.0 and np.allclose(depth[valid], raw[valid])


def test_budget_holds_when_steps_get_dearer_as_the_pyramid_opens(synth_views, fake_clock, monkeypatch):
    """Budgeted training re-times its steps: a fine level that opens late costs 4x, the schedule still ends on time.

    A fake clock (advanced by every loss call, 4x once the finest grid level is open) makes this exact
    and independent of the box's load.
    """
    import poseprobe_ros.core.scene.train as train_mod

    frames, poses, _ = synth_views
    real_loss = train_mod.SceneBranch.loss

    def timed_loss(self, step):
        out = real_loss(self, step)  # sets the c2f progress, so the level weights are this step's
        fake_clock["t"] += 0.1 + 0.3 * float(self.field.level_weights[-1])
        return out

    monkeypatch.setattr(train_mod.SceneBranch, "loss", timed_loss)
    cfg = SceneBranchConfig(n_rays=64, sampling=SamplingConfig(n_samples=16),
                            losses=SceneLossConfig(use_fea=False, use_geo=False, use_tv=False))
    cfg.grid.resolution, cfg.grid.coarse_levels = 16, 1
    budget = 40.0
    branch, stats = train_scene(frames, poses, cfg, budget_s=budget)
    # Timed on the cheap first steps alone, the schedule would ask for ~400 steps and overrun 1.15x the
    # budget (the early-stop guard); re-timed, it finishes its own schedule, with the fine level fully open.
    assert stats.steps == branch.config.total_steps
    assert fake_clock["t"] <= 1.05 * budget, fake_clock["t"]
    assert float(branch.field.level_weights[-1]) == 1.0


def test_budget_shorter_than_the_calibration_steps_still_sets_a_schedule(synth_views, fake_clock, monkeypatch):
    """A budget of 5 one-second steps (fewer than the 8 calibration steps): the schedule is set from the
    steps taken, so training ends on time with the c2f window (the fine grid level) fully open."""
    import poseprobe_ros.core.scene.train as train_mod

    frames, poses, _ = synth_views
    real_loss = train_mod.SceneBranch.loss

    def timed_loss(self, step):
        fake_clock["t"] += 1.0
        return real_loss(self, step)

    monkeypatch.setattr(train_mod.SceneBranch, "loss", timed_loss)
    cfg = SceneBranchConfig(n_rays=64, sampling=SamplingConfig(n_samples=16),
                            losses=SceneLossConfig(use_fea=False, use_geo=False, use_tv=False))
    cfg.grid.resolution, cfg.grid.coarse_levels = 16, 1
    branch, stats = train_scene(frames, poses, cfg, budget_s=5.0)
    assert branch.config.total_steps == stats.steps == 5 and not stats.stopped
    assert fake_clock["t"] <= 5.0
    assert float(branch.field.level_weights[-1]) == 1.0
