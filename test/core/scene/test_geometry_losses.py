"""L_GeoSce (eq:geo-dis on scene surface points) and the Sim(3) mapping of held-out poses."""
from __future__ import annotations

import numpy as np
import torch

from poseprobe_ros.core.geometry.camera import project
from poseprobe_ros.core.geometry.se3 import se3_exp
from poseprobe_ros.core.losses.scene_geometric import scene_projection_loss
from poseprobe_ros.core.geometry.alignment import Sim3
from poseprobe_ros.core.novel_view_eval import align_training_poses, probe_from_world


def _look_at(centre: np.ndarray) -> np.ndarray:
    z = -centre / np.linalg.norm(centre)
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    T[:3, 3] = centre
    return T


def test_projection_loss_zero_for_true_surface_and_grows_with_offset():
    K = torch.tensor([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
    T_i = torch.as_tensor(_look_at(np.array([2.0, 0.0, 0.5])), dtype=torch.float32)
    T_j = torch.as_tensor(_look_at(np.array([0.0, 2.0, 0.5])), dtype=torch.float32)
    pts = torch.rand(50, 3) * 0.6 - 0.3
    uv_x, _ = project(pts, T_i, K)
    uv_y, _ = project(pts, T_j, K)
    ok = torch.ones(50, dtype=torch.bool)
    conf = torch.rand(50)
    args = (T_j, K, uv_y)
    zero = scene_projection_loss(pts, ok, *args, pts, ok, T_i, K, uv_x, conf, 1.0)
    small = scene_projection_loss(pts + 0.01, ok, *args, pts + 0.01, ok, T_i, K, uv_x, conf, 1.0)
    large = scene_projection_loss(pts + 0.05, ok, *args, pts + 0.05, ok, T_i, K, uv_x, conf, 1.0)
    assert float(zero) < 1e-6 and 0 < float(small) < float(large)
    none = scene_projection_loss(pts, ~ok, *args, pts, ~ok, T_i, K, uv_x, conf, 1.0)
    assert float(none) == 0.0


def test_convention_sim3_maps_world_pose_into_probe_frame():
    R = se3_exp(np.array([0.3, -0.2, 0.5, 0, 0, 0]))[:3, :3]
    sim3 = Sim3(2.5, R, np.array([0.1, -0.4, 0.2]))
    T_probe_camera = _look_at(np.array([1.0, 0.5, 0.3]))
    T_world_camera = np.eye(4)
    T_world_camera[:3, :3] = R @ T_probe_camera[:3, :3]
    T_world_camera[:3, 3] = sim3.s * R @ T_probe_camera[:3, 3] + sim3.t
    assert np.allclose(probe_from_world(sim3, T_world_camera), T_probe_camera, atol=1e-12)
    assert np.allclose(sim3.apply_pose(probe_from_world(sim3, T_world_camera)), T_world_camera, atol=1e-12)


def test_training_pose_alignment_recovers_sim3():
    R = se3_exp(np.array([0.1, 0.4, -0.3, 0, 0, 0]))[:3, :3]
    est = [_look_at(c) for c in (np.array([1.0, 0, 0.3]), np.array([0, 1.0, 0.4]), np.array([-0.7, 0.7, 0.2]))]
    gt = [Sim3(3.0, R, np.array([1.0, 2.0, 3.0])).apply_pose(T) for T in est]
    sim3 = align_training_poses(est, gt)
    assert np.isclose(sim3.s, 3.0) and np.allclose(sim3.R, R) and np.allclose(probe_from_world(sim3, gt[1]), est[1])
