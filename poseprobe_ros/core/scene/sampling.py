"""Ray sampling, scene contraction and alpha compositing of the scene NeRF (Preliminaries, neural volume rendering).

Convention:
    * The scene branch works in a *normalised probe frame*: x_n = scale * x_probe, with
      `scale` = 1 / (mean distance of the training camera centres from the probe centre),
      so the cameras sit on a sphere of radius ~1 around the probe (the probe frame origin).
    * Points outside the unit ball are contracted as in mip-NeRF 360:
      contract(x) = x for |x| <= 1, (2 - 1/|x|) x/|x| otherwise (a ball of radius 2).
    * Ray distances t are in normalised units along unit directions. Samples are spaced in
      a normalised ray coordinate s in [0, 1]: linear in t over [near, t_mid] for the first
      `inner_fraction` of s, then linear in disparity 1/t up to `far` (the background).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..errors import PoseProbeError


class SceneBoundsError(PoseProbeError):
    """The training cameras do not define a usable scene extent."""


@dataclass
class SamplingConfig:
    """Where and how densely rays are sampled, in normalised units (cameras at radius `camera_radius`, default 1)."""

    camera_radius: float = 1.0
    """Mean distance of the training cameras from the probe centre in normalised units (`scene_scale`). near,
    t_mid and far are in these units: with R, t_mid = R + 1 reaches the far side of the unit ball. Not larger: a
    larger R fits the keyframes better and the held-out views worse (BENCHMARKS.md, "Scene design runs without
    a results file")."""
    n_samples: int = 48
    """Samples per ray (BARF: 128 coarse; fewer here for the CPU budget, see scene/README.md)."""
    inner_fraction: float = 0.75
    """Share of samples spent linearly in [near, t_mid]; the rest are linear in disparity."""
    near: float = 0.05
    """Closest sample distance from the camera."""
    t_mid: float = 2.0
    """End of the linear part: a camera at radius 1 looking at the probe leaves the unit ball at t = 2."""
    far: float = 100.0
    """Farthest sample (background)."""
    contracted_deltas: bool = True
    """Measure interval lengths in contracted space: the background shell then has the same optical
    extent as the inner ball, so far 'billboards' no longer win over geometry near the probe."""
    color_weight_threshold: float = 1e-4
    """Query the colour only at samples whose compositing weight exceeds this (DVGO's fast_color_thres, the
    same value); the rest composite as black. 0: every sample. Fields with a `color` method (the grid) only.
    It makes a long training's step cheaper at no held-out cost (BENCHMARKS.md, "Step cost")."""


def scene_scale(T_probe_camera_list: list[np.ndarray], camera_radius: float = 1.0) -> float:
    """Scale that puts the mean camera centre distance from the probe centre at `camera_radius`.

    Raises:
        SceneBoundsError: when the cameras coincide with the probe centre.
    """
    centres = np.stack([np.asarray(T, dtype=np.float64)[:3, 3] for T in T_probe_camera_list])  # [V,3]
    mean_dist = float(np.linalg.norm(centres, axis=1).mean())
    if not np.isfinite(mean_dist) or mean_dist < 1e-9:
        raise SceneBoundsError(f"camera centres are at the probe centre (mean distance {mean_dist}); expected > 0")
    return camera_radius / mean_dist


def contract(x: torch.Tensor) -> torch.Tensor:
    """mip-NeRF 360 contraction of points [...,3] into the ball of radius 2."""
    norm = x.norm(dim=-1, keepdim=True).clamp_min(1e-9)  # [...,1]
    return torch.where(norm <= 1.0, x, (2.0 - 1.0 / norm) * x / norm)


def s_to_t(s: torch.Tensor, config: SamplingConfig) -> torch.Tensor:
    """Ray distance t for normalised ray coordinates s in [0,1] (piecewise linear / disparity)."""
    f = config.inner_fraction
    t_lin = config.near + (config.t_mid - config.near) * (s / f)
    u = ((s - f) / (1.0 - f)).clamp(0.0, 1.0)
    t_disp = 1.0 / ((1.0 - u) / config.t_mid + u / config.far)
    return torch.where(s <= f, t_lin, t_disp)


def sample_s(n_rays: int, config: SamplingConfig, stratified: bool, device=None) -> torch.Tensor:
    """Interval edges [n_rays, n_samples+1] in s, sorted, jittered within bins when `stratified`."""
    n = config.n_samples
    edges = torch.linspace(0.0, 1.0, n + 1, device=device).expand(n_rays, n + 1)  # [R,S+1]
    if stratified:
        # Jitter the inner edges by up to half a bin: keeps them sorted and the ends fixed.
        jitter = (torch.rand(n_rays, n - 1, device=device) - 0.5) / n
        edges = torch.cat([edges[:, :1], edges[:, 1:-1] + jitter, edges[:, -1:]], dim=1)
    return edges.contiguous()


@dataclass
class RenderOutput:
    """Composited quantities of a ray batch (normalised units)."""

    rgb: torch.Tensor  # [R,3]
    depth: torch.Tensor  # [R] expected distance along the ray, normalised units, divided by opacity
    opacity: torch.Tensor  # [R] accumulated alpha
    weights: torch.Tensor  # [R,S] compositing weights w_i
    s_edges: torch.Tensor  # [R,S+1] interval edges in s
    points: torch.Tensor | None = None  # [R,S,3] contracted sample points (for grid regularisers)


def composite_weights(sigma: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
    """w_i = T_i alpha_i with alpha_i = 1 - exp(-sigma_i delta_i), T_i = prod_{j<i}(1 - alpha_j).

    Args:
        sigma: [R,S] densities; delta: [R,S] interval lengths.
    Returns:
        [R,S] weights.
    """
    tau = sigma * delta
    alpha = 1.0 - torch.exp(-tau)
    # Transmittance in log space: exp(-sum of earlier optical depths).
    trans = torch.exp(-torch.cumsum(torch.cat([torch.zeros_like(tau[:, :1]), tau[:, :-1]], dim=1), dim=1))  # [R,S]
    return trans * alpha


def render_rays(field, origins_n: torch.Tensor, dirs: torch.Tensor, config: SamplingConfig,
                stratified: bool) -> RenderOutput:
    """Volume-render rays [R,3] (origins in normalised units, unit dirs) through the scene field."""
    n_rays = origins_n.shape[0]
    s_edges = sample_s(n_rays, config, stratified, origins_n.device)  # [R,S+1]
    t_edges = s_to_t(s_edges, config)  # [R,S+1]
    t_mid = 0.5 * (t_edges[:, 1:] + t_edges[:, :-1])  # [R,S]
    points = origins_n[:, None, :] + t_mid[..., None] * dirs[:, None, :]  # [R,S,3]
    dirs_s = dirs[:, None, :].expand_as(points)  # [R,S,3]
    points_c = contract(points)  # [R,S,3]
    skip_colour = config.color_weight_threshold > 0.0 and hasattr(field, "color")
    if skip_colour:
        sigma, _ = field.density(points_c.reshape(-1, 3))
    else:
        sigma, rgb = field(points_c.reshape(-1, 3), dirs_s.reshape(-1, 3))
        rgb = rgb.reshape(n_rays, -1, 3)  # [R,S,3]
    sigma = sigma.reshape(n_rays, -1)  # [R,S]
    if config.contracted_deltas:
        edge_points = contract(origins_n[:, None, :] + t_edges[..., None] * dirs[:, None, :])  # [R,S+1,3]
        delta = (edge_points[:, 1:] - edge_points[:, :-1]).norm(dim=-1)  # [R,S]
    else:
        delta = t_edges[:, 1:] - t_edges[:, :-1]  # [R,S]
    w = composite_weights(sigma, delta)
    if skip_colour:
        # Samples that cannot show (empty space, behind the surface) skip the colour MLP, a quarter of the step.
        keep = (w.detach() > config.color_weight_threshold).reshape(-1)
        rgb_kept = field.color(points_c.reshape(-1, 3)[keep], dirs_s.reshape(-1, 3)[keep])
        rgb = rgb_kept.new_zeros(keep.shape[0], 3).index_put((keep,), rgb_kept).reshape(n_rays, -1, 3)
    opacity = w.sum(-1)
    depth = (w * t_mid).sum(-1) / opacity.clamp_min(1e-6)
    return RenderOutput((w[..., None] * rgb).sum(1), depth, opacity, w, s_edges, points_c)


def opacity_before(field, origins_n: torch.Tensor, dirs: torch.Tensor, t_stop: torch.Tensor,
                   n_samples: int, near: float) -> torch.Tensor:
    """Accumulated opacity [R] along rays from `near` up to `t_stop` [R] (SPARF-style occlusion test)."""
    n_rays = origins_n.shape[0]
    frac = torch.linspace(0.0, 1.0, n_samples + 1, device=origins_n.device)  # [S+1]
    t_end = t_stop.clamp_min(near + 1e-4)
    t_edges = near + (t_end[:, None] - near) * frac[None, :]  # [R,S+1]
    t_mid = 0.5 * (t_edges[:, 1:] + t_edges[:, :-1])
    points = origins_n[:, None, :] + t_mid[..., None] * dirs[:, None, :]  # [R,S,3]
    sigma, _ = field.density(contract(points).reshape(-1, 3))
    tau = (sigma.reshape(n_rays, -1) * (t_edges[:, 1:] - t_edges[:, :-1])).sum(-1)  # [R]
    return 1.0 - torch.exp(-tau)
