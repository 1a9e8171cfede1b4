"""Cuboid template grid and ray casting accuracy/gradients (eq:find_t, eq:inter_surface)."""
from __future__ import annotations

import numpy as np
import torch

from poseprobe_ros.core.probe.raycast import ray_aabb, raycast_surface
from poseprobe_ros.core.probe.template import CuboidTemplate, box_sdf


def _sphere(points, r=0.5):
    return points.norm(dim=-1) - r


def _rays_towards_origin(n, dist=2.0, jitter=0.3, seed=0):
    g = torch.Generator().manual_seed(seed)
    dirs_in = torch.randn(n, 3, generator=g, dtype=torch.float64)
    dirs_in = dirs_in / dirs_in.norm(dim=-1, keepdim=True)
    origins = -dist * dirs_in
    target = jitter * (torch.rand(n, 3, generator=g, dtype=torch.float64) - 0.5)
    d = target - origins
    return origins, d / d.norm(dim=-1, keepdim=True)


def test_sphere_hits_within_1e3():
    o, d = _rays_towards_origin(200)
    pts, t, hit = raycast_surface(_sphere, o, d, 0.0, 4.0, n_samples=128)
    assert hit.all()
    assert (pts.norm(dim=-1) - 0.5).abs().max() < 1e-3


def test_box_hits_and_aabb_clipping():
    h = torch.tensor([0.3, 0.2, 0.5], dtype=torch.float64)
    aabb = torch.stack([-1.5 * h, 1.5 * h])
    o, d = _rays_towards_origin(200, jitter=0.2)
    pts, t, hit = raycast_surface(lambda p: box_sdf(p, h), o, d, 0.0, 100.0, n_samples=96, aabb=aabb)
    assert hit.all()
    assert box_sdf(pts, h).abs().max() < 1e-3
    # a ray that misses the AABB never hits
    o2 = torch.tensor([[5.0, 5.0, 5.0]], dtype=torch.float64)
    d2 = torch.tensor([[1.0, 0, 0]], dtype=torch.float64)
    _, _, hit2 = raycast_surface(lambda p: box_sdf(p, h), o2, d2, 0.0, 100.0, aabb=aabb)
    assert not hit2.any()
    te, tx, inside = ray_aabb(o[:3], d[:3], aabb)
    assert inside.all() and (tx > te).all()


def test_gradient_wrt_origin_finite_and_correct():
    o = torch.tensor([[0.1, 0.05, -2.0]], dtype=torch.float64, requires_grad=True)
    d = torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64)
    pts, t, hit = raycast_surface(_sphere, o, d, 0.0, 4.0, n_samples=256)
    assert hit.all()
    t.sum().backward()
    assert torch.isfinite(o.grad).all()
    # analytic: t = -o_z - sqrt(r^2 - x^2 - y^2); dt/do_z = -1
    assert abs(o.grad[0, 2].item() + 1.0) < 1e-2
    x, y = 0.1, 0.05
    assert abs(o.grad[0, 0].item() - x / np.sqrt(0.25 - x * x - y * y)) < 2e-2


def test_template_grid_matches_exact_sdf():
    h = [0.3, 0.2, 0.5]
    tmpl = CuboidTemplate(h, resolution=96)
    g = torch.Generator().manual_seed(0)
    lo, hi = tmpl.aabb
    pts = lo + (hi - lo) * torch.rand(500, 3, generator=g)
    exact = box_sdf(pts, torch.tensor(h))
    assert (tmpl.sdf(pts) - exact).abs().max() < 0.02
    # outside the grid the SDF keeps growing
    far = torch.tensor([[3.0, 0, 0]])
    assert tmpl.sdf(far).item() > 2.0
    assert abs(tmpl.radius - float(np.linalg.norm(h))) < 1e-6
    o, d = _rays_towards_origin(100, dist=3.0, jitter=0.1)
    pts, _, hit = raycast_surface(tmpl.sdf, o.float(), d.float(), 0.0, 10.0, 96, aabb=tmpl.aabb)
    assert hit.all() and box_sdf(pts, torch.tensor(h)).abs().max() < 5e-3
