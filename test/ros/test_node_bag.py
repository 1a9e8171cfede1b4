"""probe_node over DDS (loopback UDPv4): a bag publisher process -> the node process -> this test's subscriber.

Checks content, not only arrival: stamps and frame_id of every pose, accuracy against the
bag's ground truth after Sim(3) alignment, render sizes and encodings, and a clean SIGTERM.
"""
from __future__ import annotations

import signal
import threading
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

import rosutil  # noqa: E402
from poseprobe_ros.bagio import read_capture_bag  # noqa: E402
from poseprobe_ros.core.evaluation import evaluate_poses  # noqa: E402
from poseprobe_ros.core.init.trust import TrustConfig  # noqa: E402
from poseprobe_ros.core.types import Stamp  # noqa: E402

BAG = rosutil.SHARED_BAGS / "synth_box_arm3.mcap"  # synth_box_3view with the arm's flange poses (exact stamps)
ARM_TRUTH = rosutil.SHARED_BAGS / "synth_box_arm3_arm.json"
ARM_TOL_DEG, ARM_TOL_MM = 2.0, 20.0  # plumbing and frames here (few refinement steps); accuracy: test_replay_arm.py
FIRST_POSE_BOUND_S = 120.0  # from the mask that makes a keyframe confirmable to its first pose (2-core box, loaded)
ROT_TOL_DEG = 10.0  # catches convention errors (an inverted or transposed pose is off by tens of degrees); accuracy itself is the pipeline tests' job
REFINE_STEPS = 4


class Listener:
    """The test's subscriber: records every output of the node with its arrival (steady clock)."""

    def __init__(self, node):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseArray, PoseStamped
        from sensor_msgs.msg import CameraInfo, Image
        from visualization_msgs.msg import Marker

        from msg_conventions.qos import LATCHED, RELIABLE, RESULTS, to_rclpy

        self.lock = threading.Lock()
        self.poses, self.arrays, self.images, self.depths, self.infos, self.markers, self.diags = [], [], [], [], [], [], []
        sub = node.create_subscription
        sub(PoseStamped, "/probe_node/camera_pose", lambda m: self._add(self.poses, m), to_rclpy(RESULTS))
        sub(PoseArray, "/probe_node/keyframe_poses", lambda m: self._add(self.arrays, m), to_rclpy(LATCHED))
        sub(Image, "/probe_node/rendered/image", lambda m: self._add(self.images, m), to_rclpy(RELIABLE))
        sub(Image, "/probe_node/rendered/depth", lambda m: self._add(self.depths, m), to_rclpy(RELIABLE))
        sub(CameraInfo, "/probe_node/rendered/camera_info", lambda m: self._add(self.infos, m), to_rclpy(RELIABLE))
        sub(Marker, "/probe_node/probe_marker", lambda m: self._add(self.markers, m), to_rclpy(LATCHED))
        sub(DiagnosticArray, "/diagnostics", lambda m: self._add(self.diags, m), to_rclpy(RELIABLE))
        self.hand_eye, self.probe_pose = [], []
        sub(PoseStamped, "/probe_node/hand_eye", lambda m: self._add(self.hand_eye, m), to_rclpy(LATCHED))
        sub(PoseStamped, "/probe_node/probe_pose", lambda m: self._add(self.probe_pose, m), to_rclpy(LATCHED))

    def _add(self, store, msg):
        with self.lock:
            store.append((time.monotonic(), msg))

    def last_values(self) -> dict[str, str]:
        with self.lock:
            if not self.diags:
                return {}
            status = self.diags[-1][1].status[0]
        return {kv.key: kv.value for kv in status.values}


def _published_times(log_path) -> dict[tuple[str, str], float]:
    out = {}
    for line in log_path.read_text().splitlines():
        if line.startswith("published "):
            _, topic, stamp, t = line.split()
            out[(topic, stamp)] = float(t.split("=")[1])
    return out


