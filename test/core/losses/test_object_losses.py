"""Object losses: projection distance D(x,y) (eq:geo-dis), hinge L_dis (eq:inter), L_d, L_r, L_rgb, L_m."""
from __future__ import annotations

import numpy as np
import torch

from poseprobe_ros.core.geometry.camera import project
from poseprobe_ros.core.geometry.se3 import se3_exp
from poseprobe_ros.core.losses.geometric import huber, lift, projection_distance, ray_center_hinge
from poseprobe_ros.core.losses.photometric import mask_l1, rgb_l2
from poseprobe_ros.core.losses.regularizers import deformation_regularizer, eikonal
from poseprobe_ros.core.probe.template import box_sdf

HALF = torch.tensor([0.05, 0.035, 0.08], dtype=torch.float64)
AABB = torch.stack([-1.5 * HALF, 1.5 * HALF])
K = torch.tensor([[200.0, 0, 80], [0, 200.0, 60], [0, 0, 1]], dtype=torch.float64)


def _look_at(c) -> torch.Tensor:
    c = np.asarray(c, dtype=np.float64)
    z = -c / np.linalg.norm(c)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
    T[:3, 3] = c
    return torch.as_tensor(T)


def _sdf(p):
    return box_sdf(p, HALF)


def _exact_matches(Ti, Tj, n=200):
    """Pixels in view i on the box and their exact projections in view j (visible in both)."""
    g = torch.Generator().manual_seed(0)
    uv = torch.rand(n, 2, generator=g, dtype=torch.float64) * torch.tensor([60.0, 60.0]) + torch.tensor([50.0, 30.0])
    p, hit, _, _ = lift(_sdf, Ti, K, uv, AABB, n_samples=256, n_secant=8)
    uv_j, z = project(p, Tj, K)
    # visibility in j: casting the ray back from j lands on the same point
    back, hb, _, _ = lift(_sdf, Tj, K, uv_j, AABB, n_samples=256, n_secant=8)
    ok = hit & hb & ((back - p).norm(dim=-1) < 1e-4)
    return uv[ok], uv_j[ok]


def test_projection_distance_zero_for_exact_poses_and_grows_with_error():
    Ti = _look_at([0.35, 0.2, 0.2])
    Tj = _look_at([0.1, 0.4, 0.22])
    uv_x, uv_y = _exact_matches(Ti, Tj)
    assert len(uv_x) > 50

    def mean_d(Ti_, Tj_):
        px, hx, _, _ = lift(_sdf, Ti_, K, uv_x, AABB, n_samples=256, n_secant=8)
        py, hy, _, _ = lift(_sdf, Tj_, K, uv_y, AABB, n_samples=256, n_secant=8)
        d, count = projection_distance(px, hx, Tj_, K, uv_y, py, hy, Ti_, K, uv_x, huber_delta=1.0)
        return float(d.sum() / count.sum().clamp_min(1)), float(count.mean())

    d0, c0 = mean_d(Ti, Tj)
    assert d0 < 1e-4 and c0 > 1.9
    prev = d0
    for deg in (0.5, 1.0, 2.0):
        xi = torch.tensor([np.radians(deg), 0, 0, 0, 0, 0], dtype=torch.float64)
        d, _ = mean_d(Ti @ se3_exp(xi), Tj)
        assert d > prev
        prev = d
    assert prev > 1.0  # 2 degrees is several pixels


def test_projection_distance_gradient_reaches_both_poses():
    Ti = _look_at([0.35, 0.2, 0.2])
    Tj = _look_at([0.1, 0.4, 0.22])
    uv_x, uv_y = _exact_matches(Ti, Tj)
    xi_i = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    xi_j = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    Ti2 = Ti @ se3_exp(xi_i + torch.tensor([0.02, 0, 0, 0, 0, 0], dtype=torch.float64))
    Tj2 = Tj @ se3_exp(xi_j)
    px, hx, _, _ = lift(_sdf, Ti2, K, uv_x, AABB)
    py, hy, _, _ = lift(_sdf, Tj2, K, uv_y, AABB)
    d, _ = projection_distance(px, hx, Tj2, K, uv_y, py, hy, Ti2, K, uv_x, huber_delta=1.0)
    d.sum().backward()
    assert torch.isfinite(xi_i.grad).all() and xi_i.grad.abs().sum() > 0 and xi_j.grad.abs().sum() > 0


def test_miss_and_behind_directions_do_not_count():
    p = torch.zeros(3, 3, dtype=torch.float64)
    T = _look_at([0.4, 0.0, 0.0])
    uv = torch.full((3, 2), 80.0, dtype=torch.float64)
    d, count = projection_distance(p, torch.tensor([True, False, True]), T, K, uv, p, torch.tensor([True, False, False]),
                                   T, K, uv, huber_delta=1.0)
    assert count.tolist() == [2.0, 0.0, 1.0] and float(d[1]) == 0.0


def test_huber():
    r = torch.tensor([0.0, 0.5, 1.0, 3.0])
    assert torch.allclose(huber(r, 1.0), torch.tensor([0.0, 0.125, 0.5, 2.5]))


def test_ray_center_hinge():
    o = torch.tensor([[0.0, 0.0, -1.0], [0.0, 0.3, -1.0], [0.0, 0.0, -1.0]])
    d = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])  # last points away
    h = ray_center_hinge(o, d, torch.zeros(3), radius=0.1)
    assert float(h[0]) == 0.0
    assert abs(float(h[1]) - 2.0) < 1e-6  # (0.3 - 0.1) / 0.1
    assert abs(float(h[2]) - 9.0) < 1e-6  # centre behind the camera: distance to the origin


def test_regularisers():
    jac = torch.zeros(5, 3, 3)
    assert float(deformation_regularizer(jac, torch.zeros(5))) == 0.0
    jac[:, 0, 1] = 2.0  # dv_x/dp_y
    assert abs(float(deformation_regularizer(jac, torch.full((5,), -0.1), unit=0.5)) - 2.2) < 1e-6
    g = torch.tensor([[1.0, 0, 0], [0, 2.0, 0]])
    assert abs(float(eikonal(g)) - 0.5) < 1e-6


def test_photometric():
    rgb = torch.tensor([[0.0, 0, 0], [1.0, 1, 1]])
    tgt = torch.tensor([[0.5, 0.5, 0.5], [1.0, 1, 1]])
    assert abs(float(rgb_l2(rgb, tgt)) - 0.125) < 1e-6
    assert abs(float(rgb_l2(rgb, tgt, torch.tensor([False, True])))) < 1e-9
    assert float(rgb_l2(rgb, tgt, torch.tensor([False, False]))) == 0.0
    assert abs(float(mask_l1(torch.tensor([0.9, 0.2]), torch.tensor([True, False]))) - 0.15) < 1e-6
