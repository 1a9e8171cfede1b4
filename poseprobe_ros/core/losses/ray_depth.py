"""Sparse depth prior from matched rays (DS-NeRF, Deng et al. 2022): not one of the paper's losses.

Why: with 3 wide-baseline views the photometric loss is met by colour painted anywhere along each
training ray; held-out views then look through that haze (scene/README.md). The full-image
matches already give, with the current poses, a triangulated depth for each matched ray. The
paper's L_GeoSce constrains only the *expected* depth of such a ray (a spread-out distribution
whose mean is right satisfies it); this term asks the compositing weights themselves to sit at
the triangulated depth, as DS-NeRF's ray-distribution loss does.

Convention: rays in the scene branch's normalised units; t is the distance along a unit direction.
"""
from __future__ import annotations

import torch


def triangulate_ray_pairs(o_a: torch.Tensor, d_a: torch.Tensor, o_b: torch.Tensor,
                          d_b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Closest points of ray pairs: (t_a [N], t_b [N], gap [N]) with o + t d the closest points.

    Args:
        o_a, d_a, o_b, d_b: [N,3] origins and unit directions.
    Returns:
        distances along each ray and the distance between the two closest points; parallel
        rays get t = 0 (and are caught by the caller's depth check).
    """
    w = o_a - o_b  # [N,3]
    b = (d_a * d_b).sum(-1)
    d = (d_a * w).sum(-1)
    e = (d_b * w).sum(-1)
    denom = (1.0 - b * b).clamp_min(1e-9)
    t_a = (b * e - d) / denom
    t_b = (e - b * d) / denom
    gap = ((o_a + t_a[:, None] * d_a) - (o_b + t_b[:, None] * d_b)).norm(dim=-1)
    return t_a, t_b, gap


def ray_depth_loss(weights: torch.Tensor, t_mid: torch.Tensor, target: torch.Tensor, valid: torch.Tensor,
                   sigma_rel: float = 0.03) -> torch.Tensor:
    """Mean over valid rays of -sum_i k_i log(w_i + eps), k a Gaussian at the target depth.

    k_i = exp(-(t_i - D)^2 / (2 sigma^2)) normalised over the ray's samples, sigma = sigma_rel D:
    the loss is least when the weights put their mass where k does (a KL divergence up to a
    constant), and it also asks for opacity there (DS-NeRF's form).

    Args:
        weights: [R,S] compositing weights; t_mid: [R,S] sample distances.
        target: [R] triangulated depths D; valid: [R] bool, rays whose depth is trusted.
    Returns:
        scalar loss (0 when no ray is valid).
    """
    if not bool(valid.any()):
        return weights.sum() * 0.0
    w, t, dep = weights[valid], t_mid[valid], target[valid, None]
    sigma = (sigma_rel * dep).clamp_min(1e-6)
    logk = -0.5 * ((t - dep) / sigma) ** 2
    k = torch.softmax(logk, dim=-1)  # [V,S], sums to 1 per ray
    return -(k * torch.log(w + 1e-5)).sum(-1).mean()
