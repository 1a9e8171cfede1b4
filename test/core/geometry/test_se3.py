"""SE(3) exp/log: round trips, conventions, Taylor-guarded gradients at the identity."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from poseprobe_ros.core.geometry import se3


def _random_xi(rng, n, max_angle=3.0):
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    ang = rng.uniform(0, max_angle, size=(n, 1))
    return np.concatenate([axis * ang, rng.normal(size=(n, 3))], axis=1)


def test_smoke_identity():
    T = se3.se3_exp(np.zeros(6))
    assert np.allclose(T, np.eye(4))
    assert np.allclose(se3.se3_log(np.eye(4)), 0)


@pytest.mark.parametrize("batch", [1, 5])
def test_round_trip_exp_log(batch):
    rng = np.random.default_rng(batch)
    xi = _random_xi(rng, batch)
    T = se3.se3_exp(xi)
    assert T.shape == (batch, 4, 4)
    assert all(se3.is_se3(Ti) for Ti in T)
    assert np.allclose(se3.se3_log(T), xi, atol=1e-9)


def test_round_trip_small_and_near_pi():
    rng = np.random.default_rng(0)
    for ang in [0.0, 1e-9, 1e-5, 1e-3, 0.05, np.pi - 1e-3, np.pi - 1e-7]:
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        w = axis * ang
        R = se3.so3_exp(w)
        w2 = se3.so3_log(R)
        assert np.allclose(se3.so3_exp(w2), R, atol=1e-9), ang


def test_convention_rotation_first():
    T = se3.se3_exp(np.array([0, 0, np.pi / 2, 1.0, 0, 0]))
    # +90 deg about z maps x onto y
    assert np.allclose(T[:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    # pure translation: xi = (0,0,0, t)
    T = se3.se3_exp(np.array([0, 0, 0, 1.0, 2.0, 3.0]))
    assert np.allclose(T[:3, 3], [1, 2, 3]) and np.allclose(T[:3, :3], np.eye(3))


def test_convention_compose_and_invert():
    rng = np.random.default_rng(1)
    T_a_b, T_b_c = se3.se3_exp(_random_xi(rng, 2))
    T_a_c = se3.compose(T_a_b, T_b_c)
    x_c = rng.normal(size=(4, 3))
    x_a = se3.transform_points(T_a_b, se3.transform_points(T_b_c, x_c))
    assert np.allclose(se3.transform_points(T_a_c, x_c), x_a)
    assert np.allclose(se3.invert(T_a_b) @ T_a_b, np.eye(4))
    Tt = torch.as_tensor(T_a_b)
    assert torch.allclose(se3.invert(Tt) @ Tt, torch.eye(4, dtype=torch.float64))


def test_torch_matches_numpy():
    rng = np.random.default_rng(2)
    xi = _random_xi(rng, 4)
    T_np = se3.se3_exp(xi)
    T_t = se3.se3_exp(torch.as_tensor(xi))
    assert isinstance(T_t, torch.Tensor)
    assert np.allclose(T_t.numpy(), T_np)


@pytest.mark.parametrize("scale", [0.0, 1e-6, 0.5])
def test_gradcheck_exp(scale):
    xi = (torch.randn(2, 6, dtype=torch.float64) * scale).requires_grad_(True)
    assert torch.autograd.gradcheck(se3.se3_exp, (xi,))


def test_gradient_finite_at_identity():
    xi = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    T = se3.se3_exp(xi)
    (T * torch.arange(16, dtype=torch.float64).reshape(4, 4)).sum().backward()
    assert torch.isfinite(xi.grad).all() and xi.grad.abs().sum() > 0
    Ti = torch.eye(4, dtype=torch.float64, requires_grad=True)
    se3.se3_log(Ti).sum().backward()
    assert torch.isfinite(Ti.grad).all()


def test_gradcheck_log():
    xi = torch.tensor([[0.3, -0.2, 0.1, 0.5, 0.1, -1.0], [1e-5, 0, 0, 0.1, 0, 0]], dtype=torch.float64)
    T = se3.se3_exp(xi).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda M: se3.se3_log(M), (T,))


def test_pose_refinement_convention():
    """T = T_init @ exp(xi): a pure-rho delta moves the camera along its own axes."""
    T_init = se3.se3_exp(np.array([0.0, np.pi / 2, 0, 0, 0, 0]))
    T = T_init @ se3.se3_exp(np.array([0, 0, 0, 0, 0, 1.0]))  # one unit along camera z
    assert np.allclose(T[:3, 3], T_init[:3, 2])
