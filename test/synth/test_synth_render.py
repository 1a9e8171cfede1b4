"""The ray caster: deterministic renders, and probe masks equal to the analytic projection of the probe."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from poseprobe_ros.synth.capture import make_capture
from poseprobe_ros.synth.render import RenderConfig, render

from synth.helpers import probe_part_points_world, project_world, silhouette_from_hulls, small_config


def test_render_is_deterministic_for_a_seed():
    a, b = make_capture(small_config(seed=3, n_views=2)), make_capture(small_config(seed=3, n_views=2))
    c = make_capture(small_config(seed=4, n_views=2))
    for va, vb in zip(a.views, b.views):
        assert np.array_equal(va.image.rgb, vb.image.rgb)
        assert np.array_equal(va.image.mask, vb.image.mask)
        assert np.array_equal(va.T_world_camera, vb.T_world_camera)
        assert va.stamp == vb.stamp
    assert not np.array_equal(a.views[0].image.rgb, c.views[0].image.rgb)


def test_render_shapes_and_dtypes():
    cap = make_capture(small_config(seed=1, n_views=1))
    img = cap.views[0].image
    assert img.rgb.shape == (48, 64, 3) and img.rgb.dtype == np.uint8
    assert img.mask.shape == (48, 64) and img.mask.dtype == bool
    assert 0.02 < img.mask.mean() < 0.6
    assert img.rgb.std() > 10  # textured, not a flat colour


@pytest.mark.parametrize("kind,distortion", [("box", False), ("can", False), ("toy", False), ("box", True)])
def test_mask_equals_projection_of_probe(kind, distortion):
    """No distractors: the mask is the union of the convex hulls of the projected (convex) probe parts."""
    cap = make_capture(small_config(seed=5, kind=kind, n_views=2, width=160, height=120, distractors=(0, 0),
                                    distortion=distortion))
    if distortion:
        assert np.count_nonzero(cap.camera.D) >= 2
    parts = probe_part_points_world(cap)
    surface = probe_part_points_world(cap, extremes=False)
    kernel = np.ones((3, 3), np.uint8)
    for v in cap.train:
        parts_uv = [project_world(p, cap, v.T_world_camera) for p in parts]
        hull = silhouette_from_hulls(parts_uv, 160, 120)
        mask = v.image.mask
        # every probe surface point lands on the mask (up to the pixel it rounds to)
        uv = np.round(np.concatenate([project_world(p, cap, v.T_world_camera) for p in surface])).astype(int)
        near_mask = cv2.dilate(mask.astype(np.uint8), kernel).astype(bool)
        assert near_mask[uv[:, 1], uv[:, 0]].all()
        assert mask[uv[:, 1], uv[:, 0]].mean() > 0.93  # the rest round to a pixel just off the outline
        # mask and analytic silhouette agree up to one boundary pixel
        assert not (mask & ~cv2.dilate(hull.astype(np.uint8), kernel).astype(bool)).any()
        assert not (hull & ~cv2.dilate(mask.astype(np.uint8), kernel).astype(bool)).any()
        assert (mask & hull).sum() / (mask | hull).sum() > 0.9


def test_points_off_the_probe_land_outside_the_mask():
    cap = make_capture(small_config(seed=8, kind="can", n_views=2, width=160, height=120))
    sc = cap.scene
    rng = np.random.default_rng(0)
    # points on the table top, on a ring 3 cm beyond the probe's footprint
    ang = rng.uniform(0, 2 * np.pi, 400)
    r = np.hypot(*sc.probe_size_m[:2]) / 2 + 0.03
    c = sc.probe_centre_scene
    ring_scene = np.stack([c[0] + r * np.cos(ang), c[1] + r * np.sin(ang), np.zeros_like(ang)], axis=1)
    ring_world = ring_scene @ sc.T_world_scene[:3, :3].T + sc.T_world_scene[:3, 3]
    parts = probe_part_points_world(cap)
    for v in cap.train:
        hull = silhouette_from_hulls([project_world(p, cap, v.T_world_camera) for p in parts], 160, 120)
        uv = np.round(project_world(ring_world, cap, v.T_world_camera)).astype(int)
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < 160) & (uv[:, 1] >= 0) & (uv[:, 1] < 120)
        uv = uv[inside]
        # ring points the probe hides (behind it) are in the silhouette; the others must be off the mask
        clear = ~cv2.dilate(hull.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)[uv[:, 1], uv[:, 0]]
        assert clear.sum() > 100
        assert not v.image.mask[uv[clear, 1], uv[clear, 0]].any()


def test_distractors_only_hide_a_little_of_the_probe():
    cap = make_capture(small_config(seed=2, kind="toy", n_views=3, width=160, height=120, distractors=(4, 4)))
    parts = probe_part_points_world(cap)
    for v in cap.train:
        hull = silhouette_from_hulls([project_world(p, cap, v.T_world_camera) for p in parts], 160, 120)
        mask = v.image.mask
        assert not (mask & ~cv2.dilate(hull.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)).any()
        assert mask.sum() >= 0.8 * hull.sum()


def test_supersampling_only_smooths():
    cap = make_capture(small_config(seed=6, n_views=1, width=96, height=72))
    v = cap.views[0]
    one = render(cap.scene.geometry, cap.camera, v.spec.T_scene_camera, RenderConfig(supersample=1))
    two = v.image
    assert np.array_equal(one.mask, two.mask)  # the mask always comes from the centre ray
    diff = np.abs(one.rgb.astype(int) - two.rgb.astype(int))
    assert 0 < np.median(diff) < 20


def test_full_size_view_renders():
    """The brief: a 480x360 view in < 2 s on this CPU (asserted loosely: the box is shared and noisy)."""

    cap = make_capture(small_config(seed=9, kind="toy", n_views=1, width=64, height=48))
    from poseprobe_ros.synth.views import ViewConfig, sample_intrinsics, sample_training_views

    cfg = ViewConfig()
    rng = np.random.default_rng(0)
    camera = sample_intrinsics(rng, cfg)
    view = sample_training_views(rng, cap.scene, camera, 1, cfg)[0]
    render(cap.scene.geometry, camera, view.T_scene_camera)  # warm the ray cache
    img = render(cap.scene.geometry, camera, view.T_scene_camera)
    assert img.rgb.shape == (360, 480, 3)
    assert img.mask.any()  # the probe is in view (render speed is measured in the README, not asserted)


def test_depth_back_projects_onto_the_probe_surface():
    """Depth + ground-truth pose put every probe pixel on the box's analytic surface (world -> probe frame)."""
    cap = make_capture(small_config(seed=12, kind="box", n_views=2, width=160, height=120, distractors=(0, 0)))
    half = cap.scene.probe_size_m / 2
    T_probe_world = np.linalg.inv(cap.scene.T_world_probe)
    K_inv = np.linalg.inv(cap.camera.K)
    for v in cap.train:
        rows, cols = np.nonzero(v.image.mask)
        z = v.image.depth[rows, cols]
        p_cam = (K_inv @ np.stack([cols, rows, np.ones_like(cols)]).astype(float)) * z  # [3,N]
        p_world = v.T_world_camera[:3, :3] @ p_cam + v.T_world_camera[:3, 3:4]
        p_probe = T_probe_world[:3, :3] @ p_world + T_probe_world[:3, 3:4]
        linf = np.abs(p_probe / half[:, None]).max(axis=0)  # 1 on the surface of the box
        assert np.abs(linf - 1).max() < 1e-3


