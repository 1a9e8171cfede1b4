"""BagWriter's CDR against rclpy's own serialisation (no node is started)."""
from __future__ import annotations

import numpy as np
import pytest

serialization = pytest.importorskip("rclpy.serialization")
sensor_msgs = pytest.importorskip("sensor_msgs.msg")
geometry_msgs = pytest.importorskip("geometry_msgs.msg")
diagnostic_msgs = pytest.importorskip("diagnostic_msgs.msg")
visualization_msgs = pytest.importorskip("visualization_msgs.msg")

from msg_conventions.camera_info import camera_info_from_intrinsics, intrinsics_from_camera_info  # noqa: E402
from msg_conventions.fields import fill_message, to_plain  # noqa: E402
from msg_conventions.image import image_from_array, image_to_array  # noqa: E402
from msg_conventions.pose import matrices_from_pose_array, pose_array_from_matrices  # noqa: E402
from poseprobe_ros.bagio import BagWriter, read_raw_bag  # noqa: E402
from poseprobe_ros.bagio.source import message_decoder  # noqa: E402
from poseprobe_ros.core.geometry.quaternion import pose_to_matrix  # noqa: E402
from poseprobe_ros.core.types import CameraIntrinsics, Stamp  # noqa: E402

STAMP = Stamp(1_700_000_123, 5)
CAMERA = CameraIntrinsics(K=np.array([[300.0, 0.2, 20.5], [0, 310.0, 14.5], [0, 0, 1]]), width=40, height=30, D=np.array([0.1, -0.05, 0.001, 0.002, 0.01]))


def image_cases():
    rng = np.random.default_rng(4)
    yield image_from_array(rng.integers(0, 256, (30, 40, 3), dtype=np.uint8), "bgr8", STAMP, "cam", step=125)
    yield image_from_array(rng.integers(0, 65536, (7, 9), dtype=np.uint16), "16UC1", STAMP, "cam", is_bigendian=True)
    yield image_from_array(rng.normal(size=(5, 6)).astype(np.float32), "32FC1", STAMP, "cam", step=30)


@pytest.fixture
def writer(tmp_path):
    with BagWriter(tmp_path / "x.mcap") as bag:
        yield bag


@pytest.mark.parametrize("plain", list(image_cases()), ids=["bgr8-padded", "16UC1-bigendian", "32FC1-padded"])
def test_image_cdr_both_ways(writer, plain):
    ours = writer.encode("sensor_msgs/msg/Image", plain)
    theirs = serialization.deserialize_message(ours, sensor_msgs.Image)
    np.testing.assert_array_equal(image_to_array(theirs), image_to_array(plain))
    assert (theirs.step, theirs.is_bigendian, theirs.encoding) == (plain["step"], plain["is_bigendian"], plain["encoding"])
    assert (theirs.header.stamp.sec, theirs.header.stamp.nanosec) == (STAMP.sec, STAMP.nanosec)
    rclpy_msg = fill_message(sensor_msgs.Image, plain)
    rclpy_bytes = serialization.serialize_message(rclpy_msg)
    assert len(rclpy_bytes) == len(ours)  # same layout; padding bytes may differ in content
    assert writer.encode("sensor_msgs/msg/Image", rclpy_msg) == ours  # an rclpy instance encodes like its plain dict


def test_camera_info_cdr_both_ways(writer):
    plain = camera_info_from_intrinsics(CAMERA, STAMP, "cam")
    theirs = serialization.deserialize_message(writer.encode("sensor_msgs/msg/CameraInfo", plain), sensor_msgs.CameraInfo)
    got = intrinsics_from_camera_info(theirs)
    np.testing.assert_array_equal(got.K, CAMERA.K)
    np.testing.assert_array_equal(got.D, CAMERA.D)
    np.testing.assert_array_equal(np.asarray(theirs.p).reshape(3, 4)[:, :3], CAMERA.K)


def test_rclpy_bytes_decode_with_our_reader(tmp_path):
    T = [pose_to_matrix([1.0, 2.0, 3.0], [0.1, 0.2, 0.3, 0.9]), np.eye(4)]
    msgs = {
        "/pa": ("geometry_msgs/msg/PoseArray", pose_array_from_matrices(T, STAMP, "probe", msg_class=geometry_msgs.PoseArray)),
        "/ci": ("sensor_msgs/msg/CameraInfo", camera_info_from_intrinsics(CAMERA, STAMP, "cam", msg_class=sensor_msgs.CameraInfo)),
        "/diag": ("diagnostic_msgs/msg/DiagnosticArray", fill_message(diagnostic_msgs.DiagnosticArray, {"status": [{"level": 2, "name": "n", "values": [{"key": "k", "value": "v"}]}]})),
        "/marker": ("visualization_msgs/msg/Marker", fill_message(visualization_msgs.Marker, {"ns": "probe", "id": 7, "points": [{"x": 1.0}]})),
    }
    with BagWriter(tmp_path / "r.mcap") as bag:
        for i, (topic, (msgtype, msg)) in enumerate(msgs.items()):
            bag.write(topic, msgtype, serialization.serialize_message(msg), log_time_ns=i)
    raw = read_raw_bag(tmp_path / "r.mcap")
    decode = message_decoder(raw)
    got = {m.topic: decode(m) for m in raw.messages}
    for a, b in zip(matrices_from_pose_array(got["/pa"]), T):
        np.testing.assert_allclose(a, b, atol=1e-12)
    np.testing.assert_array_equal(intrinsics_from_camera_info(got["/ci"]).K, CAMERA.K)
    assert got["/diag"].status[0].level == 2 and got["/diag"].status[0].values[0].value == "v"
    assert got["/marker"].id == 7 and got["/marker"].points[0].x == 1.0
    assert to_plain(msgs["/diag"][1])["status"][0]["level"] == 2
