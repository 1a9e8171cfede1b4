"""Dense depth priors for the scene branch by plane-sweep stereo over the posed keyframes (not in the paper).

Why: three wide-baseline views leave the scene field free to paint each view's colours anywhere along
its rays, and the held-out views show it (BENCHMARKS.md, Ablation: without this prior). The poses
are known by now, so classic multi-view stereo gives a depth for every textured pixel; the scene
branch's depth prior (losses/ray_depth.py) then asks the field's ray weights to sit there.

Method (Collins' plane sweep, Gallup et al.'s fronto-parallel form): for each reference view and each
of `n_depths` hypotheses in inverse depth, every reference pixel is back-projected to that camera z,
projected into each other view and the warped grey image compared by zero-mean NCC over a small
window; the best source per hypothesis wins (occlusion robustness), the best hypothesis per pixel is
kept if its NCC is high and distinct, and finally only depths that the other views' depth maps
confirm (forward-backward reprojection) survive.

Besides the fronto-parallel planes, the sweep can run along the normals of the scene's dominant planes
(Gallup et al. 2007, "multiple sweeping directions"; `dominant_planes` finds them among the depths the
fronto-parallel pass confirms): a window on a surface seen at a slant (a table top, a floor) is then warped by the right
homography into the other views, where fronto-parallel planes shear it and its NCC drops. Each family
of parallel planes is swept on its own; per pixel the best-scoring family wins, if no other family scores
nearly as well at another depth.

Convention: images undistorted (pinhole K), poses T_probe_camera [4,4], depths are camera z in the
poses' units.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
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
    most this far in the widest-baseline view pair (0 = n_depths exactly). Why: a fixed count's steps can move a
    pixel further than the NCC peak of a window is wide, and finer steps scored better on both bags
    (BENCHMARKS.md, "Plane-sweep depth steps and the scene matches")."""
    max_depths: int = 512
    """Cap on the hypotheses (the sweep's time and memory grow with them)."""
    window: int = 7
    """Side of the NCC window (pixels, odd)."""
    min_ncc: float = 0.5
    """A pixel's best hypothesis must correlate at least this well..."""
    min_margin: float = 0.05
    """...and beat the best hypothesis outside +-2 depth steps by this NCC margin (no repeated texture). With
    steps of <= max_step_px this asks for a sharp peak: fewer pixels pass and they are worth more; a zone in
    pixels instead of steps lost the gain (BENCHMARKS.md, "Plane-sweep depth steps and the scene matches")."""
    consistency_px: float = 1.5
    """Forward-backward reprojection tolerance (pixels) against another view's depth map."""
    consistency_rel_depth: float = 0.02
    """Relative depth tolerance of that check."""
    min_texture_std: float = 0.02
    """Windows flatter than this grey-level standard deviation (0-1 scale) get no depth."""
    dominant_planes: int = 2
    """Extra sweep families along up to this many dominant planes (`dominant_planes`) of the 3-D points the
    fronto-parallel pass confirms (0 = fronto-parallel only). Two: a cell's table and one upright surface; a
    plane that is not there costs nothing (BENCHMARKS.md, "Sweeping along the dominant planes")."""
    max_side: int = 256
    """The sweep runs on images shrunk by an integer factor until their longer side is at most this,
    and the depths are spread back to full size. Why: with the same window a smaller image confirms a depth
    on more of its pixels, and the sweep runs faster."""


@dataclass
class DepthPrior:
    """A dense depth prior of one view."""

    depth: np.ndarray  # [H,W] float32 camera z, poses' units (0 where invalid)
    valid: np.ndarray  # [H,W] bool
    ncc: np.ndarray  # [H,W] float32 best correlation
    planes: list[SweepPlanes] = field(default_factory=list)  # swept besides the fronto-parallel planes


@dataclass
class SweepPlanes:
    """A family of parallel sweep planes n . X = offset in the poses' frame (X: points, poses' units)."""

    normal: np.ndarray  # [3] unit normal
    offset_range: tuple[float, float]  # (lo, hi) of n . X to sweep
    offset: float = 0.0  # n . X of the dominant plane itself
    step: float | None = None  # spacing of the planes; None: PlaneSweepConfig.n_depths planes over the range


