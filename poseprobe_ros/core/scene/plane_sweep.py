"""Dense depth priors for the scene branch by plane-sweep stereo over the posed keyframes (not in the paper).

Why: three wide-baseline views leave the scene field free to paint each view's colours anywhere along
its rays (measured: held-out views 13 deg from a keyframe come out at 11-12 dB PSNR on DTU). The poses
are known by now, so classic multi-view stereo gives a depth for every textured pixel; the scene
branch's depth prior (losses/ray_depth.py) then asks the field's ray weights to sit there.

Method (Collins' plane sweep, Gallup et al.'s fronto-parallel form): for each reference view and each
of `n_depths` hypotheses in inverse depth, every reference pixel is back-projected to that camera z,
projected into each other view and the warped grey image compared by zero-mean NCC over a small
window; the best source per hypothesis wins (occlusion robustness), the best hypothesis per pixel is
kept if its NCC is high and distinct, and finally only depths that the other views' depth maps
confirm (forward-backward reprojection) survive.

Convention: images undistorted (pinhole K), poses T_probe_camera [4,4], depths are camera z in the
poses' units.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F


@dataclass
class PlaneSweepConfig:
    """Plane-sweep settings."""

    n_depths: int = 96
    """Depth hypotheses between z_min and z_max, uniform in inverse depth (at least; see max_step_px)."""
    max_step_px: float = 1.0
    """More hypotheses than n_depths (up to max_depths) are swept until one inverse-depth step moves a pixel at
    most this far in the widest-baseline view pair (0 = n_depths exactly). Why: 96 steps over the synthetic
    box's range moved a pixel 5-10 px, over DTU scan37's 2.8 px, wider than the NCC peak of a 7x7 window
    (measured at half resolution, 300 steps, held-out PSNR / SSIM: DTU 14.24 / 0.498 with 96, 14.74 / 0.540
    with 256, 14.76 / 0.544 with this rule (268); the box 17.19 -> 17.45 -> 17.47 (512, the cap))."""
    max_depths: int = 512
    """Cap on the hypotheses (the sweep's time and memory grow with them)."""
    window: int = 7
    """Side of the NCC window (pixels, odd)."""
    min_ncc: float = 0.5
    """A pixel's best hypothesis must correlate at least this well..."""
    min_margin: float = 0.05
    """...and beat the best hypothesis outside +-2 depth steps by this NCC margin (no repeated texture). With
    steps of <= max_step_px this asks for a sharp peak: fewer pixels pass (DTU scan37 6-9 % against 9-12 % with
    96 steps) and they are worth more (see max_step_px); a zone of 6 px instead of 2 steps passed as many as
    before and lost the gain (14.26 dB)."""
    consistency_px: float = 1.5
    """Forward-backward reprojection tolerance (pixels) against another view's depth map."""
    consistency_rel_depth: float = 0.02
    """Relative depth tolerance of that check."""
    min_texture_std: float = 0.02
    """Windows flatter than this grey-level standard deviation (0-1 scale) get no depth."""
    max_side: int = 256
    """The sweep runs on images shrunk by an integer factor until their longer side is at most this,
    and the depths are spread back to full size (measured on DTU scan37: 9-13 % of the pixels get a
    confirmed depth at 200x150 against 4-6 % at 400x300 with the same window, and 4x faster)."""


@dataclass
class DepthPrior:
    """A dense depth prior of one view."""

    depth: np.ndarray  # [H,W] float32 camera z, poses' units (0 where invalid)
    valid: np.ndarray  # [H,W] bool
    ncc: np.ndarray  # [H,W] float32 best correlation


def _grey(rgb: np.ndarray) -> torch.Tensor:
    g = torch.from_numpy(np.ascontiguousarray(rgb[..., :3])).float().mean(-1) / 255.0  # [H,W]
    return g


def _box(x: torch.Tensor, k: int) -> torch.Tensor:
    """Mean over k x k windows of [B,H,W] (replicate border)."""
    x = F.pad(x[:, None], (k // 2,) * 4, mode="replicate")
    return F.avg_pool2d(x, k, stride=1)[:, 0]


def _backproject(K: np.ndarray, z: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """Camera-frame points [D,H*W,3] of every pixel at each depth z [D]."""
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    Kinv = torch.from_numpy(np.linalg.inv(K))
    rays = torch.stack([u.reshape(-1), v.reshape(-1), torch.ones(h * w, dtype=torch.float64)], -1) @ Kinv.T  # [HW,3]
    return z[:, None, None] * rays[None]  # z-component of rays is 1


def _project(points_cam_ref: torch.Tensor, T_ref: np.ndarray, T_src: np.ndarray, K_src: np.ndarray):
    """uv [.., 2] and z [..] in the source view of reference-camera points [..,3]."""
    T = torch.from_numpy(np.linalg.inv(T_src) @ T_ref)  # src <- ref
    p = points_cam_ref @ T[:3, :3].T + T[:3, 3]
    z = p[..., 2]
    uvw = p @ torch.from_numpy(K_src).T
    uv = uvw[..., :2] / uvw[..., 2:3].clamp_min(1e-9)
    return uv, z


def _sample(img: torch.Tensor, uv: torch.Tensor, h: int, w: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Bilinear samples of img [H,W] at uv [N,2] and an in-image mask [N]."""
    gx = uv[:, 0] / (w - 1) * 2 - 1
    gy = uv[:, 1] / (h - 1) * 2 - 1
    grid = torch.stack([gx, gy], -1).float()[None, None]  # [1,1,N,2]
    val = F.grid_sample(img[None, None], grid, mode="bilinear", align_corners=True, padding_mode="border")[0, 0, 0]
    inside = (gx >= -1) & (gx <= 1) & (gy >= -1) & (gy <= 1)
    return val, inside


def hypothesis_count(Ks: Sequence[np.ndarray], poses: Sequence[np.ndarray], z_range: tuple[float, float],
                     config: PlaneSweepConfig) -> int:
    """Hypotheses to sweep: n_depths, or enough that one step moves a pixel <= max_step_px in any view pair.

    Parallax bound: a point at depth z seen from two centres a baseline B apart shifts by at most f B / z pixels,
    so one inverse-depth step d(1/z) moves it by at most f B d(1/z).
    """
    c = config
    if c.max_step_px <= 0 or len(poses) < 2:
        return c.n_depths
    needed = int(np.ceil(parallax_range_px(Ks, poses, z_range) / c.max_step_px))
    return int(min(max(c.n_depths, needed), max(c.max_depths, c.n_depths)))


def parallax_range_px(Ks: Sequence[np.ndarray], poses: Sequence[np.ndarray], z_range: tuple[float, float]) -> float:
    """Largest pixel shift between z_min and z_max over the view pairs (bound f B (1/z_min - 1/z_max))."""
    centres = [np.asarray(T, np.float64)[:3, 3] for T in poses]
    focal = [float(max(np.asarray(K)[0, 0], np.asarray(K)[1, 1])) for K in Ks]
    reach = max((focal[j] * np.linalg.norm(centres[i] - centres[j])
                 for i in range(len(poses)) for j in range(len(poses)) if i != j), default=0.0)
    return reach * (1.0 / z_range[0] - 1.0 / z_range[1])


def sweep_view(ref: int, images: Sequence[np.ndarray], Ks: Sequence[np.ndarray], poses: Sequence[np.ndarray],
               z_range: tuple[float, float], config: PlaneSweepConfig) -> tuple[np.ndarray, np.ndarray]:
    """Best depth [H,W] and its NCC [H,W] (-1 where nothing fits) of view `ref` against every other view."""
    c = config
    g_ref = _grey(images[ref])
    h, w = g_ref.shape
    inv = torch.linspace(1.0 / z_range[0], 1.0 / z_range[1], c.n_depths, dtype=torch.float64)
    z = 1.0 / inv  # [D] near -> far
    k = c.window
    mu_r = _box(g_ref[None], k)[0]
    var_r = (_box(g_ref[None] ** 2, k)[0] - mu_r ** 2).clamp_min(0.0)
    textured = var_r.sqrt() >= c.min_texture_std
    best = torch.full((c.n_depths, h, w), -1.0)
    for src in range(len(images)):
        if src == ref:
            continue
        g_src = _grey(images[src])
        hs, ws = g_src.shape
        for d0 in range(0, c.n_depths, 16):  # chunks of hypotheses bound the memory
            zz = z[d0: d0 + 16]
            pts = _backproject(np.asarray(Ks[ref], np.float64), zz, h, w)  # [d,HW,3]
            uv, zs = _project(pts, np.asarray(poses[ref], np.float64), np.asarray(poses[src], np.float64),
                              np.asarray(Ks[src], np.float64))
            val, inside = _sample(g_src, uv.reshape(-1, 2), hs, ws)
            warped = val.reshape(len(zz), h, w)
            ok = (inside.reshape(len(zz), h, w) & (zs.reshape(len(zz), h, w) > 0)).float()
            mu_s = _box(warped, k)
            var_s = (_box(warped ** 2, k) - mu_s ** 2).clamp_min(0.0)
            cov = _box(warped * g_ref[None], k) - mu_s * mu_r[None]
            ncc = (cov / (var_s * var_r[None]).sqrt().clamp_min(1e-6)).clamp(-1.0, 1.0)
            # Flat warped windows (float32 variance ~1e-7) give meaningless ratios; windows leaving the image too.
            usable = (_box(ok, k) > 0.999) & (var_s.sqrt() >= c.min_texture_std)
            ncc = torch.where(usable, ncc, torch.full_like(ncc, -1.0))
            best[d0: d0 + len(zz)] = torch.maximum(best[d0: d0 + len(zz)], ncc)
    score, arg = best.max(0)  # [H,W]
    # Distinctness: the best hypothesis away from the winner (+-2 steps) must be clearly worse.
    idx = torch.arange(c.n_depths)[:, None, None]
    far_from_best = (idx - arg[None]).abs() > 2
    second = torch.where(far_from_best, best, torch.full_like(best, -1.0)).max(0).values
    good = textured & (score >= c.min_ncc) & (score - second >= c.min_margin)
    # Sub-step peak: parabola through the winner and its neighbours, in inverse depth.
    lo, hi = (arg - 1).clamp(0, c.n_depths - 1), (arg + 1).clamp(0, c.n_depths - 1)
    s_lo, s_hi = best.gather(0, lo[None])[0], best.gather(0, hi[None])[0]
    curv = s_lo - 2 * score + s_hi
    offset = torch.where((curv < -1e-6) & (lo < arg) & (hi > arg), 0.5 * (s_lo - s_hi) / curv, torch.zeros_like(curv))
    step_inv = (inv[1] - inv[0]).item()
    inv_best = inv[arg].float() + offset.clamp(-0.5, 0.5) * step_inv
    depth = torch.where(good, 1.0 / inv_best, torch.zeros_like(score))
    return depth.numpy(), torch.where(good, score, torch.full_like(score, -1.0)).numpy()


def _consistent(ref: int, depths: Sequence[np.ndarray], Ks, poses, config: PlaneSweepConfig) -> np.ndarray:
    """Pixels of view `ref` whose depth another view's depth map confirms (forward-backward check)."""
    c = config
    d_ref = torch.from_numpy(depths[ref]).double()
    h, w = d_ref.shape
    have = d_ref > 0
    out = torch.zeros(h, w, dtype=torch.bool)
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    pixels = torch.stack([u.reshape(-1), v.reshape(-1)], -1)  # [HW,2] (u, v)
    pts = _backproject(np.asarray(Ks[ref], np.float64), torch.ones(1, dtype=torch.float64), h, w)[0] \
        * d_ref.reshape(-1, 1)  # [HW,3]
    for src in range(len(depths)):
        if src == ref:
            continue
        d_src = torch.from_numpy(depths[src]).double()
        hs, ws = d_src.shape
        uv, zs = _project(pts, np.asarray(poses[ref], np.float64), np.asarray(poses[src], np.float64),
                          np.asarray(Ks[src], np.float64))
        col = uv[:, 0].round().long()
        row = uv[:, 1].round().long()
        inside = (col >= 0) & (col < ws) & (row >= 0) & (row < hs) & (zs > 0)
        d_at = torch.zeros(h * w, dtype=torch.float64)
        d_at[inside] = d_src[row[inside], col[inside]]
        # Back from the source's depth into the reference.
        Kinv_s = torch.from_numpy(np.linalg.inv(np.asarray(Ks[src], np.float64)))
        p_src = torch.stack([uv[:, 0], uv[:, 1], torch.ones_like(uv[:, 0])], -1) @ Kinv_s.T * d_at[:, None]
        uv_back, z_back = _project(p_src, np.asarray(poses[src], np.float64), np.asarray(poses[ref], np.float64),
                                   np.asarray(Ks[ref], np.float64))
        err_px = (uv_back - pixels).norm(dim=-1)
        rel = (z_back - d_ref.reshape(-1)).abs() / d_ref.reshape(-1).clamp_min(1e-9)
        ok = inside & (d_at > 0) & (err_px < c.consistency_px) & (rel < c.consistency_rel_depth)
        out |= ok.reshape(h, w)
    return out & have


def _shrink(image: np.ndarray, K: np.ndarray, factor: int) -> tuple[np.ndarray, np.ndarray]:
    """Area-averaged image at 1/factor and its K (pixel centres kept consistent)."""
    import cv2

    h, w = image.shape[0] // factor, image.shape[1] // factor
    small = cv2.resize(image[: h * factor, : w * factor], (w, h), interpolation=cv2.INTER_AREA)
    Ks = K.copy()
    Ks[:2, :2] /= factor
    Ks[:2, 2] = (K[:2, 2] + 0.5) / factor - 0.5
    return small, Ks


def _spread(prior: DepthPrior, shape: tuple[int, int], factor: int) -> DepthPrior:
    """A shrunk view's prior at full size: every full-size pixel takes its block's value."""
    def up(a: np.ndarray, fill) -> np.ndarray:
        big = np.repeat(np.repeat(a, factor, 0), factor, 1)
        out = np.full(shape, fill, dtype=a.dtype)
        out[: big.shape[0], : big.shape[1]] = big[: shape[0], : shape[1]]
        return out

    return DepthPrior(up(prior.depth, 0.0), up(prior.valid, False), up(prior.ncc, -1.0))


def plane_sweep_priors(images: Sequence[np.ndarray], Ks: Sequence[np.ndarray], poses: Sequence[np.ndarray],
                       z_range: tuple[float, float], config: PlaneSweepConfig | None = None) -> list[DepthPrior]:
    """DepthPrior of every view (undistorted images [H,W,3] uint8, pinhole Ks, T_probe_camera poses).

    Args:
        z_range: (z_min, z_max) camera depths to sweep, poses' units (e.g. from triangulated matches).
    """
    c = config or PlaneSweepConfig()
    if len(images) < 2:
        raise ValueError("plane sweep needs at least two views")
    if not 0 < z_range[0] < z_range[1]:
        raise ValueError(f"z_range must be 0 < z_min < z_max, got {z_range}")
    factor = max(1, -(-max(max(im.shape[:2]) for im in images) // c.max_side))  # ceil division
    if factor > 1:
        small = [_shrink(im, np.asarray(K, np.float64), factor) for im, K in zip(images, Ks)]
        priors = plane_sweep_priors([im for im, _ in small], [K for _, K in small], poses, z_range,
                                    replace(c, max_side=1 << 30))
        return [_spread(p, im.shape[:2], factor) for p, im in zip(priors, images)]
    c = replace(c, n_depths=hypothesis_count(Ks, poses, z_range, c))
    sweeps = [sweep_view(i, images, Ks, poses, z_range, c) for i in range(len(images))]
    depths = [d for d, _ in sweeps]
    priors = []
    for i, (d, ncc) in enumerate(sweeps):
        valid = _consistent(i, depths, Ks, poses, c).numpy()
        priors.append(DepthPrior(np.where(valid, d, 0.0).astype(np.float32), valid, ncc.astype(np.float32)))
    return priors
