"""Bad input over the wire: each kind is reported on /diagnostics, the keyframe survives, memory stays bounded, SIGINT exits 0."""
from __future__ import annotations

import signal

import pytest

rclpy = pytest.importorskip("rclpy")

import rosutil  # noqa: E402

RSS_GROWTH_BOUND_MB = 1500.0  # pairing buffer (160 MiB) + queue (2 frames) + DDS/executor copies of 25 MB images


def test_bad_input_reported_node_survives_bounded_memory_sigint(dds, tmp_path):
    env, node, executor = dds
    diagnostics = rosutil.LatestDiagnostics(node)
    node_log = tmp_path / "node.log"
    proc = rosutil.start_node(
        env, node_log, "keyframe_mode:=stream", "max_refine_steps:=0", "diagnostics_period_s:=0.5",
        # The good frame must not be lost to a dropped UDP fragment on a loaded box: reliable inputs (explicitly,
        # whatever the publisher offers).
        "qos_overrides./camera/image_raw.subscription.reliability:=reliable",
        "qos_overrides./probe/mask.subscription.reliability:=reliable",
    )
    try:
        assert rosutil.spin_until(executor, lambda: diagnostics.get("state"), 60), rosutil.tail(node_log)
        pub_log = tmp_path / "publisher.log"
        pub = rosutil.start(
            rosutil.python_cmd(rosutil.FIXTURES / "bad_input_publisher.py", str(rosutil.SHARED_BAGS / "synth_box_3view.mcap")),
            env, pub_log,
        )
        # The good frame becomes a keyframe first.
        assert rosutil.spin_until(executor, lambda: diagnostics.get("keyframes") == "1", 90), rosutil.tail(node_log)
        baseline_rss, _ = rosutil.rss_mb(proc.pid)
        peak = baseline_rss
        while pub.poll() is None:
            executor.spin_once(timeout_sec=0.05)
            peak = max(peak, rosutil.rss_mb(proc.pid)[0])
        assert pub.returncode == 0, rosutil.tail(pub_log)
        rosutil.spin_until(executor, lambda: False, 1.5)  # last diagnostics
        assert proc.poll() is None, rosutil.tail(node_log)
        _, hwm = rosutil.rss_mb(proc.pid)
        values = diagnostics.snapshot()
        for kind in ("missing_camera_info", "wrong_encoding", "size_mismatch", "mask_without_image", "bad_camera_info"):
            assert int(values[f"bad_input_{kind}"]) >= 1, (kind, values)
        # arm poses: NaN, out-of-order and frame-less ones refused and counted; the good one kept
        assert int(values["arm_poses_received"]) == 4 and int(values["bad_input_bad_arm_pose"]) == 3, values
        # The 4K frames arrived and were judged or dropped by the bounded buffers, never kept.
        handled = int(values["frames_paired"]) + int(values["dropped_unpaired"]) + int(values["bad_input_probe_not_visible"])
        assert handled >= 3, (values, rosutil.tail(pub_log))
        assert values["keyframes"] == "1" and values["state"] != "error", values
        assert peak - baseline_rss < RSS_GROWTH_BOUND_MB and hwm - baseline_rss < RSS_GROWTH_BOUND_MB, (baseline_rss, peak, hwm)
        print(f"RSS baseline {baseline_rss:.0f} MiB, peak during flood {peak:.0f} MiB, VmHWM {hwm:.0f} MiB; "
              f"{rosutil.tail(pub_log, 3)}")
    finally:
        code = rosutil.stop(proc, signal.SIGINT, timeout=60)
    log = node_log.read_text()
    assert code == 0, log[-3000:]
    assert "worker stopped and joined" in log
    assert "wrong_encoding" not in log or "yuv422" in log  # the log line names the encoding
