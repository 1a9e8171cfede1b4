"""Scene field: c2f window ends, output ranges."""
from __future__ import annotations

import torch

from poseprobe_ros.core.fields.scene_field import SceneField, SceneFieldConfig


def test_c2f_weights_zero_and_one_at_window_ends():
    field = SceneField(SceneFieldConfig(c2f_start=0.4, c2f_end=0.7))
    for progress in (0.0, 0.4):
        field.set_progress(progress)
        assert torch.all(field.c2f() == 0)
    for progress in (0.7, 1.0):
        field.set_progress(progress)
        assert torch.all(field.c2f() == 1)
    field.set_progress(0.55)
    w = field.c2f()
    assert 0 < w.sum() < len(w) and torch.all(w[:-1] >= w[1:])  # low bands open first


def test_closed_window_ignores_high_frequencies():
    torch.manual_seed(0)
    field = SceneField()
    field.set_progress(0.0)
    p = torch.rand(5, 3)
    d = torch.nn.functional.normalize(torch.randn(5, 3), dim=-1)
    # With every band closed the trunk sees x only: a tiny shift changes sigma smoothly (Lipschitz-small).
    s0, _ = field(p, d)
    s1, _ = field(p + 1e-3, d)
    assert (s0 - s1).abs().max() < 1e-2


def test_outputs_in_range():
    field = SceneField()
    field.set_progress(1.0)
    sigma, rgb = field(torch.randn(100, 3), torch.nn.functional.normalize(torch.randn(100, 3), dim=-1))
    assert sigma.shape == (100,) and rgb.shape == (100, 3)
    assert torch.all(sigma >= 0) and torch.all((rgb >= 0) & (rgb <= 1))


def test_colour_skip_composites_skipped_samples_as_black_and_keeps_the_rest():
    from poseprobe_ros.core.fields.scene_field import SceneGridField, SceneGridFieldConfig
    from poseprobe_ros.core.scene.sampling import SamplingConfig, render_rays

    field = SceneGridField(SceneGridFieldConfig(resolution=16))
    field.set_progress(1.0)
    with torch.no_grad():  # a dense slab across the rays: weights from ~0 (behind it) to large (at it)
        field.density_grid[..., 6:9, :, :] = 8.0
    origins = torch.tensor([[0.0, 0.0, -1.5]]).repeat(6, 1)
    dirs = torch.nn.functional.normalize(torch.randn(6, 3) * 0.1 + torch.tensor([0.0, 0.0, 1.0]), dim=-1)

    def render(threshold):
        torch.manual_seed(0)
        return render_rays(field, origins, dirs, SamplingConfig(color_weight_threshold=threshold), stratified=True)

    full, tiny, skip = render(0.0), render(1e-12), render(1e-2)
    assert torch.allclose(full.rgb, tiny.rgb, atol=1e-6)
    assert torch.equal(full.weights, skip.weights)  # the geometry does not change
    kept = full.weights > 1e-2
    assert 0 < kept.sum() < kept.numel()
    # The colour lost is at most the skipped samples' weight share.
    lost = (full.weights * ~kept).sum(-1)
    assert ((full.rgb - skip.rgb).abs().max(-1).values <= lost + 1e-6).all()
    skip.rgb.sum().backward()
    assert field.feature_grid.grad is not None
