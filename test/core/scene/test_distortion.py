"""L_Dist (eq:dist_loss): the O(n) form equals the brute-force double sum."""
from __future__ import annotations

import torch

from poseprobe_ros.core.losses.distortion import distortion_loss


def brute_force(w: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    mid = 0.5 * (s[..., 1:] + s[..., :-1])
    pair = (w[:, :, None] * w[:, None, :] * (mid[:, :, None] - mid[:, None, :]).abs()).sum((1, 2))
    self_term = (w**2 * (s[..., 1:] - s[..., :-1])).sum(-1) / 3.0
    return (pair + self_term).mean()


def test_matches_brute_force_on_random_weights():
    g = torch.Generator().manual_seed(3)
    w = torch.rand(64, 37, generator=g, dtype=torch.float64)
    w = w / w.sum(-1, keepdim=True) * torch.rand(64, 1, generator=g, dtype=torch.float64)
    s = torch.sort(torch.rand(64, 38, generator=g, dtype=torch.float64), dim=-1).values
    assert torch.allclose(distortion_loss(w, s), brute_force(w, s), rtol=1e-12, atol=1e-14)


def test_single_delta_is_one_third_width():
    s = torch.linspace(0, 1, 11)[None]
    w = torch.zeros(1, 10)
    w[0, 4] = 1.0
    assert torch.isclose(distortion_loss(w, s), torch.tensor(0.1 / 3))


def test_spread_weights_cost_more_than_concentrated():
    s = torch.linspace(0, 1, 21)[None]
    concentrated = torch.zeros(1, 20)
    concentrated[0, 10] = 1.0
    spread = torch.full((1, 20), 1 / 20)
    assert distortion_loss(spread, s) > 5 * distortion_loss(concentrated, s)


def test_gradient_matches_brute_force():
    g = torch.Generator().manual_seed(5)
    w1 = torch.rand(4, 9, generator=g, dtype=torch.float64, requires_grad=True)
    w2 = w1.detach().clone().requires_grad_(True)
    s = torch.sort(torch.rand(4, 10, generator=g, dtype=torch.float64), dim=-1).values
    distortion_loss(w1, s).backward()
    brute_force(w2, s).backward()
    assert torch.allclose(w1.grad, w2.grad, atol=1e-12)
