"""Bad capture bags: one-line BagError naming topic/stamp/expectation, or dropped frames with notes."""
from __future__ import annotations

import numpy as np
import pytest

from capture_bag_factory import CaptureSpec, intrinsics, stamp_of, write_capture_bag
from msg_conventions.camera_info import camera_info_from_intrinsics
from msg_conventions.image import image_from_array
from poseprobe_ros.bagio import BagWriter, read_capture_bag
from poseprobe_ros.core.errors import BagError
from poseprobe_ros.core.types import Stamp

IMG, MASK, INFO = "/camera/image_raw", "/probe/mask", "/camera/camera_info"
IMAGE_T, INFO_T = "sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo"


def one_line_error(path, match):
    with pytest.raises(BagError) as info:
        read_capture_bag(path)
    text = str(info.value)
    assert "\n" not in text
    for part in match:
        assert part in text, f"{part!r} not in {text!r}"
    return text


def write_frames(path, n=3, mutate=None, width=8, height=6, latched_info=None, chunk_size=1024 * 1024):
    """Write n frames; mutate(i, image, mask, info) may change the plain dicts (return None to skip one)."""
    rng = np.random.default_rng(1)
    camera = intrinsics(width, height)
    with BagWriter(path, chunk_size=chunk_size) as bag:
        if latched_info is not None:
            bag.write(INFO, INFO_T, latched_info, log_time_ns=1, qos="transient_local")
        for i in range(n):
            stamp = stamp_of(i)
            image = image_from_array(rng.integers(0, 256, (height, width, 3), dtype=np.uint8), "rgb8", stamp, "cam")
            mask = image_from_array(rng.random((height, width)) < 0.5, "mono8", stamp, "cam")
            info = camera_info_from_intrinsics(camera, stamp, "cam") if latched_info is None else None
            if mutate:
                image, mask, info = mutate(i, image, mask, info)
            for topic, msgtype, msg in ((IMG, IMAGE_T, image), (MASK, IMAGE_T, mask), (INFO, INFO_T, info)):
                if msg is not None:
                    bag.write(topic, msgtype, msg, log_time_ns=10 + i)


def test_missing_file(tmp_path):
    one_line_error(tmp_path / "nope.mcap", ["nope.mcap", "no such file"])


def test_garbage_file(tmp_path):
    (tmp_path / "g.mcap").write_bytes(b"definitely not mcap" * 20)
    one_line_error(tmp_path / "g.mcap", ["not an MCAP file"])


def test_empty_directory(tmp_path):
    one_line_error(tmp_path, ["holds no .mcap"])


@pytest.mark.parametrize("topic,what", [(IMG, "sensor_msgs/msg/Image"), (MASK, "sensor_msgs/msg/Image"), (INFO, "sensor_msgs/msg/CameraInfo")])
def test_missing_topic(tmp_path, topic, what):
    write_capture_bag(tmp_path / "b.mcap", CaptureSpec(), skip=(topic,))
    one_line_error(tmp_path / "b.mcap", [f"no {what} messages on {topic}", "topics present"])


def test_wrong_type_on_topic(tmp_path):
    with BagWriter(tmp_path / "b.mcap") as bag:
        bag.write(IMG, "std_msgs/msg/String", {"data": "x"}, log_time_ns=1)
    one_line_error(tmp_path / "b.mcap", [IMG, "std_msgs/msg/String", "expected sensor_msgs/msg/Image"])


def shift_mask(which):
    def mutate(i, image, mask, info):
        if i in which:
            mask["header"]["stamp"]["nanosec"] += 1
        return image, mask, info

    return mutate


def test_unpaired_mask_drops_that_frame_only(tmp_path):
    write_frames(tmp_path / "b.mcap", mutate=shift_mask({1}))
    bag = read_capture_bag(tmp_path / "b.mcap")
    assert [f.stamp for f in bag.frames] == [stamp_of(0), stamp_of(2)]
    notes = " | ".join(bag.notes)
    assert f"{IMG} stamp {stamp_of(1)}: no {MASK} with that stamp" in notes
    shifted = Stamp(stamp_of(1).sec, stamp_of(1).nanosec + 1)
    assert f"{MASK} stamp {shifted}: unpaired mask" in notes
    assert "kept 2 of 3 frames" in notes


def test_all_masks_unpaired_raises(tmp_path):
    write_frames(tmp_path / "b.mcap", mutate=shift_mask({0, 1, 2}))
    one_line_error(tmp_path / "b.mcap", ["no complete frame", f"{IMG} stamp {stamp_of(0)}", f"no {MASK} with that stamp"])


def bad_encoding(which, encoding="yuv422"):
    def mutate(i, image, mask, info):
        if i in which:
            image["encoding"] = encoding
        return image, mask, info

    return mutate


def test_unsupported_encoding_dropped_with_note(tmp_path):
    write_frames(tmp_path / "b.mcap", mutate=bad_encoding({0}))
    bag = read_capture_bag(tmp_path / "b.mcap")
    assert len(bag.frames) == 2
    assert any(f"{IMG} stamp {stamp_of(0)}" in n and "'yuv422'" in n for n in bag.notes)


def test_unsupported_encoding_everywhere_raises(tmp_path):
    write_frames(tmp_path / "b.mcap", mutate=bad_encoding({0, 1, 2}, "16UC1"))
    one_line_error(tmp_path / "b.mcap", [IMG, str(stamp_of(0)), "'16UC1'", "expected one of rgb8, bgr8, rgba8, bgra8, mono8"])


