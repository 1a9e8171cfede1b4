"""Occlusion-aware surface points by ray casting: first sign change (eq:find_t), linear interpolation (eq:inter_surface)."""
from __future__ import annotations

from typing import Callable

import torch


def ray_aabb(origins: torch.Tensor, dirs: torch.Tensor, aabb: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Slab test of rays against an axis-aligned box.

    Args:
        origins, dirs: [N,3]; aabb: [2,3] (min row, max row).
    Returns:
        t_enter [N], t_exit [N], hit [N] bool (t_exit > max(t_enter, 0)).
    """
    safe = torch.where(dirs.abs() < 1e-12, torch.full_like(dirs, 1e-12), dirs)
    inv = 1.0 / safe
    t0 = (aabb[0].to(origins) - origins) * inv  # [N,3]
    t1 = (aabb[1].to(origins) - origins) * inv
    t_enter = torch.minimum(t0, t1).max(dim=-1).values
    t_exit = torch.maximum(t0, t1).min(dim=-1).values
    return t_enter, t_exit, t_exit > t_enter.clamp_min(0.0)


def raycast_surface(
    sdf_fn: Callable[[torch.Tensor], torch.Tensor],
    origins: torch.Tensor,
    dirs: torch.Tensor,
    t_near: float | torch.Tensor,
    t_far: float | torch.Tensor,
    n_samples: int = 128,
    aabb: torch.Tensor | None = None,
    n_secant: int = 0,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Surface point S(P, x) = o + t_hat v of each ray.

    Samples p_i = o + t_i v uniformly in [t_near, t_far] (clipped to the AABB when given), finds
    i* = argmin{i | S(p_i) S(p_i+1) < 0} without gradients (eq:find_t), then evaluates the SDF at
    p_i*, p_i*+1 WITH gradients and interpolates t_hat = (S_i t_i+1 - S_i+1 t_i) / (S_i - S_i+1)
    (eq:inter_surface, written in t), so t_hat is differentiable w.r.t. origins, dirs and the SDF.

    Args:
        sdf_fn: points [M,3] -> SDF [M] (probe frame, negative inside).
        origins, dirs: [N,3] rays (dirs unit length for t in probe units).
        t_near, t_far: scalars or [N].
        n_samples: samples per ray.
        aabb: optional [2,3] box that bounds the surface; rays that miss it never hit.
        n_secant: optional extra secant steps (no gradient) that shrink the bracket before the
            final interpolation; 0 is the paper's method.
    Returns:
        points [N,3], t [N], hit [N] bool. Rays without a sign change get hit=False, t = t_far.
    """
    if origins.shape != dirs.shape or origins.ndim != 2 or origins.shape[-1] != 3:
        raise ValueError(f"origins/dirs must both be [N,3], got {tuple(origins.shape)}, {tuple(dirs.shape)}")
    n = origins.shape[0]
    near = torch.as_tensor(t_near, dtype=origins.dtype, device=origins.device).expand(n).clone()
    far = torch.as_tensor(t_far, dtype=origins.dtype, device=origins.device).expand(n).clone()
    valid = far > near
    with torch.no_grad():
        if aabb is not None:
            te, tx, inside = ray_aabb(origins, dirs, aabb)
            near = torch.maximum(near, te)
            far = torch.minimum(far, tx)
            valid = valid & inside & (far > near)
        steps = torch.linspace(0.0, 1.0, n_samples, dtype=origins.dtype, device=origins.device)
        t_s = near[:, None] + (far - near)[:, None] * steps  # [N,S]
        p_s = origins[:, None, :] + t_s[..., None] * dirs[:, None, :]  # [N,S,3]
        s_s = sdf_fn(p_s.reshape(-1, 3)).reshape(n, n_samples)  # [N,S]
        change = (s_s[:, :-1] * s_s[:, 1:]) < 0  # [N,S-1]
        hit = change.any(dim=-1) & valid
        idx = torch.argmax(change.to(torch.int8), dim=-1)  # first True
        t_a = t_s.gather(1, idx[:, None])[:, 0]
        t_b = t_s.gather(1, (idx + 1).clamp_max(n_samples - 1)[:, None])[:, 0]
        s_a = s_s.gather(1, idx[:, None])[:, 0]
        # Secant steps keep a minimum bracket width so that S(p_a) - S(p_b) never vanishes in the
        # differentiable interpolation below (a collapsed bracket would divide 0 by 0).
        min_w = 1e-3 * (far - near) / max(n_samples - 1, 1)
        for _ in range(n_secant):
            s_b = sdf_fn(origins + t_b[:, None] * dirs)
            den = s_a - s_b
            t_m = (s_a * t_b - s_b * t_a) / torch.where(den.abs() > 1e-12, den, torch.ones_like(den))
            room = (t_b - t_a) > 2 * min_w
            t_m = torch.minimum(torch.maximum(t_m, t_a + min_w), t_b - min_w)
            upd = hit & room
            s_m = sdf_fn(origins + t_m[:, None] * dirs)
            same = (s_m * s_a) > 0
            t_a = torch.where(upd & same, t_m, t_a)
            s_a = torch.where(upd & same, s_m, s_a)
            t_b = torch.where(upd & ~same, t_m, t_b)
    # Differentiable part: the bracket ends are constants, the SDF values are not.
    p_a = origins + t_a[:, None] * dirs
    p_b = origins + t_b[:, None] * dirs
    sa = sdf_fn(p_a)
    sb = sdf_fn(p_b)
    denom = sa - sb
    good = hit & (denom.abs() > 1e-12)
    t_hat = (sa * t_b - sb * t_a) / torch.where(good, denom, torch.ones_like(denom))
    t_hat = torch.where(good, t_hat, torch.where(hit, (t_a + t_b) / 2, far.detach()))
    points = origins + t_hat[:, None] * dirs
    return points, t_hat, hit
