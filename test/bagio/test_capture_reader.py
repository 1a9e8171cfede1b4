"""read_capture_bag on generated bags: pairing by stamp, encodings, latched info, ground truth kept apart."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import yaml

from capture_bag_factory import CaptureSpec, intrinsics, stamp_of, write_capture_bag
from msg_conventions.camera_info import camera_info_from_intrinsics
from msg_conventions.topics import CaptureTopics
from poseprobe_ros.bagio import BagWriter, iter_bag_messages, iter_decoded_messages, read_capture_bag
from poseprobe_ros.core.errors import BagError
from poseprobe_ros.core.types import Frame, Stamp


def check_frames(bag, expected, spec):
    assert [f.stamp for f in bag.frames] == [e.stamp for e in expected]
    camera = intrinsics(spec.width, spec.height)
    for frame, exp in zip(bag.frames, expected):
        assert frame.rgb.dtype == np.uint8 and frame.rgb.shape == (spec.height, spec.width, 3)
        np.testing.assert_array_equal(frame.rgb, exp.rgb)
        assert frame.mask.dtype == np.bool_
        np.testing.assert_array_equal(frame.mask, exp.mask)
        np.testing.assert_array_equal(frame.camera.K, camera.K)
        np.testing.assert_array_equal(frame.camera.D, camera.D)
        assert (frame.camera.width, frame.camera.height) == (spec.width, spec.height)


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "rgba8", "bgra8", "mono8"])
@pytest.mark.parametrize("pad", [0, 5])
def test_encodings_and_row_padding(tmp_path, encoding, pad):
    spec = CaptureSpec(encoding=encoding, pad=pad)
    expected = write_capture_bag(tmp_path / "b.mcap", spec)
    bag = read_capture_bag(tmp_path / "b.mcap")
    check_frames(bag, expected, spec)
    assert bag.notes == []


@pytest.mark.parametrize("latched", [False, True])
def test_arrival_order_and_latched_camera_info(tmp_path, latched):
    spec = CaptureSpec(n_frames=5, shuffle=True, latched_info=latched, seed=3)
    expected = write_capture_bag(tmp_path / "b.mcap", spec)
    check_frames(read_capture_bag(tmp_path / "b.mcap"), expected, spec)


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_compressions(tmp_path, compression):
    spec = CaptureSpec(compression=compression)
    expected = write_capture_bag(tmp_path / "b.mcap", spec)
    check_frames(read_capture_bag(tmp_path / "b.mcap"), expected, spec)


def test_rosbag2_directory(tmp_path):
    spec = CaptureSpec(directory=True, compression="lz4")
    expected = write_capture_bag(tmp_path / "capture", spec)
    assert (tmp_path / "capture" / "metadata.yaml").is_file()
    assert (tmp_path / "capture" / "capture_0.mcap").is_file()
    check_frames(read_capture_bag(tmp_path / "capture"), expected, spec)


def test_ground_truth_only_in_ground_truth(tmp_path):
    spec = CaptureSpec(n_frames=4, n_eval=3)
    expected = write_capture_bag(tmp_path / "b.mcap", spec)
    bag = read_capture_bag(tmp_path / "b.mcap")
    assert len(bag.frames) == 4
    # frames carry no pose and no eval image
    assert {f.name for f in dataclasses.fields(Frame)} == {"stamp", "rgb", "mask", "camera", "frame_id"}
    eval_stamps = {v.stamp for v in bag.ground_truth.eval_views}
    assert len(eval_stamps) == 3 and not eval_stamps & {f.stamp for f in bag.frames}
    assert set(bag.ground_truth.T_world_camera) == {e.stamp for e in expected}
    for e in expected:
        np.testing.assert_allclose(bag.ground_truth.T_world_camera[e.stamp], e.T_world_camera, atol=1e-12)
    assert bag.ground_truth.frame_id == "world"


def test_eval_views_fall_back_to_training_intrinsics(tmp_path):
    spec = CaptureSpec(eval_info=False)
    write_capture_bag(tmp_path / "b.mcap", spec)
    bag = read_capture_bag(tmp_path / "b.mcap")
    assert len(bag.ground_truth.eval_views) == 2
    for view in bag.ground_truth.eval_views:
        np.testing.assert_array_equal(view.camera.K, bag.frames[0].camera.K)


def test_remapped_topics(tmp_path):
    topics = CaptureTopics(image="/cam/rgb", camera_info="/cam/info", probe_mask="/seg/probe")
    spec = CaptureSpec(topics=topics)
    expected = write_capture_bag(tmp_path / "b.mcap", spec)
    check_frames(read_capture_bag(tmp_path / "b.mcap", topics), expected, spec)
    with pytest.raises(BagError, match="/camera/image_raw"):
        read_capture_bag(tmp_path / "b.mcap")


def test_rosbag2_directory_with_several_files(tmp_path):
    spec = CaptureSpec(n_frames=4)
    expected = write_capture_bag(tmp_path / "whole.mcap", spec)
    messages = list(iter_bag_messages(tmp_path / "whole.mcap"))
    bag_dir = tmp_path / "split"
    bag_dir.mkdir()
    halves = [messages[: len(messages) // 2], messages[len(messages) // 2 :]]
    names = []
    for i, part in enumerate(halves):  # second file first in time would also be fine: pairing is by stamp
        names.append(f"split_{i}.mcap")
        with BagWriter(bag_dir / names[-1]) as bag:
            for m in part:
                bag.write(m.topic, m.msgtype, m.data, log_time_ns=m.log_time_ns)
    (bag_dir / "metadata.yaml").write_text(
        yaml.safe_dump({"rosbag2_bagfile_information": {"version": 9, "storage_identifier": "mcap", "relative_file_paths": names}})
    )
    check_frames(read_capture_bag(bag_dir), expected, spec)
    (bag_dir / names[1]).unlink()
    with pytest.raises(BagError, match="lists split_1.mcap, which is missing"):
        read_capture_bag(bag_dir)


def test_unmatched_per_frame_camera_info_is_noted(tmp_path):
    spec = CaptureSpec(n_frames=3)
    write_capture_bag(tmp_path / "a.mcap", spec, skip=(spec.topics.camera_info,))
    with BagWriter(tmp_path / "b.mcap") as bag:
        for m in iter_decoded_messages(tmp_path / "a.mcap"):
            bag.write(m.topic, m.msgtype, m.message, log_time_ns=m.log_time_ns)
        for i in range(2):  # two infos, 1 ns before frames 0 and 2: neither matches exactly
            s = stamp_of(2 * i)
            bag.write(spec.topics.camera_info, "sensor_msgs/msg/CameraInfo",
                      camera_info_from_intrinsics(intrinsics(spec.width, spec.height), Stamp(s.sec, s.nanosec - 1), "c"), log_time_ns=1)
    bag = read_capture_bag(tmp_path / "b.mcap")
    assert len(bag.frames) == 3
    assert sum("no /camera/camera_info with that stamp; used the one of" in n for n in bag.notes) == 3
