"""Probe-anchored bundle adjustment: the two-way projection distance D(x, y) (eq:geo-dis), the ray-to-probe hinge (eq:inter) and a shared probe surface, eq:geo-cons.

Why this form: eq:geo-dis lifts x onto the probe surface S(P_i, x) and projects it into view j.
While the probe is still the initial cuboid, the lifted point sits at the cuboid's depth, not the
object's, and every pose absorbs that shape error. Here each match's point is the triangulation of
its two rays under the current poses, and D(x, y) is that point's two-way reprojection error: the
same objective with a surface free enough to be right. The unknowns are only the poses (6 per
view), so a dense Gauss-Newton (scipy least_squares, Huber rho) converges in well under a second,
and from the PnP start it reaches the data's optimum, where a free depth per match end barely moves
(BENCHMARKS.md, Poses: "What changed and why"). There is no superquadric surface term: its rounded
edges bias the points and made the poses worse.

Convention:
    * Poses are T_probe_camera (OpenCV optical axes), refined as T = T_init @ se3_exp(xi),
      xi rotation first (see geometry/se3.py).
    * Gauge: the first view's pose is held fixed (it fixes the probe frame's orientation and
      origin); the scale is held by a prior on the distance between the first two cameras, which
      comes from the probe (mask alignment + PnP; metric when the probe size is given). A prior on
      a single pose keeps the problem small.
    * Residuals are in pixels; the hinge is converted to pixels by f / distance.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial
from typing import Collection

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from ..init.geometric_refine import PairMatches
from ..init.silhouette import Silhouette, tangency_residuals
from .block_jacobian import Block, chained_jacobian, increment_of, parameter_steps, se3_exp_np



@dataclass
class BundleAdjustConfig:
    """Weights and robustness of the probe-anchored bundle adjustment."""

    huber_px: float = 1.5
    """Huber threshold of rho in eq:geo-dis (pixels)."""
    ray_weight: float = 1.0
    """Weight of the ray-to-probe hinge (eq:inter), in pixels per pixel-equivalent of miss distance: rays
    through the probe's matches must pass within L of the probe centre. It ties chained views (whose
    matches share few points) to the probe, without which a ring of views bends (BENCHMARKS.md, Poses:
    "What changed and why")."""
    ray_radius_scale: float = 1.5
    """L of eq:inter = this x the probe radius passed in (the initial cuboid's half diagonal). Above 1 because
    the mask is dilated and the cuboid approximate: at 1.0 the hinge pulls right poses off (BENCHMARKS.md,
    Poses: "What changed and why")."""
    scale_weight: float = 100.0
    """Weight of the scale-gauge prior (log ratio of the first two cameras' distance to its initial value)."""
    outlier_px: float = 4.0
    """After a solve, match ends whose projection distance exceeds max(outlier_px, 3 x median) are dropped."""
    rounds: int = 3
    """Solve / drop-outliers rounds."""
    max_nfev: int = 100
    """Jacobian evaluations per solve."""
    per_view_jacobian: bool = True
    """Finite differences per view over only the residuals that depend on it, a pair's from one of its views
    (optim/block_jacobian.py); False: scipy's own over every residual for every parameter (the same Jacobian to
    finite differences' accuracy at a cost growing with views x residuals; kept as the reference the benchmarks
    and tests compare against)."""
    scene_matches: bool = True
    """Also use full-image matches (the scene branch's L_GeoSce): they see far more of the field of view
    than the probe and break the rotation/translation ambiguity of a small object."""
    local_check_from_views: int = 4
    """From this many registered views on, the matches-only solve before a new view's joint adjustment moves only
    the new view, against the others held. It only gives the joint adjustment (which moves every view) its start,
    so the poses stay those of an all-views check at less cost (BENCHMARKS.md, Bundle adjustment's cost). 0: off."""
    local_from_views: int = 0
    """From this many registered views on, the joint adjustment after a registration moves only the new view too
    (its pairs and silhouette tangencies), and refine() adjusts all views jointly: the incremental cost grows with
    the views instead of their square, but the later views' PnP inliers, and so the final poses, change by up to
    0.14 deg on DTU scan37's 6 views (BENCHMARKS.md, Bundle adjustment's cost). 0: off."""
    scene_in_incremental: bool = False
    """Use the full-image matches already in the incremental adjustment after each registration (one
    whole-image matching pass per new pair before the next view's pose), not only in refine()."""
    scene_epipolar_px: float = 8.0
    """Full-image matches must agree with the current (probe-based) poses within this Sampson distance."""
    scene_weight: float = 1.0
    """Weight of a full-image match's residuals relative to a probe match's (both also weighted by their
    confidence)."""
    min_parallax_deg: float = 1.0
    """Full-image matches whose rays meet at a smaller angle (at the start) are left out."""
    silhouette_weight: float = 1.0
    """Weight of the silhouettes' epipolar tangency (init/silhouette.py) for every pair of views, matched
    or not: 2 residuals a pair, f x angle difference (pixels), i.e. a mask edge counts like a match
    end of pixel accuracy. Higher weights trust the masks more than they deserve on real data (DTU scan37's
    poses got worse)."""


@dataclass
class BundleAdjustResult:
    """Refined poses, the surface points of the inlier matches and the fit quality."""

    poses: dict[int, np.ndarray]
    """view -> T_probe_camera [4,4]."""
    points: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    """view -> (uv [n,2], surface points [n,3]) of the inlier match ends seen in that view."""
    inliers: list[np.ndarray] = field(default_factory=list)
    """Per input pair, [N] bool."""
    median_px: dict[int, float] = field(default_factory=dict)
    """view -> median projection distance of its inlier match ends (pixels)."""
    n_inliers: dict[int, int] = field(default_factory=dict)
    """view -> inlier match ends involving it."""


def _normalised(K: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Camera-frame ray directions [N,3] with z = 1 (K^-1 [u, v, 1])."""
    return np.column_stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(uv))])


def _rays(T: np.ndarray, K: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Ray directions [N,3] in the probe frame, scaled so that depth (camera z) 1 lies at dir."""
    return _normalised(K, uv) @ T[:3, :3].T


def so3_log_np(R: np.ndarray) -> np.ndarray:
    """Axis-angle vector of one rotation matrix in plain numpy (the residuals' small rotation gaps)."""
    c = np.clip(0.5 * (np.trace(R) - 1.0), -1.0, 1.0)
    v = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    th = float(np.arccos(c))
    if th < 1e-6:
        return v
    if th > np.pi - 1e-3:  # near a half turn the skew part vanishes: the axis from R + I
        return Rotation.from_matrix(R).as_rotvec()
    return v * (th / np.sin(th))


def _project(X: np.ndarray, T: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    Xc = (X - T[:3, 3]) @ T[:3, :3]  # probe -> camera
    z = Xc[:, 2]
    uv = Xc[:, :2] / np.where(np.abs(z) < 1e-9, 1e-9, z)[:, None] @ K[:2, :2].T + K[:2, 2]
    return uv, z


def triangulate_depths(T_i: np.ndarray, K_i: np.ndarray, uv_i: np.ndarray, T_j: np.ndarray, K_j: np.ndarray,
                       uv_j: np.ndarray, min_parallax_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Midpoint triangulation; depths (camera z) of each match in view i and view j, NaN where ill-posed."""
    return ray_depths(T_i[:3, 3], _rays(T_i, K_i, uv_i), T_j[:3, 3], _rays(T_j, K_j, uv_j), min_parallax_deg)


def ray_depths(ci: np.ndarray, di: np.ndarray, cj: np.ndarray, dj: np.ndarray,
                min_parallax_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """triangulate_depths on rays ci + a di, cj + b dj (for callers that have the rays already)."""
    # minimise |ci + a di - cj - b dj|: 2x2 normal equations per match
    a11 = (di * di).sum(1)
    a22 = (dj * dj).sum(1)
    a12 = -(di * dj).sum(1)
    w = cj - ci
    b1 = (di * w).sum(1)
    b2 = -(dj * w).sum(1)
    det = a11 * a22 - a12 * a12
    a = (b1 * a22 - a12 * b2) / np.where(np.abs(det) < 1e-18, np.nan, det)
    b = (a11 * b2 - a12 * b1) / np.where(np.abs(det) < 1e-18, np.nan, det)
    ok = (a > 0) & (b > 0)
    if min_parallax_deg > 0:  # the angle costs an arccos per match: only where a floor asks for it
        cosang = (di * dj).sum(1) / np.sqrt(a11 * a22)
        ok &= np.degrees(np.arccos(np.clip(cosang, -1, 1))) >= min_parallax_deg
    return np.where(ok, a, np.nan), np.where(ok, b, np.nan)


def triangulate_midpoints(T_i: np.ndarray, K_i: np.ndarray, uv_i: np.ndarray, T_j: np.ndarray, K_j: np.ndarray,
                          uv_j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Midpoints [N,3] (probe frame) of the closest points of each match's two rays, and [N] bool
    where both depths are positive (NaN-free otherwise: the points there are meaningless)."""
    di, dj = _rays(T_i, K_i, uv_i), _rays(T_j, K_j, uv_j)
    d_i, d_j = ray_depths(T_i[:3, 3], di, T_j[:3, 3], dj, 0.0)
    ok = np.isfinite(d_i) & np.isfinite(d_j)
    X_i = T_i[:3, 3] + np.where(ok, d_i, 1.0)[:, None] * di
    X_j = T_j[:3, 3] + np.where(ok, d_j, 1.0)[:, None] * dj
    return 0.5 * (X_i + X_j), ok


def tangency_px(T_a: np.ndarray, K_a: np.ndarray, sil_a: Silhouette, T_b: np.ndarray, K_b: np.ndarray,
                sil_b: Silhouette, weight: float = 1.0) -> np.ndarray:
    """The silhouettes' epipolar tangency residuals of a pair in pixels (weight x f x angle; 0 where undefined)."""
    f = 0.5 * (K_a[0, 0] + K_b[0, 0])
    r = tangency_residuals(T_a, sil_a, T_b, sil_b, softness=1.0 / f)  # smooth extremes: one pixel's angle
    return weight * f * np.nan_to_num(r, nan=0.0)


def two_view_residuals(T_i: np.ndarray, K_i: np.ndarray, uv_i: np.ndarray, T_j: np.ndarray, K_j: np.ndarray,
                       uv_j: np.ndarray, w: np.ndarray) -> np.ndarray:
    """D(x, y) of eq:geo-dis as residuals: each match's triangulated point reprojected into both views,
    weighted by w (pixels; 0 where the rays do not meet in front of both cameras)."""
    X, ok = triangulate_midpoints(T_i, K_i, uv_i, T_j, K_j, uv_j)
    w = w * ok
    return np.concatenate([(w[:, None] * (_project(X, T_j, K_j)[0] - uv_j)).ravel(),
                           (w[:, None] * (_project(X, T_i, K_i)[0] - uv_i)).ravel()])


class _Problem:
    """Parameter packing (se(3) deltas of the free poses) and residuals."""

    def __init__(self, poses, Ks, pairs, keep, on_probe, radius, gauge, cfg, silhouettes=None, free=None):
        self.poses0, self.Ks, self.cfg = poses, Ks, cfg
        self.pairs = [_Kept(p, kp, probe, 1.0 if probe else cfg.scene_weight) for p, kp, probe in zip(pairs, keep, on_probe)]
        self.radius = radius * cfg.ray_radius_scale
        self.gauge = gauge
        sil = silhouettes or {}
        views = [k for k in sorted(poses) if sil.get(k) is not None]
        self.free = [k for k in sorted(poses) if k != gauge] if free is None else sorted(free)
        moving = set(self.free)
        self.sil_pairs = ([(a, b, sil[a], sil[b]) for n, a in enumerate(views) for b in views[n + 1:]
                           if a in moving or b in moving] if cfg.silhouette_weight > 0 else [])
        # scale gauge: the distance between the first two cameras stays as initialised (from the probe); with two
        # or more views held (a local adjustment) they hold the scale
        self.scale_view = self.free[0] if self.free and free is None else None
        self.baseline0 = (np.linalg.norm(poses[self.scale_view][:3, 3] - poses[gauge][:3, 3])
                          if self.scale_view is not None else 1.0)
        self.col = {k: 6 * n for n, k in enumerate(self.free)}
        self.n_pose = 6 * len(self.free)
        self.n_params = self.n_pose
        self.blocks = self._blocks()
        self._last = None

    def pose(self, x: np.ndarray, k: int) -> np.ndarray:
        if k not in self.col:
            return self.poses0[k]
        c = self.col[k]
        return self.poses0[k] @ se3_exp_np(x[c:c + 6])

    def _blocks(self) -> list[Block]:
        """The residuals as blocks, in their order, each with the views it depends on (a view's Jacobian columns
        are non-zero only in its blocks) and whether it sees only their relative pose."""
        blocks = []
        for kp in self.pairs:
            i, j = kp.pair.i, kp.pair.j
            blocks.append(((i, j), partial(self._distance, kp), True))
            if kp.probe:  # eq:inter only for rays of matches on the probe, of the views that move
                blocks += [((k,), partial(self._hinge, k, uv), False) for k, uv in ((i, kp.uv_i), (j, kp.uv_j))
                           if k in self.col]
        blocks += [((a, b), partial(self._tangency, a, b, sa, sb), True) for a, b, sa, sb in self.sil_pairs]
        if self.scale_view is not None:
            blocks.append(((self.scale_view, self.gauge), self._scale_prior, True))
        return blocks

    def residuals(self, x: np.ndarray) -> np.ndarray:
        T = {k: self.pose(x, k) for k in self.poses0}
        parts = [fn(T) for _, fn, _ in self.blocks]
        self._last = (x.copy(), T, parts)  # the solver asks for the Jacobian where it last evaluated
        return np.concatenate(parts)

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """Forward differences block by block (block_jacobian.py) in the poses' increments, chained with the
        increments' derivatives in x: each block is evaluated six times per moving view, or six in all where it
        sees only a relative pose."""
        if self._last is None or not np.array_equal(self._last[0], x):
            self.residuals(x)
        _, T, r0 = self._last
        steps = parameter_steps(x)
        dxi = {k: (c, self._increment_jacobian(x, steps, k, T[k])) for k, c in self.col.items()}
        return chained_jacobian(self.blocks, T, r0, dxi, self.n_params)

    def _increment_jacobian(self, x: np.ndarray, steps: np.ndarray, k: int, T_k: np.ndarray) -> np.ndarray:
        """d (right increment of view k's pose) / d x[its 6 columns], by the parameters' forward steps."""
        c0 = self.col[k]
        out = np.zeros((6, 6))
        for d in range(6):
            x1 = x.copy()
            x1[c0 + d] += steps[c0 + d]
            out[:, d] = increment_of(T_k, self.pose(x1, k)) / (x1[c0 + d] - x[c0 + d])
        return out

    def _distance(self, kp: _Kept, T: dict[int, np.ndarray]) -> np.ndarray:
        i, j = kp.pair.i, kp.pair.j
        return two_view_residuals(T[i], self.Ks[i], kp.uv_i, T[j], self.Ks[j], kp.uv_j, kp.w)

    def _tangency(self, a: int, b: int, sa: Silhouette, sb: Silhouette, T: dict[int, np.ndarray]) -> np.ndarray:
        return tangency_px(T[a], self.Ks[a], sa, T[b], self.Ks[b], sb, self.cfg.silhouette_weight)

    def _scale_prior(self, T: dict[int, np.ndarray]) -> np.ndarray:
        baseline = np.linalg.norm(T[self.scale_view][:3, 3] - T[self.gauge][:3, 3])
        return np.array([self.cfg.scale_weight * np.log(baseline / self.baseline0)])

    def _hinge(self, k: int, uv: np.ndarray, T: dict[int, np.ndarray]) -> np.ndarray:
        """eq:inter: max(dist(ray, probe centre) - L, 0), in pixels at the probe's distance."""
        d = _rays(T[k], self.Ks[k], uv)
        d = d / np.sqrt((d * d).sum(1))[:, None]
        c = -T[k][:3, 3]  # probe centre (origin) relative to the camera centre
        along = d @ c
        dist = np.linalg.norm(c[None] - along[:, None] * d, axis=1)
        px = self.Ks[k][0, 0] / max(np.linalg.norm(c), 1e-9)
        return self.cfg.ray_weight * px * np.maximum(dist - self.radius, 0.0)


class _Kept:
    """The kept matches of one pair, with their residual weights."""

    def __init__(self, pair: PairMatches, keep: np.ndarray, probe: bool, weight: float = 1.0) -> None:
        self.pair, self.probe = pair, probe
        self.uv_i, self.uv_j = pair.uv_i[keep], pair.uv_j[keep]
        self.w = weight * np.sqrt(np.clip(pair.confidence[keep], 1e-3, None))


def bundle_adjust(poses: dict[int, np.ndarray], Ks: dict[int, np.ndarray], pairs: list[PairMatches], probe_radius: float,
                  config: BundleAdjustConfig | None = None,
                  scene_pairs: list[PairMatches] | None = None,
                  silhouettes: dict[int, Silhouette] | None = None,
                  free: Collection[int] | None = None) -> BundleAdjustResult:
    """Refine every pose but the first (the gauge), or only the `free` ones against the others held; the match
    points are triangulated, not unknowns.

    Args:
        poses: view -> initial T_probe_camera [4,4]; the smallest index is the gauge.
        Ks: view -> [3,3] intrinsics (undistorted pixels).
        pairs: probe matches between posed views (undistorted uv).
        probe_radius: L of eq:inter (probe frame units).
        scene_pairs: optional full-image matches (the scene branch's L_GeoSce): same
            projection distance, no probe hinge or surface, no scale prior; matches whose rays
            meet at less than min_parallax_deg at the start are left out.
        silhouettes: view -> probe outline (undistorted) for the epipolar tangency term.
        free: a local adjustment: only these views move, and only the residuals that involve one of them enter
            (their pairs, their tangency with every view); at least two views are held, which hold the gauge
            and the scale. The result's points are those of the pairs that entered.
    Returns:
        BundleAdjustResult.
    """
    cfg = config or BundleAdjustConfig()
    if free is not None and len(set(poses) - set(free)) < 2:
        raise ValueError("a local bundle adjustment holds at least two views (they fix the gauge and the scale)")
    moving = set(poses) if free is None else set(free)
    probe_pairs = [p for p in pairs if _enters(p, poses, moving)]
    extra = [p for p in (scene_pairs or []) if _enters(p, poses, moving)]
    pairs = probe_pairs + extra
    on_probe = [True] * len(probe_pairs) + [False] * len(extra)
    gauge = min(poses) if free is None else min(set(poses) - moving)
    if not pairs:
        return BundleAdjustResult(poses={k: v.copy() for k, v in poses.items()})
    keep = []
    for p, probe in zip(pairs, on_probe):
        dx, dy = triangulate_depths(poses[p.i], Ks[p.i], p.uv_i, poses[p.j], Ks[p.j], p.uv_j, cfg.min_parallax_deg)
        keep.append(np.ones(len(dx), bool) if probe else np.isfinite(dx) & np.isfinite(dy))
    x = None
    for _ in range(max(1, cfg.rounds)):
        prob = _Problem(poses, Ks, pairs, keep, on_probe, probe_radius, gauge, cfg, silhouettes, free)
        x0 = np.zeros(prob.n_params) if x is None else x
        sol = least_squares(prob.residuals, x0, jac=prob.jacobian if cfg.per_view_jacobian else "2-point",
                            loss="huber", f_scale=cfg.huber_px, x_scale="jac", method="trf", max_nfev=cfg.max_nfev)
        x = sol.x
        T = {k: prob.pose(x, k) for k in poses}
        res_px, valid = _pair_errors(T, Ks, pairs)
        allr = np.concatenate([r[k] for r, k in zip(res_px, keep)]) if any(k.any() for k in keep) else np.zeros(1)
        thr = max(cfg.outlier_px, 3.0 * float(np.median(allr)))
        new_keep = [(r < thr) & v & (k | probe) for r, v, k, probe in zip(res_px, valid, keep, on_probe)]
        if all(np.array_equal(a, b) for a, b in zip(new_keep, keep)):
            break
        keep = new_keep
    n = len(probe_pairs)
    return _result(T, Ks, pairs[:n], new_keep[:n], res_px[:n])


def _enters(p: PairMatches, poses: dict[int, np.ndarray], moving: set[int]) -> bool:
    """Whether a pair's matches enter an adjustment: both views posed, some matches, and one of its views moves."""
    return p.i in poses and p.j in poses and len(p.uv_i) > 0 and (p.i in moving or p.j in moving)


def probe_evidence_cost(poses: dict[int, np.ndarray], Ks: dict[int, np.ndarray], pairs: list[PairMatches],
                        silhouettes: dict[int, Silhouette] | None, config: BundleAdjustConfig | None = None,
                        free: Collection[int] | None = None) -> float:
    """How badly poses explain the probe's own evidence: the sum of min(r^2, outlier_px^2) over the probe matches'
    two-view residuals and the silhouettes' epipolar tangency (pixels), so a wrong match counts at most
    outlier_px and the cuboid's shape does not enter. With `free`, only the terms that involve one of those views."""
    cfg = config or BundleAdjustConfig()
    moving = set(poses) if free is None else set(free)
    parts = [two_view_residuals(poses[p.i], Ks[p.i], p.uv_i, poses[p.j], Ks[p.j], p.uv_j, np.ones(len(p.uv_i)))
             for p in pairs if _enters(p, poses, moving)]
    views = [k for k in sorted(poses) if (silhouettes or {}).get(k) is not None]
    parts += [tangency_px(poses[a], Ks[a], silhouettes[a], poses[b], Ks[b], silhouettes[b], cfg.silhouette_weight)
              for n, a in enumerate(views) for b in views[n + 1:] if a in moving or b in moving]
    r = np.concatenate(parts) if parts else np.zeros(0)
    return float(np.minimum(r * r, cfg.outlier_px ** 2).sum())


def adjust_with_scene_pull(poses: dict[int, np.ndarray], Ks: dict[int, np.ndarray], pairs: list[PairMatches],
                           scene_pairs: list[PairMatches], silhouettes: dict[int, Silhouette] | None,
                           probe_radius: float, config: BundleAdjustConfig | None = None,
                           free: Collection[int] | None = None) -> tuple[BundleAdjustResult, float]:
    """The adjustment with the full-image matches, and the factor by which they raise the probe's own evidence
    (probe_evidence_cost) over the adjustment without them.

    Near 1 when the two agree, or when the full-image matches only settle the rotation/translation ambiguity a
    small probe's matches leave; well above it when they contradict the probe: matches on a repeated texture agree
    with each other and with a wrong pose."""
    cfg = config or BundleAdjustConfig()
    alone = bundle_adjust(poses, Ks, pairs, probe_radius, cfg, silhouettes=silhouettes, free=free)
    joint = bundle_adjust(poses, Ks, pairs, probe_radius, cfg, scene_pairs=scene_pairs, silhouettes=silhouettes, free=free)
    cost = probe_evidence_cost(alone.poses, Ks, pairs, silhouettes, cfg, free)
    return joint, probe_evidence_cost(joint.poses, Ks, pairs, silhouettes, cfg, free) / max(cost, 1e-9)


def _pair_errors(T, Ks, pairs) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per match: the larger of the two reprojection distances of its triangulated point (pixels),
    and whether it triangulates in front of both cameras."""
    err, valid = [], []
    for p in pairs:
        X, ok = triangulate_midpoints(T[p.i], Ks[p.i], p.uv_i, T[p.j], Ks[p.j], p.uv_j)
        e1 = np.linalg.norm(_project(X, T[p.j], Ks[p.j])[0] - p.uv_j, axis=1)
        e2 = np.linalg.norm(_project(X, T[p.i], Ks[p.i])[0] - p.uv_i, axis=1)
        err.append(np.where(ok, np.maximum(e1, e2), np.inf))
        valid.append(ok)
    return err, valid


def _result(T, Ks, pairs, keep, res_px) -> BundleAdjustResult:
    pts: dict[int, list] = {}
    med: dict[int, list] = {}
    for p, kp, r in zip(pairs, keep, res_px):
        X, _ = triangulate_midpoints(T[p.i], Ks[p.i], p.uv_i[kp], T[p.j], Ks[p.j], p.uv_j[kp])
        pts.setdefault(p.i, []).append((p.uv_i[kp], X))
        pts.setdefault(p.j, []).append((p.uv_j[kp], X))
        med.setdefault(p.i, []).append(r[kp])
        med.setdefault(p.j, []).append(r[kp])
    points = {k: (np.concatenate([a for a, _ in v]), np.concatenate([b for _, b in v])) for k, v in pts.items()}
    return BundleAdjustResult(
        poses=T,
        points=points,
        inliers=keep,
        median_px={k: float(np.median(np.concatenate(v))) if sum(len(a) for a in v) else float("nan") for k, v in med.items()},
        n_inliers={k: int(sum(len(a) for a in v)) for k, v in med.items()},
    )
