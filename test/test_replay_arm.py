"""replay_bag on an arm cell: a 50 Hz flange stream beside the bundled box's 3 views, with bad arm messages.

The stream is interpolated to each image stamp; the NaN and the out-of-order poses are refused and
counted, nothing else is lost; the hand-eye, cameras and probe come out in the base frame, in metres.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from msg_conventions.stamp import stamp_from_ns
from msg_conventions.tum import parse_tum
from poseprobe_ros.replay import ReplayOptions, replay
from poseprobe_ros.synth.arm import (ARM_TOPIC, ArmConfig, arm_cell_from_bag, arm_truth, flange_messages,
                                     flange_records, write_arm_bag)

from shared_paths import SHARED_BAGS

SOURCE = SHARED_BAGS / "synth_box_3view.mcap"
# This stream (seed 3) gave X 0.63 deg / 7.1 mm (the closed form alone: 1-1.5 deg); the bounds catch a refinement
# or frame that stops working, the 3-view targets are BENCHMARKS.md's ("Arm cell")
X_DEG, X_MM, CAMERA_MM, PROBE_MM = 1.0, 10.0, 12.0, 15.0


def _bad_records(first_ns: int, last_ns: int) -> list:
    nan_pose = {"header": {"stamp": {"sec": first_ns // 10**9, "nanosec": first_ns % 10**9 + 7}, "frame_id": "base_link"},
                "pose": {"position": {"x": math.nan, "y": 0.0, "z": 0.0},
                         "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}
    old = stamp_from_ns(first_ns + 11)
    old_pose = {**nan_pose, "header": {"stamp": {"sec": old.sec, "nanosec": old.nanosec}, "frame_id": "base_link"},
                "pose": {**nan_pose["pose"], "position": {"x": 0.5, "y": 0.0, "z": 0.0}}}
    return [(ARM_TOPIC, "geometry_msgs/msg/PoseStamped", nan_pose, first_ns + 7),
            (ARM_TOPIC, "geometry_msgs/msg/PoseStamped", old_pose, last_ns + 1)]  # logged last, stamped early


@pytest.fixture(scope="module")
def arm_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("arm")
    config = ArmConfig(seed=3, rate_hz=50.0)
    cell = arm_cell_from_bag(SOURCE, config)
    records = flange_records(flange_messages(cell, config), config.base_frame)
    bag = write_arm_bag(SOURCE, tmp / "box_arm_stream.mcap", records + _bad_records(records[0][3], records[-1][3]))
    out = replay(bag, tmp / "out", ReplayOptions(progress=False))
    return out, arm_truth(cell, config, SOURCE.name), len(records)


def _gap(a, b) -> tuple[float, float]:
    a, b = np.asarray(a), np.asarray(b)
    return (float(np.degrees(np.linalg.norm(Rotation.from_matrix(a[:3, :3].T @ b[:3, :3]).as_rotvec()))),
            float(1000 * np.linalg.norm(a[:3, 3] - b[:3, 3])))


def test_hand_eye_cameras_and_probe_in_metres(arm_run):
    out, truth, _ = arm_run
    hand_eye = json.loads((out / "hand_eye.json").read_text())
    rot, mm = _gap(hand_eye["T_flange_camera"], truth["T_flange_camera"])
    assert rot < X_DEG and mm < X_MM, (rot, mm)
    probe_mm = 1000 * np.linalg.norm(np.array(hand_eye["T_base_probe"])[:3, 3] - np.array(truth["T_base_world"])[:3, 3])
    assert probe_mm < PROBE_MM, probe_mm
    poses = parse_tum((out / "poses_base_tum.txt").read_text())
    assert [s.to_tum() for s, _ in poses] == list(truth["T_base_camera"])  # every keyframe, exact stamps
    for stamp, T in poses:
        assert _gap(T, truth["T_base_camera"][stamp.to_tum()])[1] < CAMERA_MM
    assert hand_eye["n_views"] == 3 and hand_eye["base_frame"] == "base_link"
    assert hand_eye["sigma_trans_mm"] < 10.0 and hand_eye["reprojection_px"] < 2.0


def test_bad_arm_messages_are_counted_and_nothing_else_is_lost(arm_run):
    out, _, n_good = arm_run
    metrics = json.loads((out / "metrics.json").read_text())
    counters = metrics["session"]["counters"]
    assert counters["arm_poses_received"] == n_good + 2 and counters["bad_input_bad_arm_pose"] == 2
    assert metrics["n_registered"] == 3 and metrics["arm_cell"]["ok"]
    assert set(metrics["arm_cell"]["views"].values()) == {"arm+vision"}
    assert metrics["stage_times_s"]["arm_cell"] < 10.0


def test_easy_handeye2_file_loads_as_the_same_transform(arm_run):
    out, _, _ = arm_run
    calib = yaml.safe_load((out / "hand_eye_easy_handeye2.yaml").read_text())
    hand_eye = json.loads((out / "hand_eye.json").read_text())
    assert calib["parameters"]["eye_on_hand"] is True and calib["parameters"]["robot_effector_frame"] == "tool0"
    tr = calib["transformation"]
    R = Rotation.from_quat([tr["qx"], tr["qy"], tr["qz"], tr["qw"]]).as_matrix()
    X = np.array(hand_eye["T_flange_camera"])
    assert np.allclose(R, X[:3, :3], atol=1e-9) and np.allclose([tr["x"], tr["y"], tr["z"]], X[:3, 3], atol=1e-12)
    assert (out / "probe_mesh_base.ply").is_file()
