"""Probe-anchored bundle adjustment: the two-way projection distance D(x, y) (eq:geo-dis) and the ray-to-probe hinge (eq:inter), eq:geo-cons.

Why this exists: eq:geo-dis lifts x onto the probe surface S(P_i, x) and projects it into
view j. While the probe is still the initial cuboid, the lifted point sits at the cuboid's
depth, not the object's, and every pose absorbs that shape error. Here the surface point of
each match end is its own unknown -- a depth along the ray of x (resp. y) -- initialised by
triangulation or by ray casting on the current SDF. Minimising D over poses and those depths
is the same objective with a surface free enough to be right, solved by sparse Gauss-Newton
(scipy least_squares, Huber rho). The object branch then fits its SDF to these points.

Convention:
    * Poses are T_probe_camera (OpenCV optical axes), refined as T = T_init @ se3_exp(xi),
      xi rotation first (see geometry/se3.py).
    * Gauge: the first view's pose is held fixed (it fixes the probe frame's orientation and
      origin); the scale is held by a prior on the distance between the first two cameras, which
      comes from the probe (mask alignment + PnP; metric when the probe size is given). A prior on
      a single pose keeps the Jacobian's columns groupable (finite differences stay cheap).
    * Residuals are in pixels; the hinge is converted to pixels by f / distance.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import coo_matrix

from ..init.geometric_refine import PairMatches


@dataclass
class BundleAdjustConfig:
    """Weights and robustness of the probe-anchored bundle adjustment."""

    huber_px: float = 1.5
    """Huber threshold of rho in eq:geo-dis (pixels)."""
    ray_weight: float = 1.0
    """Weight of the ray-to-probe hinge (eq:inter), in pixels per pixel-equivalent of miss distance."""
    scale_weight: float = 100.0
    """Weight of the scale-gauge prior (log ratio of the first two cameras' distance to its initial value)."""
    outlier_px: float = 4.0
    """After a solve, match ends whose projection distance exceeds max(outlier_px, 3 x median) are dropped."""
    rounds: int = 3
    """Solve / drop-outliers rounds."""
    max_nfev: int = 50
    """Function evaluations per solve (each Jacobian is one per free pose parameter plus two)."""
    scene_matches: bool = True
    """Also use full-image matches (the scene branch's L_GeoSce): they see far more of the field of view
    than the probe and break the rotation/translation ambiguity of a small object."""
    scene_epipolar_px: float = 8.0
    """Full-image matches must agree with the current (probe-based) poses within this Sampson distance."""
    min_parallax_deg: float = 1.0
    """Triangulated initial depths need at least this ray angle; otherwise the fallback depth is used."""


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


def _se3_exp_fast(xi: np.ndarray) -> np.ndarray:
    """se3_exp of one 6-vector (rotation first) in plain numpy: the residuals call it thousands of times."""
    w, rho = xi[:3], xi[3:]
    th2 = float(w @ w)
    W = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if th2 < 1e-8:
        A, B, C = 1 - th2 / 6, 0.5 - th2 / 24, 1 / 6 - th2 / 120
    else:
        th = np.sqrt(th2)
        A, B, C = np.sin(th) / th, (1 - np.cos(th)) / th2, (th - np.sin(th)) / (th2 * th)
    WW = W @ W
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + A * W + B * WW
    T[:3, 3] = (np.eye(3) + B * W + C * WW) @ rho
    return T


def _project(X: np.ndarray, T: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    Xc = (X - T[:3, 3]) @ T[:3, :3]  # probe -> camera
    z = Xc[:, 2]
    uv = Xc[:, :2] / np.where(np.abs(z) < 1e-9, 1e-9, z)[:, None] @ K[:2, :2].T + K[:2, 2]
    return uv, z


def triangulate_depths(T_i: np.ndarray, K_i: np.ndarray, uv_i: np.ndarray, T_j: np.ndarray, K_j: np.ndarray,
                       uv_j: np.ndarray, min_parallax_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Midpoint triangulation; depths (camera z) of each match in view i and view j, NaN where ill-posed."""
    di, dj = _rays(T_i, K_i, uv_i), _rays(T_j, K_j, uv_j)
    ci, cj = T_i[:3, 3], T_j[:3, 3]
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
    cosang = (di * dj).sum(1) / np.sqrt(a11 * a22)
    ok = (a > 0) & (b > 0) & (np.degrees(np.arccos(np.clip(cosang, -1, 1))) >= min_parallax_deg)
    return np.where(ok, a, np.nan), np.where(ok, b, np.nan)


class _Problem:
    """Parameter packing and residuals of one bundle adjustment."""

    def __init__(self, poses, Ks, pairs, keep, radius, gauge, cfg, on_probe):
        self.on_probe = on_probe
        self.poses0 = poses
        self.Ks = Ks
        self.pairs = pairs
        self.keep = keep
        self.radius = radius
        self.gauge = gauge
        self.cfg = cfg
        self.free = [k for k in sorted(poses) if k != gauge]
        # scale gauge: the distance between the first two cameras stays as initialised (from the probe)
        self.scale_view = self.free[0] if self.free else None
        self.baseline0 = (np.linalg.norm(poses[self.scale_view][:3, 3] - poses[gauge][:3, 3])
                          if self.scale_view is not None else 1.0)
        self.col = {k: 6 * n for n, k in enumerate(self.free)}
        self.n_pose = 6 * len(self.free)
        self.depth_slices = []
        self.nrm = [(_normalised(Ks[p.i], p.uv_i[kp]), _normalised(Ks[p.j], p.uv_j[kp])) for p, kp in zip(pairs, keep)]
        off = self.n_pose
        for p, kp in zip(pairs, keep):
            n = int(kp.sum())
            self.depth_slices.append((off, off + n, off + n, off + 2 * n))
            off += 2 * n
        self.n_params = off

    def pose(self, x: np.ndarray, k: int) -> np.ndarray:
        if k == self.gauge:
            return self.poses0[k]
        c = self.col[k]
        return self.poses0[k] @ _se3_exp_fast(x[c:c + 6])

    def residuals(self, x: np.ndarray) -> np.ndarray:
        T = {k: self.pose(x, k) for k in self.poses0}
        out = []
        for p, kp, (s0, e0, s1, e1), probe, (n_i, n_j) in zip(self.pairs, self.keep, self.depth_slices, self.on_probe,
                                                               self.nrm):
            w = np.sqrt(np.clip(p.confidence[kp], 1e-3, None))[:, None]
            uv_i, uv_j = p.uv_i[kp], p.uv_j[kp]
            d_x, d_y = np.exp(np.clip(x[s0:e0], -30, 30)), np.exp(np.clip(x[s1:e1], -30, 30))  # FD probes can overshoot
            X_x = T[p.i][:3, 3] + d_x[:, None] * (n_i @ T[p.i][:3, :3].T)
            X_y = T[p.j][:3, 3] + d_y[:, None] * (n_j @ T[p.j][:3, :3].T)
            proj_j, _ = _project(X_x, T[p.j], self.Ks[p.j])
            proj_i, _ = _project(X_y, T[p.i], self.Ks[p.i])
            out.append((w * (proj_j - uv_j)).ravel())
            out.append((w * (proj_i - uv_i)).ravel())
            if probe:  # eq:inter only for rays of matches on the probe
                out.append(self._hinge(T[p.i], self.Ks[p.i], n_i))
                out.append(self._hinge(T[p.j], self.Ks[p.j], n_j))
        if self.scale_view is not None:
            baseline = np.linalg.norm(T[self.scale_view][:3, 3] - T[self.gauge][:3, 3])
            out.append(np.array([self.cfg.scale_weight * np.log(baseline / self.baseline0)]))
        return np.concatenate(out)

    def _hinge(self, T: np.ndarray, K: np.ndarray, nrm: np.ndarray) -> np.ndarray:
        """eq:inter: max(dist(ray, probe centre) - L, 0), in pixels at the probe's distance."""
        d = nrm @ T[:3, :3].T
        d = d / np.sqrt((d * d).sum(1))[:, None]
        c = -T[:3, 3]  # probe centre (origin) relative to the camera centre
        along = d @ c
        dist = np.linalg.norm(c[None] - along[:, None] * d, axis=1)
        px = K[0, 0] / max(np.linalg.norm(c), 1e-9)
        return self.cfg.ray_weight * px * np.maximum(dist - self.radius, 0.0)

    def sparsity(self) -> coo_matrix:
        """Which parameters each residual depends on (rows in the order of `residuals`)."""
        rows, cols = [], []

        def pose_cols(rr: np.ndarray, views) -> None:
            for v in views:
                if v != self.gauge:
                    c = self.col[v]
                    rows.append(np.repeat(rr, 6))
                    cols.append(np.tile(np.arange(c, c + 6), len(rr)))

        r = 0
        for p, kp, (s0, e0, s1, e1), probe in zip(self.pairs, self.keep, self.depth_slices, self.on_probe):
            n = int(kp.sum())
            idx = np.arange(n)
            for blk, dep0 in enumerate((s0, s1)):  # projection of X_x into j, then of X_y into i
                rr = r + blk * 2 * n + np.stack([2 * idx, 2 * idx + 1], 1).ravel()  # [2n]
                rows.append(rr)
                cols.append(np.repeat(dep0 + idx, 2))
                pose_cols(rr, (p.i, p.j))
            r += 4 * n
            if probe:  # hinge rows depend on one pose each
                pose_cols(r + idx, (p.i,))
                pose_cols(r + n + idx, (p.j,))
                r += 2 * n
        if self.scale_view is not None:
            pose_cols(np.array([r]), (self.scale_view,))
            r += 1
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        return coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(r, self.n_params))


def bundle_adjust(poses: dict[int, np.ndarray], Ks: dict[int, np.ndarray], pairs: list[PairMatches], probe_radius: float,
                  fallback_depth: dict[int, float], config: BundleAdjustConfig | None = None,
                  scene_pairs: list[PairMatches] | None = None) -> BundleAdjustResult:
    """Refine every pose but the first (the gauge) and one surface depth per match end.

    Args:
        poses: view -> initial T_probe_camera [4,4]; the smallest index is the gauge.
        Ks: view -> [3,3] intrinsics (undistorted pixels).
        pairs: probe matches between posed views (undistorted uv).
        probe_radius: L of eq:inter (probe frame units).
        fallback_depth: view -> depth (camera z) used where triangulation is ill-posed
            (typically the probe centre's depth).
        scene_pairs: optional full-image matches (the scene branch's L_GeoSce): same
            projection distance, no probe hinge, no scale prior; ends that cannot be
            triangulated are left out.
    Returns:
        BundleAdjustResult.
    """
    cfg = config or BundleAdjustConfig()
    probe_pairs = [p for p in pairs if p.i in poses and p.j in poses and len(p.uv_i) > 0]
    extra = [p for p in (scene_pairs or []) if p.i in poses and p.j in poses and len(p.uv_i) > 0]
    pairs = probe_pairs + extra
    on_probe = [True] * len(probe_pairs) + [False] * len(extra)
    gauge = min(poses)
    if not pairs:
        return BundleAdjustResult(poses={k: v.copy() for k, v in poses.items()})
    keep, init_d = [], []
    for p, probe in zip(pairs, on_probe):
        dx, dy = triangulate_depths(poses[p.i], Ks[p.i], p.uv_i, poses[p.j], Ks[p.j], p.uv_j, cfg.min_parallax_deg)
        keep.append(np.ones(len(dx), bool) if probe else np.isfinite(dx) & np.isfinite(dy))
        dx = np.where(np.isfinite(dx), dx, fallback_depth[p.i])
        dy = np.where(np.isfinite(dy), dy, fallback_depth[p.j])
        init_d.append((np.log(dx), np.log(dy)))
    x_pose = np.zeros(6 * (len(poses) - 1))
    cur_d = init_d
    res_px = None
    for _ in range(max(1, cfg.rounds)):
        prob = _Problem(poses, Ks, pairs, keep, probe_radius, gauge, cfg, on_probe)
        x0 = np.concatenate([x_pose] + [d[kp] for (ldx, ldy), kp in zip(cur_d, keep) for d in (ldx, ldy)])
        sol = least_squares(prob.residuals, x0, jac_sparsity=prob.sparsity(), loss="huber", f_scale=cfg.huber_px,
                            x_scale="jac", method="trf", max_nfev=cfg.max_nfev, tr_solver="lsmr")
        x_pose = sol.x[:prob.n_pose]
        # write the solved depths back at the kept positions, then re-judge every match end
        new_d = []
        for (ldx, ldy), kp, (s0, e0, s1, e1) in zip(cur_d, keep, prob.depth_slices):
            ldx, ldy = ldx.copy(), ldy.copy()
            ldx[kp], ldy[kp] = sol.x[s0:e0], sol.x[s1:e1]
            new_d.append((ldx, ldy))
        cur_d = new_d
        T = {k: prob.pose(sol.x, k) for k in poses}
        res_px = _pair_errors(T, Ks, pairs, cur_d)
        allr = np.concatenate([r[k] for r, k in zip(res_px, keep)]) if any(k.any() for k in keep) else np.zeros(1)
        thr = max(cfg.outlier_px, 3.0 * float(np.median(allr)))
        new_keep = [(r < thr) & (k | probe) for r, k, probe in zip(res_px, keep, on_probe)]
        if all(np.array_equal(a, b) for a, b in zip(new_keep, keep)):
            keep = new_keep
            break
        keep = new_keep
    n = len(probe_pairs)
    return _result(T, Ks, pairs[:n], keep[:n], cur_d[:n], res_px[:n])


def _pair_errors(T, Ks, pairs, depths) -> list[np.ndarray]:
    """Per match: the larger of the two projection distances (pixels)."""
    out = []
    for p, (ldx, ldy) in zip(pairs, depths):
        X_x = T[p.i][:3, 3] + np.exp(ldx)[:, None] * _rays(T[p.i], Ks[p.i], p.uv_i)
        X_y = T[p.j][:3, 3] + np.exp(ldy)[:, None] * _rays(T[p.j], Ks[p.j], p.uv_j)
        e1 = np.linalg.norm(_project(X_x, T[p.j], Ks[p.j])[0] - p.uv_j, axis=1)
        e2 = np.linalg.norm(_project(X_y, T[p.i], Ks[p.i])[0] - p.uv_i, axis=1)
        out.append(np.maximum(e1, e2))
    return out


def _result(T, Ks, pairs, keep, depths, res_px) -> BundleAdjustResult:
    pts: dict[int, list] = {}
    med: dict[int, list] = {}
    for p, kp, (ldx, ldy), r in zip(pairs, keep, depths, res_px):
        X_x = T[p.i][:3, 3] + np.exp(ldx[kp])[:, None] * _rays(T[p.i], Ks[p.i], p.uv_i[kp])
        X_y = T[p.j][:3, 3] + np.exp(ldy[kp])[:, None] * _rays(T[p.j], Ks[p.j], p.uv_j[kp])
        pts.setdefault(p.i, []).append((p.uv_i[kp], X_x))
        pts.setdefault(p.j, []).append((p.uv_j[kp], X_y))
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