def _spread_of(points: np.ndarray) -> float:
    """Median distance of points [N,3] from their median: the scale of the inlier tolerances (1.0 if none)."""
    return float(np.median(np.linalg.norm(points - np.median(points, 0), axis=1))) if len(points) else 1.0


def dominant_planes(points: np.ndarray, count: int = 1, inlier_rel: float = 0.01, min_share: float = 0.10,
                    iterations: int = 400, seed: int = 0) -> list[SweepPlanes]:
    """Up to `count` dominant planes of 3-D points [N,3] (RANSAC), each as a sweep family over the points' extent.

    A plane counts if at least `min_share` of the points (and 30) lie within `inlier_rel` x their median
    distance from the points' centroid. Later planes are searched among the points earlier ones left and
    must be at least 30 deg from them. The family's offsets span every point's n . X (2-98 %, widened by a
    quarter of the span each side): parallel surfaces (a table and an object's top) share a family.
    """
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(1)]
    if len(pts) < 30 or count <= 0:
        return []
    tol = inlier_rel * max(_spread_of(pts), 1e-12)
    rng = np.random.default_rng(seed)
    left = pts
    found: list[SweepPlanes] = []
    for _ in range(count):
        if len(left) < 30:
            break
        best_n, best_in = None, None
        for _ in range(iterations):
            a, b, c = left[rng.choice(len(left), 3, replace=False)]
            n = np.cross(b - a, c - a)
            if np.linalg.norm(n) < 1e-12:
                continue
            n /= np.linalg.norm(n)
            if any(abs(float(n @ f.normal)) > np.cos(np.radians(30)) for f in found):
                continue
            inl = np.abs((left - a) @ n) < tol
            if best_in is None or inl.sum() > best_in.sum():
                best_n, best_in = n, inl
        if best_in is None or best_in.sum() < max(30, min_share * len(pts)):
            break
        # Least-squares normal of the inliers (smallest principal axis).
        q = left[best_in]
        n = np.linalg.svd(q - q.mean(0), full_matrices=False)[2][-1]
        n = n if n @ best_n >= 0 else -n
        proj = pts @ n
        lo, hi = np.percentile(proj, 2), np.percentile(proj, 98)
        pad = 0.25 * max(hi - lo, tol)
        found.append(SweepPlanes(n, (float(lo - pad), float(hi + pad)), float(np.median(q @ n))))
        left = left[~best_in]
    return found


def _grey(rgb: np.ndarray) -> torch.Tensor:
    g = torch.from_numpy(np.ascontiguousarray(rgb[..., :3])).float().mean(-1) / 255.0  # [H,W]
    return g


