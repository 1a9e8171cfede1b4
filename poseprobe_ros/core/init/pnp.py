"""Initial pose of a new view by PnP-RANSAC on 2D-3D probe correspondences, LM-refined on inliers, with failure checks.

Convention: points are in the probe frame, uv are undistorted pixels of the new view; the
result is T_probe_camera (OpenCV optical axes).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..geometry import se3
from ..geometry.camera import project


@dataclass
class PnPConfig:
    """PnP-RANSAC and acceptance thresholds."""

    ransac_px: float = 4.0
    """RANSAC inlier threshold on the reprojection error (pixels)."""
    iterations: int = 5000
    """RANSAC iterations."""
    confidence: float = 0.9999
    """RANSAC confidence."""
    min_correspondences: int = 12
    """Fewer 2D-3D pairs than this: not attempted."""
    min_inliers: int = 12
    """Fewer inliers than this: rejected."""
    min_inlier_ratio: float = 0.10
    """Inlier fraction below this: rejected (mostly wrong matches)."""
    max_median_px: float = 3.0
    """Median inlier reprojection error above this: rejected."""
    min_support: int = 30
    """A pose needs at least this many matches (with all posed views) that agree with it epipolarly
    (< 1.5 px) and triangulate in front of both cameras; weaker views wait for more posed neighbours.
    Why: a handful of PnP inliers can register a view far off (BENCHMARKS.md, Poses: "What changed and why")."""
    max_tangency_deg: float = 3.0
    """Silhouette check (init/silhouette.py): a candidate pose off the posed views' silhouettes by more
    than this gives way to the other candidate, and a view still off by more after its bundle
    adjustment is taken back. Why both: adjusted right poses fit the silhouettes and poses from
    self-consistent wrong matches do not (BENCHMARKS.md, Poses: "What changed and why"), but a right PnP
    pose can be off until it is adjusted. Measured on the trust benchmark's development seeds 1020-1039 (final
    poses, `evidence.tangency_deg`): right views at most 0.18 deg where no wrong view shares their set, so 3 deg
    is about 17x the worst; wrong views that pass it measure 0.06-1.8 deg (BENCHMARKS.md, Trust)."""
    hypothesis_deg: float = 2.0
    """A view's PnP and relative-pose candidates that both fit the silhouettes and have the support above, yet
    differ by more than this (deg), are both kept: each is adjusted with the posed views and the adjustments
    decide (core/pipeline/adjustment.py), instead of the candidate with a few more agreeing matches winning
    silently. 2 deg: the benchmark's line between a right and a wrong view."""
    hypothesis_cost_ratio: float = 0.8
    """Of two adjusted hypotheses still more than hypothesis_deg apart, one wins only if its cost over the probe's
    own evidence (matches and silhouettes, probe_evidence_cost) is at most this times the other's; otherwise the
    view is refused as ambiguous and retried when more views are posed."""


@dataclass
class PnPResult:
    """Outcome of one PnP solve; T_probe_camera is None unless ok."""

    ok: bool
    T_probe_camera: np.ndarray | None
    inliers: np.ndarray
    """[N] bool over the input correspondences."""
    median_px: float
    reason: str

    @property
    def n_inliers(self) -> int:
        return int(self.inliers.sum())

    @property
    def inlier_ratio(self) -> float:
        return float(self.inliers.mean()) if len(self.inliers) else 0.0


def _fail(n: int, reason: str) -> PnPResult:
    return PnPResult(False, None, np.zeros(n, bool), float("inf"), reason)


def solve_pnp(points_probe: np.ndarray, uv: np.ndarray, K: np.ndarray, probe_radius: float,
              config: PnPConfig | None = None, seed: int = 0) -> PnPResult:
    """Camera pose from 2D-3D correspondences.

    Args:
        points_probe: [N,3] surface points (probe frame).
        uv: [N,2] undistorted pixels of the same points in the new view.
        K: [3,3] intrinsics.
        probe_radius: L of eq:inter; the camera must be outside this sphere, facing the probe.
        seed: OpenCV RNG seed (deterministic RANSAC).
    Returns:
        PnPResult (ok=False with a reason instead of raising).
    """
    cfg = config or PnPConfig()
    pts = np.asarray(points_probe, dtype=np.float64).reshape(-1, 3)
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    n = len(pts)
    if n < max(cfg.min_correspondences, 6):
        return _fail(n, f"too few 2D-3D correspondences ({n} < {max(cfg.min_correspondences, 6)})")
    K = np.asarray(K, dtype=np.float64)
    cv2.setRNGSeed(seed)
    try:
        ok, rvec, tvec, idx = cv2.solvePnPRansac(
            pts, uv, K, None, iterationsCount=cfg.iterations, reprojectionError=cfg.ransac_px,
            confidence=cfg.confidence, flags=cv2.SOLVEPNP_AP3P)
    except cv2.error as exc:
        return _fail(n, f"PnP-RANSAC failed: {exc.err}")
    if not ok or idx is None or len(idx) < 4:
        return _fail(n, "PnP-RANSAC found no consistent pose")
    inl = np.zeros(n, bool)
    inl[idx.ravel()] = True
    # LM on the inliers, then re-select inliers with the refined pose and refine once more.
    for _ in range(2):
        rvec, tvec = cv2.solvePnPRefineLM(pts[inl], uv[inl], K, None, rvec, tvec)
        T_cam_probe = np.eye(4)
        T_cam_probe[:3, :3] = cv2.Rodrigues(rvec)[0]
        T_cam_probe[:3, 3] = tvec.ravel()
        T_probe_camera = se3.invert(T_cam_probe)
        proj, depth = project(pts, T_probe_camera, K)
        err = np.linalg.norm(proj - uv, axis=1)
        inl = (err < cfg.ransac_px) & (depth > 0)
        if inl.sum() < 4:
            return _fail(n, "PnP refinement lost its inliers")
    med = float(np.median(err[inl]))
    res = PnPResult(True, T_probe_camera, inl, med, "registered by PnP")
    if res.n_inliers < cfg.min_inliers:
        return PnPResult(False, None, inl, med, f"too few PnP inliers ({res.n_inliers} < {cfg.min_inliers})")
    if res.inlier_ratio < cfg.min_inlier_ratio:
        return PnPResult(False, None, inl, med,
                         f"PnP inlier ratio {res.inlier_ratio:.2f} < {cfg.min_inlier_ratio:.2f}")
    if med > cfg.max_median_px:
        return PnPResult(False, None, inl, med, f"median reprojection error {med:.1f} px > {cfg.max_median_px} px")
    centre_depth = float(T_cam_probe[2, 3])
    if centre_depth <= 0:
        return PnPResult(False, None, inl, med, "probe centre is behind the camera")
    if np.linalg.norm(T_probe_camera[:3, 3]) < probe_radius:
        return PnPResult(False, None, inl, med, "camera centre inside the probe")
    return res
