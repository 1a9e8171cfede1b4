"""Finite-difference Jacobians of residual blocks in their poses' right se(3) increments (rotation first).

Bundle adjustment and the arm cell's calibration fit residuals in blocks that each depend on one or two camera
poses. A block over two poses that sees only their relative pose (a pair's matches, its silhouettes' tangency)
gets both poses' columns from one pose's differences: T_i exp(a) changes T_i^-1 T_j as T_j exp(-Ad(T_j^-1 T_i) a)
does, so half the block evaluations of differencing each pose.
"""
from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

Poses = dict[int, np.ndarray]

FD_STEP = float(np.finfo(float).eps) ** 0.5  # scipy's relative step for 2-point differences


def se3_exp_np(xi: np.ndarray) -> np.ndarray:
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


def adjoint(T: np.ndarray) -> np.ndarray:
    """Ad(T) [6,6] for rotation-first twists: T exp(xi) T^-1 = exp(Ad(T) xi)."""
    R, t = T[:3, :3], T[:3, 3]
    t_hat = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    out = np.zeros((6, 6))
    out[:3, :3] = R
    out[3:, 3:] = R
    out[3:, :3] = t_hat @ R
    return out


def increment_of(T: np.ndarray, T1: np.ndarray) -> np.ndarray:
    """The small right increment xi with T1 = T exp(xi), to first order (6-vector)."""
    D = np.linalg.solve(T, T1)
    return np.r_[0.5 * (D[2, 1] - D[1, 2]), 0.5 * (D[0, 2] - D[2, 0]), 0.5 * (D[1, 0] - D[0, 1]), D[:3, 3]]


def block_derivatives(block: Callable[[Poses], np.ndarray], poses: Poses, r0: np.ndarray, moving: Sequence[int],
                      relative: bool = False) -> dict[int, np.ndarray]:
    """d block / d (right increment of T_k), [len(r0), 6] for each k in moving, by forward differences.

    relative: the block depends on its two poses only through their relative pose; with both moving, the first's
    columns come from the second's by the adjoint."""
    moving = list(moving)
    if relative and len(moving) == 2:
        i, j = moving
        D_j = _differences(block, poses, r0, j)
        return {i: -D_j @ adjoint(np.linalg.solve(poses[j], poses[i])), j: D_j}
    return {k: _differences(block, poses, r0, k) for k in moving}


_STEPS = [se3_exp_np(FD_STEP * np.eye(6)[d]) for d in range(6)]
"""exp of a forward step along each increment direction."""


def _differences(block: Callable[[Poses], np.ndarray], poses: Poses, r0: np.ndarray, k: int) -> np.ndarray:
    out = np.zeros((len(r0), 6))
    for d, step in enumerate(_STEPS):
        out[:, d] = (block({**poses, k: poses[k] @ step}) - r0) / FD_STEP
    return out
