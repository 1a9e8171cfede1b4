"""Scene projection-distance loss L_GeoSce: eq:geo-dis on full-image matches with surface points from the scene's rendered depth."""
from __future__ import annotations

import torch

from .geometric import projection_distance


def scene_projection_loss(points_x: torch.Tensor, valid_x: torch.Tensor, T_probe_camera_j: torch.Tensor,
                          K_j: torch.Tensor, uv_y: torch.Tensor, points_y: torch.Tensor, valid_y: torch.Tensor,
                          T_probe_camera_i: torch.Tensor, K_i: torch.Tensor, uv_x: torch.Tensor,
                          confidence: torch.Tensor, huber_delta: float) -> torch.Tensor:
    """sum_x w_x D(x, y) / sum_x w_x over matches with at least one valid direction (eq:geo-dis, eq:geo-cons).

    Args:
        points_x, points_y: [N,3] probe-frame surface points o + depth * d rendered at x (view i), y (view j).
        valid_x, valid_y: [N] bool, rendered depth usable (ray opaque enough).
        confidence: [N] matching confidence w_x.
    Returns:
        scalar, Huber pixels; 0 when nothing is valid.
    """
    d, count = projection_distance(points_x, valid_x, T_probe_camera_j, K_j, uv_y,
                                   points_y, valid_y, T_probe_camera_i, K_i, uv_x, huber_delta)
    w = confidence.to(d) * (count > 0).to(d)
    return (w * d).sum() / w.sum().clamp_min(1e-6)
