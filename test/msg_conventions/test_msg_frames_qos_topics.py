"""Axis conventions (CV vs GL), frame names, QoS specs and default topic names."""
from __future__ import annotations

from shared_paths import SHARED_BAGS as SHARED_BAGS_DIR

from pathlib import Path

import numpy as np
import pytest
import yaml

from msg_conventions import frames, qos, topics
from poseprobe_ros.core.geometry.quaternion import pose_to_matrix

SHARED_BAG = SHARED_BAGS_DIR / "synth_box_3view.mcap"


def test_convention_gl_camera_looks_down_minus_z():
    T_world_cameraCV = pose_to_matrix([1.0, 2.0, 3.0], [0.3, -0.1, 0.2, 0.9])
    T_world_cameraGL = frames.T_world_cameraGL_from_T_world_cameraCV(T_world_cameraCV)
    # same centre, same viewing direction: CV +z == GL -z, CV +y (down) == GL -y (up is +y)
    np.testing.assert_array_equal(T_world_cameraGL[:3, 3], T_world_cameraCV[:3, 3])
    np.testing.assert_allclose(T_world_cameraGL[:3, 2], -T_world_cameraCV[:3, 2])
    np.testing.assert_allclose(T_world_cameraGL[:3, 1], -T_world_cameraCV[:3, 1])
    np.testing.assert_allclose(T_world_cameraGL[:3, 0], T_world_cameraCV[:3, 0])
    np.testing.assert_allclose(frames.T_world_cameraCV_from_T_world_cameraGL(T_world_cameraGL), T_world_cameraCV)


def test_world_to_camera_side_is_consistent():
    T_world_cameraCV = pose_to_matrix([0.0, 0.0, -2.0], [0.0, 0.0, 0.0, 1.0])
    T_cameraGL_world = frames.T_cameraGL_world_from_T_cameraCV_world(np.linalg.inv(T_world_cameraCV))
    np.testing.assert_allclose(T_cameraGL_world, np.linalg.inv(frames.T_world_cameraGL_from_T_world_cameraCV(T_world_cameraCV)))
    point_world = np.array([0.0, 0.0, 0.0, 1.0])  # 2 units in front of the camera
    assert (np.linalg.inv(T_world_cameraCV) @ point_world)[2] == pytest.approx(2.0)
    assert (T_cameraGL_world @ point_world)[2] == pytest.approx(-2.0)
    np.testing.assert_allclose(frames.T_cameraCV_world_from_T_cameraGL_world(T_cameraGL_world), np.linalg.inv(T_world_cameraCV))


def test_batched_and_shape_guard():
    batch = np.stack([np.eye(4)] * 3)
    assert frames.T_world_cameraGL_from_T_world_cameraCV(batch).shape == (3, 4, 4)
    with pytest.raises(ValueError, match="4, 4"):
        frames.T_world_cameraGL_from_T_world_cameraCV(np.eye(3))


def test_frame_names():
    assert frames.PROBE_FRAME == "probe"
    assert (frames.MAP_FRAME, frames.ODOM_FRAME, frames.BASE_LINK_FRAME) == ("map", "odom", "base_link")
    assert frames.optical_frame("camera") == "camera_optical_frame"


def test_qos_specs():
    assert (qos.SENSOR_DATA.reliability, qos.SENSOR_DATA.depth, qos.SENSOR_DATA.durability) == ("best_effort", 5, "volatile")
    assert (qos.LATCHED.reliability, qos.LATCHED.depth, qos.LATCHED.durability) == ("reliable", 1, "transient_local")
    assert (qos.RESULTS.reliability, qos.RESULTS.depth, qos.RESULTS.durability) == ("reliable", 10, "transient_local")
    with pytest.raises(ValueError, match="unknown QoS profile"):
        qos.qos_spec("fast")
    with pytest.raises(ValueError, match="reliability"):
        qos.QosSpec(reliability="sometimes")


@pytest.mark.parametrize("name", ["reliable", "sensor_data", "transient_local", "results"])
def test_offered_qos_yaml_matches_spec(name):
    spec = qos.qos_spec(name)
    (parsed,) = yaml.safe_load(qos.offered_qos_profiles_yaml(name))
    assert (parsed["history"], parsed["depth"], parsed["reliability"], parsed["durability"]) == (
        spec.history, spec.depth, spec.reliability, spec.durability,
    )
    assert parsed["deadline"] == {"sec": 9223372036, "nsec": 854775807}


def test_offered_qos_yaml_byte_exact_with_recorded_bag():
    if not SHARED_BAG.exists():
        pytest.skip("shared development bag not present")
    from mcap.reader import make_reader

    with open(SHARED_BAG, "rb") as f:
        channel = next(iter(make_reader(f).get_summary().channels.values()))
    assert qos.offered_qos_profiles_yaml("reliable") == channel.metadata["offered_qos_profiles"]


def test_to_rclpy():
    rclpy_qos = pytest.importorskip("rclpy.qos")
    profile = qos.to_rclpy("sensor_data")
    assert profile.reliability == rclpy_qos.ReliabilityPolicy.BEST_EFFORT and profile.depth == 5
    latched = qos.to_rclpy(qos.LATCHED)
    assert latched.durability == rclpy_qos.DurabilityPolicy.TRANSIENT_LOCAL and latched.depth == 1


def test_topic_defaults_match_contract():
    t = topics.CaptureTopics()
    assert (t.image, t.camera_info, t.probe_mask) == ("/camera/image_raw", "/camera/camera_info", "/probe/mask")
    assert t.evaluation_topics() == ("/ground_truth/camera_pose", "/eval/image_raw", "/eval/camera_pose", "/eval/camera_info")
    assert topics.CAMERA_POSE == "~/camera_pose" and topics.DIAGNOSTICS == "/diagnostics"
    assert (topics.SRV_RESET, topics.SRV_SAVE, topics.SRV_ADD_KEYFRAME) == ("~/reset", "~/save", "~/add_keyframe")