def test_bag_through_node_poses_renders_accuracy_and_sigterm(dds, tmp_path):
    env, node, executor = dds
    listener = Listener(node)
    out_dir = tmp_path / "results"
    node_log = tmp_path / "node.log"
    proc = rosutil.start_node(
        env, node_log, "keyframe_mode:=views", f"max_refine_steps:={REFINE_STEPS}", "refine_chunk_steps:=2",
        "render_period_s:=0.0", "render_scale:=0.25", "save_render_scale:=0.25", f"output_dir:={out_dir}",
        "probe_frame:=probe",
        # Every frame of a views bag is a keyframe: take them reliably (the adaptation would too; this keeps the
        # explicit qos_overrides path, which subscribes at once, covered).
        "qos_overrides./camera/image_raw.subscription.reliability:=reliable",
        "qos_overrides./probe/mask.subscription.reliability:=reliable",
    )
    try:
        assert rosutil.spin_until(executor, lambda: listener.diags, 60), rosutil.tail(node_log)
        pub_log = tmp_path / "publisher.log"
        pub = rosutil.start(
            rosutil.python_cmd(rosutil.FIXTURES / "bag_publisher.py", str(BAG), "--gap", "0.5", "--linger", "2"),
            env, pub_log,
        )
        truth = read_capture_bag(BAG)
        stamps = [f.stamp for f in truth.frames]

        def got_all_first():
            if pub.poll() not in (None, 0) or proc.poll() is not None:
                return True  # a child died: stop waiting, the asserts below say which
            if listener.last_values().get("dropped_unpaired", "0") != "0":
                return True  # an image or mask was lost on the way: fail now
            with listener.lock:
                return {Stamp.from_msg(m.header.stamp) for _, m in listener.poses} >= set(stamps)

        assert rosutil.spin_until(executor, got_all_first, 240), rosutil.tail(node_log) + rosutil.tail(pub_log)
        assert listener.last_values().get("dropped_unpaired", "0") == "0", rosutil.tail(node_log)
        assert pub.wait(60) == 0, rosutil.tail(pub_log)
        assert proc.poll() is None, rosutil.tail(node_log)

        def settled():
            v = listener.last_values()
            return v.get("state") == "idle" and v.get("iteration") == str(REFINE_STEPS)

        assert rosutil.spin_until(executor, settled, 240), rosutil.tail(node_log)
        executor.spin_once(timeout_sec=0.5)

        # Poses: right stamps (exact integers), right frame_id, first one within the bound.
        with listener.lock:
            poses = list(listener.poses)
        assert all(m.header.frame_id == "probe" for _, m in poses)
        assert {Stamp.from_msg(m.header.stamp) for _, m in poses} == set(stamps)
        sent = _published_times(pub_log)
        first_arrival = {}
        for t, m in poses:
            first_arrival.setdefault(Stamp.from_msg(m.header.stamp), t)
        last_arrival = {}
        for t, m in poses:
            last_arrival[Stamp.from_msg(m.header.stamp)] = t
        # a pose is published once trust.min_views keyframes agree: its latency counts from the mask that makes
        # that possible (its own, or the min_views-th keyframe's, whichever is later)
        masks = sorted(sent[("/probe/mask", s.to_tum())] for s in stamps)
        quorum = masks[min(TrustConfig().min_views, len(masks)) - 1]
        for s in stamps:
            ready = max(sent[("/probe/mask", s.to_tum())], quorum)
            assert 0 < first_arrival[s] - ready < FIRST_POSE_BOUND_S, (s, first_arrival[s] - ready)
            print(f"latency {s}: first pose {first_arrival[s] - ready:.2f} s, "
                  f"last refined pose {last_arrival[s] - ready:.2f} s after the mask that made it confirmable")

        # Accuracy of the latest pose per keyframe vs ground truth after Sim(3) alignment.
        from msg_conventions.pose import matrix_from_pose

        latest = {}
        for _, m in poses:
            latest[Stamp.from_msg(m.header.stamp)] = matrix_from_pose(m.pose)
        ev = evaluate_poses([(s, latest[s]) for s in stamps], truth.ground_truth)
        assert ev is not None and ev.n_evaluated == len(stamps)
        assert ev.by_alignment["umeyama"].mean_rot_deg < ROT_TOL_DEG, ev.to_dict()

        # Renders: rgb8 + 32FC1 at render_scale x the keyframe size, with a matching camera_info.
        with listener.lock:
            images, depths, infos = list(listener.images), list(listener.depths), list(listener.infos)
            arrays, markers = list(listener.arrays), list(listener.markers)
        assert images and depths and infos
        frame = truth.frames[-1]
        w, h = round(frame.camera.width * 0.25), round(frame.camera.height * 0.25)
        img, dep, info = images[-1][1], depths[-1][1], infos[-1][1]
        assert (img.encoding, img.width, img.height) == ("rgb8", w, h)
        assert (dep.encoding, dep.width, dep.height) == ("32FC1", w, h)
        assert (info.width, info.height) == (w, h)
        depth = np.frombuffer(bytes(dep.data), dtype=np.float32)
        assert np.isfinite(depth).all() and (depth > 0).any()
        assert len(arrays[-1][1].poses) == len(stamps)
        assert markers and markers[-1][1].type == 11 and len(markers[-1][1].points) % 3 == 0

        # Diagnostics carry the counters and latencies.
        values = listener.last_values()
        assert values["keyframes"] == "3" and values["registered_views"] == "3"
        assert float(values["keyframe_0_first_pose_latency_s"]) > 0

        # Parameters are validated on set; ~/save writes the results folder.
        from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
        from rcl_interfaces.srv import SetParameters
        from std_srvs.srv import Trigger

        def call(client, request, timeout=120.0):
            assert client.wait_for_service(timeout_sec=30)
            future = client.call_async(request)
            assert rosutil.spin_until(executor, future.done, timeout)
            return future.result()

        bad = Parameter(name="keyframe_mode", value=ParameterValue(type=ParameterType.PARAMETER_STRING, string_value="all"))
        reply = call(node.create_client(SetParameters, "/probe_node/set_parameters"), SetParameters.Request(parameters=[bad]))
        assert not reply.results[0].successful and "keyframe_mode" in reply.results[0].reason
        saved = call(node.create_client(Trigger, "/probe_node/save"), Trigger.Request())
        assert saved.success, saved.message
        lines = (out_dir / "poses_tum.txt").read_text().splitlines()
        assert [line.split()[0] for line in lines] == [s.to_tum() for s in stamps]
        assert (out_dir / "metrics.json").is_file() and (out_dir / "probe_mesh.ply").is_file()
        assert len(list((out_dir / "renders").glob("keyframe_*_rgb.png"))) == len(stamps)
        _check_arm_cell(listener, out_dir, stamps, values)

        # ~/train_scene: the scene model trains (tiny budget here) and the next render comes from it.
        def number(name, value, kind=ParameterType.PARAMETER_DOUBLE):
            field = "double_value" if kind == ParameterType.PARAMETER_DOUBLE else "integer_value"
            return Parameter(name=name, value=ParameterValue(type=kind, **{field: value}))

        reply = call(node.create_client(SetParameters, "/probe_node/set_parameters"), SetParameters.Request(
            parameters=[number("scene_budget_s", 15.0), number("scene_downscale", 4, ParameterType.PARAMETER_INTEGER)]))
        assert all(r.successful for r in reply.results), [r.reason for r in reply.results]
        train_client = node.create_client(Trigger, "/probe_node/train_scene")
        assert train_client.wait_for_service(timeout_sec=30)
        training = train_client.call_async(Trigger.Request())
        assert rosutil.spin_until(executor, lambda: listener.last_values().get("scene_model") == "training", 60), \
            rosutil.tail(node_log)
        # While the scene trains the other services answer (the training has a thread and a callback group of
        # its own); a forced keyframe here only arms the next frame.
        armed = call(node.create_client(Trigger, "/probe_node/add_keyframe"), Trigger.Request(), timeout=10.0)
        assert armed.message and not training.done()
        with listener.lock:
            n_images = len(listener.images)
        assert rosutil.spin_until(executor, training.done, 300.0), rosutil.tail(node_log)
        trained = training.result()
        assert trained.success and "scene model trained on 3 keyframes" in trained.message, trained.message
        assert rosutil.spin_until(executor, lambda: listener.last_values().get("scene_model") == "trained", 30)
        assert rosutil.spin_until(executor, lambda: len(listener.images) > n_images, 30), rosutil.tail(node_log)
    finally:
        code = rosutil.stop(proc, signal.SIGTERM, timeout=60)
    log = node_log.read_text()
    assert code == 0, log[-3000:]
    assert "worker stopped and joined" in log


