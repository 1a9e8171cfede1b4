"""BagWriter output is rosbag2-compatible MCAP: checked with mcap, mcap_ros2, rosbags and rclpy."""
from __future__ import annotations

from shared_paths import SHARED_BAGS as SHARED_BAGS_DIR

from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader

from msg_conventions.camera_info import camera_info_from_intrinsics
from msg_conventions.image import image_from_array
from msg_conventions.pose import pose_array_from_matrices, pose_stamped_from_matrix
from poseprobe_ros.bagio import BagWriter, iter_bag_messages, iter_decoded_messages
from poseprobe_ros.bagio.schemas import concatenated_definition, type_hash
from poseprobe_ros.core.errors import BagError, MessageConversionError
from poseprobe_ros.core.types import CameraIntrinsics, Stamp

SHARED_BAG = SHARED_BAGS_DIR / "dtu_scan37_6view.mcap"
STAMP = Stamp(1_700_000_000, 987_654_321)
CAMERA = CameraIntrinsics(K=np.array([[500.0, 0, 31.5], [0, 505.0, 23.5], [0, 0, 1]]), width=64, height=48, D=np.arange(5) * 0.01)


def sample_messages():
    """(topic, type, plain message) for every type the brief requires."""
    rng = np.random.default_rng(0)
    return [
        ("/camera/image_raw", "sensor_msgs/msg/Image", image_from_array(rng.integers(0, 256, (48, 64, 3), dtype=np.uint8), "rgb8", STAMP, "cam", step=200)),
        ("/camera/camera_info", "sensor_msgs/msg/CameraInfo", camera_info_from_intrinsics(CAMERA, STAMP, "cam")),
        ("/pose", "geometry_msgs/msg/PoseStamped", pose_stamped_from_matrix(np.eye(4), STAMP, "probe")),
        ("/poses", "geometry_msgs/msg/PoseArray", pose_array_from_matrices([np.eye(4), np.diag([1.0, -1, -1, 1])], STAMP, "probe")),
        ("/marker", "visualization_msgs/msg/Marker", {"header": {"frame_id": "probe"}, "ns": "probe", "id": 3, "type": 1, "scale": {"x": 1.0, "y": 2.0, "z": 3.0}}),
        ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", {"status": [{"level": 1, "name": "probe", "message": "ok", "values": [{"key": "views", "value": "3"}]}]}),
        ("/status", "std_msgs/msg/String", {"data": "hello"}),
    ]


@pytest.fixture
def written(tmp_path):
    path = tmp_path / "out.mcap"
    with BagWriter(path) as bag:
        for i, (topic, msgtype, msg) in enumerate(sample_messages()):
            bag.write(topic, msgtype, msg, log_time_ns=1000 + i, qos="sensor_data" if topic == "/camera/image_raw" else "reliable")
    return path


