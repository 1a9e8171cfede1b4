"""Integration: a tiny scene trained on a downscaled shared synthetic bag (ground-truth poses) fits its training views."""
from __future__ import annotations


import numpy as np

from poseprobe_ros.core.novel_view_eval import NovelViewEvalConfig, evaluate_novel_views, identity_sim3
from poseprobe_ros.core.scene.branch import SceneBranchConfig, SceneLossConfig
from poseprobe_ros.core.scene.metrics import psnr
from poseprobe_ros.core.scene.renders import RenderRequest, write_renders
from poseprobe_ros.core.scene.sampling import SamplingConfig
from poseprobe_ros.core.scene.train import downscale_frame, train_scene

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
    paths = write_renders(tmp_path, branch, [RenderRequest("kf0", poses[0], frames[0].camera, frames[0].rgb)], held)
    names = {p.name for p in paths}
    assert {"kf0_rgb.png", "kf0_depth.png", "kf0_depth.npy", "kf0_sheet.png"} <= names
    assert any(n.endswith("_sheet.png") and n.startswith("eval_") for n in names)
    depth = np.load(tmp_path / "renders" / "kf0_depth.npy")
    assert depth.dtype == np.float32 and depth.shape == (frames[0].camera.height, frames[0].camera.width)
