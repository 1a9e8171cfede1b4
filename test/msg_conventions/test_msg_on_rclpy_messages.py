"""The converters read real rclpy messages and the builders fill real rclpy classes."""
from __future__ import annotations

import array

import numpy as np
import pytest

sensor_msgs = pytest.importorskip("sensor_msgs.msg")
geometry_msgs = pytest.importorskip("geometry_msgs.msg")

from msg_conventions.camera_info import camera_info_from_intrinsics, intrinsics_from_camera_info  # noqa: E402
from msg_conventions.image import image_from_array, image_to_array, image_to_rgb8  # noqa: E402
from msg_conventions.pose import matrices_from_pose_array, matrix_from_pose_stamped, pose_array_from_matrices, pose_stamped_from_matrix  # noqa: E402
from msg_conventions.stamp import header_stamp, stamp_to_msg  # noqa: E402
from poseprobe_ros.core.geometry.quaternion import pose_to_matrix  # noqa: E402
from poseprobe_ros.core.types import CameraIntrinsics, Stamp  # noqa: E402

STAMP = Stamp(1_700_000_000, 42)


def test_image_fill_and_read():
    rgb = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    msg = image_from_array(rgb[:, :, ::-1], "bgr8", STAMP, "cam", msg_class=sensor_msgs.Image, step=12)
    assert isinstance(msg, sensor_msgs.Image) and isinstance(msg.data, array.array)
    assert header_stamp(msg) == STAMP and msg.header.frame_id == "cam"
    np.testing.assert_array_equal(image_to_rgb8(msg), rgb)
    depth = image_from_array(np.array([[1, 65535]], np.uint16), "16UC1", STAMP, "cam", msg_class=sensor_msgs.Image, is_bigendian=True)
    assert image_to_array(depth).tolist() == [[1, 65535]]


def test_camera_info_fill_and_read():
    camera = CameraIntrinsics(K=np.array([[200.0, 0, 10], [0, 210.0, 8], [0, 0, 1]]), width=20, height=16, D=np.arange(5) * 0.1)
    msg = camera_info_from_intrinsics(camera, STAMP, "cam", msg_class=sensor_msgs.CameraInfo)
    assert isinstance(msg, sensor_msgs.CameraInfo) and msg.distortion_model == "plumb_bob"
    back = intrinsics_from_camera_info(msg)
    np.testing.assert_array_equal(back.K, camera.K)
    np.testing.assert_array_equal(back.D, camera.D)


def test_pose_fill_and_read():
    T = pose_to_matrix([1.0, -2.0, 0.5], [0.2, 0.1, -0.3, 0.9])
    msg = pose_stamped_from_matrix(T, STAMP, "world", msg_class=geometry_msgs.PoseStamped)
    stamp, frame_id, back = matrix_from_pose_stamped(msg)
    assert (stamp, frame_id) == (STAMP, "world")
    np.testing.assert_allclose(back, T, atol=1e-12)
    arr = pose_array_from_matrices([T, np.eye(4)], STAMP, "probe", msg_class=geometry_msgs.PoseArray)
    assert isinstance(arr.poses[0], geometry_msgs.Pose)
    np.testing.assert_allclose(matrices_from_pose_array(arr)[0], T, atol=1e-12)


def test_time_fill():
    builtin = pytest.importorskip("builtin_interfaces.msg")
    t = stamp_to_msg(STAMP, msg_class=builtin.Time)
    assert (t.sec, t.nanosec) == (STAMP.sec, STAMP.nanosec)
