"""First view by mask alignment (incremental pose optimization): sample cuboid orientations, render silhouettes with K, keep the best IoU.

Convention: returns T_probe_camera of view 0 (OpenCV optical axes). The cuboid is centred at
the probe-frame origin with its edges along the probe axes. Only the image, its mask and K are
used; the distance comes from the mask's apparent size, so its unit is that of the half extents.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import minimize

from ..geometry import se3

_CORNER_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)


@dataclass
class MaskAlignConfig:
    """Search settings of the first-view mask alignment."""

    n_directions: int = 96
    """Viewing directions sampled on a Fibonacci sphere (half of them suffice by the cuboid's symmetry; all are kept for simplicity)."""
    n_rolls: int = 12
    """In-plane rotations per viewing direction."""
    work_size: int = 160
    """Long side (pixels) of the downscaled mask the IoU is computed on."""
    n_refine: int = 4
    """Best candidates refined locally with Nelder-Mead."""
    refine_iters: int = 250
    """Nelder-Mead iterations per refined candidate (per stage)."""
    search_aspect: bool = True
    """Also fit the cuboid's proportions (2 log-ratios; the longest half side stays fixed) when its size is not given."""
    aspect_candidates: tuple[float, ...] = (1.0, 0.7, 0.45)
    """Ratios of the two shorter half sides to the longest one tried in the coarse search."""


@dataclass
class MaskAlignResult:
    """Outcome of the first-view alignment."""

    T_probe_camera: np.ndarray
    """[4,4] pose of view 0."""
    iou: float
    """Silhouette IoU of the returned pose with the mask (working resolution)."""
    half_extents: np.ndarray
    """[3] cuboid half extents used (fitted when the aspect search ran)."""
    n_evaluated: int = 0
    """Silhouettes rendered."""
    candidates: list[tuple[float, np.ndarray]] = field(default_factory=list)
    """(IoU, T_probe_camera) of the refined candidates, best first."""


def fibonacci_sphere(n: int) -> np.ndarray:
    """[n,3] near-uniform unit vectors."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    r = np.sqrt(1 - z * z)
    phi = np.pi * (1 + 5**0.5) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def _look_rotations(dirs: np.ndarray, rolls: np.ndarray) -> np.ndarray:
    """R_camera_probe [n_dirs*n_rolls,3,3]: the probe seen from direction `dir` (probe->camera), rolled."""
    out = []
    for v in dirs:
        z = -v  # optical axis points from the camera to the probe
        up = np.array([0.0, 0, 1]) if abs(z[2]) < 0.9 else np.array([1.0, 0, 0])
        x = np.cross(z, up)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R_probe_cam = np.stack([x, y, z], axis=1)
        for r in rolls:
            c, s = np.cos(r), np.sin(r)
            Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
            out.append((R_probe_cam @ Rz).T)
    return np.asarray(out)


class _Silhouette:
    """IoU of a projected cuboid with a (downscaled) mask; the projection is clipped to the image."""

    def __init__(self, mask: np.ndarray, K: np.ndarray, work_size: int) -> None:
        h, w = mask.shape
        self.s = min(1.0, work_size / max(h, w))
        self.size = (max(1, round(w * self.s)), max(1, round(h * self.s)))
        small = cv2.resize(mask.astype(np.uint8), self.size, interpolation=cv2.INTER_AREA)
        self.mask = small > 0
        self.mask_area = float(self.mask.sum())
        S = np.diag([self.s, self.s, 1.0])
        # pixel centres: u_small = s * (u + 0.5) - 0.5
        S[0, 2] = S[1, 2] = 0.5 * self.s - 0.5
        self.K = S @ K
        self.canvas = np.zeros(self.mask.shape, dtype=np.uint8)
        self.n = 0

    def render(self, R_cam_probe: np.ndarray, t_cam_probe: np.ndarray, half: np.ndarray) -> np.ndarray | None:
        p = (_CORNER_SIGNS * half) @ R_cam_probe.T + t_cam_probe  # [8,3] camera frame
        if np.any(p[:, 2] <= 1e-6):
            return None
        uv = (p / p[:, 2:]) @ self.K.T
        hull = cv2.convexHull(np.round(uv[:, :2] * 16).astype(np.int32))
        self.canvas[:] = 0
        cv2.fillConvexPoly(self.canvas, hull, 1, lineType=cv2.LINE_8, shift=4)
        self.n += 1
        return self.canvas.astype(bool)

    def iou(self, R_cam_probe, t_cam_probe, half) -> float:
        sil = self.render(R_cam_probe, t_cam_probe, half)
        if sil is None:
            return 0.0
        inter = float(np.logical_and(sil, self.mask).sum())
        union = float(sil.sum()) + self.mask_area - inter
        return inter / union if union > 0 else 0.0


def _centroid_ray(mask: np.ndarray, K: np.ndarray) -> np.ndarray:
    ys, xs = np.nonzero(mask)
    d = np.linalg.solve(K, np.array([xs.mean(), ys.mean(), 1.0]))
    return d / d[2]


def _projected_area(R, half, K, depth, ray) -> float:
    p = (_CORNER_SIGNS * half) @ R.T + depth * ray
    uv = (p / p[:, 2:]) @ K.T
    hull = cv2.convexHull(uv[:, :2].astype(np.float32))
    return float(cv2.contourArea(hull))


def align_first_view(mask: np.ndarray, K: np.ndarray, half_extents, config: MaskAlignConfig | None = None,
                     fit_aspect: bool | None = None) -> MaskAlignResult:
    """Pose of the first camera from its probe mask alone.

    Args:
        mask: [H,W] bool probe mask (undistorted image).
        K: [3,3] intrinsics.
        half_extents: [3] cuboid half extents; when the aspect is fitted, only the longest one is kept.
        fit_aspect: override `config.search_aspect` (False when the user gave the probe's dimensions).
    Returns:
        MaskAlignResult with T_probe_camera and its IoU.
    Raises:
        ValueError: empty mask.
    """
    cfg = config or MaskAlignConfig()
    mask = np.asarray(mask, dtype=bool)
    if mask.sum() < 16:
        raise ValueError(f"mask has {int(mask.sum())} probe pixels; need at least 16")
    K = np.asarray(K, dtype=np.float64)
    fit = cfg.search_aspect if fit_aspect is None else fit_aspect
    half0 = np.asarray(half_extents, dtype=np.float64).reshape(3)
    sil = _Silhouette(mask, K, cfg.work_size)
    ray = _centroid_ray(sil.mask, sil.K)
    mask_area = sil.mask_area
    if fit:
        L = float(half0.max())
        ratios = sorted(set(cfg.aspect_candidates), reverse=True)
        halves = [np.array([L, L * a, L * b]) for i, a in enumerate(ratios) for b in ratios[i:]]
    else:
        halves = [half0]
    rotations = _look_rotations(fibonacci_sphere(cfg.n_directions), np.linspace(0, 2 * np.pi, cfg.n_rolls, endpoint=False))

    scored = []
    d_ref = 10.0 * float(np.linalg.norm(half0))
    for half in halves:
        for R in rotations:
            # depth from apparent size: area scales with 1/depth^2
            a = _projected_area(R, half, sil.K, d_ref, ray)
            if a <= 0:
                continue
            depth = d_ref * np.sqrt(a / mask_area)
            if depth < 1.2 * np.linalg.norm(half):
                depth = 1.2 * np.linalg.norm(half)
            t = depth * ray
            scored.append((sil.iou(R, t, half), R, t, half))
    scored.sort(key=lambda s: -s[0])

    # Local refinement on (rotation vector, log depth, image-plane shift[, log aspect]).
    def unpack(x, R0, t0, h0):
        R = se3.so3_exp(x[:3]) @ R0
        t = t0 * np.exp(x[3]) + np.array([x[4], x[5], 0.0]) * t0[2]
        h = h0.copy()
        if fit and len(x) > 6:
            order = np.argsort(-h0)
            h[order[1]] = min(h0[order[0]], h0[order[1]] * np.exp(x[6]))
            h[order[2]] = min(h0[order[0]], h0[order[2]] * np.exp(x[7]))
        return R, t, h

    refined = []
    seen = []
    for iou0, R0, t0, h0 in scored:
        if len(refined) >= cfg.n_refine:
            break
        # skip near-duplicates of an already refined candidate (same silhouette, symmetric box)
        if any(np.degrees(np.arccos(np.clip((np.trace(R0 @ Rs.T) - 1) / 2, -1, 1))) < 20 and np.allclose(h0, hs)
               for Rs, hs in seen):
            continue
        seen.append((R0, h0))
        x0 = np.zeros(8 if fit else 6)
        simplex_step = np.array([0.15, 0.15, 0.15, 0.1, 0.05, 0.05, 0.3, 0.3][: len(x0)])
        res = minimize(lambda x: -sil.iou(*unpack(x, R0, t0, h0)), x0, method="Nelder-Mead",
                       options={"maxiter": cfg.refine_iters, "xatol": 1e-4, "fatol": 1e-5,
                                "initial_simplex": np.vstack([x0, x0 + np.diag(simplex_step)])})
        R1, t1, h1 = unpack(res.x, R0, t0, h0)
        # second, finer pass from the improved point
        res2 = minimize(lambda x: -sil.iou(*unpack(x, R1, t1, h1)), np.zeros_like(x0), method="Nelder-Mead",
                        options={"maxiter": cfg.refine_iters, "xatol": 1e-5, "fatol": 1e-6,
                                 "initial_simplex": np.vstack([x0, x0 + np.diag(simplex_step * 0.2)])})
        R2, t2, h2 = unpack(res2.x, R1, t1, h1)
        refined.append((sil.iou(R2, t2, h2), R2, t2, h2))
    refined.sort(key=lambda s: -s[0])
    best_iou, R, t, half = refined[0]
    T_cam_probe = np.eye(4)
    T_cam_probe[:3, :3] = R
    T_cam_probe[:3, 3] = t
    cands = []
    for iou, Rc, tc, _ in refined:
        Tc = np.eye(4)
        Tc[:3, :3], Tc[:3, 3] = Rc, tc
        cands.append((iou, se3.invert(Tc)))
    return MaskAlignResult(T_probe_camera=se3.invert(T_cam_probe), iou=float(best_iou), half_extents=half,
                           n_evaluated=sil.n, candidates=cands)
