"""Per-view se(3) deltas: T_probe_camera = T_init @ se3_exp(xi), rho in units of |t_init|."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from poseprobe_ros.core.geometry.se3 import se3_exp
from poseprobe_ros.core.optim.pose_params import PoseDeltas


def _T() -> np.ndarray:
    T = se3_exp(np.array([0.3, -0.2, 0.1, 0.4, 0.1, -0.5]))
    return T


def test_zero_init_is_the_initial_pose():
    p = PoseDeltas()
    p.add(3, _T())
    assert np.allclose(p.matrix(3), _T(), atol=1e-12)
    assert p(3).dtype == torch.float32 and np.allclose(p(3).detach().numpy(), _T(), atol=1e-6)
    assert p.indices == [3]


def test_convention_right_multiplied_and_scaled_translation():
    p = PoseDeltas()
    T0 = _T()
    p.add(0, T0)
    with torch.no_grad():
        p.parameter(0).copy_(torch.tensor([0.0, 0.0, 0.1, 0.2, 0.0, 0.0]))
    unit = np.linalg.norm(T0[:3, 3])
    expected = T0 @ se3_exp(np.array([0.0, 0.0, 0.1, 0.2 * unit, 0.0, 0.0]))
    assert np.allclose(p.matrix(0), expected, atol=1e-9)


def test_finite_gradient_at_identity():
    p = PoseDeltas()
    p.add(0, _T())
    p(0).sum().backward()
    g = p.parameter(0).grad
    assert g is not None and torch.isfinite(g).all() and g.abs().sum() > 0


def test_frozen_and_duplicates():
    p = PoseDeltas()
    assert not p.add(0, _T(), frozen=True).requires_grad
    with pytest.raises(ValueError):
        p.add(0, _T())
    with pytest.raises(ValueError):
        p.add(1, np.eye(3))
