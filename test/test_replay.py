"""replay_bag end to end on a shared bag (real pipeline, small budget), and one-line failures on bad bags."""
from __future__ import annotations

from shared_paths import SHARED_BAGS as SHARED_BAGS_DIR

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from poseprobe_ros.bagio import BagWriter, iter_decoded_messages, read_capture_bag
from poseprobe_ros.core.types import Stamp

REPO = Path(__file__).resolve().parents[1]
BAG = SHARED_BAGS_DIR / "synth_box_3view.mcap"
if not BAG.exists():
    BAG = REPO / "bags" / "synth_can_3view.mcap"


def run_replay(*args: str, timeout: float = 400) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO), HF_HUB_OFFLINE="1")
    return subprocess.run(
        [sys.executable, "-m", "poseprobe_ros.replay", *args], cwd=REPO, env=env, capture_output=True, text=True,
        timeout=timeout,
    )


@pytest.fixture(scope="module")
def replayed(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("replay") / "out"
    done = run_replay(str(BAG), "--out", str(out), "--max-refine-steps", "2", "--render-scale", "0.25", "--no-progress")
    assert done.returncode == 0, done.stderr[-3000:]
    return out


def test_results_folder_complete_with_exact_stamps(replayed):
    truth = read_capture_bag(BAG)
    stamps = [f.stamp.to_tum() for f in truth.frames]
    lines = (replayed / "poses_tum.txt").read_text().splitlines()
    assert [line.split()[0] for line in lines] == stamps  # written from the integers, in keyframe order
    assert all(len(line.split()) == 8 for line in lines)
    metrics = json.loads((replayed / "metrics.json").read_text())
    assert metrics["n_registered"] == len(stamps)
    for view in metrics["views"]:  # what each confidence came from, for diagnosing a confidently wrong view
        assert view["trust"]["views"] == len(stamps) and 0.97 <= view["trust"]["hull_coverage"] <= 1.0, view
        assert 0.0 <= view["trust"]["tangency_deg"] < 3.0, view  # a reported view fits the others' silhouettes
    assert metrics["pose_errors"]["n_evaluated"] == len(stamps)  # ground truth reached the evaluation
    assert metrics["session"]["refine_steps"] == 2
    assert set(metrics["latency_s"]["first_pose"]) == set(stamps)
    assert (replayed / "probe_mesh.ply").read_bytes().startswith(b"ply")
    renders = sorted(p.name for p in (replayed / "renders").iterdir())
    for i, s in enumerate(stamps):
        assert f"keyframe_{i:02d}_{s}_rgb.png" in renders and f"keyframe_{i:02d}_{s}_depth.png" in renders
    assert sum(name.startswith("eval_") and name.endswith("_rgb.png") for name in renders) == len(
        truth.ground_truth.eval_views
    )
    import numpy as np

    # Held-out poses mapped into the probe frame by the training Sim(3): the probe is in view.
    depths = [np.load(replayed / "renders" / n) for n in renders if n.startswith("eval_") and n.endswith(".npy")]
    assert depths and all((d > 0).mean() > 0.01 for d in depths)


def test_output_mcap_readable_by_rosbags_and_mcap_ros2(replayed):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    bag = replayed / "output.mcap"
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        poses = [
            reader.deserialize(raw, c.msgtype)
            for c, _, raw in reader.messages()
            if c.topic == "/probe_node/camera_pose"
        ]
    assert topics["/probe_node/camera_pose"] == "geometry_msgs/msg/PoseStamped"
    for name in ("/probe_node/keyframe_poses", "/probe_node/rendered/image", "/probe_node/rendered/depth",
                 "/probe_node/rendered/camera_info", "/probe_node/probe_marker", "/diagnostics"):
        assert name in topics, name
    truth = {f.stamp for f in read_capture_bag(BAG).frames}
    assert {Stamp(p.header.stamp.sec, p.header.stamp.nanosec) for p in poses} == truth
    assert all(p.header.frame_id == "probe" for p in poses)

    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(bag, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        images = [m for _, c, _, m in reader.iter_decoded_messages(topics=["/probe_node/rendered/image"])]
    assert images and images[-1].encoding == "rgb8" and len(images[-1].data) == images[-1].height * images[-1].step


def test_missing_bag_one_line_nonzero(tmp_path):
    done = run_replay(str(tmp_path / "nope.mcap"), "--out", str(tmp_path / "o"), "--no-progress")
    assert done.returncode != 0
    assert len(done.stderr.strip().splitlines()) == 1 and "nope.mcap" in done.stderr


def test_garbage_bag_one_line_nonzero(tmp_path):
    bad = tmp_path / "garbage.mcap"
    bad.write_bytes(b"this is not an mcap file" * 10)
    done = run_replay(str(bad), "--out", str(tmp_path / "o"), "--no-progress")
    assert done.returncode != 0
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr


def test_wrong_encoding_names_topic_stamp_and_expectation(tmp_path):
    bad = tmp_path / "yuv.mcap"
    with BagWriter(bad) as writer:
        for m in iter_decoded_messages(BAG, topics={"/camera/image_raw", "/probe/mask", "/camera/camera_info"}):
            from msg_conventions.fields import to_plain

            plain = to_plain(m.message)
            if m.topic == "/camera/image_raw":
                plain["encoding"] = "yuv422"
            writer.write(m.topic, m.msgtype, plain, m.log_time_ns)
    done = run_replay(str(bad), "--out", str(tmp_path / "o"), "--no-progress")
    assert done.returncode == 2, done.stderr
    line = done.stderr.strip()
    assert len(line.splitlines()) == 1
    first = read_capture_bag(BAG).frames[0].stamp.to_tum()
    assert "/camera/image_raw" in line and first in line and "yuv422" in line and "expected" in line


def test_refused_capture_saves_every_reason_and_exits_nonzero(tmp_path):
    """Two views cannot vouch for each other: both are held back, and the results folder still says why per view."""
    two = tmp_path / "two_views.mcap"
    stamps = [f.stamp for f in read_capture_bag(BAG).frames[:2]]
    with BagWriter(two) as writer:
        for m in iter_decoded_messages(BAG, topics={"/camera/image_raw", "/probe/mask", "/camera/camera_info"}):
            from msg_conventions.fields import to_plain

            plain = to_plain(m.message)
            stamp = Stamp(plain["header"]["stamp"]["sec"], plain["header"]["stamp"]["nanosec"])
            if m.topic == "/camera/camera_info" or stamp in stamps:
                writer.write(m.topic, m.msgtype, plain, m.log_time_ns)
    out = tmp_path / "o"
    done = run_replay(str(two), "--out", str(out), "--max-refine-steps", "2", "--render-scale", "0.25", "--no-progress")
    assert done.returncode != 0 and len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert "no keyframe could be registered" in done.stderr and "metrics.json" in done.stderr
    views = json.loads((out / "metrics.json").read_text())["views"]
    assert len(views) == 2 and not any(v["registered"] for v in views)
    assert all(v["reason"] for v in views)
    assert any("cannot vouch" in v["reason"] for v in views), [v["reason"] for v in views]
    assert (out / "poses_tum.txt").read_text().strip() == ""


def test_scene_stage_fills_renders_and_metrics(tmp_path):
    """--scene-budget-s: the scene model trains on the estimated poses (the opt-ins on: joint training with the
    learned object branch, probe depth prior); renders/ and metrics.json carry it."""
    out = tmp_path / "scene"
    done = run_replay(str(BAG), "--out", str(out), "--max-refine-steps", "2", "--scene-budget-s", "20",
                      "--scene-downscale", "8", "--scene-joint", "--scene-probe-depth", "--no-progress",
                      "--set", "scene_eval_pose_steps=10")
    assert done.returncode == 0, done.stderr[-3000:]
    metrics = json.loads((out / "metrics.json").read_text())
    scene = metrics["scene"]
    assert scene["train_steps"] > 0 and scene["resolution"][0] == read_capture_bag(BAG).frames[0].camera.width // 8
    # the joint pose refinement ran (opt-in) and reports the poses it ends with; the pipeline's stay in poses_tum
    assert scene["poses_refined"] is True and len(scene["T_probe_camera"]) == len(scene["pose_change_deg"])
    assert "object/total" in scene["final_losses"] and len(scene["joint_object"]["view_ids"]) == len(scene["T_probe_camera"])
    assert metrics["stage_times_s"]["scene"] > 0
    assert "probe depth added on" in scene["matches"]  # --scene-probe-depth reached the stage (opt-in)
    truth = read_capture_bag(BAG)
    if truth.ground_truth.eval_views:
        nv = scene["novel_view"]
        assert len(nv["per_view"]) == len(truth.ground_truth.eval_views) and nv["test_time_steps"] == 10
        assert 0 < nv["with_refinement"]["psnr"] < 60 and 0 < nv["with_refinement"]["ssim"] <= 1
        assert nv["with_refinement"]["lpips"] is not None or nv["lpips_reason"]  # a value or the reason why not
    import numpy as np

    w = truth.frames[0].camera.width // 8
    depth = np.load(next((out / "renders").glob("keyframe_00_*_depth.npy")))
    assert depth.shape[1] == w  # the scene model's render, not the full-size probe render
    assert "held-out views" in done.stdout and "scene model" in done.stdout
