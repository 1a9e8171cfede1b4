"""The scene stage (core/scene/stage.py) that replay_bag --scene-budget-s runs: training, renders, held-out scores."""
from __future__ import annotations

import numpy as np
import pytest

from poseprobe_ros.core.novel_view_eval import NovelViewEvalConfig
from poseprobe_ros.core.scene.metrics import psnr
from poseprobe_ros.core.scene.stage import SceneStageConfig, run_scene_stage
from poseprobe_ros.core.scene.train import downscale_frame


def test_stage_trains_renders_and_scores(synth_views, tmp_path):
    _, _, bag = synth_views
    frames = bag.frames
    poses = [np.asarray(bag.ground_truth.T_world_camera[f.stamp]) for f in frames]
    cfg = SceneStageConfig(max_steps=150, downscale=8, scene_matches=False, refine_poses=True,
                           evaluation=NovelViewEvalConfig(test_time_steps=10, test_time_rays=128))
    metrics, branch = run_scene_stage(frames, poses, tmp_path, cfg, ground_truth=bag.ground_truth)
    assert metrics["train_steps"] == 150
    small = [downscale_frame(f, 8) for f in frames]
    grey = [psnr(np.full_like(f.rgb, int(f.rgb.mean())), f.rgb) for f in small]
    # it learned the views: better than their mean colour by a clear margin
    assert min(np.subtract(metrics["train_view_psnr"], grey)) > 2.0, (metrics["train_view_psnr"], grey)
    nv = metrics["novel_view"]
    assert len(nv["per_view"]) == len(bag.ground_truth.eval_views)
    assert np.isfinite(nv["with_refinement"]["psnr"]) and 0 < nv["with_refinement"]["ssim"] <= 1
    names = {p.name for p in (tmp_path / "renders").iterdir()}
    for i, f in enumerate(frames):
        stem = f"keyframe_{i:02d}_{f.stamp.to_tum()}"
        assert {f"{stem}_rgb.png", f"{stem}_depth.png", f"{stem}_depth.npy", f"{stem}_sheet.png"} <= names
    assert sum(n.startswith("eval_") and n.endswith("_sheet.png") for n in names) == len(bag.ground_truth.eval_views)
    # joint pose refinement: reported before/after, and it must not wreck right (ground-truth) poses
    before, after = metrics["pose_error"]["before_scene"], metrics["pose_error"]["after_scene"]
    assert before["rot_deg"] < 1e-3 and after["rot_deg"] < 1.0, metrics["pose_error"]
    assert metrics["pose_change_deg"][0] == 0.0  # the first keyframe holds the gauge


def test_stage_without_ground_truth_says_why(synth_views, tmp_path):
    _, _, bag = synth_views
    poses = [np.asarray(bag.ground_truth.T_world_camera[f.stamp]) for f in bag.frames]
    cfg = SceneStageConfig(budget_s=2.0, downscale=8, scene_matches=False)
    metrics, _ = run_scene_stage(bag.frames, poses, tmp_path, cfg, ground_truth=None)
    assert metrics["novel_view"] is None and "no held-out views" in metrics["novel_view_reason"]
    assert any(p.name.endswith("_depth.npy") for p in (tmp_path / "renders").iterdir())


def _frame(mask: np.ndarray):
    from poseprobe_ros.core.types import CameraIntrinsics, Frame, Stamp

    h, w = mask.shape
    cam = CameraIntrinsics(K=np.array([[50.0, 0, (w - 1) / 2], [0, 50.0, (h - 1) / 2], [0, 0, 1]]), width=w, height=h)
    return Frame(Stamp(1, 0), np.zeros((h, w, 3), np.uint8), mask, cam)


