"""Arm-cell bags: flange poses compose to the truth, streams keep their rate, the sidecar matches the contract."""
from __future__ import annotations

import json

import numpy as np
import pytest

from msg_conventions.pose import matrix_from_pose_stamped
from msg_conventions.stamp import stamp_to_ns
from poseprobe_ros.core.arm import FlangeTrack
from poseprobe_ros.core.geometry.se3 import invert, rotation_angle_deg
from poseprobe_ros.core.types import Stamp
from poseprobe_ros.synth import arm_cli
from poseprobe_ros.synth.arm import (ARM_TOPIC, ArmConfig, arm_cell_for_capture, arm_truth, flange_messages,
                                     flange_records, sample_base_placement, sample_hand_eye)
from poseprobe_ros.synth.capture import make_capture, write_capture_bag

from shared_paths import SHARED_BAGS
from synth.helpers import small_config

source = pytest.importorskip("poseprobe_ros.bagio.source")


@pytest.fixture(scope="module")
def capture():
    return make_capture(small_config(seed=4, n_views=4, width=48, height=36))


def _errors(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(rotation deg, translation mm) between two poses."""
    return rotation_angle_deg(T_a[:3, :3], T_b[:3, :3]), float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]) * 1e3)


def test_exact_flange_poses_compose_with_hand_eye_to_the_truth(capture, tmp_path):
    cfg = ArmConfig(seed=5)
    cell = arm_cell_for_capture(capture, cfg)
    msgs = flange_messages(cell, cfg)
    assert [m.stamp for m in msgs] == [v.stamp for v in capture.train]
    bag = write_capture_bag(capture, tmp_path / "a.mcap", extra=flange_records(msgs, cfg.base_frame))
    read = list(source.iter_decoded_messages(bag, {ARM_TOPIC}))
    assert len(read) == len(capture.train)
    for m, v, T_base_camera in zip(read, capture.train, cell.T_base_camera):
        stamp, frame, T_base_flange = matrix_from_pose_stamped(m.message)
        assert stamp == v.stamp and frame == "base_link" and m.log_time_ns == stamp_to_ns(stamp)
        rot, trans = _errors(T_base_flange @ cell.T_flange_camera, T_base_camera)
        assert 0 < rot < 5 * np.sqrt(3) * cfg.rot_noise_deg  # noisy, within 5 sigma
        # the camera's error adds the flange rotation noise acting over the hand-eye lever arm
        lever_mm = np.linalg.norm(cell.T_flange_camera[:3, 3]) * 1e3 * np.radians(rot)
        assert 0 < trans < 5 * np.sqrt(3) * cfg.trans_noise_mm + lever_mm
        assert np.allclose(T_base_camera, cell.T_base_world @ v.T_world_camera, atol=1e-12)


def test_stream_is_at_the_rate_misses_every_image_stamp_and_covers_them(capture):
    cfg = ArmConfig(seed=6, rate_hz=200.0)
    msgs = flange_messages(arm_cell_for_capture(capture, cfg), cfg)
    ns = np.array([stamp_to_ns(m.stamp) for m in msgs])
    images = [stamp_to_ns(v.stamp) for v in capture.train]
    assert np.all(np.diff(ns) == 5_000_000)
    assert not set(images) & set(ns.tolist())
    assert ns[0] < min(images) - 0.2e9 and ns[-1] > max(images) + 0.2e9


def test_noise_free_stream_at_an_image_stamp_is_the_keyframe_pose(capture):
    cfg = ArmConfig(seed=7, rate_hz=50.0, rot_noise_deg=0.0, trans_noise_mm=0.0)
    cell = arm_cell_for_capture(capture, cfg)
    msgs = flange_messages(cell, cfg)
    track = FlangeTrack()  # the product's reader of the stream
    for m in msgs:
        assert track.add(stamp_to_ns(m.stamp), "base_link", m.T_base_flange) is None
    for stamp, T_key in zip(cell.stamps, cell.T_base_flange):
        got = track.at(stamp_to_ns(stamp))
        assert got.how == "interpolated" and np.allclose(got.T_base_flange, T_key, atol=1e-9)
    # smooth: no jump between consecutive messages beyond what a 50 Hz arm moves
    steps = [_errors(a.T_base_flange, b.T_base_flange) for a, b in zip(msgs, msgs[1:])]
    assert max(s[0] for s in steps) < 3.0 and max(s[1] for s in steps) < 30.0
    assert not track.at(stamp_to_ns(Stamp(msgs[0].stamp.sec - 1, 0))).ok


def test_base_placement_and_hand_eye_ranges():
    rng = np.random.default_rng(0)
    for _ in range(200):
        T_base_world = sample_base_placement(rng)  # world = the probe frame, z up
        assert 0.3 <= np.linalg.norm(T_base_world[:2, 3]) <= 0.8 and 0.0 <= T_base_world[2, 3] <= 0.3
        assert np.allclose(T_base_world[:3, 2], [0, 0, 1])
        T_flange_camera = sample_hand_eye(rng)
        assert 0.02 <= np.linalg.norm(T_flange_camera[:3, 3]) <= 0.10
        assert np.degrees(np.arccos(np.clip(T_flange_camera[2, 2], -1, 1))) <= 20.0 + 1e-9
        assert np.allclose(T_flange_camera[:3, :3] @ T_flange_camera[:3, :3].T, np.eye(3), atol=1e-12)


def test_sidecar_has_the_contract_keys(capture):
    cfg = ArmConfig(seed=8, rate_hz=100.0)
    cell = arm_cell_for_capture(capture, cfg)
    truth = arm_truth(cell, cfg, "x.mcap")
    keys = {"source", "seed", "base_frame", "T_base_world", "T_flange_camera", "rot_noise_deg", "trans_noise_mm",
            "rate_hz", "T_base_camera"}
    example = SHARED_BAGS / "synth_box_arm3_arm.json"
    if example.is_file():
        keys = set(json.loads(example.read_text()))
    assert set(truth) == keys
    assert list(truth["T_base_camera"]) == [v.stamp.to_tum() for v in capture.train]
    T0 = np.array(truth["T_base_camera"][capture.train[0].stamp.to_tum()])
    assert np.allclose(T0, np.array(truth["T_base_world"]) @ capture.train[0].T_world_camera, atol=1e-12)
    assert np.allclose(invert(np.array(truth["T_flange_camera"])) @ cell.T_flange_camera, np.eye(4), atol=1e-12)


def test_cli_writes_a_streamed_arm_bag_and_adds_one_to_an_existing_bag(tmp_path, capsys):
    common = ["--out", str(tmp_path), "--width", "48", "--height", "36", "--eval", "0", "--seed", "9"]
    assert arm_cli.main(common + ["--views", "3", "--arm-rate-hz", "100", "--base-frame", "arm_base"]) == 0
    bag = tmp_path / "synth_box_arm3.mcap"
    truth = json.loads((tmp_path / "synth_box_arm3_arm.json").read_text())
    assert truth["rate_hz"] == 100.0 and truth["base_frame"] == "arm_base" and len(truth["T_base_camera"]) == 3
    topics = {m.topic for m in source.iter_bag_messages(bag)}
    assert {ARM_TOPIC, "/camera/image_raw", "/probe/mask", "/ground_truth/camera_pose"} <= topics
    assert arm_cli.main(common + ["--from-bag", str(bag), "--name", "again"]) == 0
    again = list(source.iter_bag_messages(tmp_path / "again.mcap"))
    assert sum(m.topic == ARM_TOPIC for m in again) == 3  # the stream replaced by one pose per image
    assert len(again) == len(list(source.iter_bag_messages(bag))) - sum(m.topic == ARM_TOPIC for m in
                                                                           source.iter_bag_messages(bag)) + 3
    assert json.loads((tmp_path / "again_arm.json").read_text())["source"] == "synth_box_arm3.mcap"
    capsys.readouterr()
    assert arm_cli.main(common + ["--views", "2"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--views" in err
