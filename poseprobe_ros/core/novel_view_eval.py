"""Novel-view synthesis evaluation (Metrics): held-out poses mapped by the training-pose Sim(3), test-time pose refinement, PSNR/SSIM/LPIPS.

Convention:
    * `Sim3` (core/geometry/alignment.py) maps the estimated probe frame into the ground-truth
      world frame: x_world = s R x_probe + t. A held-out T_world_camera becomes
      T_probe_camera = [R^T R_wc | R^T (t_wc - t) / s].
    * Test-time refinement follows the project's pose-delta convention
      T_probe_camera = T_init @ se3_exp(xi), xi rotation first (core/geometry/se3.py),
      optimising only xi against the held-out image with the scene frozen.
    * Ground truth enters here only, never the estimator.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from .geometry.alignment import Sim3, umeyama
from .geometry.camera import undistort_image
from .geometry.se3 import se3_exp
from .scene.branch import SceneBranch
from .scene.metrics import lpips_or_reason, psnr, ssim
from .scene.sampling import render_rays
from .types import EvalView, Frame


def probe_from_world(sim3: Sim3, T_world_camera: np.ndarray) -> np.ndarray:
    """T_probe_camera [4,4] (estimate frame) of a camera given in the ground-truth world frame.

    Inverse of `Sim3.apply_pose`: rotation R^T R_wc, centre R^T (t_wc - t) / s.
    """
    T = np.asarray(T_world_camera, dtype=np.float64)
    out = np.eye(4)
    out[:3, :3] = sim3.R.T @ T[:3, :3]
    out[:3, 3] = sim3.R.T @ (T[:3, 3] - sim3.t) / sim3.s
    return out


def identity_sim3(t: np.ndarray | None = None) -> Sim3:
    """Sim(3) with unit scale and no rotation (estimate frame = world frame shifted by t)."""
    return Sim3(1.0, np.eye(3), np.zeros(3) if t is None else np.asarray(t, dtype=np.float64))


def align_training_poses(T_probe_camera_est: list[np.ndarray], T_world_camera_gt: list[np.ndarray]) -> Sim3:
    """Sim(3) (Umeyama on camera centres, core/geometry/alignment.py) from estimated to ground-truth training poses."""
    src = np.stack([np.asarray(T)[:3, 3] for T in T_probe_camera_est])  # [V,3]
    dst = np.stack([np.asarray(T)[:3, 3] for T in T_world_camera_gt])  # [V,3]
    return umeyama(src, dst, with_scale=True)


@dataclass
class NovelViewEvalConfig:
    """Test-time pose refinement and rendering of held-out views."""

    test_time_steps: int = 100
    """Adam steps of photometric pose refinement per held-out view (0 disables it)."""
    test_time_rays: int = 512
    """Random pixel rays per refinement step."""
    test_time_lr: float = 2e-3
    """Initial Adam learning rate of the pose delta, decayed x0.1 over the steps."""
    compute_lpips: bool = True
    """Try LPIPS (only where its weights are on disk)."""


def refine_eval_pose(branch: SceneBranch, T_init: np.ndarray, rgb: np.ndarray, K: np.ndarray,
                     config: NovelViewEvalConfig, seed: int = 0) -> np.ndarray:
    """Photometric test-time refinement of one held-out pose with the scene frozen: T_init @ se3_exp(xi)."""
    if config.test_time_steps <= 0:
        return np.asarray(T_init, dtype=np.float64)
    dev = branch.device
    scale = branch._ensure_scale()
    target = torch.from_numpy(np.ascontiguousarray(rgb)).float().div(255.0).to(dev).reshape(-1, 3)  # [HW,3]
    h, w = rgb.shape[:2]
    T0 = torch.as_tensor(np.asarray(T_init), dtype=torch.float32, device=dev)
    Kt = torch.as_tensor(np.asarray(K), dtype=torch.float32, device=dev)
    xi = torch.zeros(6, device=dev, requires_grad=True)
    opt = torch.optim.Adam([xi], lr=config.test_time_lr)
    gen = torch.Generator().manual_seed(seed)
    from .geometry.camera import camera_rays

    requires = [p.requires_grad for p in branch.field.parameters()]
    for p in branch.field.parameters():
        p.requires_grad_(False)
    try:
        for step in range(config.test_time_steps):
            for g in opt.param_groups:
                g["lr"] = config.test_time_lr * 0.1 ** (step / config.test_time_steps)
            flat = torch.randint(0, h * w, (config.test_time_rays,), generator=gen).to(dev)
            uv = torch.stack([flat % w, flat // w], dim=-1).float()  # [n,2]
            T = T0 @ se3_exp(xi)  # [4,4]
            o, d = camera_rays(T, Kt, uv)
            out = render_rays(branch.field, o * scale, d, branch.config.sampling, stratified=True)
            loss = ((out.rgb - target[flat]) ** 2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
    finally:
        for p, r in zip(branch.field.parameters(), requires):
            p.requires_grad_(r)
    with torch.no_grad():
        return (T0.double() @ se3_exp(xi.detach().double())).cpu().numpy()


@dataclass
class HeldOutRender:
    """One held-out view as evaluated: the pose used, the render and the reference."""

    name: str
    T_probe_camera: np.ndarray
    rgb: np.ndarray  # [H,W,3] uint8 render
    depth: np.ndarray  # [H,W] float32
    reference: np.ndarray  # [H,W,3] uint8 ground truth (undistorted)
    camera: object


def evaluate_novel_views(branch: SceneBranch, eval_views: list[EvalView], sim3: Sim3,
                         config: NovelViewEvalConfig | None = None) -> tuple[dict, list[HeldOutRender]]:
    """PSNR/SSIM(/LPIPS) of held-out views without and with test-time pose refinement.

    Returns:
        metrics {"without_refinement": {...}, "with_refinement": {...}, "per_view": [...],
        "lpips_reason": str | None, "wall_s": float} and the refined renders (for write_renders).
    """
    config = config or NovelViewEvalConfig()
    t0 = time.perf_counter()
    branch.field.set_progress(1.0)
    per_view, renders = [], []
    lpips_reason = None
    for k, ev in enumerate(eval_views):
        reference = undistort_image(ev.rgb, ev.camera)
        T_init = probe_from_world(sim3, ev.T_world_camera)
        entry = {"stamp": ev.stamp.to_tum()}
        for label, T in (("without_refinement", T_init),
                         ("with_refinement", refine_eval_pose(branch, T_init, reference, ev.camera.K, config, k))):
            rgb, depth = branch.render(T, ev.camera)
            m = {"psnr": psnr(rgb, reference), "ssim": ssim(rgb, reference), "lpips": None}
            if config.compute_lpips:
                m["lpips"], lpips_reason = lpips_or_reason(rgb, reference)
            entry[label] = m
            if label == "with_refinement":
                renders.append(HeldOutRender(f"eval_{k:02d}_{ev.stamp.to_tum()}", T, rgb, depth, reference, ev.camera))
        per_view.append(entry)
    metrics: dict = {"per_view": per_view, "lpips_reason": lpips_reason if config.compute_lpips else "disabled",
                     "test_time_steps": config.test_time_steps}
    for label in ("without_refinement", "with_refinement"):
        vals = [v[label] for v in per_view]
        metrics[label] = {
            "psnr": float(np.mean([v["psnr"] for v in vals])) if vals else None,
            "ssim": float(np.mean([v["ssim"] for v in vals])) if vals else None,
            "lpips": (float(np.mean([v["lpips"] for v in vals]))
                      if vals and all(v["lpips"] is not None for v in vals) else None),
        }
    metrics["wall_s"] = time.perf_counter() - t0
    return metrics, renders


def model_free_baselines(frames: list[Frame], T_world_camera_train: list[np.ndarray | None],
                         eval_views: list[EvalView]) -> dict:
    """PSNR/SSIM that held-out views get from images alone, no scene model: the scale a render's score needs.

    * "mean_colour": a constant image of the training views' mean colour;
    * "nearest_view": the training image whose optical axis is closest to the held-out one, unwarped
      (None where a training pose is unknown or the image sizes differ).
    Both undistorted like the references `evaluate_novel_views` scores.
    """
    train = [undistort_image(f.rgb, f.camera)[..., :3] for f in frames]
    mean = np.mean([t.reshape(-1, 3).astype(np.float64).mean(0) for t in train], axis=0)
    per_view = []
    for ev in eval_views:
        reference = undistort_image(ev.rgb, ev.camera)[..., :3]
        constant = np.broadcast_to(np.round(mean).astype(np.uint8), reference.shape)
        entry = {"stamp": ev.stamp.to_tum(), "mean_colour": {"psnr": psnr(constant, reference),
                                                                "ssim": ssim(constant, reference)}, "nearest_view": None}
        axes = [None if T is None else np.asarray(T)[:3, 2] for T in T_world_camera_train]
        if all(a is not None for a in axes):
            k = int(np.argmax([a @ np.asarray(ev.T_world_camera)[:3, 2] for a in axes]))
            if train[k].shape == reference.shape:
                entry["nearest_view"] = {"stamp": frames[k].stamp.to_tum(), "psnr": psnr(train[k], reference),
                                         "ssim": ssim(train[k], reference)}
        per_view.append(entry)
    nearest = [v["nearest_view"]["psnr"] for v in per_view if v["nearest_view"] is not None]
    return {"per_view": per_view,
            "mean_colour_psnr": float(np.mean([v["mean_colour"]["psnr"] for v in per_view])) if per_view else None,
            "nearest_view_psnr": float(np.mean(nearest)) if nearest and len(nearest) == len(per_view) else None}
