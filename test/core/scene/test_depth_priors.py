"""Depth priors of the scene branch: plane-sweep stereo (scene/plane_sweep.py), the ray-depth loss, grid TV."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from poseprobe_ros.core.losses.ray_depth import ray_depth_loss, triangulate_ray_pairs
from poseprobe_ros.core.scene.plane_sweep import PlaneSweepConfig, plane_sweep_priors

W, H, F = 160, 120, 150.0
K = np.array([[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1.0]])


def look_at(centre: np.ndarray, target=np.zeros(3), up=np.array([0.0, 1.0, 0.0])) -> np.ndarray:
    """T_world_camera (OpenCV: z forward, y down) of a camera at `centre` looking at `target`."""
    z = (target - centre) / np.linalg.norm(target - centre)
    x = np.cross(-up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], 1)
    T[:3, 3] = centre
    return T


def render_textured_plane(T: np.ndarray, texture: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Image [H,W,3] uint8 and true camera z [H,W] of the plane z = 0 textured over x, y in [-2, 2]."""
    import cv2

    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T @ T[:3, :3].T  # world directions
    t = -T[2, 3] / rays[..., 2]
    pts = T[:3, 3] + t[..., None] * rays
    n = texture.shape[0]
    mx = ((pts[..., 0] + 2) / 4 * (n - 1)).astype(np.float32)
    my = ((pts[..., 1] + 2) / 4 * (n - 1)).astype(np.float32)
    grey = cv2.remap(texture, mx, my, cv2.INTER_LINEAR)
    cam = (np.linalg.inv(T) @ np.concatenate([pts.reshape(-1, 3), np.ones((H * W, 1))], 1).T)[2].reshape(H, W)
    return np.repeat(grey[..., None], 3, -1), cam