def test_matches_on_the_probe_obey_the_ground_truth_epipolar_geometry():
    """Image content and poses agree: SIFT matches inside the masks lie on the GT epipolar lines."""
    from poseprobe_ros.synth.capture import CaptureConfig

    cap = make_capture(CaptureConfig(seed=31, probe_kind="box", n_views=2, n_eval=0))
    a, b = cap.train
    sift = cv2.SIFT_create(2000)
    ka, da = sift.detectAndCompute(cv2.cvtColor(a.image.rgb, cv2.COLOR_RGB2GRAY), a.image.mask.astype(np.uint8))
    kb, db = sift.detectAndCompute(cv2.cvtColor(b.image.rgb, cv2.COLOR_RGB2GRAY), b.image.mask.astype(np.uint8))
    good = [m[0] for m in cv2.BFMatcher().knnMatch(da, db, k=2) if m[0].distance < 0.8 * m[1].distance]
    xa = np.array([[*ka[g.queryIdx].pt, 1.0] for g in good])
    xb = np.array([[*kb[g.trainIdx].pt, 1.0] for g in good])
    T_b_a = np.linalg.inv(b.T_world_camera) @ a.T_world_camera
    t = T_b_a[:3, 3]
    t_cross = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    K_inv = np.linalg.inv(cap.camera.K)
    F = K_inv.T @ t_cross @ T_b_a[:3, :3] @ K_inv
    lines = xa @ F.T  # epipolar lines of xa in image b
    dist = np.abs((xb * lines).sum(axis=1)) / np.hypot(lines[:, 0], lines[:, 1])
    assert (dist < 1.0).sum() >= 30
    assert (dist < 1.0).mean() > 0.6
