"""Volume rendering of the object field in the AABB: NeuS opacity from S, compositing, depth."""
from __future__ import annotations

import torch

from poseprobe_ros.core.fields.object_field import ObjectField, ObjectFieldConfig
from poseprobe_ros.core.probe.template import CuboidTemplate
from poseprobe_ros.core.render.object_renderer import render_rays
from poseprobe_ros.core.render.volume import compositing_weights, neus_alpha, stratified_t

HALF = (0.05, 0.04, 0.06)


def _field() -> ObjectField:
    f = ObjectField(CuboidTemplate(HALF, resolution=48),
                    ObjectFieldConfig(feature_resolution=16, color_hidden_layers=1, color_hidden_width=16))
    for p in f.deform.parameters():
        p.requires_grad_(False)
    return f


def _rays(n: int, offset_x: float):
    o = torch.tensor([[offset_x, 0.0, -0.5]]).expand(n, 3).clone()
    d = torch.tensor([[0.0, 0.0, 1.0]]).expand(n, 3).clone()
    return o, d


def test_opacity_telescopes_independent_of_sampling():
    s = torch.linspace(3.0, -3.0, 65)[None]  # S along a ray crossing the surface
    coarse = s[:, ::8]
    o_fine = compositing_weights(neus_alpha(s)).sum()
    o_coarse = compositing_weights(neus_alpha(coarse)).sum()
    expected = 1 - torch.sigmoid(torch.tensor(-3.0)) / torch.sigmoid(torch.tensor(3.0))
    assert torch.allclose(o_fine, expected, atol=1e-4) and torch.allclose(o_coarse, expected, atol=1e-4)


def test_stratified_boundaries_cover_the_chord():
    t = stratified_t(torch.tensor([1.0, 2.0]), torch.tensor([3.0, 2.5]), 8, jitter=True)
    assert t.shape == (2, 9)
    assert torch.allclose(t[:, 0], torch.tensor([1.0, 2.0])) and torch.allclose(t[:, -1], torch.tensor([3.0, 2.5]))
    assert bool((t[:, 1:] >= t[:, :-1]).all())


def test_hit_and_miss_rays():
    f = _field()
    o_hit, d_hit = _rays(4, 0.0)
    o_out, d_out = _rays(4, 0.3)  # outside the AABB entirely
    o_edge, d_edge = _rays(4, 0.068)  # inside the AABB, beside the box
    out = render_rays(f, torch.cat([o_hit, o_out, o_edge]), torch.cat([d_hit, d_out, d_edge]), n_intervals=32)
    assert out.rgb.shape == (12, 3) and out.weights.shape == (12, 32) and out.t.shape == (12, 33)
    assert bool((out.opacity[:4] > 0.95).all())
    assert out.opacity[4:8].abs().max() == 0 and out.rgb[4:8].abs().max() == 0
    assert bool((out.opacity[8:] < 0.05).all())
    # expected distance ~ the front face at z = -0.06, i.e. 0.44 from the camera
    assert torch.allclose(out.distance[:4] / out.opacity[:4], torch.full((4,), 0.44), atol=0.01)


def test_gradients_reach_pose_and_field():
    f = _field()
    for p in f.deform.parameters():
        p.requires_grad_(True)
    o, d = _rays(16, 0.0)
    o = (o + 0.03 * torch.randn(16, 3)).requires_grad_(True)
    out = render_rays(f, o, d, n_intervals=16, jitter=True)
    (out.rgb.sum() + out.opacity.sum()).backward()
    assert torch.isfinite(o.grad).all()
    assert f.feature_grid.grad is not None and torch.isfinite(f.feature_grid.grad).all()
    assert f.mapping.raw_beta.grad is not None