def _box(x: torch.Tensor, k: int) -> torch.Tensor:
    """Mean over k x k windows of [B,H,W] (replicate border)."""
    x = F.pad(x[:, None], (k // 2,) * 4, mode="replicate")
    return F.avg_pool2d(x, k, stride=1)[:, 0]


def _pixel_rays(K: np.ndarray, h: int, w: int) -> torch.Tensor:
    """Camera-frame rays [H*W,3] (z = 1) of every pixel."""
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    Kinv = torch.from_numpy(np.linalg.inv(K))
    return torch.stack([u.reshape(-1), v.reshape(-1), torch.ones(h * w, dtype=torch.float64)], -1) @ Kinv.T


def _backproject(K: np.ndarray, z: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """Camera-frame points [D,H*W,3] of every pixel at each depth z [D]."""
    return z[:, None, None] * _pixel_rays(K, h, w)[None]  # z-component of rays is 1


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


def with_plane_steps(planes: SweepPlanes, points: np.ndarray, Ks: Sequence[np.ndarray],
                     poses: Sequence[np.ndarray], config: PlaneSweepConfig) -> SweepPlanes:
    """The family with a step that moves the dominant plane's pixels about `max_step_px` in the widest pair.

    Why not n_depths planes over the range: the range comes from the points, and on a scene that is mostly
    that one plane it is tiny, the steps shrink to hundredths of a pixel and the distinctness test (a peak
    sharper than +-2 steps) fails everywhere. Parallax of a plane shift d_offset at camera depth z, seen at
    cosine c between ray and normal: about f B d_offset / (c z^2); medians over the plane's points and the
    views, f B of the widest pair. The range is widened to at least 8 steps each side of the plane.
    """
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    on_plane = pts[np.abs(pts @ planes.normal - planes.offset) < 0.02 * max(_spread_of(pts), 1e-12)]
    z, cos = [], []
    for T in poses:
        T = np.asarray(T, np.float64)
        rel = on_plane - T[:3, 3]
        depth = rel @ T[:3, 2]
        ok = depth > 0
        z.append(depth[ok])
        cos.append(np.abs(rel[ok] @ planes.normal) / np.linalg.norm(rel[ok], axis=1))
    z, cos = np.concatenate(z), np.concatenate(cos)
    max_step = config.max_step_px if config.max_step_px > 0 else 1.0
    reach = parallax_range_px(Ks, poses, (1.0, float("inf")))  # max f B over the pairs
    if len(z) == 0 or reach <= 0:
        return planes
    step = max_step * float(np.median(cos)) * float(np.median(z)) ** 2 / reach
    lo = min(planes.offset_range[0], planes.offset - 8 * step)
    hi = max(planes.offset_range[1], planes.offset + 8 * step)
    step = max(step, (hi - lo) / max(config.max_depths - 1, 1))  # cap the hypotheses
    return replace(planes, offset_range=(lo, hi), step=step)


def parallax_range_px(Ks: Sequence[np.ndarray], poses: Sequence[np.ndarray], z_range: tuple[float, float]) -> float:
    """Largest pixel shift between z_min and z_max over the view pairs (bound f B (1/z_min - 1/z_max))."""
    centres = [np.asarray(T, np.float64)[:3, 3] for T in poses]
    focal = [float(max(np.asarray(K)[0, 0], np.asarray(K)[1, 1])) for K in Ks]
    reach = max((focal[j] * np.linalg.norm(centres[i] - centres[j])
                 for i in range(len(poses)) for j in range(len(poses)) if i != j), default=0.0)
    return reach * (1.0 / z_range[0] - 1.0 / z_range[1])


class _Family:
    """Hypotheses of one sweep family in one reference view: a parameter per plane, a depth map per parameter.

    Fronto-parallel planes are parametrised by inverse depth; planes n . X = p of the poses' frame by p,
    whose camera depth at a pixel with ray r is (p - n . c) / (n_cam . r) (c: camera centre).
    """

    def __init__(self, planes: SweepPlanes | None, z_range: tuple[float, float], count: int,
                 T_ref: np.ndarray, rays: torch.Tensor) -> None:
        self.planes = planes
        self.rays = rays
        if planes is None:
            self.params = torch.linspace(1.0 / z_range[0], 1.0 / z_range[1], count, dtype=torch.float64)
        else:
            n = np.asarray(planes.normal, np.float64)
            lo, hi = planes.offset_range
            if planes.step:
                self.params = torch.arange(lo, hi + 0.5 * planes.step, planes.step, dtype=torch.float64)
            else:
                self.params = torch.linspace(lo, hi, count, dtype=torch.float64)
            self.n_dot_c = float(n @ np.asarray(T_ref, np.float64)[:3, 3])
            cos = rays @ torch.from_numpy(np.asarray(T_ref, np.float64)[:3, :3].T @ n)  # [HW] n_cam . r
            # Planes within ~6 deg of the ray give no usable homography: no depth there.
            grazing = cos.abs() < 0.1 * rays.norm(dim=-1)
            self.cos = torch.where(grazing, torch.full_like(cos, float("nan")), cos)
        self.z_range = z_range

    def depths(self, params: torch.Tensor) -> torch.Tensor:
        """Camera depth [d,HW] of every pixel on each plane of `params` [d] (<= 0 or NaN: no depth)."""
        if self.planes is None:
            return (1.0 / params)[:, None].expand(-1, len(self.rays))
        return (params[:, None] - self.n_dot_c) / self.cos[None]

    def depth_at(self, param: torch.Tensor) -> torch.Tensor:
        """Camera depth [HW] of each pixel on its own plane `param` [HW]."""
        if self.planes is None:
            return 1.0 / param
        return (param - self.n_dot_c) / self.cos


def _sweep_family(fam: _Family, g_ref: torch.Tensor, mu_r: torch.Tensor, var_r: torch.Tensor,
                  greys: Sequence[torch.Tensor], ref: int, Ks, poses, config: PlaneSweepConfig) -> torch.Tensor:
    """Best NCC over the source views [D,H,W] of every hypothesis of one family (-1: nothing fits)."""
    c = config
    h, w = g_ref.shape
    k = c.window
    rays = fam.rays
    z_lo, z_hi = fam.z_range
    n_hyp = len(fam.params)
    best = torch.full((n_hyp, h, w), -1.0)
    for src, g_src in enumerate(greys):
        if src == ref:
            continue
        hs, ws = g_src.shape
        for d0 in range(0, n_hyp, 16):  # chunks of hypotheses bound the memory
            zz = fam.depths(fam.params[d0: d0 + 16])  # [d,HW]
            # Depths outside the swept range (slanted planes far away) count as no hypothesis.
            in_range = (zz >= 0.5 * z_lo) & (zz <= 2.0 * z_hi)  # False where NaN (grazing)
            zz = torch.where(in_range, zz, torch.ones_like(zz))
            pts = zz[..., None] * rays[None]  # [d,HW,3]
            uv, zs = _project(pts, np.asarray(poses[ref], np.float64), np.asarray(poses[src], np.float64),
                              np.asarray(Ks[src], np.float64))
            d = len(zz)
            val, inside = _sample(g_src, uv.reshape(-1, 2), hs, ws)
            warped = val.reshape(d, h, w)
            ok = (inside.reshape(d, h, w) & (zs.reshape(d, h, w) > 0) & in_range.reshape(d, h, w)).float()
            mu_s = _box(warped, k)
            var_s = (_box(warped ** 2, k) - mu_s ** 2).clamp_min(0.0)
            cov = _box(warped * g_ref[None], k) - mu_s * mu_r[None]
            ncc = (cov / (var_s * var_r[None]).sqrt().clamp_min(1e-6)).clamp(-1.0, 1.0)
            # Flat warped windows (float32 variance ~1e-7) give meaningless ratios; windows leaving the image too.
            usable = (_box(ok, k) > 0.999) & (var_s.sqrt() >= c.min_texture_std)
            ncc = torch.where(usable, ncc, torch.full_like(ncc, -1.0))
            best[d0: d0 + d] = torch.maximum(best[d0: d0 + d], ncc)
    return best


def _peak(fam: _Family, best: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(score, runner-up outside +-2 steps, sub-step depth) [H,W] of one family's NCC volume [D,H,W]."""
    n_hyp, h, w = best.shape
    score, arg = best.max(0)  # [H,W]
    idx = torch.arange(n_hyp)[:, None, None]
    far_from_best = (idx - arg[None]).abs() > 2
    second = torch.where(far_from_best, best, torch.full_like(best, -1.0)).max(0).values
    # Sub-step peak: parabola through the winner and its neighbours, in the family's parameter.
    lo, hi = (arg - 1).clamp(0, n_hyp - 1), (arg + 1).clamp(0, n_hyp - 1)
    s_lo, s_hi = best.gather(0, lo[None])[0], best.gather(0, hi[None])[0]
    curv = s_lo - 2 * score + s_hi
    offset = torch.where((curv < -1e-6) & (lo < arg) & (hi > arg), 0.5 * (s_lo - s_hi) / curv, torch.zeros_like(curv))
    step = (fam.params[1] - fam.params[0]).item() if n_hyp > 1 else 0.0
    param = fam.params[arg.reshape(-1)] + offset.reshape(-1).double().clamp(-0.5, 0.5) * step
    depth = torch.nan_to_num(fam.depth_at(param), nan=0.0).float().reshape(h, w)
    return score, second, depth


class _ViewSweep:
    """One reference view's sweep: its texture mask and the (score, runner-up, depth) maps of each family."""

    def __init__(self, ref: int, greys: Sequence[torch.Tensor], Ks: Sequence[np.ndarray],
                 poses: Sequence[np.ndarray], z_range: tuple[float, float], config: PlaneSweepConfig) -> None:
        self.args = (ref, greys, Ks, poses, z_range, config)
        g_ref = greys[ref]
        k = config.window
        self.grey = g_ref
        self.mu = _box(g_ref[None], k)[0]
        self.var = (_box(g_ref[None] ** 2, k)[0] - self.mu ** 2).clamp_min(0.0)
        self.textured = self.var.sqrt() >= config.min_texture_std
        self.rays = _pixel_rays(np.asarray(Ks[ref], np.float64), *g_ref.shape)
        self.peaks: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []

    def add_family(self, planes: SweepPlanes | None) -> None:
        """Sweep one family (None: the fronto-parallel planes) and keep its peak maps.

        A family sweeps config.n_depths planes, or its own `step` when it has one (`with_plane_steps`).
        """
        ref, greys, Ks, poses, z_range, c = self.args
        fam = _Family(planes, z_range, c.n_depths, np.asarray(poses[ref], np.float64), self.rays)
        self.peaks.append(_peak(fam, _sweep_family(fam, self.grey, self.mu, self.var, greys, ref, Ks, poses, c)))

    def best(self) -> tuple[np.ndarray, np.ndarray]:
        """Depth [H,W] and NCC [H,W] (0 / -1 where no family gives a distinct, unrivalled peak)."""
        c = self.args[-1]
        scores = torch.stack([p[0] for p in self.peaks])  # [F,H,W]
        seconds = torch.stack([p[1] for p in self.peaks])
        depths = torch.stack([p[2] for p in self.peaks])
        win = scores.argmax(0, keepdim=True)  # [1,H,W]
        score, second, depth = (t.gather(0, win)[0] for t in (scores, seconds, depths))
        # Another family as good at another depth: the window's match is ambiguous (e.g. repeated texture).
        other_depth = (depths - depth[None]).abs() > c.consistency_rel_depth * depth[None]
        rival = ((scores >= score[None] - c.min_margin) & other_depth).any(0)
        good = self.textured & (score >= c.min_ncc) & (score - second >= c.min_margin) & ~rival & (depth > 0)
        depth = torch.where(good, depth, torch.zeros_like(score))
        return depth.numpy(), torch.where(good, score, torch.full_like(score, -1.0)).numpy()


def _world_points(depths: Sequence[np.ndarray], Ks: Sequence[np.ndarray], poses: Sequence[np.ndarray]) -> np.ndarray:
    """Points [N,3] in the poses' frame of every pixel with a depth (> 0)."""
    out = [np.zeros((0, 3))]
    for d, K, T in zip(depths, Ks, poses):
        z = np.asarray(d, np.float64).reshape(-1)
        cam = _pixel_rays(np.asarray(K, np.float64), *d.shape).numpy()[z > 0] * z[z > 0, None]
        T = np.asarray(T, np.float64)
        out.append(cam @ T[:3, :3].T + T[:3, 3])
    return np.concatenate(out)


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

    return DepthPrior(up(prior.depth, 0.0), up(prior.valid, False), up(prior.ncc, -1.0), prior.planes)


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
    greys = [_grey(im) for im in images]
    views = [_ViewSweep(i, greys, Ks, poses, z_range, c) for i in range(len(images))]
    for view in views:
        view.add_family(None)
    planes: list[SweepPlanes] = []
    if c.dominant_planes > 0:
        # The fronto-parallel sweep's confirmed depths show the scene's dominant planes; sweep along them too.
        first = [view.best()[0] for view in views]
        confirmed = [np.where(_consistent(i, first, Ks, poses, c).numpy(), d, 0.0) for i, d in enumerate(first)]
        points = _world_points(confirmed, Ks, poses)
        planes = [with_plane_steps(p, points, Ks, poses, c)
                  for p in dominant_planes(points, c.dominant_planes, inlier_rel=0.02)]
    for p in planes:
        for view in views:
            view.add_family(p)
    sweeps = [view.best() for view in views]
    depths = [d for d, _ in sweeps]
    priors = []
    for i, (d, ncc) in enumerate(sweeps):
        valid = _consistent(i, depths, Ks, poses, c).numpy()
        priors.append(DepthPrior(np.where(valid, d, 0.0).astype(np.float32), valid, ncc.astype(np.float32),
                                 list(planes)))
    return priors
