"""Camera-axis and frame-name conventions, written down once.

Convention:
- CV ("optical", REP 103 `*_optical_frame`, OpenCV, the whole core): x right,
  y down, z forward (into the scene).
- GL (OpenGL / NeRF / Blender / nerfstudio): x right, y up, z backward.
- The two differ by a half turn about x: T_cameraCV_cameraGL = diag(1, -1, -1, 1),
  its own inverse. A point p_GL in GL camera axes is p_CV = T_cameraCV_cameraGL @ p_GL.
Example: the GL camera looks along its -z; T_world_cameraGL_from_T_world_cameraCV(I)
has its third column (0, 0, -1), i.e. GL +z points backwards.
"""
from __future__ import annotations

import numpy as np

# T_cameraCV_cameraGL (equal to T_cameraGL_cameraCV): flip y and z.
T_CAMERACV_CAMERAGL = np.diag([1.0, -1.0, -1.0, 1.0])

# Frame names (REP 105 for the robot frames).
PROBE_FRAME = "probe"
MAP_FRAME = "map"
ODOM_FRAME = "odom"
BASE_LINK_FRAME = "base_link"
WORLD_FRAME = "world"


def optical_frame(camera: str = "camera") -> str:
    """REP 103 name of a camera's optical frame: '<camera>_optical_frame'."""
    return f"{camera}_optical_frame"


def _check(T: np.ndarray) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape[-2:] != (4, 4):
        raise ValueError(f"expected [..., 4, 4] transforms, got shape {list(T.shape)}")
    return T


def T_world_cameraGL_from_T_world_cameraCV(T_world_cameraCV: np.ndarray) -> np.ndarray:
    """Camera-to-world pose with GL camera axes, from one with CV axes ([..., 4, 4])."""
    return _check(T_world_cameraCV) @ T_CAMERACV_CAMERAGL


def T_world_cameraCV_from_T_world_cameraGL(T_world_cameraGL: np.ndarray) -> np.ndarray:
    """Camera-to-world pose with CV axes, from one with GL camera axes ([..., 4, 4])."""
    return _check(T_world_cameraGL) @ T_CAMERACV_CAMERAGL


def T_cameraGL_world_from_T_cameraCV_world(T_cameraCV_world: np.ndarray) -> np.ndarray:
    """World-to-camera transform into GL camera axes, from one into CV axes ([..., 4, 4])."""
    return T_CAMERACV_CAMERAGL @ _check(T_cameraCV_world)


def T_cameraCV_world_from_T_cameraGL_world(T_cameraGL_world: np.ndarray) -> np.ndarray:
    """World-to-camera transform into CV camera axes, from one into GL axes ([..., 4, 4])."""
    return T_CAMERACV_CAMERAGL @ _check(T_cameraGL_world)