def test_mask_size_mismatch(tmp_path):
    def mutate(i, image, mask, info):
        if i == 2:
            mask = image_from_array(np.ones((5, 8), bool), "mono8", stamp_of(2), "cam")
        return image, mask, info

    write_frames(tmp_path / "b.mcap", mutate=mutate)
    bag = read_capture_bag(tmp_path / "b.mcap")
    assert len(bag.frames) == 2
    assert any(f"{MASK} stamp {stamp_of(2)}: mask is 8x5, expected the image size 8x6" in n for n in bag.notes)


def test_mask_wrong_encoding_named(tmp_path):
    def mutate(i, image, mask, info):
        return image, {**image, "header": mask["header"]}, info  # an rgb8 "mask"

    write_frames(tmp_path / "b.mcap", n=1, mutate=mutate)
    one_line_error(tmp_path / "b.mcap", [MASK, "'rgb8'", "for a mask"])


def test_camera_info_size_mismatch(tmp_path):
    def mutate(i, image, mask, info):
        info["width"] = 9
        return image, mask, info

    write_frames(tmp_path / "b.mcap", n=1, mutate=mutate)
    one_line_error(tmp_path / "b.mcap", [IMG, str(stamp_of(0)), "image is 8x6", INFO, "9x6"])


def test_nan_in_k_per_frame_drops_frame(tmp_path):
    def mutate(i, image, mask, info):
        if i == 1:
            info["k"][0] = float("nan")
        return image, mask, info

    write_frames(tmp_path / "b.mcap", mutate=mutate)
    bag = read_capture_bag(tmp_path / "b.mcap")
    assert [f.stamp for f in bag.frames] == [stamp_of(0), stamp_of(2)]
    assert any(f"{INFO} stamp {stamp_of(1)}: CameraInfo.k: non-finite" in n for n in bag.notes)


def test_nan_in_latched_k_raises(tmp_path):
    info = camera_info_from_intrinsics(intrinsics(8, 6), Stamp(1, 0), "cam")
    info["k"][4] = float("nan")
    write_frames(tmp_path / "b.mcap", latched_info=info)
    one_line_error(tmp_path / "b.mcap", [INFO, "CameraInfo.k", "non-finite"])


def test_latched_info_applies_to_all(tmp_path):
    write_frames(tmp_path / "b.mcap", latched_info=camera_info_from_intrinsics(intrinsics(8, 6), Stamp(1, 0), "cam"))
    assert len(read_capture_bag(tmp_path / "b.mcap").frames) == 3


def test_duplicate_stamp_noted(tmp_path):
    def mutate(i, image, mask, info):
        if i == 1:
            for msg in (image, mask, info):
                msg["header"]["stamp"] = {"sec": stamp_of(0).sec, "nanosec": stamp_of(0).nanosec}
        return image, mask, info

    write_frames(tmp_path / "b.mcap", mutate=mutate)
    bag = read_capture_bag(tmp_path / "b.mcap")
    assert len(bag.frames) == 2
    assert any(f"{IMG} stamp {stamp_of(0)}: duplicate message dropped" in n for n in bag.notes)


@pytest.mark.parametrize("chunk_size,width,height,keep", [(512, 32, 24, 0.35), (1024 * 1024, 160, 120, 0.5)])
def test_truncated_file_keeps_decoded_frames(tmp_path, chunk_size, width, height, keep):
    # 512-byte chunks: every message in its own chunk (the summary is ~40 % of the file);
    # 1 MiB: one chunk, recovered from the complete zstd blocks of its prefix
    write_frames(tmp_path / "b.mcap", n=6, chunk_size=chunk_size, width=width, height=height)
    full = (tmp_path / "b.mcap").read_bytes()
    (tmp_path / "t.mcap").write_bytes(full[: int(len(full) * keep)])
    bag = read_capture_bag(tmp_path / "t.mcap")
    assert 1 <= len(bag.frames) < 6
    good = read_capture_bag(tmp_path / "b.mcap")
    for frame in bag.frames:  # what was kept is intact
        ref = next(f for f in good.frames if f.stamp == frame.stamp)
        np.testing.assert_array_equal(frame.rgb, ref.rgb)
        np.testing.assert_array_equal(frame.mask, ref.mask)
    notes = " | ".join(bag.notes)
    assert "truncated" in notes and f"kept {len(bag.frames)} of" in notes


def test_truncated_to_nothing_raises(tmp_path):
    write_frames(tmp_path / "b.mcap")
    full = (tmp_path / "b.mcap").read_bytes()
    (tmp_path / "t.mcap").write_bytes(full[:40])
    one_line_error(tmp_path / "t.mcap", ["unreadable, no message could be read", "truncated"])


def test_corrupt_chunk_is_reported(tmp_path):
    write_frames(tmp_path / "b.mcap", n=6, chunk_size=512, width=32, height=24)
    data = bytearray((tmp_path / "b.mcap").read_bytes())
    data[len(data) // 3] ^= 0xFF
    (tmp_path / "c.mcap").write_bytes(bytes(data))
    try:
        bag = read_capture_bag(tmp_path / "c.mcap")
    except BagError as exc:  # the flip may hit the only record of a required topic
        assert "damaged" in str(exc) and "\n" not in str(exc)
        return
    assert len(bag.frames) < 6
    assert any("CRC" in n or "corrupt" in n or "malformed" in n for n in bag.notes)
