"""sensor_msgs/CameraInfo <-> CameraIntrinsics (the pinhole K of every view).

Convention: `k` is row-major 3x3, fx = k[0], fy = k[4], cx = k[2], cy = k[5] in
pixels (OpenCV pixel centres). `d` holds plumb_bob (k1, k2, t1, t2, k3) or
rational_polynomial (k1, k2, t1, t2, k3, k4, k5, k6) coefficients, or is empty
(no distortion, whatever `distortion_model` says). `p` = [K | 0], `r` = identity
for a monocular camera.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from msg_conventions.fields import fill_message, get_field
from msg_conventions.stamp import header_to_msg
from poseprobe_ros.core.errors import MessageConversionError
from poseprobe_ros.core.types import CameraIntrinsics, Stamp

# distortion_model -> number of coefficients in d
DISTORTION_MODELS = {"plumb_bob": 5, "rational_polynomial": 8}


def _floats(msg: Any, name: str) -> np.ndarray:
    values = np.asarray(list(get_field(msg, name, "CameraInfo")), dtype=np.float64)
    if not np.all(np.isfinite(values)):
        raise MessageConversionError(f"CameraInfo.{name}: non-finite entries {values.tolist()}")
    return values


def intrinsics_from_camera_info(msg: Any) -> CameraIntrinsics:
    """CameraIntrinsics of a CameraInfo-like object, validated.

    Raises MessageConversionError naming the field for: non-finite k or d, fx or fy
    not positive, a last row of K other than (0, 0, 1), zero width/height, a
    distortion model other than plumb_bob / rational_polynomial with non-empty d, or
    a coefficient count that does not fit the model.
    """
    k = _floats(msg, "k")
    if k.size != 9:
        raise MessageConversionError(f"CameraInfo.k: expected 9 entries, got {k.size}")
    K = k.reshape(3, 3)
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise MessageConversionError(f"CameraInfo.k: fx and fy must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
    if not np.allclose(K[2], [0.0, 0.0, 1.0]):
        raise MessageConversionError(f"CameraInfo.k: last row must be [0, 0, 1], got {K[2].tolist()}")
    width, height = int(get_field(msg, "width", "CameraInfo")), int(get_field(msg, "height", "CameraInfo"))
    if width <= 0 or height <= 0:
        raise MessageConversionError(f"CameraInfo.width/height: must be positive, got {width}x{height}")
    d = _floats(msg, "d")
    model = str(get_field(msg, "distortion_model", "CameraInfo"))
    if d.size == 0:
        return CameraIntrinsics(K=K.copy(), width=width, height=height, D=d, distortion_model=model or "plumb_bob")
    if model not in DISTORTION_MODELS:
        raise MessageConversionError(
            f"CameraInfo.distortion_model: unsupported {model!r} (expected plumb_bob, rational_polynomial or empty d)"
        )
    if d.size != DISTORTION_MODELS[model]:
        raise MessageConversionError(
            f"CameraInfo.d: {model} needs {DISTORTION_MODELS[model]} coefficients, got {d.size}"
        )
    return CameraIntrinsics(K=K.copy(), width=width, height=height, D=d, distortion_model=model)


def camera_info_from_intrinsics(
    camera: CameraIntrinsics, stamp: Stamp, frame_id: str, msg_class: type | None = None
) -> Any:
    """A CameraInfo (plain dict, or `msg_class` instance) with k, p = [K|0], r = I, d, width, height."""
    K = np.asarray(camera.K, dtype=np.float64).reshape(3, 3)
    P = np.zeros((3, 4))
    P[:, :3] = K
    D = np.asarray(camera.D, dtype=np.float64).reshape(-1)
    plain = {
        "header": header_to_msg(stamp, frame_id),
        "height": int(camera.height),
        "width": int(camera.width),
        "distortion_model": camera.distortion_model if D.size else (camera.distortion_model or "plumb_bob"),
        "d": D.tolist(),
        "k": K.reshape(-1).tolist(),
        "r": np.eye(3).reshape(-1).tolist(),
        "p": P.reshape(-1).tolist(),
        "binning_x": 0,
        "binning_y": 0,
        "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
    }
    return fill_message(msg_class, plain) if msg_class is not None else plain
