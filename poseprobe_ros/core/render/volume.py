"""Volume rendering weights w(t_i) = T(t_i) alpha(t_i) with NeuS-style opacity from the mapped SDF S (eq:mapping)."""
from __future__ import annotations

import torch


def stratified_t(t_near: torch.Tensor, t_far: torch.Tensor, n_intervals: int, jitter: bool) -> torch.Tensor:
    """Interval boundaries t [N, n_intervals+1] between t_near [N] and t_far [N].

    With jitter the inner boundaries move uniformly inside their bins (stratified sampling);
    the end points stay at t_near and t_far so the whole chord is covered.
    """
    steps = torch.linspace(0.0, 1.0, n_intervals + 1, dtype=t_near.dtype, device=t_near.device)
    steps = steps.expand(t_near.shape[0], -1)  # [N,n+1]
    if jitter and n_intervals > 1:
        u = (torch.rand_like(steps[:, 1:-1]) - 0.5) / n_intervals
        steps = torch.cat([steps[:, :1], steps[:, 1:-1] + u, steps[:, -1:]], dim=-1)
    return t_near[:, None] + (t_far - t_near)[:, None] * steps


def neus_alpha(mapped: torch.Tensor) -> torch.Tensor:
    """Opacity alpha [N,n] of each interval from S at its two ends, mapped [N,n+1].

    Convention: S (eq:mapping) is read as a rescaled SDF (positive outside) and
    Phi = sigmoid(S) as the NeuS occupancy CDF, so alpha_k = max((Phi_k - Phi_k+1) / Phi_k, 0).
    The product of (1 - alpha_k) telescopes to Phi_last / Phi_first, so the opacity of a ray
    that crosses the surface does not depend on how finely it is sampled; beta bounds S
    (|S| < beta/2: the largest opacity is 1 - sigmoid(-beta/2) / sigmoid(beta/2)) and
    beta * gamma / 4 is the sharpness at the surface.
    """
    phi = torch.sigmoid(mapped)  # [N,n+1]
    alpha = (phi[:, :-1] - phi[:, 1:]) / phi[:, :-1].clamp_min(1e-6)
    return alpha.clamp(0.0, 1.0)


def compositing_weights(alpha: torch.Tensor) -> torch.Tensor:
    """w_k = alpha_k prod_{j<k} (1 - alpha_j), [N,n] from alpha [N,n]."""
    trans = torch.cumprod(torch.cat([torch.ones_like(alpha[:, :1]), 1.0 - alpha + 1e-10], dim=-1), dim=-1)
    return alpha * trans[:, :-1]
