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

from ..geometry.se3 import rotation_angle_deg
from ..novel_view_eval import NovelViewEvalConfig, align_training_poses, evaluate_novel_views, model_free_baselines
from ..types import CameraIntrinsics, EvalView, Frame, GroundTruth
from .branch import SceneBranchConfig
from .depth_support import KeyframeDepths, valid_fraction
from .joint import JointObject
from .metrics import psnr
from .plane_sweep import PlaneSweepConfig, plane_sweep_priors
from .renders import RenderRequest, write_renders
from .train import downscale_frame, train_scene


@dataclass
class SceneStageConfig:
    """Budget and resolution of the scene stage."""

    budget_s: float = 300.0
    """Training wall-clock budget (seconds); the step count is calibrated to it."""
    max_steps: int | None = None
    """A fixed number of training steps instead of the budget (reproducible runs and tests)."""
    downscale: int = 1
    """Train and render at 1/downscale of the keyframes' resolution (CPU cost grows with pixels)."""
    branch: SceneBranchConfig = field(default_factory=lambda: SceneBranchConfig(n_rays=512))
    """Scene branch settings (512 rays a step: the paper's 1024 halves the steps a CPU budget buys)."""
    evaluation: NovelViewEvalConfig = field(default_factory=NovelViewEvalConfig)
    scene_matches: bool = True
    """Full-image matches for L_GeoSce (core/init/matching.py)."""
    match_epipolar_px: float = 8.0
    """Scene matches must agree with the keyframes' poses within this Sampson distance (pixels at the stage's
    resolution; 0 = no check), as the pose pipeline asks of its own scene matches
    (`bundle_adjust.scene_epipolar_px`), before the plane sweep's range and the branch take them. Why: the
    branch's fundamental-matrix RANSAC, fitted to few wide-baseline matches, keeps wrong ones too."""
    refine_poses: bool = False
    """Refine the keyframe poses jointly with the scene (paper: poses optimised in the first 30 % of training,
    `branch.pose_fraction`); the first keyframe stays fixed (it holds the probe frame's gauge). Off by
    default: it improves the renders but makes the poses worse against the ground truth, the translation above
    all (BENCHMARKS.md, "Scene branch"), so the scene must not move the poses unasked."""
    pose_lr: float = 1e-4
    """Adam learning rate of the pose deltas, decayed x0.1; the paper's 1e-3 made the poses worse here
    (BENCHMARKS.md, "Scene branch")."""
    depth_priors: bool = True
    """Plane-sweep depth priors of the keyframes (scene/plane_sweep.py) for the branch's dense depth term."""
    plane_sweep: PlaneSweepConfig = field(default_factory=PlaneSweepConfig)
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


def pose_consistent_matches(frames: Sequence[Frame], poses: Sequence[np.ndarray], matches,
                            max_px: float) -> tuple[list, int]:
    """The matches within `max_px` (Sampson distance, undistorted pixels) of the poses' epipolar lines, and how
    many were dropped. `max_px` <= 0 keeps all."""
    from ..geometry.camera import undistort_uv
    from ..init.matching import Matches
    from ..geometry.epipolar import sampson_px

    if max_px <= 0:
        return list(matches), 0
    out, dropped = [], 0
    for a, b, m in matches:
        ka, kb = frames[a].camera, frames[b].camera
        uv_a, uv_b = np.asarray(m.uv_a, np.float64).reshape(-1, 2), np.asarray(m.uv_b, np.float64).reshape(-1, 2)
        err = sampson_px(np.asarray(poses[a], np.float64), np.asarray(ka.K), np.asarray(poses[b], np.float64),
                         np.asarray(kb.K), undistort_uv(uv_a, ka), undistort_uv(uv_b, kb)) if len(uv_a) else np.zeros(0)
        keep = err < max_px
        dropped += int((~keep).sum())
        out.append((a, b, Matches(uv_a[keep], uv_b[keep], np.asarray(m.confidence, np.float64).reshape(-1)[keep])))
    return out, dropped


