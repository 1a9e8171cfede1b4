"""Camera placement: baselines, elevations, intrinsics, probe in view, and the ground-truth frame conventions."""
from __future__ import annotations

import numpy as np
import pytest

from poseprobe_ros.core.errors import ConfigError
from poseprobe_ros.synth.capture import make_capture
from poseprobe_ros.synth.views import ViewConfig, look_at

from synth.helpers import probe_part_points_world, project_world, small_config


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


@pytest.mark.parametrize("seed,baseline", [(0, (25.0, 60.0)), (1, (25.0, 60.0)), (2, (40.0, 45.0))])
def test_baselines_between_consecutive_views_are_in_range(seed, baseline):
    cap = make_capture(small_config(seed=seed, kind="can", n_views=6, n_eval=2, baseline_deg=baseline))
    # measured from the world-frame ground truth alone: camera centres seen from the probe centre
    c = cap.scene.T_world_probe[:3, 3]
    centres = [v.T_world_camera[:3, 3] for v in cap.train]
    angles = [_angle_deg(a - c, b - c) for a, b in zip(centres, centres[1:])]
    assert len(angles) == 5
    assert all(baseline[0] - 1e-6 <= a <= baseline[1] + 1e-6 for a in angles), angles
    assert np.allclose(angles, cap.baselines_deg())


def test_elevations_intrinsics_and_probe_inside_every_image():
    cfg = small_config(seed=4, kind="toy", n_views=4, n_eval=3, width=160, height=120)
    cap = make_capture(cfg)
    K = cap.camera.K
    scale = 160 / 480
    assert 400 * scale <= K[0, 0] <= 500 * scale and K[0, 0] == K[1, 1]
    assert abs(K[0, 2] - 79.5) <= 6 * scale + 1e-9 and abs(K[1, 2] - 59.5) <= 6 * scale + 1e-9
    up_world = cap.scene.T_world_scene[:3, 2]  # the table normal in the world frame
    c = cap.scene.T_world_probe[:3, 3]
    parts = probe_part_points_world(cap)
    for v in cap.views:
        el = 90.0 - _angle_deg(v.T_world_camera[:3, 3] - c, up_world)
        assert 35.0 - 1e-6 <= el <= 70.0 + 1e-6
        uv = np.concatenate([project_world(p, cap, v.T_world_camera) for p in parts])
        assert uv.min() >= 0 and uv[:, 0].max() <= 159 and uv[:, 1].max() <= 119
    assert len(cap.eval) == 3 and len(cap.train) == 4


def test_eval_views_are_interleaved_in_time_and_stamps_are_unique():
    cap = make_capture(small_config(seed=7, n_views=3, n_eval=3))
    stamps = [v.stamp for v in cap.views]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    assert cap.views[0].role == "train" and {v.role for v in cap.views} == {"train", "eval"}
    assert all(s.sec > 1_700_000_000 for s in stamps)
    assert len({s.nanosec for s in stamps}) == len(stamps)  # arbitrary nanoseconds


def test_world_frame_is_neither_the_probe_centre_nor_the_scene_frame():
    for seed in range(4):
        cap = make_capture(small_config(seed=seed, n_views=1))
        assert np.linalg.norm(cap.scene.T_world_probe[:3, 3]) > 0.1  # world origin off the probe centre
        R = cap.scene.T_world_scene[:3, :3]
        assert np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))) > 5.0  # and rotated


def test_convention_optical_frame_x_right_y_down_z_forward():
    T = look_at(np.array([0.0, -1.0, 0.0]), np.zeros(3))  # looking along +y, scene z up
    assert np.allclose(T[:3, 2], [0, 1, 0])  # z forward
    assert np.allclose(T[:3, 0], [1, 0, 0])  # x right
    assert np.allclose(T[:3, 1], [0, 0, -1])  # y down
    cap = make_capture(small_config(seed=3, n_views=2))
    for v in cap.train:
        R_camera_world = v.T_world_camera[:3, :3].T
        up_cam = R_camera_world @ cap.scene.T_world_scene[:3, 2]
        assert up_cam[1] < 0  # the table normal points up in the image
        p_cam = np.linalg.inv(v.T_world_camera) @ np.append(cap.scene.T_world_probe[:3, 3], 1.0)
        assert p_cam[2] > 0  # the probe is in front


def test_bad_view_config_is_refused():
    with pytest.raises(ConfigError, match="elevation_deg"):
        ViewConfig(elevation_deg=(50.0, 95.0))
    with pytest.raises(ConfigError, match="baseline_deg"):
        ViewConfig(baseline_deg=(60.0, 30.0))