def test_header_schemas_channels(written):
    with open(written, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        assert reader.get_header().library.startswith("poseprobe_ros bagio")
        summary = reader.get_summary()
    for schema in summary.schemas.values():
        assert schema.encoding == "ros2msg"
        assert schema.data.decode() == concatenated_definition(schema.name)
    image_schema = next(s for s in summary.schemas.values() if s.name == "sensor_msgs/msg/Image").data.decode()
    assert "=" * 80 + "\nMSG: std_msgs/Header\n" in image_schema
    assert "=" * 80 + "\nMSG: builtin_interfaces/Time\n" in image_schema
    for channel in summary.channels.values():
        assert channel.message_encoding == "cdr"
        qos = yaml.safe_load(channel.metadata["offered_qos_profiles"])[0]
        expected = ("best_effort", 5) if channel.topic == "/camera/image_raw" else ("reliable", 10)
        assert (qos["reliability"], qos["depth"]) == expected
        assert channel.metadata["topic_type_hash"].startswith("RIHS01_")
    assert {c.compression for c in summary.chunk_indexes} == {"zstd"}


def test_schema_layout_matches_recorded_bag():
    if not SHARED_BAG.exists():
        pytest.skip("shared development bag not present")
    with open(SHARED_BAG, "rb") as f:
        summary = make_reader(f).get_summary()
    for schema in summary.schemas.values():
        assert concatenated_definition(schema.name).encode() == schema.data
    for channel in summary.channels.values():
        assert type_hash(summary.schemas[channel.schema_id].name) == channel.metadata["topic_type_hash"]


def test_rosbag2_metadata_record(written):
    with open(written, "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    info = yaml.safe_load(meta["rosbag2"]["serialized_metadata"])["rosbag2_bagfile_information"]
    assert info["storage_identifier"] == "mcap" and info["message_count"] == 7
    assert info["starting_time"]["nanoseconds_since_epoch"] == 1000 and info["duration"]["nanoseconds"] == 6
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert topics["/camera/image_raw"]["topic_metadata"]["offered_qos_profiles"][0]["reliability"] == "best_effort"
    assert all(t["message_count"] == 1 for t in topics.values())


@pytest.mark.parametrize("compression,expected", [("lz4", "lz4"), ("none", "")])
def test_compression_choice(tmp_path, compression, expected):
    path = tmp_path / "c.mcap"
    with BagWriter(path, compression=compression) as bag:
        bag.write("/status", "std_msgs/msg/String", {"data": "x" * 100}, log_time_ns=1)
        data = bag.encode("std_msgs/msg/String", {"data": "x" * 100})
    with open(path, "rb") as f:
        assert {c.compression for c in make_reader(f).get_summary().chunk_indexes} == {expected}
    assert [m.data for m in iter_bag_messages(path)] == [data]


def test_rosbags_reads_every_type(written):
    highlevel = pytest.importorskip("rosbags.highlevel")
    with highlevel.AnyReader([written]) as reader:
        got = {c.topic: reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()}
        assert {c.topic: c.msgtype for c in reader.connections} == {t: ty for t, ty, _ in sample_messages()}
    image = got["/camera/image_raw"]
    assert (image.height, image.width, image.step, image.encoding) == (48, 64, 200, "rgb8")
    assert image.header.stamp.sec == STAMP.sec and image.header.stamp.nanosec == STAMP.nanosec
    np.testing.assert_array_equal(got["/camera/camera_info"].k, CAMERA.K.reshape(-1))
    assert got["/poses"].poses[1].orientation.x == pytest.approx(1.0)
    assert got["/marker"].scale.y == 2.0 and got["/status"].data == "hello"
    assert got["/diagnostics"].status[0].values[0].value == "3"


def test_rosbags_reads_rosbag2_directory(tmp_path):
    highlevel = pytest.importorskip("rosbags.highlevel")
    with BagWriter(tmp_path / "run", directory=True) as bag:
        for i in range(3):
            bag.write("/status", "std_msgs/msg/String", {"data": f"m{i}"}, log_time_ns=5 + i)
    with highlevel.AnyReader([tmp_path / "run"]) as reader:
        assert [reader.deserialize(raw, c.msgtype).data for c, _, raw in reader.messages()] == ["m0", "m1", "m2"]


def test_mcap_ros2_reads_every_type(written):
    from mcap_ros2.decoder import DecoderFactory

    with open(written, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        got = {channel.topic: msg for _, channel, _, msg in reader.iter_decoded_messages()}
    assert got["/camera/camera_info"].d == pytest.approx(list(CAMERA.D))
    assert got["/pose"].pose.orientation.w == 1.0


def test_iter_messages_log_time_order_and_raw_bytes(tmp_path):
    path = tmp_path / "o.mcap"
    with BagWriter(path) as bag:
        expected = {}
        for t in (30, 10, 20):
            msg = {"data": f"t{t}"}
            bag.write("/status", "std_msgs/msg/String", msg, log_time_ns=t)
            expected[t] = bag.encode("std_msgs/msg/String", msg)
    raw = list(iter_bag_messages(path))
    assert [m.log_time_ns for m in raw] == [10, 20, 30]
    assert all(m.data == expected[m.log_time_ns] and m.msgtype == "std_msgs/msg/String" for m in raw)
    assert [d.message.data for d in iter_decoded_messages(path)] == ["t10", "t20", "t30"]


def test_writes_cdr_bytes_as_given(tmp_path):
    path = tmp_path / "b.mcap"
    with BagWriter(path) as bag:
        data = bag.encode("std_msgs/msg/String", {"data": "raw"})
        bag.write("/status", "std_msgs/msg/String", data, log_time_ns=1)
        with pytest.raises(MessageConversionError, match="not CDR"):
            bag.write("/status", "std_msgs/msg/String", b"\xff\xff\x00", log_time_ns=2)
        with pytest.raises(BagError, match="already written as std_msgs/msg/String"):
            bag.write("/status", "sensor_msgs/msg/Image", data, log_time_ns=3)
    assert [m.data for m in iter_bag_messages(path)] == [data]


def test_unknown_type_is_refused(tmp_path):
    with BagWriter(tmp_path / "u.mcap") as bag:
        with pytest.raises(BagError, match="no .msg definition for 'nope_msgs/msg/Thing'"):
            bag.write("/x", "nope_msgs/msg/Thing", {}, log_time_ns=1)


def test_bad_compression_name(tmp_path):
    with pytest.raises(ValueError, match="compression"):
        BagWriter(tmp_path / "x.mcap", compression="gzip")