def stage_matches(frames: Sequence[Frame], poses: Sequence[np.ndarray], cfg: SceneStageConfig) -> tuple[list, str]:
    """The stage's scene matches (none if `cfg.scene_matches` is off), those off the poses' epipolar lines dropped,
    and a one-line note."""
    if not cfg.scene_matches:
        return [], "L_GeoSce off"
    matches, note = full_image_matches(frames, cfg.device)
    if matches:
        matches, dropped = pose_consistent_matches(frames, poses, matches, cfg.match_epipolar_px)
        note += f", {dropped} of them > {cfg.match_epipolar_px:g} px off the poses' epipolar lines dropped"
    return matches, note


def sweep_range(frames: Sequence[Frame], poses: Sequence[np.ndarray], matches) -> tuple[float, float]:
    """Camera-depth range to sweep: the triangulated matches' 2-98 % depths, widened; else 0.3-3x the camera distance."""
    from ..geometry.camera import undistort_uv
    from ..optim.bundle_adjust import triangulate_midpoints

    z = []
    for a, b, m in matches:
        if len(m.uv_a) == 0:
            continue
        ka, kb = frames[a].camera, frames[b].camera
        X, _ = triangulate_midpoints(poses[a], np.asarray(ka.K), undistort_uv(np.asarray(m.uv_a, float), ka),
                                     poses[b], np.asarray(kb.K), undistort_uv(np.asarray(m.uv_b, float), kb))
        for i in (a, b):
            Xc = (np.linalg.inv(poses[i]) @ np.c_[X, np.ones(len(X))].T)[2]
            z.append(Xc[Xc > 0])
    z = np.concatenate(z) if z else np.zeros(0)
    if len(z) >= 16:
        return float(np.percentile(z, 2) * 0.8), float(np.percentile(z, 98) * 1.25)
    dist = float(np.mean([np.linalg.norm(np.asarray(T)[:3, 3]) for T in poses]))
    return 0.3 * dist, 3.0 * dist


def keyframe_depth_priors(frames: Sequence[Frame], poses: Sequence[np.ndarray], matches,
                          config: PlaneSweepConfig) -> tuple[dict[int, np.ndarray], str]:
    """{index: plane-sweep camera-depth map (0 = unknown)} of the keyframes and a one-line note."""
    from ..geometry.camera import undistort_image

    z_range = sweep_range(frames, poses, matches)
    images = [undistort_image(f.rgb, f.camera) for f in frames]
    priors = plane_sweep_priors(images, [np.asarray(f.camera.K) for f in frames], poses, z_range, config)
    share = ", ".join(f"{p.valid.mean() * 100:.0f}%" for p in priors)
    normals = "".join(f", planes along n = ({p.normal[0]:.2f}, {p.normal[1]:.2f}, {p.normal[2]:.2f})"
                      for p in priors[0].planes)
    return ({i: p.depth for i, p in enumerate(priors)},
            f"plane-sweep depth on {share} of the pixels (z {z_range[0]:.2f}-{z_range[1]:.2f}{normals})")


def _downscaled_eval_views(views: Sequence[EvalView], factor: int) -> list[EvalView]:
    if factor == 1:
        return list(views)
    out = []
    for ev in views:
        f = downscale_frame(Frame(ev.stamp, ev.rgb, np.zeros(ev.rgb.shape[:2], bool), ev.camera), factor)
        out.append(replace(ev, rgb=f.rgb, camera=f.camera))
    return out