def _check_arm_cell(listener, out_dir, stamps, values) -> None:
    """The arm poses published beside the camera: ~/hand_eye and ~/probe_pose in their frames, the files, the truth."""
    import json

    from msg_conventions.pose import matrix_from_pose
    from scipy.spatial.transform import Rotation

    assert values["arm_poses_received"] == "3" and values["arm_cell"].startswith("calibrated from 3 views"), values
    with listener.lock:
        hand_eye, probe_pose = list(listener.hand_eye), list(listener.probe_pose)
    assert hand_eye and probe_pose
    assert hand_eye[-1][1].header.frame_id == "tool0" and probe_pose[-1][1].header.frame_id == "base_link"
    truth = json.loads(ARM_TRUTH.read_text())
    X, X_true = matrix_from_pose(hand_eye[-1][1].pose), np.array(truth["T_flange_camera"])
    rot = np.degrees(np.linalg.norm(Rotation.from_matrix(X[:3, :3].T @ X_true[:3, :3]).as_rotvec()))
    assert rot < ARM_TOL_DEG and 1000 * np.linalg.norm(X[:3, 3] - X_true[:3, 3]) < ARM_TOL_MM
    saved = json.loads((out_dir / "hand_eye.json").read_text())
    assert saved["base_frame"] == "base_link" and saved["n_views"] == 3
    lines = (out_dir / "poses_base_tum.txt").read_text().splitlines()
    assert [line.split()[0] for line in lines] == [s.to_tum() for s in stamps]