@pytest.fixture(scope="module")
def plane_views():
    import cv2

    rng = np.random.default_rng(0)
    texture = cv2.GaussianBlur((rng.random((400, 400)) * 255).astype(np.float32), (0, 0), 2.0)
    texture = cv2.normalize(texture, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    poses = [look_at(np.array([3.0 * np.sin(a), 0.3, -3.0 * np.cos(a)])) for a in np.radians([-20, 0, 20])]
    views = [render_textured_plane(T, texture) for T in poses]
    return [im for im, _ in views], [z for _, z in views], poses


def test_plane_sweep_recovers_a_textured_plane(plane_views):
    images, true_z, poses = plane_views
    priors = plane_sweep_priors(images, [K] * 3, poses, (1.5, 6.0), PlaneSweepConfig(n_depths=64))
    for prior, z in zip(priors, true_z):
        assert prior.valid.mean() > 0.3, prior.valid.mean()
        rel = np.abs(prior.depth[prior.valid] - z[prior.valid]) / z[prior.valid]
        assert np.median(rel) < 0.01 and np.mean(rel < 0.03) > 0.95, (np.median(rel), np.mean(rel < 0.03))


def test_plane_sweep_gives_no_depth_on_a_flat_image(plane_views):
    _, _, poses = plane_views
    flat = [np.full((H, W, 3), 128, np.uint8)] * 3
    priors = plane_sweep_priors(flat, [K] * 3, poses, (1.5, 6.0), PlaneSweepConfig(n_depths=16))
    assert all(not p.valid.any() for p in priors)


def test_plane_sweep_rejects_bad_range(plane_views):
    images, _, poses = plane_views
    with pytest.raises(ValueError, match="z_range"):
        plane_sweep_priors(images, [K] * 3, poses, (2.0, 1.0))


def test_triangulate_ray_pairs_meets_at_the_point():
    p = torch.tensor([[0.3, -0.2, 2.0]])
    o_a, o_b = torch.zeros(1, 3), torch.tensor([[1.0, 0.0, 0.0]])
    d_a, d_b = p - o_a, p - o_b
    d_a, d_b = d_a / d_a.norm(dim=-1, keepdim=True), d_b / d_b.norm(dim=-1, keepdim=True)
    t_a, t_b, gap = triangulate_ray_pairs(o_a, d_a, o_b, d_b)
    assert torch.allclose(o_a + t_a[:, None] * d_a, p, atol=1e-5)
    assert torch.allclose(o_b + t_b[:, None] * d_b, p, atol=1e-5) and gap.item() < 1e-5


def test_ray_depth_loss_prefers_weights_at_the_target():
    t = torch.linspace(0.1, 4.0, 64)[None].repeat(3, 1)  # [3,64]
    target = torch.tensor([2.0, 2.0, 2.0])
    at = torch.softmax(-((t - 2.0) / 0.05) ** 2, -1)  # mass at the target
    spread = torch.full_like(t, 1.0 / 64)  # right mean, no peak
    wrong = torch.softmax(-((t - 3.0) / 0.05) ** 2, -1)
    valid = torch.ones(3, dtype=torch.bool)
    la, ls, lw = (ray_depth_loss(w, t, target, valid).item() for w in (at, spread, wrong))
    assert la < ls < lw
    # invalid rays do not count
    assert ray_depth_loss(wrong, t, target, torch.zeros(3, dtype=torch.bool)).item() == 0.0


def test_grid_tv_is_zero_on_a_constant_grid_and_local():
    from poseprobe_ros.core.fields.scene_field import SceneGridField, SceneGridFieldConfig

    field = SceneGridField(SceneGridFieldConfig(resolution=16))
    with torch.no_grad():
        field.density_grid.fill_(1.0)
        field.feature_grid.fill_(0.5)
    points = torch.tensor([[0.1, 0.2, -0.3]])
    tv_d, tv_f = field.total_variation(points)
    assert tv_d.item() == 0.0 and tv_f.item() == 0.0
    with torch.no_grad():
        field.density_grid.normal_()
    tv_d, _ = field.total_variation(points)
    tv_d.backward()
    touched = (field.density_grid.grad != 0).sum().item()
    assert tv_d.item() > 0 and 0 < touched <= 4  # one voxel and its three forward neighbours


def test_direct_tv_gradient_equals_autograd_of_the_tv():
    from poseprobe_ros.core.fields.scene_field import SceneGridField, SceneGridFieldConfig

    field = SceneGridField(SceneGridFieldConfig(resolution=8, density_resolution=4, coarse_levels=1))
    with torch.no_grad():
        field.density_grid.normal_()
        field.feature_grid.normal_()
    # Neighbouring points: voxels that are each other's neighbours, so index_add_ must accumulate.
    points = torch.rand(200, 3) * 1.5 - 0.75
    tv_d, tv_f = field.total_variation(points)
    (0.3 * tv_d + 0.7 * tv_f).backward()
    reference = [field.density_grid.grad.clone(), field.feature_grid.grad.clone()]
    field.zero_grad(set_to_none=False)  # the direct form adds to a gradient already there
    field.feature_grid.grad = None  # ...or makes one
    values = field.add_total_variation_grad(points, 0.3, 0.7)
    assert values == pytest.approx((tv_d.item(), tv_f.item()), rel=1e-6)
    for got, want in zip([field.density_grid.grad, field.feature_grid.grad], reference):
        assert torch.allclose(got, want, atol=1e-7) and want.abs().sum() > 0


def test_density_grid_can_be_coarser_than_the_colour_grid():
    from poseprobe_ros.core.fields.scene_field import SceneGridField, SceneGridFieldConfig

    field = SceneGridField(SceneGridFieldConfig(resolution=16, density_resolution=8, coarse_levels=1))
    assert [g.shape[-1] for g in field.density_grids] == [4, 8]
    assert [g.shape[-1] for g in field.feature_grids] == [8, 16]
    field.set_progress(1.0)
    pts = torch.rand(20, 3) - 0.5
    sigma, rgb = field(pts, torch.nn.functional.normalize(torch.randn(20, 3), dim=-1))
    assert sigma.shape == (20,) and rgb.shape == (20, 3)
    with torch.no_grad():
        field.density_grid.normal_()
        field.feature_grid.normal_()
    tv_d, tv_f = field.total_variation(torch.tensor([[0.1, 0.2, -0.3]]))
    (tv_d + tv_f).backward()
    # Each grid's TV touches one voxel of its own resolution and its three forward neighbours.
    assert 0 < (field.density_grid.grad != 0).sum().item() <= 4
    assert 0 < (field.feature_grid.grad != 0).any(dim=1).sum().item() <= 4


def test_colour_without_view_dependence_ignores_direction():
    from poseprobe_ros.core.fields.scene_field import SceneGridField, SceneGridFieldConfig

    field = SceneGridField(SceneGridFieldConfig(resolution=16, view_dependent=False))
    pts = torch.rand(5, 3) - 0.5
    d1 = torch.nn.functional.normalize(torch.randn(5, 3), dim=-1)
    d2 = torch.nn.functional.normalize(torch.randn(5, 3), dim=-1)
    assert torch.equal(field(pts, d1)[1], field(pts, d2)[1])


def test_plane_sweep_at_reduced_resolution_keeps_full_size_maps(plane_views):
    images, true_z, poses = plane_views
    priors = plane_sweep_priors(images, [K] * 3, poses, (1.5, 6.0), PlaneSweepConfig(n_depths=64, max_side=80))
    for prior, z in zip(priors, true_z):
        assert prior.depth.shape == z.shape and prior.valid.mean() > 0.2
        rel = np.abs(prior.depth[prior.valid] - z[prior.valid]) / z[prior.valid]
        assert np.median(rel) < 0.02, np.median(rel)  # blocks of 2x2 pixels share a depth


def test_grid_pyramid_opens_its_finer_levels_with_the_c2f_window():
    from poseprobe_ros.core.fields.scene_field import SceneGridField, SceneGridFieldConfig

    field = SceneGridField(SceneGridFieldConfig(resolution=16, coarse_levels=2, c2f_start=0.4, c2f_end=0.7))
    assert [g.shape[-1] for g in field.density_grids] == [4, 8, 16]
    assert field.density_grid is field.density_grids[-1]
    grouped = {id(p) for g in field.parameter_groups(1e-3) for p in g["params"]}
    assert all(id(g) in grouped for g in [*field.density_grids, *field.feature_grids])
    pts = torch.rand(50, 3) - 0.5
    dirs = torch.nn.functional.normalize(torch.randn(50, 3), dim=-1)

    def sigma_with_finest(value: float, progress: float) -> torch.Tensor:
        field.set_progress(progress)
        with torch.no_grad():
            field.density_grid.fill_(value)
        return field(pts, dirs)[0]

    # Before the window opens only the coarsest level counts; once it has opened, all of them do.
    assert torch.equal(sigma_with_finest(0.0, 0.2), sigma_with_finest(3.0, 0.2))
    assert not torch.allclose(sigma_with_finest(0.0, 0.8), sigma_with_finest(3.0, 0.8))
    field.set_progress(0.55)  # halfway: the middle level fully open, the finest still closed
    assert field.level_weights.tolist() == [1.0, 1.0, 0.0]


def test_scene_scale_puts_the_cameras_at_the_requested_radius():
    from poseprobe_ros.core.scene.sampling import SceneBoundsError, scene_scale

    poses = [np.eye(4), np.eye(4)]
    poses[0][:3, 3], poses[1][:3, 3] = [0.0, 0.0, -4.0], [6.0, 0.0, 0.0]
    assert scene_scale(poses) == pytest.approx(1 / 5.0)
    assert scene_scale(poses, camera_radius=2.5) == pytest.approx(0.5)
    with pytest.raises(SceneBoundsError):
        scene_scale([np.eye(4)])


def test_hypotheses_are_added_until_a_step_moves_a_pixel_at_most_max_step_px():
    from poseprobe_ros.core.scene.plane_sweep import hypothesis_count

    poses = [np.eye(4), np.eye(4)]
    poses[1][:3, 3] = [0.5, 0.0, 0.0]  # baseline 0.5: f B = 75 px per unit of inverse depth
    z_range = (1.5, 6.0)  # 1/z spans 0.5: 37.5 px of parallax in all
    assert hypothesis_count([K] * 2, poses, z_range, PlaneSweepConfig(n_depths=16, max_step_px=1.0)) == 38
    assert hypothesis_count([K] * 2, poses, z_range, PlaneSweepConfig(n_depths=64, max_step_px=1.0)) == 64  # floor
    assert hypothesis_count([K] * 2, poses, z_range, PlaneSweepConfig(n_depths=16, max_step_px=0.1,
                                                                      max_depths=200)) == 200  # cap
    assert hypothesis_count([K] * 2, poses, z_range, PlaneSweepConfig(n_depths=16, max_step_px=0.0)) == 16  # off


@pytest.fixture(scope="module")
def ground_views():
    """A textured ground plane z = 0 seen at 25 deg elevation from three azimuths 30 deg apart."""
    import cv2

    rng = np.random.default_rng(1)
    texture = cv2.GaussianBlur((rng.random((400, 400)) * 255).astype(np.float32), (0, 0), 1.5)
    texture = cv2.normalize(texture, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    el = np.radians(25.0)
    poses = [look_at(2.0 * np.array([np.cos(el) * np.cos(a), np.cos(el) * np.sin(a), np.sin(el)]),
                     up=np.array([0.0, 0.0, 1.0])) for a in np.radians([-30, 0, 30])]
    views = [render_textured_plane(T, texture) for T in poses]
    return [im for im, _ in views], [z for _, z in views], poses


def test_dominant_planes_finds_the_plane_among_outliers():
    from poseprobe_ros.core.scene.plane_sweep import dominant_planes

    rng = np.random.default_rng(0)
    n = np.array([0.3, -0.2, 0.93]) / np.linalg.norm([0.3, -0.2, 0.93])
    on_plane = rng.normal(size=(300, 3))
    on_plane -= (on_plane @ n - 0.5)[:, None] * n  # n . X = 0.5
    on_plane += rng.normal(scale=1e-3, size=on_plane.shape)
    clutter = rng.uniform(-2, 2, size=(200, 3))
    (plane,) = dominant_planes(np.concatenate([on_plane, clutter]), count=1, inlier_rel=0.02)
    assert abs(plane.normal @ n) > 0.999
    lo, hi = plane.offset_range
    assert lo < 0.5 * np.sign(plane.normal @ n) < hi
    assert dominant_planes(clutter, count=1) == []  # no plane holds 10 % of uniform clutter


def test_sweeping_along_the_dominant_plane_recovers_a_slanted_ground(ground_views):
    images, true_z, poses = ground_views
    fronto = plane_sweep_priors(images, [K] * 3, poses, (1.0, 8.0), PlaneSweepConfig(dominant_planes=0))
    both = plane_sweep_priors(images, [K] * 3, poses, (1.0, 8.0), PlaneSweepConfig(dominant_planes=1))
    (plane,) = both[0].planes
    assert abs(plane.normal[2]) > 0.99  # the ground's normal, found from the fronto-parallel pass's depths
    for a, b, z in zip(fronto, both, true_z):
        assert b.valid.mean() > a.valid.mean() + 0.1, (a.valid.mean(), b.valid.mean())
        rel = np.abs(b.depth[b.valid] - z[b.valid]) / z[b.valid]
        assert np.median(rel) < 0.01 and np.mean(rel < 0.03) > 0.95, (np.median(rel), np.mean(rel < 0.03))
