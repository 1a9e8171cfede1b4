"""/tf_static of the arm calibration as plain dicts: flange -> camera (X), base -> probe (T_base_probe), no rclpy."""
from __future__ import annotations

import numpy as np
import pytest

from msg_conventions.pose import matrix_from_pose, transform_stamped_from_matrix
from poseprobe_ros.core.arm import ArmCalibration
from poseprobe_ros.core.geometry.quaternion import pose_to_matrix
from poseprobe_ros.core.types import Stamp
from poseprobe_ros.publishing import OUTPUT_TOPICS, MessageOutputs, tf_static_msg

STAMP = Stamp(1_700_000_000, 42)
X = pose_to_matrix([0.01, -0.02, 0.08], [0.5, -0.5, 0.5, 0.5])  # T_flange_camera
T_BASE_PROBE = pose_to_matrix([0.6, 0.1, 0.02], [0.0, 0.0, 0.38268343, 0.92387953])


def calibration(ok: bool = True) -> ArmCalibration:
    return ArmCalibration(ok=ok, reason="" if ok else "too few views", base_frame="base_link", X=X,
                          T_base_probe=T_BASE_PROBE, T_base_camera={0: np.eye(4)})


def matrix_of(transform_stamped: dict) -> np.ndarray:
    tf = transform_stamped["transform"]
    return matrix_from_pose({"position": tf["translation"], "orientation": tf["rotation"]})


def test_transform_stamped_parent_child_and_values():
    msg = transform_stamped_from_matrix(X, STAMP, "tool0", "camera_optical_frame")
    assert msg["header"] == {"stamp": {"sec": STAMP.sec, "nanosec": STAMP.nanosec}, "frame_id": "tool0"}
    assert msg["child_frame_id"] == "camera_optical_frame"
    assert msg["transform"]["rotation"]["w"] >= 0.0
    np.testing.assert_allclose(matrix_of(msg), X, atol=1e-12)


def test_tf_static_msg_has_flange_camera_and_base_probe():
    msg = tf_static_msg(calibration(), STAMP, "tool0", "camera_optical_frame", "probe")
    pairs = [(t["header"]["frame_id"], t["child_frame_id"]) for t in msg["transforms"]]
    assert pairs == [("tool0", "camera_optical_frame"), ("base_link", "probe")]
    np.testing.assert_allclose(matrix_of(msg["transforms"][0]), X, atol=1e-12)
    np.testing.assert_allclose(matrix_of(msg["transforms"][1]), T_BASE_PROBE, atol=1e-12)


@pytest.mark.parametrize("camera_frame", ["", "tool0"])
def test_tf_static_msg_leaves_out_empty_and_self_transforms(camera_frame):
    msg = tf_static_msg(calibration(), STAMP, "tool0", camera_frame, "probe")
    assert [t["child_frame_id"] for t in msg["transforms"]] == ["probe"]


def test_tf_static_topic_is_latched_like_static_broadcaster():
    spec = OUTPUT_TOPICS["tf_static"]
    assert (spec.name, spec.msgtype) == ("/tf_static", "tf2_msgs/msg/TFMessage")
    assert (spec.qos.reliability, spec.qos.durability, spec.qos.history, spec.qos.depth) == (
        "reliable", "transient_local", "keep_last", 1)


@pytest.mark.parametrize("tf_static", [True, False])
def test_publish_arm_emits_tf_static_only_when_enabled(tf_static):
    out: list[tuple[str, dict]] = []
    sink = MessageOutputs(lambda k, m: out.append((k, m)), probe_frame="probe", tf_static=tf_static)
    sink.publish_arm(calibration(ok=False), [STAMP], "tool0", "cam")
    assert out == []
    sink.publish_arm(calibration(), [Stamp(1, 0), STAMP], "tool0", "cam")
    keys = [k for k, _ in out]
    assert keys == ["hand_eye", "probe_pose", "keyframe_poses_base"] + (["tf_static"] if tf_static else [])
    if tf_static:
        tfs = out[-1][1]["transforms"]
        assert [(t["header"]["frame_id"], t["child_frame_id"]) for t in tfs] == [("tool0", "cam"), ("base_link", "probe")]
        assert all(t["header"]["stamp"] == {"sec": STAMP.sec, "nanosec": STAMP.nanosec} for t in tfs)


def test_session_publishes_the_arm_answer_with_the_images_frame_id():
    from types import SimpleNamespace

    from poseprobe_ros.session.publisher import OutputPublisher

    calls = []
    outputs = SimpleNamespace(publish_arm=lambda *args: calls.append(args))
    keyframes = [SimpleNamespace(frame=SimpleNamespace(stamp=Stamp(k, 0), frame_id="cam_optical")) for k in (1, 2)]
    publisher = OutputPublisher(lambda: SimpleNamespace(flange_frame="tool0"), outputs,
                                SimpleNamespace(keyframes=keyframes), None, None, lambda: None,
                                SimpleNamespace(update=lambda pipeline: calibration()))
    publisher.arm_cell()
    (cal, stamps, flange, camera), = calls
    assert cal.ok and stamps == [Stamp(1, 0), Stamp(2, 0)] and (flange, camera) == ("tool0", "cam_optical")
