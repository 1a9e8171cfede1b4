"""Default QoS that delivers: a plain reliable publisher (depth 10, volatile; latched camera_info), a node with
no qos_overrides: every image and mask arrives and makes a keyframe, Fast DDS shared memory on and off."""
from __future__ import annotations

import signal
import time

import pytest

rclpy = pytest.importorskip("rclpy")

import rosutil  # noqa: E402

BAG = rosutil.REPO / "bags" / "synth_toy_3view.mcap"  # 3 views of 480x360 rgb8: 518 KB an image
N_VIEWS = 3


def test_reliable_publisher_every_frame_arrives_at_a_default_node(dds_shm_on_off, tmp_path):
    env, node, executor = dds_shm_on_off
    value = rosutil.LatestDiagnostics(node).get
    node_log, pub_log = tmp_path / "node.log", tmp_path / "publisher.log"
    started = time.monotonic()
    # The shipped defaults, no QoS override; views mode makes every paired frame a keyframe (stream mode would
    # judge them). The test ends once they are queued: registering them takes 5-40 s a view on a loaded 2-core box.
    proc = rosutil.start_node(env, node_log, "keyframe_mode:=views", "max_refine_steps:=0")
    try:
        assert rosutil.spin_until(executor, lambda: value("state"), 60), rosutil.tail(node_log)
        pub = rosutil.start(
            rosutil.python_cmd(rosutil.FIXTURES / "bag_publisher.py", str(BAG), "--latched-info", "--gap", "0.3",
                               "--linger", "1"),
            env, pub_log,
        )

        def delivered():  # every pair arrived, or a child died, or something was lost: the asserts say which
            return (value("frames_paired") == str(N_VIEWS) or value("dropped_unpaired") not in ("", "0")
                    or pub.poll() not in (None, 0) or proc.poll() is not None)

        assert rosutil.spin_until(executor, delivered, 45), rosutil.tail(node_log) + rosutil.tail(pub_log)
        assert pub.wait(30) == 0, rosutil.tail(pub_log)
        # every pair arrived and went to the worker as a keyframe: none unpaired, none dropped from the queue
        counters = tuple(value(k) for k in ("frames_paired", "dropped_unpaired", "dropped_keyframes_full",
                                            "dropped_queue_full"))
        assert counters == (str(N_VIEWS), "0", "0", "0"), (counters, rosutil.tail(node_log))
        assert value("input_stall") == ""
        log = node_log.read_text()
        for topic in ("/camera/image_raw", "/probe/mask"):
            assert f"{topic}: 1 publisher offers reliable/volatile; subscribed reliable volatile" in log, log[-3000:]
        assert "/camera/camera_info: 1 publisher offers reliable/transient_local; subscribed reliable transient_local" in log
        print(f"{N_VIEWS} image+mask pairs queued as keyframes {time.monotonic() - started:.1f} s after the node started")
    finally:
        rosutil.stop(proc, signal.SIGINT, timeout=10)  # mid-registration: the worker may not stop at once (killed)
