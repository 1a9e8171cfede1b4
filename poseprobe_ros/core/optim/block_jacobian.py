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
Block = tuple[tuple[int, ...], Callable[[Poses], np.ndarray], bool]
"""(the views a residual block depends on, its residual function of the poses, whether it sees only their
relative pose)"""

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


def parameter_steps(x: np.ndarray) -> np.ndarray:
    """scipy's forward step per parameter: FD_STEP relative to |x| (at least 1), away from zero."""
    return FD_STEP * np.where(x >= 0, 1.0, -1.0) * np.maximum(1.0, np.abs(x))


def chained_jacobian(blocks: Sequence[Block], poses: Poses, r0: Sequence[np.ndarray],
                     pose_derivatives: dict[int, tuple[int, np.ndarray]], n_params: int) -> np.ndarray:
    """d residuals / d x for blocks over poses that depend on the parameters x: each block's pose differences
    (block_derivatives) chained with pose_derivatives[k] = (first column c, d(increment of T_k) / d x[c:c+w],
    [6, w]). r0: each block's residuals at `poses`; views without pose_derivatives are held."""
    start = np.cumsum([0] + [len(r) for r in r0])
    J = np.zeros((start[-1], n_params))
    for n, (views, fn, relative) in enumerate(blocks):
        moving = [k for k in views if k in pose_derivatives]
        for k, D in block_derivatives(fn, poses, r0[n], moving, relative).items():
            c, M = pose_derivatives[k]
            J[start[n]:start[n + 1], c:c + M.shape[1]] += D @ M
    return J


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
