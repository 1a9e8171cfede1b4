"""The node's /tf_static in-process (no pipeline): a late transient-local subscriber gets flange -> camera and
base -> probe from the node's arm publication; without tf2_msgs the node starts with /tf_static off."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

import rosutil  # noqa: E402
from poseprobe_ros.core.arm import ArmCalibration  # noqa: E402
from poseprobe_ros.core.geometry.quaternion import pose_to_matrix  # noqa: E402
from poseprobe_ros.core.types import Stamp  # noqa: E402

STAMP = Stamp(1_700_000_000, 500)
X = pose_to_matrix([0.01, -0.02, 0.08], [0.5, -0.5, 0.5, 0.5])  # T_flange_camera
T_BASE_PROBE = pose_to_matrix([0.6, 0.1, 0.02], [0.0, 0.0, 0.38268343, 0.92387953])


def _start_node(monkeypatch=None, tf_off_reason: str = ""):
    """An in-process ProbeNode on a fake pipeline (its own context and executor)."""
    from rclpy.executors import SingleThreadedExecutor

    import poseprobe_ros.node as node_module

    if tf_off_reason:
        monkeypatch.setattr(node_module, "tf_message_class", lambda: (None, tf_off_reason))
    context = rclpy.Context()
    rclpy.init(context=context, args=["--ros-args", "-p", "flange_frame:=tool0", "-p", "probe_frame:=probe"])
    node = node_module.ProbeNode(pipeline_factory=lambda config: SimpleNamespace(), context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    return node, executor, context


def _stop(node, executor, context) -> None:
    node.shutdown(10.0)
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown(context=context)


def _matrix(transform) -> np.ndarray:
    t, q = transform.translation, transform.rotation
    return pose_to_matrix([t.x, t.y, t.z], [q.x, q.y, q.z, q.w])


def test_late_transient_local_subscriber_gets_both_static_transforms(dds):
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from poseprobe_ros.node import tf_message_class

    TFMessage, why = tf_message_class()
    if TFMessage is None:
        pytest.skip(f"{why} (the build needs cmake and a C/C++ compiler)")

    _, listener, listener_executor = dds
    node, executor, context = _start_node()
    try:
        assert node._outputs.tf_static and "tf_static" in node._output_pubs
        calibration = ArmCalibration(ok=True, reason="", base_frame="base_link", X=X, T_base_probe=T_BASE_PROBE,
                                     T_base_camera={0: np.eye(4)})
        node._outputs.publish_arm(calibration, [STAMP], "tool0", "camera_optical_frame")
        # subscribed after the publication, with tf2_ros TransformListener's static QoS
        got: list = []
        qos = QoSProfile(depth=100, durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE)
        listener.create_subscription(TFMessage, "/tf_static", got.append, qos)

        def arrived():
            executor.spin_once(timeout_sec=0.0)
            return bool(got)

        assert rosutil.spin_until(listener_executor, arrived, 20), "no /tf_static message arrived"
        transforms = {(t.header.frame_id, t.child_frame_id): t for t in got[-1].transforms}
        assert set(transforms) == {("tool0", "camera_optical_frame"), ("base_link", "probe")}
        for key, T in ((("tool0", "camera_optical_frame"), X), (("base_link", "probe"), T_BASE_PROBE)):
            stamp = transforms[key].header.stamp
            assert (stamp.sec, stamp.nanosec) == (STAMP.sec, STAMP.nanosec)
            np.testing.assert_allclose(_matrix(transforms[key].transform), T, atol=1e-9)
    finally:
        _stop(node, executor, context)


def test_without_tf2_msgs_the_node_starts_with_tf_static_off(dds, monkeypatch):
    node, executor, context = _start_node(monkeypatch, tf_off_reason="tf2_msgs does not import (test)")
    try:
        assert not node._outputs.tf_static and "tf_static" not in node._output_pubs
        assert {"hand_eye", "probe_pose"} <= set(node._output_pubs)
    finally:
        _stop(node, executor, context)
