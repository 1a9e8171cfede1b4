"""Compact distribution regularisation L_Dist: the mip-NeRF 360 distortion loss (eq:dist_loss), exact O(n) form.

Convention:
    * `s_edges` are interval edges in the normalised ray coordinate s in [0, 1] (mip-NeRF 360
      measures the loss in this normalised space so that the background does not dominate).
"""
from __future__ import annotations

import torch


def distortion_loss(weights: torch.Tensor, s_edges: torch.Tensor) -> torch.Tensor:
    """Mean over rays of eq:dist_loss.

    sum_{i,j} w_i w_j |m_i - m_j| + 1/3 sum_i w_i^2 (s_{i+1} - s_i), with m_i the interval
    midpoints. Because the m_i are sorted, the double sum equals
    2 sum_i w_i (m_i W_{<i} - (w m)_{<i}) with exclusive prefix sums W_{<i}, (w m)_{<i}: O(n).

    Args:
        weights: [R,S] compositing weights.
        s_edges: [R,S+1] sorted interval edges.
    Returns:
        scalar loss.
    """
    if s_edges.shape[-1] != weights.shape[-1] + 1:
        raise ValueError(f"s_edges must be [R,S+1] for weights [R,S]; got {tuple(s_edges.shape)} vs {tuple(weights.shape)}")
    mid = 0.5 * (s_edges[..., 1:] + s_edges[..., :-1])  # [R,S]
    width = s_edges[..., 1:] - s_edges[..., :-1]  # [R,S]
    wm = weights * mid
    w_before = torch.cumsum(weights, dim=-1) - weights  # exclusive prefix sum [R,S]
    wm_before = torch.cumsum(wm, dim=-1) - wm
    cross = 2.0 * (weights * (mid * w_before - wm_before)).sum(-1)  # [R]
    self_term = (weights**2 * width).sum(-1) / 3.0  # [R]
    return (cross + self_term).mean()
