"""Multi-view geometric consistency of the object branch: projection distance D(x,y) (eq:geo-dis), ray hinge L_dis (eq:inter), L_GeoObj (eq:geo-cons)."""
from __future__ import annotations

from typing import Callable

import torch

from ..geometry.camera import camera_rays, project
from ..probe.raycast import raycast_surface


def huber(r: torch.Tensor, delta: float) -> torch.Tensor:
    """rho(r) of non-negative residual norms r [*]: r^2/2 below delta, delta (r - delta/2) above."""
    return torch.where(r <= delta, 0.5 * r * r, delta * (r - 0.5 * delta))


def lift(
    sdf_fn: Callable[[torch.Tensor], torch.Tensor],
    T_probe_camera: torch.Tensor,
    K: torch.Tensor,
    uv: torch.Tensor,
    aabb: torch.Tensor,
    n_samples: int = 64,
    n_secant: int = 0,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Surface points S(P, x) of pixels by ray casting the current SDF (eq:find_t, eq:inter_surface).

    Args:
        sdf_fn: probe points [M,3] -> SDF [M].
        T_probe_camera: [4,4] (differentiable); K: [3,3]; uv: [N,2] undistorted pixels.
        aabb: [2,3] box bounding the probe.
        n_samples, n_secant: ray-casting samples and secant steps (core.probe.raycast).
    Returns:
        points [N,3] (probe frame), hit [N] bool, ray origins [N,3], unit dirs [N,3].
    """
    origins, dirs = camera_rays(T_probe_camera, K, uv)
    points, _, hit = raycast_surface(sdf_fn, origins, dirs, 0.0, 1e9, n_samples=n_samples, aabb=aabb, n_secant=n_secant)
    return points, hit, origins, dirs


def projection_distance(
    points_x: torch.Tensor,
    hit_x: torch.Tensor,
    T_probe_camera_j: torch.Tensor,
    K_j: torch.Tensor,
    uv_y: torch.Tensor,
    points_y: torch.Tensor,
    hit_y: torch.Tensor,
    T_probe_camera_i: torch.Tensor,
    K_i: torch.Tensor,
    uv_x: torch.Tensor,
    huber_delta: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """D(x,y) = rho(|pi(S_x, P_j) - y|) + rho(|pi(S_y, P_i) - x|) per match (eq:geo-dis).

    Convention: residuals are in pixels; rho is the Huber function of the residual's norm
    (isotropic). A direction whose ray missed the probe or whose point lies behind the other
    camera contributes 0 and is not counted.

    Args:
        points_x, points_y: [N,3] surface points lifted from x in view i and y in view j.
        hit_x, hit_y: [N] bool ray-casting hits.
        T_probe_camera_i/j: [4,4]; K_i/j: [3,3]; uv_x, uv_y: [N,2] matched pixels.
    Returns:
        D [N] (Huber pixels), count [N] in {0, 1, 2}: directions that contributed.
    """
    uv_xj, z_xj = project(points_x, T_probe_camera_j, K_j)
    uv_yi, z_yi = project(points_y, T_probe_camera_i, K_i)
    ok_x = hit_x & (z_xj > 1e-6)
    ok_y = hit_y & (z_yi > 1e-6)
    r_x = (uv_xj - uv_y).norm(dim=-1)
    r_y = (uv_yi - uv_x).norm(dim=-1)
    zero = torch.zeros_like(r_x)
    d = torch.where(ok_x, huber(r_x, huber_delta), zero) + torch.where(ok_y, huber(r_y, huber_delta), zero)
    return d, ok_x.to(r_x.dtype) + ok_y.to(r_x.dtype)


def ray_center_hinge(origins: torch.Tensor, dirs: torch.Tensor, centre: torch.Tensor, radius: float) -> torch.Tensor:
    """L_dis(r, o) = max(dis(r, o) - L, 0) per ray, in units of L (eq:inter).

    dis is the distance from the probe centre to the ray (half-line from the camera: a centre
    behind the camera is measured from the origin). Dividing by L makes the hinge unit-free.

    Args:
        origins, dirs: [N,3] rays (unit dirs); centre: [3]; radius: L, the probe's largest radius.
    Returns:
        [N] hinge values.
    """
    to_c = centre.to(origins) - origins  # [N,3]
    t = (to_c * dirs).sum(-1).clamp_min(0.0)
    dist = (to_c - t[:, None] * dirs).norm(dim=-1)
    return (dist / radius - 1.0).clamp_min(0.0)
