"""Block Jacobians (optim/block_jacobian.py): the adjoint, and a relative block's columns from one of its poses."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from poseprobe_ros.core.init.silhouette import silhouette_outline
from poseprobe_ros.core.optim.block_jacobian import (adjoint, block_derivatives, chained_jacobian, increment_of,
                                                     parameter_steps, se3_exp_np)
from poseprobe_ros.core.optim.bundle_adjust import tangency_px, two_view_residuals

from object_synth import look_at

K = np.array([[450.0, 0, 240], [0, 450.0, 180], [0, 0, 1]])
HALF = np.array([0.06, 0.04, 0.1])


def _project(X, T):
    Xc = (X - T[:3, 3]) @ T[:3, :3]
    return Xc[:, :2] / Xc[:, 2:3] @ K[:2, :2].T + K[:2, 2]


def _outline(T):
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * HALF
    mask = np.zeros((360, 480), np.uint8)
    cv2.fillConvexPoly(mask, cv2.convexHull(_project(corners, T).astype(np.int32)), 1)
    return silhouette_outline(mask, K)


def test_adjoint_moves_a_right_increment_to_the_left():
    rng = np.random.default_rng(3)
    T = se3_exp_np(rng.normal(size=6))
    xi = 1e-6 * rng.normal(size=6)
    left = increment_of(np.eye(4), T @ se3_exp_np(xi) @ np.linalg.inv(T))
    np.testing.assert_allclose(left, adjoint(T) @ xi, rtol=1e-4, atol=1e-12)


@pytest.mark.parametrize("block", ["matches", "tangency"])
def test_a_relative_block_needs_only_one_pose_differenced(block):
    """Both poses' columns from the second pose's differences equal differencing each pose on its own (to forward
    differences' accuracy), for the two kinds of pair block the adjustments have."""
    rng = np.random.default_rng(5)
    poses = {0: look_at(np.array([0.45, 0.1, 0.2])), 1: look_at(np.array([0.3, 0.35, 0.22]))}
    poses = {k: T @ se3_exp_np(np.r_[rng.normal(size=3) * 0.02, rng.normal(size=3) * 0.005]) for k, T in poses.items()}
    if block == "matches":
        X = rng.uniform(-1, 1, (200, 3)) * HALF
        uv0, uv1 = _project(X, poses[0]) + rng.normal(0, 0.5, (200, 2)), _project(X, poses[1])
        fn = lambda P: two_view_residuals(P[0], K, uv0, P[1], K, uv1, np.ones(200))  # noqa: E731
    else:
        s0, s1 = _outline(poses[0]), _outline(poses[1] @ se3_exp_np(np.r_[0.0, 0.01, 0.0, 0.0, 0.0, 0.0]))
        fn = lambda P: tangency_px(P[0], K, s0, P[1], K, s1)  # noqa: E731
    r0 = fn(poses)
    assert np.abs(r0).max() > 0.1  # the pair is off its optimum: the derivatives are not trivially zero
    each = block_derivatives(fn, poses, r0, [0, 1], relative=False)
    shared = block_derivatives(fn, poses, r0, [0, 1], relative=True)
    scale = max(np.abs(each[0]).max(), np.abs(each[1]).max())
    for k in (0, 1):
        assert np.abs(shared[k] - each[k]).max() <= 1e-5 * scale


def test_chained_jacobian_matches_central_differences_in_the_parameters():
    """Blocks over two poses that share a parameter (a common left factor) and each have their own: the chained
    Jacobian equals central differences of the stacked residuals in x, and a held view gets no columns."""
    rng = np.random.default_rng(11)
    base = {0: look_at(np.array([0.45, 0.1, 0.2])), 1: look_at(np.array([0.3, 0.35, 0.22])),
            2: look_at(np.array([0.2, -0.4, 0.3]))}
    X = rng.uniform(-1, 1, (60, 3)) * HALF
    uv = {k: _project(X, T) + rng.normal(0, 0.5, (60, 2)) for k, T in base.items()}

    def poses_at(x):  # x = [shared left twist (6), view 1's right twist (6)]; views 0 and 2 share only the left one
        L = se3_exp_np(x[:6])
        return {0: L @ base[0], 1: L @ base[1] @ se3_exp_np(x[6:]), 2: base[2]}

    blocks = [((0, 1), lambda P: two_view_residuals(P[0], K, uv[0], P[1], K, uv[1], np.ones(60)), True),
              ((1, 2), lambda P: two_view_residuals(P[1], K, uv[1], P[2], K, uv[2], np.ones(60)), True)]
    x = np.r_[rng.normal(size=6) * 0.01, rng.normal(size=6) * 0.01]
    P = poses_at(x)
    r0 = [fn(P) for _, fn, _ in blocks]
    steps = parameter_steps(x)
    derivs = {}
    for k in (0, 1):  # d(increment of P_k) / dx by forward steps; view 2 is held
        D = np.zeros((6, 12))
        for c in range(12):
            x1 = x.copy()
            x1[c] += steps[c]
            D[:, c] = increment_of(P[k], poses_at(x1)[k]) / steps[c]
        derivs[k] = (0, D)
    J = chained_jacobian(blocks, P, r0, derivs, 12)

    def stacked(x):
        Q = poses_at(x)
        return np.concatenate([fn(Q) for _, fn, _ in blocks])
    h = 1e-6
    J_ref = np.stack([(stacked(x + h * e) - stacked(x - h * e)) / (2 * h) for e in np.eye(12)], axis=1)
    assert np.abs(J_ref).max() > 1.0
    np.testing.assert_allclose(J, J_ref, atol=1e-3 * np.abs(J_ref).max())
