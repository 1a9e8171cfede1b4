"""Pinhole camera: pixel <-> ray and projection pi(S, P) of eq:geo-dis, plumb_bob undistortion of input pixels.

Convention:
    * OpenCV optical axes: x right, y down, z forward. Pixel centres at integer uv
      (u = column, v = row); a point on the optical axis projects to (cx, cy).
    * K is 3x3 row-major [[fx, s, cx], [0, fy, cy], [0, 0, 1]] (skew s honoured by the inverse).
    * Poses are T_probe_camera (camera -> probe frame). Ray directions are unit length, so
      the ray parameter t is a distance in probe units.
"""
from __future__ import annotations

import cv2
import numpy as np
import torch

from ..types import CameraIntrinsics


def camera_rays(T_probe_camera: torch.Tensor, K: torch.Tensor, uv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Rays through pixels, in the probe frame.

    Args:
        T_probe_camera: [4,4] or [N,4,4] (one pose per pixel).
        K: [3,3] intrinsics.
        uv: [N,2] pixel coordinates (undistorted).
    Returns:
        origins [N,3] (camera centre in the probe frame), dirs [N,3] unit vectors.
    """
    if uv.ndim != 2 or uv.shape[-1] != 2:
        raise ValueError(f"uv must be [N,2], got {tuple(uv.shape)}")
    uv1 = torch.cat([uv, torch.ones_like(uv[:, :1])], dim=-1)  # [N,3]
    d_cam = torch.linalg.solve(K.to(uv1), uv1.T).T  # [N,3], z = 1
    R = T_probe_camera[..., :3, :3]
    t = T_probe_camera[..., :3, 3]
    if T_probe_camera.ndim == 2:
        d = d_cam @ R.T  # [N,3]
        o = t.expand_as(d)
    else:
        d = (R @ d_cam[..., None])[..., 0]  # [N,3]
        o = t
    return o, d / d.norm(dim=-1, keepdim=True)


def project(points_probe, T_probe_camera, K):
    """Project probe-frame points into a camera: pi(S, P).

    Args:
        points_probe: [N,3] (numpy or torch).
        T_probe_camera: [4,4].
        K: [3,3].
    Returns:
        uv [N,2] pixels, depth [N] (camera z; <= 0 means behind the camera).
    """
    if isinstance(points_probe, torch.Tensor):
        T = T_probe_camera
        R, t = T[:3, :3], T[:3, 3]
        p_cam = (points_probe - t) @ R  # R^T (p - t)  [N,3]
        z = p_cam[:, 2]
        zs = torch.where(z.abs() < 1e-9, torch.full_like(z, 1e-9), z)
        xy = p_cam[:, :2] / zs[:, None]
        Kt = K.to(points_probe)
        u = Kt[0, 0] * xy[:, 0] + Kt[0, 1] * xy[:, 1] + Kt[0, 2]
        v = Kt[1, 1] * xy[:, 1] + Kt[1, 2]
        return torch.stack([u, v], dim=-1), z
    p = np.asarray(points_probe, dtype=np.float64).reshape(-1, 3)
    T = np.asarray(T_probe_camera, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    p_cam = (p - T[:3, 3]) @ T[:3, :3]
    z = p_cam[:, 2]
    zs = np.where(np.abs(z) < 1e-9, 1e-9, z)
    xy1 = np.stack([p_cam[:, 0] / zs, p_cam[:, 1] / zs, np.ones_like(z)], axis=1)
    uv = (xy1 @ K.T)[:, :2]
    return uv, z


def undistort_uv(uv: np.ndarray, camera: CameraIntrinsics) -> np.ndarray:
    """Undistorted pixel coordinates [N,2] (same K) of distorted input pixels [N,2] (plumb_bob).

    Identity when the camera has no distortion.
    """
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    if not camera.has_distortion or len(uv) == 0:
        return uv.copy()
    if camera.distortion_model not in ("plumb_bob", "rational_polynomial", ""):
        raise ValueError(f"unsupported distortion model {camera.distortion_model!r} (expected plumb_bob)")
    K = np.asarray(camera.K, dtype=np.float64)
    out = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, np.asarray(camera.D, dtype=np.float64), P=K)
    return out.reshape(-1, 2)


def undistort_image(image: np.ndarray, camera: CameraIntrinsics, nearest: bool = False) -> np.ndarray:
    """The image remapped to the undistorted pinhole camera with the same K (identity without distortion).

    Args:
        image: [H,W] or [H,W,C].
        nearest: use nearest-neighbour sampling (for masks).
    """
    if not camera.has_distortion:
        return image
    K = np.asarray(camera.K, dtype=np.float64)
    D = np.asarray(camera.D, dtype=np.float64)
    map1, map2 = cv2.initUndistortRectifyMap(K, D, None, K, (camera.width, camera.height), cv2.CV_32FC1)
    interp = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    src = image.astype(np.uint8) if image.dtype == bool else image
    out = cv2.remap(src, map1, map2, interp)
    return out.astype(bool) if image.dtype == bool else out


def pixel_grid(height: int, width: int, stride: int = 1) -> np.ndarray:
    """Integer pixel centres uv [H*W/stride^2, 2] in row-major order."""
    v, u = np.mgrid[0:height:stride, 0:width:stride]
    return np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64)
