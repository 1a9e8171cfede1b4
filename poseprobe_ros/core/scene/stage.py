"""The scene stage of a run: train the scene branch on the posed keyframes, render them (and held-out views), score.

Shared by `replay_bag --scene-budget-s` and benchmarks/run_scene.py, so that what the benchmark
measures is what a user's results folder holds. Ground truth, when given, is used only after
training, to place and score the held-out views.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from ..novel_view_eval import NovelViewEvalConfig, align_training_poses, evaluate_novel_views
from ..types import EvalView, Frame, GroundTruth
from .branch import SceneBranchConfig
from .metrics import psnr
from .renders import RenderRequest, write_renders
from .train import downscale_frame, train_scene


@dataclass
class SceneStageConfig:
    """Budget and resolution of the scene stage."""

    budget_s: float = 300.0
    """Training wall-clock budget (seconds); the step count is calibrated to it."""
    downscale: int = 1
    """Train and render at 1/downscale of the keyframes' resolution (CPU cost grows with pixels)."""
    branch: SceneBranchConfig = field(default_factory=lambda: SceneBranchConfig(n_rays=512))
    """Scene branch settings (512 rays a step: the paper's 1024 halves the steps a CPU budget buys)."""
    evaluation: NovelViewEvalConfig = field(default_factory=NovelViewEvalConfig)
    scene_matches: bool = True
    """Full-image matches for L_GeoSce (core/init/matching.py)."""
    device: str = "cpu"


def full_image_matches(frames: Sequence[Frame], device: str = "cpu") -> tuple[list, str]:
    """(index_a, index_b, Matches) over every pair, whole images, and a one-line note."""
    from ..init.matching import Matcher, MatcherConfig

    matcher = Matcher(MatcherConfig(device=device))
    out = []
    for a in range(len(frames)):
        for b in range(a + 1, len(frames)):
            fa, fb = frames[a], frames[b]
            out.append((a, b, matcher.match(a, fa.rgb, fa.mask, b, fb.rgb, fb.mask, region="scene")))
    return out, f"{sum(len(m[2]) for m in out)} scene matches over {len(out)} pairs"


def _downscaled_eval_views(views: Sequence[EvalView], factor: int) -> list[EvalView]:
    if factor == 1:
        return list(views)
    out = []
    for ev in views:
        f = downscale_frame(Frame(ev.stamp, ev.rgb, np.zeros(ev.rgb.shape[:2], bool), ev.camera), factor)
        out.append(replace(ev, rgb=f.rgb, camera=f.camera))
    return out


def run_scene_stage(frames: Sequence[Frame], poses: Sequence[np.ndarray], out_dir: str | Path,
                    config: SceneStageConfig | None = None, ground_truth: GroundTruth | None = None,
                    sim3=None, log: Callable[[str], None] | None = None) -> tuple[dict, object]:
    """Train on (frames, T_probe_camera poses), write out_dir/renders/, return (metrics dict, branch).

    Args:
        frames: the registered keyframes.
        poses: their estimated T_probe_camera [4,4].
        ground_truth: when it has held-out views and the keyframes' poses, those views are mapped into the
            probe frame by the Sim(3) of the training poses and scored (PSNR/SSIM/LPIPS).
        sim3: that Sim(3), when the caller already has it (e.g. ground-truth development runs).
    Returns:
        metrics {"train_wall_s", "train_steps", "ms_per_step", "train_view_psnr", "resolution",
        "novel_view" (or None with "novel_view_reason")} and the trained SceneBranch.
    """
    cfg = config or SceneStageConfig()
    say = log or (lambda s: None)
    t0 = time.perf_counter()
    frames = [downscale_frame(f, cfg.downscale) for f in frames]
    poses = [np.asarray(T, dtype=np.float64) for T in poses]
    matches, note = full_image_matches(frames, cfg.device) if cfg.scene_matches else ([], "L_GeoSce off")
    say(f"scene stage: {len(frames)} views {frames[0].camera.width}x{frames[0].camera.height}, {note}")
    branch, stats = train_scene(frames, poses, replace(cfg.branch, device=cfg.device), budget_s=cfg.budget_s, matches=matches, log=say)
    metrics: dict = {"budget_s": cfg.budget_s, "train_wall_s": stats.wall_s, "train_steps": stats.steps,
                     "ms_per_step": stats.step_s * 1e3, "resolution": [frames[0].camera.width, frames[0].camera.height],
                     "matches": note, "final_losses": stats.final_losses}
    keyframes, train_psnr = [], []
    for i, f in enumerate(frames):
        rgb, _ = branch.render(poses[i], f.camera)
        train_psnr.append(psnr(rgb, f.rgb))
        keyframes.append(RenderRequest(f"keyframe_{i:02d}_{f.stamp.to_tum()}", poses[i], f.camera, f.rgb))
    metrics["train_view_psnr"] = train_psnr
    held_out = []
    gt_train = [] if ground_truth is None else [ground_truth.T_world_camera.get(f.stamp) for f in frames]
    if ground_truth is None or not ground_truth.eval_views:
        metrics["novel_view"], metrics["novel_view_reason"] = None, "no held-out views in the input"
    elif sim3 is None and (len(gt_train) < 3 or any(T is None for T in gt_train)):
        metrics["novel_view"] = None
        metrics["novel_view_reason"] = "held-out views need ground-truth poses of at least 3 keyframes (Sim(3))"
    else:
        sim3 = sim3 if sim3 is not None else align_training_poses(poses, gt_train)
        eval_views = _downscaled_eval_views(ground_truth.eval_views, cfg.downscale)
        metrics["novel_view"], held_out = evaluate_novel_views(branch, eval_views, sim3, cfg.evaluation)
    write_renders(out_dir, branch, keyframes, held_out)
    metrics["wall_s"] = time.perf_counter() - t0
    return metrics, branch
