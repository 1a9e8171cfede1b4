"""Renders the object field along rays clipped to the probe's AABB: C = sum_i w(t_i) c(t_i), opacity, depth."""
from __future__ import annotations

from dataclasses import dataclass

import torch

from ..fields.object_field import ObjectField, SdfGeometry
from ..probe.raycast import ray_aabb
from .volume import compositing_weights, neus_alpha, stratified_t


@dataclass
class RenderOutput:
    """Per-ray results of rendering N rays with n intervals each."""

    rgb: torch.Tensor
    """[N,3] sum_i w_i c_i (black where nothing is hit)."""
    opacity: torch.Tensor
    """[N] sum_i w_i, the rendered probe mask."""
    distance: torch.Tensor
    """[N] sum_i w_i t_i, expected distance along the unit ray (0 where nothing is hit)."""
    weights: torch.Tensor
    """[N,n] compositing weights."""
    t: torch.Tensor
    """[N,n+1] interval boundaries (distance along the ray)."""
    geometry: SdfGeometry | None
    """Stencil geometry at the shaded points (top-k interval midpoints of hitting rays; for L_d, L_r), None if no ray hits."""


def render_rays(
    field: ObjectField,
    origins: torch.Tensor,
    dirs: torch.Tensor,
    n_intervals: int = 32,
    jitter: bool = False,
    with_color: bool = True,
    shade_top_k: int = 4,
) -> RenderOutput:
    """Volume-render rays [N,3] (probe frame, unit dirs) through the field inside its AABB.

    Only rays that cross the AABB are evaluated. Opacity comes from the SDF at the n+1 interval
    ends (one evaluation each). Colour, normals and the stencil geometry are computed only at the
    midpoints of each ray's `shade_top_k` heaviest intervals (the rest carry almost no weight at a
    sharp surface): rgb = sum over those intervals of w_i c_i. This cuts the DeformNet evaluations
    ~3x against shading every sample.
    """
    n = origins.shape[0]
    dev, dt = origins.device, origins.dtype
    t_in, t_out, hit = ray_aabb(origins, dirs, field.aabb)
    t_in = t_in.clamp_min(1e-4)
    rgb = torch.zeros(n, 3, device=dev, dtype=dt)
    opacity = torch.zeros(n, device=dev, dtype=dt)
    distance = torch.zeros(n, device=dev, dtype=dt)
    weights = torch.zeros(n, n_intervals, device=dev, dtype=dt)
    t_all = torch.zeros(n, n_intervals + 1, device=dev, dtype=dt)
    idx = torch.nonzero(hit).squeeze(-1)
    if idx.numel() == 0:
        return RenderOutput(rgb, opacity, distance, weights, t_all, None)
    o, d = origins[idx], dirs[idx]  # [M,3]
    m = idx.numel()
    t = stratified_t(t_in[idx].detach(), t_out[idx].detach(), n_intervals, jitter)  # [M,n+1]
    pts = o[:, None, :] + t[..., None] * d[:, None, :]  # [M,n+1,3]
    mapped = field.mapped(field.sdf(pts.reshape(-1, 3))).reshape(m, n_intervals + 1)
    w = compositing_weights(neus_alpha(mapped))  # [M,n]
    t_mid = 0.5 * (t[:, 1:] + t[:, :-1])  # [M,n]
    opacity = opacity.index_put((idx,), w.sum(-1))
    distance = distance.index_put((idx,), (w * t_mid).sum(-1))
    weights = weights.index_put((idx,), w)
    t_all = t_all.index_put((idx,), t)
    k = max(1, min(int(shade_top_k), n_intervals))
    top = w.detach().topk(k, dim=-1).indices  # [M,k]
    t_top = t_mid.gather(1, top)  # [M,k]
    p_top = (o[:, None, :] + t_top[..., None] * d[:, None, :]).reshape(-1, 3)  # [M*k,3]
    geo = field.geometry(p_top)
    if with_color:
        dir_top = d[:, None, :].expand(-1, k, -1).reshape(-1, 3)
        c = field.color(p_top, geo.normal, dir_top).reshape(m, k, 3)
        rgb = rgb.index_put((idx,), (w.gather(1, top)[..., None] * c).sum(1))
    return RenderOutput(rgb, opacity, distance, weights, t_all, geo)