def probe_depth_prior(frame: Frame, probe_depth: np.ndarray, factor: int) -> np.ndarray:
    """The probe's camera-z map of an undistorted keyframe, kept on its (undistorted) mask, at 1/factor.

    Args:
        frame: the keyframe at full resolution (its mask says where the probe is seen, not occluded).
        probe_depth: camera z of the probe's surface from this keyframe's pose, 0 = no hit, cast at the
            stage's camera as `render_probe_depths` does: [H/factor, W/factor].
    Returns:
        [H/factor, W/factor] float32, 0 = no probe depth.
    """
    from ..geometry.camera import undistort_image

    h, w = frame.camera.height // factor, frame.camera.width // factor
    if probe_depth.shape != (h, w):
        raise ValueError(f"probe depth {probe_depth.shape} of {frame.stamp} is not at the stage's resolution "
                         f"{(h, w)} (1/{factor}; cast it with render_probe_depths)")
    mask = undistort_image((frame.mask > 0).astype(np.uint8), frame.camera, nearest=True) > 0
    if factor > 1:  # the full-resolution mask pixel nearest each small pixel's centre
        mask = mask[factor // 2: h * factor: factor, factor // 2: w * factor: factor]
    return np.ascontiguousarray(np.where(mask & np.isfinite(probe_depth), probe_depth, 0.0), dtype=np.float32)


def render_probe_depths(render: Callable[[np.ndarray, CameraIntrinsics], tuple], frames: Sequence[Frame],
                        poses: Sequence[np.ndarray], factor: int) -> list[np.ndarray]:
    """The probe's camera-z map of each keyframe, cast directly at the stage's camera (1/factor: a full-resolution
    cast would cost factor^2 as much only to be subsampled).

    Args:
        render: `render(T_probe_camera, camera) -> (rgb, depth)` of the pose pipeline's probe
            (`PoseProbePipeline.render`).
    Returns:
        [H/factor, W/factor] float32 per keyframe, 0 = no hit (`fit_scene(probe_depths=...)` takes them).
    """
    return [np.asarray(render(np.asarray(T, np.float64), downscale_frame(f, factor).camera)[1], np.float32)
            for f, T in zip(frames, poses)]


def _merge_probe_depths(priors: dict[int, np.ndarray] | None, probe: Sequence[np.ndarray]) -> tuple[dict, str]:
    """Plane-sweep depth where it has one (measured), the probe's elsewhere on its mask (a model)."""
    merged, added = {}, []
    for i, z_probe in enumerate(probe):
        z = priors.get(i) if priors else None
        z = np.zeros_like(z_probe) if z is None else z
        fill = (z <= 0) & (z_probe > 0)
        merged[i] = np.where(fill, z_probe, z).astype(np.float32)
        added.append(fill.mean())
    return merged, "probe depth added on " + ", ".join(f"{a * 100:.0f}%" for a in added) + " of the pixels"


def fit_scene(frames: Sequence[Frame], poses: Sequence[np.ndarray], config: SceneStageConfig | None = None,
              log: Callable[[str], None] | None = None,
              should_stop: Callable[[], bool] | None = None,
              probe_depths: Sequence[np.ndarray] | None = None,
              joint: JointObject | None = None) -> tuple[object, dict]:
    """Train the scene branch on (frames, T_probe_camera poses): full-image matches, depth priors, budget.

    `joint` (opt-in): the learned object branch trains with the scene (L = lambda L_Obj + L_Sce, both on its
    poses, refined in the first 30 % of the steps; core/scene/joint.py). `poses` must then be its current
    poses of `joint.view_ids` (checked); the metrics' T_probe_camera are its poses afterwards.

    `probe_depths` (opt-in): per keyframe, the probe's camera-z map of the undistorted view (0 = no probe) at
    the stage's resolution (`render_probe_depths`). They fill the dense depth prior on the
    probe's mask wherever the plane sweep found no depth: the probe's estimated shape constrains the scene
    there too -- as far as that shape is right (BENCHMARKS.md, "The probe's shape as a depth prior": a cuboid
    on DTU's bricks-and-tools probe lowered the held-out PSNR).

    Returns the trained SceneBranch (render it at any pose and camera) and the training metrics
    {"budget_s", "train_wall_s", "train_steps", "ms_per_step", "resolution", "matches", "final_losses",
    "stopped"}; `should_stop` (polled every step) ends the training early, e.g. when the node shuts down.
    """
    cfg = config or SceneStageConfig()
    probe = _probe_priors(frames, probe_depths, cfg)
    return _fit_downscaled([downscale_frame(f, cfg.downscale) for f in frames], poses, cfg, log, should_stop, probe,
                           joint)


def _probe_priors(frames: Sequence[Frame], probe_depths: Sequence[np.ndarray] | None,
                  cfg: SceneStageConfig) -> list[np.ndarray] | None:
    if probe_depths is None:
        return None
    if len(probe_depths) != len(frames):
        raise ValueError(f"{len(probe_depths)} probe depth maps for {len(frames)} keyframes")
    return [probe_depth_prior(f, np.asarray(z), cfg.downscale) for f, z in zip(frames, probe_depths)]


def _fit_downscaled(frames: Sequence[Frame], poses: Sequence[np.ndarray], cfg: SceneStageConfig,
                    log: Callable[[str], None] | None,
                    should_stop: Callable[[], bool] | None = None,
                    probe: Sequence[np.ndarray] | None = None,
                    joint: JointObject | None = None) -> tuple[object, dict]:
    """fit_scene on frames already at the stage's resolution (`probe`: from `_probe_priors`, same resolution)."""
    say = log or (lambda s: None)
    poses = [np.asarray(T, dtype=np.float64) for T in poses]
    if joint is not None:
        if len(joint.view_ids) != len(frames):
            raise ValueError(f"joint training: {len(joint.view_ids)} object-branch views for {len(frames)} keyframes")
        start = [joint.branch.T_probe_camera(v) for v in joint.view_ids]
        if not all(np.allclose(a, b, atol=1e-6) for a, b in zip(poses, start)):
            raise ValueError("joint training: the poses given are not the object branch's current ones")
    matches, note = stage_matches(frames, poses, cfg)
    say(f"scene stage: {len(frames)} views {frames[0].camera.width}x{frames[0].camera.height}, {note}")
    priors = None
    if cfg.depth_priors and len(frames) > 1:
        t_sweep = time.perf_counter()
        priors, sweep_note = keyframe_depth_priors(frames, poses, matches, cfg.plane_sweep)
        note += f"; {sweep_note} in {time.perf_counter() - t_sweep:.1f} s"
        say(f"scene stage: {sweep_note}")
    if probe is not None:
        priors, probe_note = _merge_probe_depths(priors, probe)
        note += f"; {probe_note}"
        say(f"scene stage: {probe_note}")
    if joint is not None:  # the object branch's poses, shared by both branches
        pose_fn, deltas = joint.pose_fn, joint.pose_parameters()
    else:
        pose_fn, deltas = _pose_deltas(poses, cfg.device) if cfg.refine_poses else (poses, None)
    branch, stats = train_scene(frames, pose_fn, replace(cfg.branch, device=cfg.device), budget_s=cfg.budget_s,
                                matches=matches, depth_priors=priors, pose_parameters=deltas, pose_lr=cfg.pose_lr,
                                max_steps=cfg.max_steps, should_stop=should_stop, log=say, joint=joint)
    metrics: dict = {"budget_s": cfg.budget_s, "train_wall_s": stats.wall_s, "train_steps": stats.steps,
                     "ms_per_step": stats.step_s * 1e3, "resolution": [frames[0].camera.width, frames[0].camera.height],
                     "matches": note, "final_losses": stats.final_losses, "stopped": stats.stopped}
    if joint is not None:
        refined = [np.asarray(joint.branch.T_probe_camera(v), dtype=np.float64) for v in joint.view_ids]
        metrics["joint_object"] = {"weight": joint.weight, "view_ids": [int(v) for v in joint.view_ids]}
    elif deltas:
        refined = poses[:1] + [pose_fn(i).detach().double().cpu().numpy() for i in range(1, len(poses))]
    else:
        refined = poses
    metrics["poses_refined"] = cfg.refine_poses or joint is not None
    metrics["pose_change_deg"] = [rotation_angle_deg(np.asarray(a)[:3, :3], np.asarray(b)[:3, :3]) for a, b in zip(poses, refined)]
    metrics["T_probe_camera"] = [np.asarray(T).tolist() for T in refined]
    return branch, metrics


def _pose_error(frames: Sequence[Frame], poses, ground_truth: GroundTruth) -> dict | None:
    """Mean rotation (deg) / translation (x100) error after Umeyama Sim(3), or None without ground truth."""
    from ..evaluation import evaluate_poses

    ev = evaluate_poses([(f.stamp, np.asarray(T)) for f, T in zip(frames, poses)], ground_truth)
    e = None if ev is None else ev.by_alignment.get("umeyama")
    return None if e is None else {"rot_deg": e.mean_rot_deg, "trans_x100": e.mean_trans_x100}


def _pose_deltas(poses: Sequence[np.ndarray], device: str):
    """pose_fn(i) = T_i @ se3_exp(xi_i) with xi_0 fixed at 0, and the trainable [6] deltas of views 1.."""
    import torch

    from ..geometry.se3 import se3_exp

    base = [torch.as_tensor(np.asarray(T), dtype=torch.float32, device=device) for T in poses]
    deltas = [torch.zeros(6, device=device, requires_grad=True) for _ in poses[1:]]

    def pose_fn(index: int):
        return base[index] if index == 0 else base[index] @ se3_exp(deltas[index - 1])

    return pose_fn, deltas


def run_scene_stage(frames: Sequence[Frame], poses: Sequence[np.ndarray], out_dir: str | Path,
                    config: SceneStageConfig | None = None, ground_truth: GroundTruth | None = None,
                    sim3=None, log: Callable[[str], None] | None = None,
                    probe_depths: Sequence[np.ndarray] | None = None,
                    joint: JointObject | None = None) -> tuple[dict, object]:
    """Train on (frames, T_probe_camera poses), write out_dir/renders/, return (metrics dict, branch).

    Args:
        frames: the registered keyframes.
        poses: their estimated T_probe_camera [4,4].
        ground_truth: when it has held-out views and the keyframes' poses, those views are mapped into the
            probe frame by the Sim(3) of the training poses and scored (PSNR/SSIM/LPIPS).
        sim3: that Sim(3), when the caller already has it (e.g. ground-truth development runs).
        probe_depths: the probe's depth maps of the keyframes (see `fit_scene`).
        joint: train the learned object branch with the scene (see `fit_scene`).
    Returns:
        metrics {"train_wall_s", "train_steps", "ms_per_step", "train_view_psnr", "resolution",
        "novel_view" (or None with "novel_view_reason")} and the trained SceneBranch.
    """
    cfg = config or SceneStageConfig()
    t0 = time.perf_counter()
    probe = _probe_priors(frames, probe_depths, cfg)
    frames = [downscale_frame(f, cfg.downscale) for f in frames]
    branch, metrics = _fit_downscaled(frames, poses, cfg, log, probe=probe, joint=joint)
    depths = KeyframeDepths(branch)
    keyframes, held_out = score_scene(branch, metrics, frames, poses, cfg, ground_truth, sim3, depths)
    write_renders(out_dir, depths, keyframes, held_out)
    metrics["wall_s"] = time.perf_counter() - t0
    return metrics, branch


def score_scene(branch, metrics: dict, frames: Sequence[Frame], poses: Sequence[np.ndarray],
                config: SceneStageConfig | None = None, ground_truth: GroundTruth | None = None,
                sim3=None, depths: KeyframeDepths | None = None) -> tuple[list[RenderRequest], list]:
    """Score a trained branch into `metrics` (train-view PSNR, the share of valid depth, held-out views with ground
    truth, pose errors).

    Args:
        metrics: `fit_scene`'s metrics of `branch` (its "T_probe_camera" are the poses it ends with).
        frames: the keyframes at the stage's resolution; poses: the T_probe_camera it was trained from.
        depths: the branch's keyframe depths (built here when not given).
    Returns:
        the keyframe renders to write and the held-out renders, their depth NaN where unsupported (`write_renders`
        takes both).
    """
    cfg = config or SceneStageConfig()
    depths = depths or KeyframeDepths(branch)
    if ground_truth is not None and metrics["poses_refined"]:
        metrics["pose_error"] = {"before_scene": _pose_error(frames, poses, ground_truth),
                                 "after_scene": _pose_error(frames, metrics["T_probe_camera"], ground_truth)}
    poses = [np.asarray(T, dtype=np.float64) for T in metrics["T_probe_camera"]]  # refined, when refined
    keyframes, train_psnr, valid = [], [], []
    for i, f in enumerate(frames):
        rgb, depth = depths.render(poses[i], f.camera)
        train_psnr.append(psnr(rgb, f.rgb))
        valid.append(valid_fraction(depth))
        keyframes.append(RenderRequest(f"keyframe_{i:02d}_{f.stamp.to_tum()}", poses[i], f.camera, f.rgb))
    metrics["train_view_psnr"] = train_psnr
    metrics["depth_valid_fraction"] = {"keyframes": valid, "held_out": []}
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
        held_out = [replace(h, depth=depths.validate(h.depth, h.T_probe_camera, h.camera.K)) for h in held_out]
        metrics["depth_valid_fraction"]["held_out"] = [valid_fraction(h.depth) for h in held_out]
        metrics["novel_view"]["model_free_baselines"] = model_free_baselines(frames, gt_train, eval_views)
    return keyframes, held_out
