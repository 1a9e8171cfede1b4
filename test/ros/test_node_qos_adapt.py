"""The node's input QoS in-process (no pipeline): a best-effort publisher is taken best effort, an explicit
qos_overrides reliability wins without waiting, and camera_info without images names the cause on the status."""
from __future__ import annotations

import time
from types import SimpleNamespace

import pytest

rclpy = pytest.importorskip("rclpy")

import rosutil  # noqa: E402

IMAGE, MASK, INFO = "/qos_adapt/image", "/qos_adapt/mask", "/qos_adapt/camera_info"


def test_best_effort_adopted_override_wins_and_missing_images_named(dds):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import CameraInfo, Image

    from msg_conventions.qos import LATCHED, to_rclpy
    from poseprobe_ros.node import ProbeNode

    _, listener, listener_executor = dds
    image_pub = listener.create_publisher(Image, IMAGE, qos_profile_sensor_data)  # a best-effort camera driver
    info_pub = listener.create_publisher(CameraInfo, INFO, to_rclpy(LATCHED))
    info_pub.publish(CameraInfo(width=4, height=3, k=[1.0, 0.0, 2.0, 0.0, 1.0, 1.5, 0.0, 0.0, 1.0]))
    context = rclpy.Context()
    rclpy.init(context=context, args=["--ros-args", "-r", f"image:={IMAGE}", "-r", f"probe_mask:={MASK}",
                                      "-r", f"camera_info:={INFO}",
                                      "-p", f"qos_overrides.{MASK}.subscription.reliability:=reliable"])
    node = ProbeNode(pipeline_factory=lambda config: SimpleNamespace(), context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        # the override: subscribed at once, reliable, though no mask publisher exists
        assert node._subs.reliability[MASK] == "reliable"
        assert node.get_parameter(f"qos_overrides.{MASK}.subscription.reliability").value == "reliable"

        def adopted():
            listener_executor.spin_once(timeout_sec=0.0)
            return node._subs.reliability.get(IMAGE) == "best_effort" and node.session.status().counters[
                "camera_infos_received"] > 0

        assert rosutil.spin_until(executor, adopted, 20), node._subs.reliability
        node.session.watch_inputs(node._subs.hint, now=time.monotonic() + 6.0)
        stall = node.session.status().input_stall
        assert stall.startswith(f"camera_info received on {INFO} but no image on {IMAGE} for "), stall
        assert "1 publisher offers best_effort/volatile; subscribed best_effort (a large image" in stall, stall
        assert f"but no mask on {MASK}" in stall and "no publisher discovered; subscribed reliable" in stall, stall
        assert node.session.status().level == 1
    finally:
        node.shutdown(10.0)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
