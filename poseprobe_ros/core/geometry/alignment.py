"""Similarity alignment of estimated to ground-truth cameras (evaluation only, after estimation): Umeyama and pair-anchored Sim(3).

Convention: a Sim(3) (s, R, t) maps estimate-frame points x to ground-truth-frame points
s R x + t. Camera poses are T_world_camera 4x4 (optical frame); only ever called with ground
truth AFTER the estimator ran.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Sim3:
    """x_gt = s R x_est + t."""

    s: float
    R: np.ndarray
    t: np.ndarray

    def apply_pose(self, T_est_world_camera: np.ndarray) -> np.ndarray:
        """A camera pose of the estimate frame, expressed in the ground-truth frame (rotation and centre; scale on the centre only)."""
        T = np.eye(4)
        T[:3, :3] = self.R @ T_est_world_camera[:3, :3]
        T[:3, 3] = self.s * self.R @ T_est_world_camera[:3, 3] + self.t
        return T


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = True) -> Sim3:
    """Least-squares similarity dst ~ s R src + t (Umeyama 1991, "Least-squares estimation of
    transformation parameters between two point patterns", eqs. 34-43), float64 SVD.

    Args:
        src, dst: [N,3] corresponding points, N >= 2 (N >= 3 non-collinear for a unique R).
    """
    X = np.asarray(src, dtype=np.float64).reshape(-1, 3)
    Y = np.asarray(dst, dtype=np.float64).reshape(-1, 3)
    if len(X) != len(Y) or len(X) < 2:
        raise ValueError(f"need >= 2 corresponding points, got {len(X)} and {len(Y)}")
    n = len(X)
    mx, my = X.mean(0), Y.mean(0)  # eq. 34, 35
    Xc, Yc = X - mx, Y - my
    var_x = (Xc * Xc).sum() / n  # eq. 36
    cov = Yc.T @ Xc / n  # eq. 38
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:  # eq. 39/43: keep a proper rotation
        S[2, 2] = -1
    R = U @ S @ Vt  # eq. 40
    s = float(np.trace(np.diag(D) @ S) / var_x) if with_scale and var_x > 0 else 1.0  # eq. 42
    t = my - s * R @ mx  # eq. 41
    return Sim3(s, R, t)


def pair_anchored(T_est_0: np.ndarray, T_est_1: np.ndarray, T_gt_0: np.ndarray, T_gt_1: np.ndarray) -> Sim3:
    """Sim(3) that puts estimated view 0 exactly on ground-truth view 0 (rotation and centre) and
    scales by the view0-view1 centre distance (the usual few-view protocol)."""
    R = T_gt_0[:3, :3] @ T_est_0[:3, :3].T
    d_est = np.linalg.norm(T_est_1[:3, 3] - T_est_0[:3, 3])
    d_gt = np.linalg.norm(T_gt_1[:3, 3] - T_gt_0[:3, 3])
    s = float(d_gt / d_est) if d_est > 1e-12 else 1.0
    t = T_gt_0[:3, 3] - s * R @ T_est_0[:3, 3]
    return Sim3(s, R, t)
