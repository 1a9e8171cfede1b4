"""CameraInfo <-> CameraIntrinsics: round trips and every refusal."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from msg_conventions.camera_info import camera_info_from_intrinsics, intrinsics_from_camera_info
from poseprobe_ros.core.errors import MessageConversionError
from poseprobe_ros.core.types import CameraIntrinsics, Stamp

STAMP = Stamp(10, 20)
finite = st.floats(-1e4, 1e4, allow_nan=False)


@st.composite
def cameras(draw):
    fx, fy = draw(st.floats(1e-3, 1e5)), draw(st.floats(1e-3, 1e5))
    K = np.array([[fx, draw(finite), draw(finite)], [0.0, fy, draw(finite)], [0.0, 0.0, 1.0]])
    model, n = draw(st.sampled_from([("plumb_bob", 5), ("rational_polynomial", 8), ("plumb_bob", 0), ("", 0)]))
    D = np.array(draw(st.lists(st.floats(-10, 10), min_size=n, max_size=n)), dtype=np.float64)
    return CameraIntrinsics(K=K, width=draw(st.integers(1, 8000)), height=draw(st.integers(1, 8000)), D=D, distortion_model=model)


@settings(max_examples=100, deadline=None)
@given(cameras())
def test_round_trip(camera):
    msg = camera_info_from_intrinsics(camera, STAMP, "cam")
    back = intrinsics_from_camera_info(SimpleNamespace(**msg))
    np.testing.assert_array_equal(back.K, camera.K)
    np.testing.assert_array_equal(back.D, camera.D)
    assert (back.width, back.height) == (camera.width, camera.height)
    assert back.distortion_model == (camera.distortion_model or "plumb_bob")
    np.testing.assert_array_equal(np.reshape(msg["p"], (3, 4)), np.hstack([camera.K, np.zeros((3, 1))]))
    np.testing.assert_array_equal(np.reshape(msg["r"], (3, 3)), np.eye(3))
    assert msg["header"] == {"stamp": {"sec": 10, "nanosec": 20}, "frame_id": "cam"}


def info(**over):
    msg = dict(k=[500.0, 0, 320, 0, 500.0, 240, 0, 0, 1], d=[0.0] * 5, distortion_model="plumb_bob", width=640, height=480)
    msg.update(over)
    return msg


def test_convention_k_layout():
    cam = intrinsics_from_camera_info(info(k=[100.0, 0.5, 30.0, 0, 200.0, 40.0, 0, 0, 1]))
    assert (cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2], cam.K[0, 1]) == (100.0, 200.0, 30.0, 40.0, 0.5)


@pytest.mark.parametrize(
    "over,match",
    [
        (dict(k=[float("nan")] + [0.0] * 3 + [500.0, 240, 0, 0, 1]), r"CameraInfo\.k: non-finite"),
        (dict(k=[0.0] * 9), r"CameraInfo\.k: fx and fy must be positive"),
        (dict(k=[500.0, 0, 320, 0, -1.0, 240, 0, 0, 1]), r"fy=-1\.0"),
        (dict(k=[500.0, 0, 320, 0, 500.0, 240, 0, 0, 2]), r"last row must be \[0, 0, 1\]"),
        (dict(k=[1.0] * 8), r"expected 9 entries"),
        (dict(d=[0.0, float("inf"), 0, 0, 0]), r"CameraInfo\.d: non-finite"),
        (dict(d=[0.0] * 4), r"CameraInfo\.d: plumb_bob needs 5 coefficients, got 4"),
        (dict(distortion_model="rational_polynomial"), r"rational_polynomial needs 8"),
        (dict(distortion_model="equidistant", d=[0.1] * 4), r"CameraInfo\.distortion_model: unsupported 'equidistant'"),
        (dict(width=0), r"CameraInfo\.width/height"),
    ],
)
def test_refusals(over, match):
    with pytest.raises(MessageConversionError, match=match):
        intrinsics_from_camera_info(info(**over))


def test_empty_d_means_no_distortion_whatever_the_model():
    cam = intrinsics_from_camera_info(info(d=[], distortion_model="equidistant"))
    assert cam.D.size == 0 and not cam.has_distortion
