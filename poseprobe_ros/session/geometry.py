"""Small camera and pose helpers of the session: render intrinsics at a scale, pose-change test."""
from __future__ import annotations

import numpy as np

from poseprobe_ros.core.types import CameraIntrinsics


def scaled_camera(camera: CameraIntrinsics, scale: float) -> CameraIntrinsics:
    """Intrinsics of the same camera at `scale` x the resolution (pixel centres kept: OpenCV convention)."""
    if scale == 1.0:
        return camera
    w, h = max(1, round(camera.width * scale)), max(1, round(camera.height * scale))
    sx, sy = w / camera.width, h / camera.height
    K = np.asarray(camera.K, dtype=np.float64).copy()
    K[0, :] *= sx
    K[1, :] *= sy
    K[0, 2] = (camera.K[0, 2] + 0.5) * sx - 0.5
    K[1, 2] = (camera.K[1, 2] + 0.5) * sy - 0.5
    return CameraIntrinsics(K=K, width=w, height=h, D=camera.D, distortion_model=camera.distortion_model)


def pose_moved(T_old: np.ndarray | None, T_new: np.ndarray, max_deg: float, max_rel: float) -> bool:
    """Whether T_new differs from T_old by more than `max_deg` rotation or `max_rel` relative translation."""
    if T_old is None:
        return True
    dR = T_old[:3, :3].T @ T_new[:3, :3]
    angle = np.degrees(np.arccos(np.clip((np.trace(dR) - 1.0) / 2.0, -1.0, 1.0)))
    scale = max(np.linalg.norm(T_old[:3, 3]), 1e-9)
    return bool(angle > max_deg or np.linalg.norm(T_new[:3, 3] - T_old[:3, 3]) > max_rel * scale)
