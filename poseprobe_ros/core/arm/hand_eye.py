"""Closed-form start of the arm cell: hand-eye X, probe pose Z and scale s from A_i X = Z S_s(B_i).

A_i = T_base_flange_i (metres), B_i = T_probe_camera_i (probe units), S_s scales a translation by s.
Relative motions give A_ij X = X S_s(B_ij): the rotation R_X aligns the motions' rotation vectors
(Park and Martin's least squares, here by Kabsch), then (R_Aij - I) t_X - s R_X t_Bij = -t_Aij is
linear in (t_X, s). Z is the chordal mean of A_i X S_s(B_i)^-1. The refinement (calibrate.py) starts here.
"""
from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np
from scipy.spatial.transform import Rotation


@dataclass(frozen=True)
class HandEyeStart:
    """X = T_flange_camera, Z = T_base_probe, scale = metres per probe unit."""

    X: np.ndarray
    Z: np.ndarray
    scale: float


def _rotvec(R: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(R).as_rotvec()


def relative_motions(Ts: list[np.ndarray]) -> list[tuple[int, int, np.ndarray]]:
    """(i, j, T_i^-1 T_j) for every pair i < j."""
    return [(i, j, np.linalg.inv(Ts[i]) @ Ts[j]) for i, j in combinations(range(len(Ts)), 2)]


def scaled(T: np.ndarray, s: float) -> np.ndarray:
    """T with its translation multiplied by s (probe units -> metres for s in m/unit)."""
    out = T.copy()
    out[:3, 3] *= s
    return out


def _kabsch(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """R minimising sum |dst - R src|^2 (rows are vectors)."""
    U, _, Vt = np.linalg.svd(dst.T @ src)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def mean_pose(Ts: list[np.ndarray]) -> np.ndarray:
    """Chordal mean rotation and mean translation of rigid transforms."""
    U, _, Vt = np.linalg.svd(sum(T[:3, :3] for T in Ts))
    R = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = R, np.mean([T[:3, 3] for T in Ts], axis=0)
    return out


def closed_form(A: list[np.ndarray], B: list[np.ndarray], scale: float | None = None) -> HandEyeStart:
    """X, Z and s from flange poses A and vision poses B (same order, at least 3, motion not degenerate).

    `scale` fixes s (metres per probe unit) when known; otherwise it is solved with t_X."""
    motions_a, motions_b = relative_motions(A), relative_motions(B)
    a = np.stack([_rotvec(M[:3, :3]) for _, _, M in motions_a])
    b = np.stack([_rotvec(M[:3, :3]) for _, _, M in motions_b])
    R_X = _kabsch(b, a)
    rows, rhs = [], []
    for (_, _, Ma), (_, _, Mb) in zip(motions_a, motions_b):
        lhs = np.hstack([Ma[:3, :3] - np.eye(3), -(R_X @ Mb[:3, 3])[:, None]])
        rows.append(lhs)
        rhs.append(-Ma[:3, 3])
    M, y = np.vstack(rows), np.concatenate(rhs)
    # the lengths of the motions, flange against camera: a rough scale that cannot collapse (it ignores the lever arm)
    rough = sum(np.linalg.norm(M[:3, 3]) for _, _, M in motions_a) / max(
        sum(np.linalg.norm(M[:3, 3]) for _, _, M in motions_b), 1e-12)
    s = float(scale) if scale is not None else None
    if s is None:
        sol, *_ = np.linalg.lstsq(M, y, rcond=None)
        # keyframes at one distance from the probe leave (t_X, s) a line of solutions reaching s = 0
        s = float(sol[3]) if 0.5 * rough < sol[3] < 2.0 * rough else rough
    t_X, *_ = np.linalg.lstsq(M[:, :3], y - s * M[:, 3], rcond=None)
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = R_X, t_X
    Z = mean_pose([Ai @ X @ np.linalg.inv(scaled(Bi, s)) for Ai, Bi in zip(A, B)])
    return HandEyeStart(X, Z, s)


def motion_problem(A: list[np.ndarray], min_views: int = 3, min_rotation_deg: float = 10.0,
                   min_axis_spread_deg: float = 10.0) -> str | None:
    """Why these flange poses cannot determine the hand-eye, with the motion that would fix it; None if they can.

    X's rotation needs two relative rotations about axes apart by min_axis_spread_deg; its translation
    needs rotation (a pure translation leaves t_X free)."""
    if len(A) < min_views:
        return (f"{len(A)} arm pose(s) with a vision pose; the hand-eye needs at least {min_views}: "
                f"take more keyframes from other arm poses")
    motions = [M for _, _, M in relative_motions(A)]
    rotvecs = np.stack([_rotvec(M[:3, :3]) for M in motions])
    angles = np.degrees(np.linalg.norm(rotvecs, axis=1))
    if angles.max() < min_rotation_deg:
        return (f"the flange rotates at most {angles.max():.1f} deg between keyframes (need {min_rotation_deg:.0f}): "
                f"the hand-eye is undetermined; rotate the wrist between keyframes, about two different axes")
    axes = rotvecs[angles >= 0.5 * min_rotation_deg]
    axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
    spread = max(np.degrees(np.arccos(np.clip(abs(float(u @ v)), 0.0, 1.0))) for u in axes for v in axes)
    if spread < min_axis_spread_deg:
        axis = np.round(axes[0], 2).tolist()
        return (f"every flange rotation is about one axis ({axis} in the flange frame, spread {spread:.1f} deg, need "
                f"{min_axis_spread_deg:.0f}): the camera's offset along it is undetermined; tilt the wrist about a "
                f"second axis (e.g. pitch as well as yaw) between keyframes")
    return None


def screw_angle_gap_deg(A_ij: np.ndarray, B_ij: np.ndarray) -> float:
    """|angle(A_ij) - angle(B_ij)|: a relative motion's rotation angle is the same seen from flange and camera,
    whatever X is, so a gap means the vision pose (or the arm pose) of one of the two views is wrong."""
    return abs(float(np.degrees(np.linalg.norm(_rotvec(A_ij[:3, :3])) - np.linalg.norm(_rotvec(B_ij[:3, :3])))))
