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
    scored = _coarse_search(sil, _candidate_halves(half0, fit, cfg), half0, cfg)
    refined = _refine_best(sil, scored, fit, cfg)
    best_iou, R, t, half = refined[0]
    cands = [(iou, _probe_camera(Rc, tc)) for iou, Rc, tc, _ in refined]
    return MaskAlignResult(T_probe_camera=_probe_camera(R, t), iou=float(best_iou), half_extents=half,
                           n_evaluated=sil.n, candidates=cands)


def _candidate_halves(half0: np.ndarray, fit: bool, cfg: MaskAlignConfig) -> list[np.ndarray]:
    """Cuboids tried in the coarse search: the given one, or (fitting the aspect) every pair of ratios of the
    shorter half sides to the longest one."""
    if not fit:
        return [half0]
    L = float(half0.max())
    ratios = sorted(set(cfg.aspect_candidates), reverse=True)
    return [np.array([L, L * a, L * b]) for i, a in enumerate(ratios) for b in ratios[i:]]


def _coarse_search(sil: _Silhouette, halves: list[np.ndarray], half0: np.ndarray,
                   cfg: MaskAlignConfig) -> list[tuple[float, np.ndarray, np.ndarray, np.ndarray]]:
    """(IoU, R_cam_probe, t_cam_probe, half extents) of every sampled orientation and cuboid, best first; each
    placed on the mask's centroid ray at the depth that matches the mask's area."""
    ray = _centroid_ray(sil.mask, sil.K)
    rotations = _look_rotations(fibonacci_sphere(cfg.n_directions),
                                np.linspace(0, 2 * np.pi, cfg.n_rolls, endpoint=False))
    scored = []
    d_ref = 10.0 * float(np.linalg.norm(half0))
    for half in halves:
        for R in rotations:
            # depth from apparent size: area scales with 1/depth^2
            a = _projected_area(R, half, sil.K, d_ref, ray)
            if a <= 0:
                continue
            depth = d_ref * np.sqrt(a / sil.mask_area)
            if depth < 1.2 * np.linalg.norm(half):
                depth = 1.2 * np.linalg.norm(half)
            t = depth * ray
            scored.append((sil.iou(R, t, half), R, t, half))
    scored.sort(key=lambda s: -s[0])
    return scored


def _unpack(x: np.ndarray, R0: np.ndarray, t0: np.ndarray, h0: np.ndarray, fit: bool):
    """(R, t, half extents) of a local step x = (rotation vector, log depth, image-plane shift[, log aspect])."""
    R = se3.so3_exp(x[:3]) @ R0
    t = t0 * np.exp(x[3]) + np.array([x[4], x[5], 0.0]) * t0[2]
    h = h0.copy()
    if fit and len(x) > 6:
        order = np.argsort(-h0)
        h[order[1]] = min(h0[order[0]], h0[order[1]] * np.exp(x[6]))
        h[order[2]] = min(h0[order[0]], h0[order[2]] * np.exp(x[7]))
    return R, t, h


def _refine_best(sil: _Silhouette, scored, fit: bool,
                 cfg: MaskAlignConfig) -> list[tuple[float, np.ndarray, np.ndarray, np.ndarray]]:
    """The n_refine best distinct coarse candidates, each refined locally, best first."""
    refined = []
    seen = []
    for _, R0, t0, h0 in scored:
        if len(refined) >= cfg.n_refine:
            break
        # skip near-duplicates of an already refined candidate (same silhouette, symmetric box)
        if any(np.degrees(np.arccos(np.clip((np.trace(R0 @ Rs.T) - 1) / 2, -1, 1))) < 20 and np.allclose(h0, hs)
               for Rs, hs in seen):
            continue
        seen.append((R0, h0))
        refined.append(_refine_candidate(sil, R0, t0, h0, fit, cfg))
    refined.sort(key=lambda s: -s[0])
    return refined


def _refine_candidate(sil: _Silhouette, R0: np.ndarray, t0: np.ndarray, h0: np.ndarray, fit: bool,
                      cfg: MaskAlignConfig) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """(IoU, R, t, half extents) after two Nelder-Mead passes on the IoU: a coarse one, then a finer one from it."""
    x0 = np.zeros(8 if fit else 6)
    simplex_step = np.array([0.15, 0.15, 0.15, 0.1, 0.05, 0.05, 0.3, 0.3][: len(x0)])
    res = minimize(lambda x: -sil.iou(*_unpack(x, R0, t0, h0, fit)), x0, method="Nelder-Mead",
                   options={"maxiter": cfg.refine_iters, "xatol": 1e-4, "fatol": 1e-5,
                            "initial_simplex": np.vstack([x0, x0 + np.diag(simplex_step)])})
    R1, t1, h1 = _unpack(res.x, R0, t0, h0, fit)
    res2 = minimize(lambda x: -sil.iou(*_unpack(x, R1, t1, h1, fit)), np.zeros_like(x0), method="Nelder-Mead",
                    options={"maxiter": cfg.refine_iters, "xatol": 1e-5, "fatol": 1e-6,
                             "initial_simplex": np.vstack([x0, x0 + np.diag(simplex_step * 0.2)])})
    R2, t2, h2 = _unpack(res2.x, R1, t1, h1, fit)
    return sil.iou(R2, t2, h2), R2, t2, h2


def _probe_camera(R_cam_probe: np.ndarray, t_cam_probe: np.ndarray) -> np.ndarray:
    """[4,4] T_probe_camera of the camera-from-probe rotation and translation."""
    T_cam_probe = np.eye(4)
    T_cam_probe[:3, :3] = R_cam_probe
    T_cam_probe[:3, 3] = t_cam_probe
    return se3.invert(T_cam_probe)