def test_probe_depth_prior_keeps_the_probe_mask_and_downscales():
    from poseprobe_ros.core.scene.stage import probe_depth_prior

    mask = np.zeros((8, 12), bool)
    mask[2:6, 4:10] = True
    z = np.full((8, 12), 2.0, np.float32)
    z[0, 0] = np.nan
    full = probe_depth_prior(_frame(mask), z, 1)
    assert np.array_equal(full > 0, mask) and np.all(full[mask] == 2.0)  # off the mask: another surface occludes
    half = probe_depth_prior(_frame(mask), np.full((4, 6), 2.0, np.float32), 2)  # as render_probe_depths casts
    assert half.shape == (4, 6) and np.array_equal(half > 0, mask[1::2, 1::2]) and np.all(half[half > 0] == 2.0)
    with pytest.raises(ValueError, match="not at the stage's resolution"):
        probe_depth_prior(_frame(mask), z, 2)  # a full-resolution map at a downscaled stage


def test_probe_depths_are_cast_at_the_stage_resolution():
    from poseprobe_ros.core.scene.stage import render_probe_depths

    cameras = []

    def render(T, camera):
        cameras.append(camera)
        return np.zeros((camera.height, camera.width, 3), np.uint8), np.full((camera.height, camera.width), 3.0)

    frame = _frame(np.ones((8, 12), bool))
    (z,) = render_probe_depths(render, [frame], [np.eye(4)], 4)
    assert z.shape == (2, 3) and z.dtype == np.float32 and (cameras[0].width, cameras[0].height) == (3, 2)
    assert cameras[0].K[0, 0] == frame.camera.K[0, 0] / 4


def test_probe_depths_fill_only_where_the_plane_sweep_has_none():
    from poseprobe_ros.core.scene.stage import _merge_probe_depths

    sweep = {0: np.array([[0.0, 1.5], [0.0, 0.0]], np.float32)}
    probe = [np.array([[2.0, 2.0], [0.0, 2.5]], np.float32), np.array([[3.0, 0.0], [0.0, 0.0]], np.float32)]
    merged, note = _merge_probe_depths(sweep, probe)
    assert np.array_equal(merged[0], [[2.0, 1.5], [0.0, 2.5]])  # the measured depth wins where both exist
    assert np.array_equal(merged[1], probe[1]) and "probe depth added" in note
    merged_alone, _ = _merge_probe_depths(None, probe)
    assert np.array_equal(merged_alone[0], probe[0])


def test_scene_matches_off_the_poses_epipolar_lines_are_dropped():
    """A wrong match a fundamental matrix would absorb (few, wide-baseline matches) is caught by the keyframes'
    poses before the plane sweep and the branch see it."""
    import torch

    from poseprobe_ros.core.geometry.camera import project
    from poseprobe_ros.core.init.matching import Matches
    from poseprobe_ros.core.scene.stage import pose_consistent_matches
    from poseprobe_ros.core.types import CameraIntrinsics, Frame, Stamp

    def look_at(centre):
        z = -centre / np.linalg.norm(centre)
        x = np.cross([0.0, 0.0, 1.0], z)
        x /= np.linalg.norm(x)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = np.stack([x, np.cross(z, x), z], axis=1), centre
        return T

    K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
    cam = CameraIntrinsics(K=K, width=320, height=240)
    frames = [Frame(Stamp(i, 0), np.zeros((240, 320, 3), np.uint8), np.zeros((240, 320), bool), cam) for i in range(2)]
    poses = [look_at(np.array([2.0, 0.0, 0.5])), look_at(np.array([0.0, 2.0, 0.5]))]
    pts = torch.as_tensor(np.random.default_rng(0).uniform(-0.3, 0.3, (40, 3)))
    uv = [project(pts, torch.as_tensor(T), torch.as_tensor(K))[0].numpy() for T in poses]
    uv_b = uv[1].copy()
    uv_b[:5] = uv[1][5:10]  # five wrong partners: other points' pixels, far off their epipolar lines
    matches = [(0, 1, Matches(uv[0], uv_b, np.linspace(0.5, 1.0, 40)))]
    kept, dropped = pose_consistent_matches(frames, poses, matches, 8.0)
    assert dropped == 5 and np.array_equal(kept[0][2].uv_a, uv[0][5:])
    assert np.allclose(kept[0][2].confidence, np.linspace(0.5, 1.0, 40)[5:])
    assert pose_consistent_matches(frames, poses, matches, 0.0)[1] == 0  # 0 switches the check off
