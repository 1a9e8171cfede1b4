"""Object field: hybrid SDF (eq:qurey_sdf), mapping S (eq:mapping), c2f encoding, colour head."""
from __future__ import annotations

import math

import pytest
import torch

from poseprobe_ros.core.fields.encodings import PositionalEncoding, c2f_window
from poseprobe_ros.core.fields.object_field import ObjectField, ObjectFieldConfig
from poseprobe_ros.core.probe.deform import DeformNetConfig
from poseprobe_ros.core.probe.sdf import SdfMapping
from poseprobe_ros.core.probe.template import CuboidTemplate, box_sdf

HALF = (0.05, 0.03, 0.08)


def _field(init_scale: float = 0.0, trainable: bool = True) -> ObjectField:
    cfg = ObjectFieldConfig(feature_resolution=16, color_hidden_layers=2, color_hidden_width=32,
                            deform=DeformNetConfig(init_scale=init_scale))
    f = ObjectField(CuboidTemplate(HALF, resolution=48), cfg)
    for p in f.deform.parameters():
        p.requires_grad_(trainable)
    return f


def _points(n: int, f: ObjectField, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    lo, hi = f.aabb
    return lo + (hi - lo) * torch.rand(n, 3, generator=g)


def test_smoke_shapes():
    f = _field(init_scale=1e-3)
    p = _points(50, f)
    geo = f.geometry(p)
    assert f.sdf(p).shape == (50,)
    assert geo.sdf.shape == (50,) and geo.gradient.shape == (50, 3)
    assert geo.deform_jacobian.shape == (50, 3, 3) and geo.correction.shape == (50,)
    c = f.color(p, geo.normal, torch.nn.functional.normalize(torch.randn(50, 3), dim=-1))
    assert c.shape == (50, 3) and bool(((c >= 0) & (c <= 1)).all())


def test_sdf_rejects_bad_shape():
    with pytest.raises(ValueError):
        _field().sdf(torch.zeros(4, 2))


def test_initial_sdf_is_the_template():
    # zero-initialised last layer: SDF(p) = T(p + 0) + 0 exactly, with D trainable or frozen
    for trainable in (True, False):
        f = _field(trainable=trainable)
        p = _points(200, f)
        assert torch.allclose(f.sdf(p), f.template.sdf(p), atol=0)
    assert _field(trainable=False).deform_bypassed()
    assert not _field(trainable=True).deform_bypassed()


def test_finite_gradients_through_points_and_parameters():
    f = _field(init_scale=1e-2)
    p = _points(64, f).requires_grad_(True)
    geo = f.geometry(p)
    c = f.color(p, geo.normal, torch.nn.functional.normalize(torch.ones(64, 3), dim=-1))
    loss = f.mapped(geo.sdf).square().mean() + geo.deform_jacobian.square().mean() + c.mean()
    loss.backward()
    assert torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0
    for name, q in f.named_parameters():
        if q.requires_grad:
            assert q.grad is not None and torch.isfinite(q.grad).all(), name
    assert f.deform.head.weight.grad.abs().sum() > 0


def test_tetrahedral_gradient_matches_analytic_box():
    f = _field(trainable=False)
    p = torch.tensor([[0.07, 0.0, 0.0], [0.0, -0.05, 0.01], [0.0, 0.0, 0.1], [0.02, 0.0, -0.075]])
    n = f.geometry(p).normal
    expected = torch.tensor([[1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0], [0, 0, -1.0]])
    assert torch.allclose(n, expected, atol=1e-3)


def test_eikonal_of_frozen_cuboid_is_small_in_band():
    f = _field(trainable=False)
    p = _points(4000, f, seed=1)
    s = box_sdf(p, torch.tensor(HALF))
    q = (p.abs() - torch.tensor(HALF))
    # band around the surface, away from edges where the true SDF has no gradient
    band = (s.abs() < 0.02) & ((q > -0.01).sum(-1) == 1)
    g = f.geometry(p[band]).gradient
    assert band.sum() > 100
    assert (g.norm(dim=-1) - 1).abs().mean() < 0.02


def test_mapping_keeps_sign_and_init_values():
    m = SdfMapping()
    assert math.isclose(float(m.beta.detach()), 10.0, rel_tol=1e-5) and math.isclose(float(m.gamma.detach()), 2.0, rel_tol=1e-5)
    mag = torch.logspace(-3, 0.7, 50)
    s = torch.cat([-mag, mag])
    out = m(s).detach()
    assert torch.equal(torch.sign(out), torch.sign(s))
    assert float(out.abs().max()) < 5.0  # bounded by beta / 2
    assert math.isclose(float(m(torch.tensor(1.0)).detach()), 10 * (1 / (1 + math.exp(-2)) - 0.5), rel_tol=1e-5)
    with torch.no_grad():
        m.raw_beta.fill_(-30.0)  # softplus keeps beta > 0 even for very negative raw values
    assert torch.equal(torch.sign(m(s).detach()), torch.sign(s))


def test_c2f_window_and_band_weights():
    assert c2f_window(0.2, 0.5, 1.0) == 0.0 and c2f_window(0.75, 0.5, 1.0) == 0.5 and c2f_window(1.2, 0.5, 1.0) == 1.0
    pe = PositionalEncoding(3, 4)
    x = torch.rand(5, 3)
    pe.set_window(0.0)
    closed = pe(x)
    assert closed.shape == (5, pe.out_dim) and torch.equal(closed[:, :3], x) and closed[:, 3:].abs().max() == 0
    pe.set_window(0.5)
    assert torch.allclose(pe.band_weights(), torch.tensor([1.0, 1.0, 0.0, 0.0]))
    pe.set_window(1.0)
    assert torch.allclose(pe.band_weights(), torch.ones(4))


def test_feature_grid_upsampling_keeps_values():
    f = _field()
    with torch.no_grad():
        f.feature_grid.normal_()
    p = _points(100, f)
    before = f.features(p)
    f.set_feature_resolution(31)  # (16-1)*2+1: old voxel corners stay on the new grid
    assert f.feature_grid.shape[-1] == 31
    # trilinear resampling of a trilinear field is close to it (exact at the old grid corners)
    assert (f.features(p) - before).abs().mean() < 0.2 * before.abs().mean()
