"""Pinhole rays/projection conventions and plumb_bob undistortion."""
from __future__ import annotations

import numpy as np
import torch

from poseprobe_ros.core.geometry import camera, se3
from poseprobe_ros.core.types import CameraIntrinsics

K = np.array([[400.0, 0, 320], [0, 410.0, 240], [0, 0, 1]])


def test_convention_principal_point_on_axis():
    uv, z = camera.project(np.array([[0.0, 0, 2.0]]), np.eye(4), K)
    assert np.allclose(uv, [[320, 240]]) and np.allclose(z, [2.0])
    # x right, y down
    uv, _ = camera.project(np.array([[0.1, 0.2, 1.0]]), np.eye(4), K)
    assert uv[0, 0] > 320 and uv[0, 1] > 240


def test_rays_project_round_trip():
    rng = np.random.default_rng(0)
    T = se3.se3_exp(np.array([0.2, -0.4, 0.1, 0.3, -0.1, -2.0]))
    uv = rng.uniform([0, 0], [640, 480], size=(50, 2))
    o, d = camera.camera_rays(torch.as_tensor(T), torch.as_tensor(K), torch.as_tensor(uv))
    assert torch.allclose(d.norm(dim=-1), torch.ones(50, dtype=torch.float64))
    pts = o + 1.7 * d
    uv2, depth = camera.project(pts, torch.as_tensor(T), torch.as_tensor(K))
    assert torch.allclose(uv2, torch.as_tensor(uv), atol=1e-8)
    assert (depth > 0).all()
    uv3, _ = camera.project(pts.numpy(), T, K)
    assert np.allclose(uv3, uv, atol=1e-8)
    # batched poses give the same rays
    o2, d2 = camera.camera_rays(torch.as_tensor(T).expand(50, 4, 4), torch.as_tensor(K), torch.as_tensor(uv))
    assert torch.allclose(o, o2) and torch.allclose(d, d2)


def test_undistort_inverts_distortion():
    D = np.array([-0.2, 0.05, 0.001, -0.002, 0.0])
    cam = CameraIntrinsics(K=K, width=640, height=480, D=D)
    rng = np.random.default_rng(1)
    uv_true = rng.uniform([50, 50], [590, 430], size=(30, 2))
    xy = np.linalg.solve(K, np.c_[uv_true, np.ones(30)].T).T
    distorted, _ = __import__("cv2").projectPoints(np.c_[xy[:, :2], np.ones(30)], np.zeros(3), np.zeros(3), K, D)
    uv_u = camera.undistort_uv(distorted.reshape(-1, 2), cam)
    assert np.abs(uv_u - uv_true).max() < 0.05
    assert np.allclose(camera.undistort_uv(uv_true, CameraIntrinsics(K=K, width=640, height=480)), uv_true)
