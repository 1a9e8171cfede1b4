"""Stamp pairing: exact integer stamps, either arrival order, latched or per-frame camera_info, bounded buffers."""
from __future__ import annotations

import numpy as np
import pytest

from msg_conventions.camera_info import camera_info_from_intrinsics
from msg_conventions.image import image_from_array
from poseprobe_ros.core.types import CameraIntrinsics, Stamp
from poseprobe_ros.pairing import PairingConfig, ProblemKind, StampPairer

S = 10**9
CAM = CameraIntrinsics(K=np.array([[40.0, 0, 15.5], [0, 40.0, 11.5], [0, 0, 1]]), width=32, height=24)


def msgs(stamp: Stamp, w=32, h=24):
    rgb = np.zeros((h, w, 3), np.uint8)
    mask = np.zeros((h, w), bool)
    mask[5:15, 5:20] = True
    return (image_from_array(rgb, "rgb8", stamp, "c"), image_from_array(mask, "mono8", stamp, "c"),
            camera_info_from_intrinsics(CAM, stamp, "c"))


def kinds(result):
    return [p.kind for p in result.problems]


@pytest.mark.parametrize("order", ["image_first", "mask_first", "info_last"])
def test_pairs_in_any_order(order):
    p = StampPairer()
    img, mask, info = msgs(Stamp(5, 1))
    seq = {"image_first": [("i", img), ("c", info), ("m", mask)], "mask_first": [("m", mask), ("c", info), ("i", img)],
           "info_last": [("i", img), ("m", mask), ("c", info)]}[order]
    ready = []
    for kind, m in seq:
        add = {"i": p.add_image, "m": p.add_mask, "c": p.add_camera_info}[kind]
        ready += add(m, 0).ready
    assert len(ready) == 1 and ready[0].stamp == Stamp(5, 1) and ready[0].camera_info_exact


def test_convention_stamps_match_as_integers_not_floats():
    # 1e9 + 1 ns and 1e9 + 2 ns are the same float64 seconds but different stamps.
    p = StampPairer()
    a, b = Stamp(1_700_000_000, 123456789), Stamp(1_700_000_000, 123456790)
    assert float(f"{a.sec}.{a.nanosec:09d}") == float(f"{b.sec}.{b.nanosec:09d}")
    img, _, info = msgs(a)
    _, mask, _ = msgs(b)
    p.add_camera_info(info, 0)
    assert not p.add_image(img, 0).ready and not p.add_mask(mask, 0).ready
    assert p.held_count == 2


def test_latched_info_applies_to_every_frame():
    p = StampPairer()
    _, _, info = msgs(Stamp(0, 0))
    p.add_camera_info(info, 0)
    for sec in range(1, 4):
        img, mask, _ = msgs(Stamp(sec, 0))
        p.add_image(img, sec * S)
        out = p.add_mask(mask, sec * S)
        assert len(out.ready) == 1 and not out.ready[0].camera_info_exact


def test_per_frame_infos_wait_then_fall_back():
    p = StampPairer(PairingConfig(camera_info_wait_s=0.5))
    img, mask, info = msgs(Stamp(1, 0))
    p.add_camera_info(info, 0)
    p.add_image(img, 0)
    assert p.add_mask(mask, 0).ready[0].camera_info_exact
    img, mask, _ = msgs(Stamp(2, 0))  # its own info never comes
    p.add_image(img, S)
    assert not p.add_mask(mask, S).ready  # waits for its own info ...
    out = p.poll(S + S // 2 + 1)  # ... then takes the latest one
    assert len(out.ready) == 1 and not out.ready[0].camera_info_exact


def test_missing_camera_info_reported_once_then_dropped_at_timeout():
    p = StampPairer(PairingConfig(camera_info_wait_s=0.5, pair_timeout_s=2.0, camera_info_timeout_s=10.0))
    img, mask, _ = msgs(Stamp(1, 0))
    p.add_image(img, 0)
    p.add_mask(mask, 0)
    assert kinds(p.poll(S)) == [ProblemKind.MISSING_CAMERA_INFO]
    assert kinds(p.poll(S + 1)) == []
    # Past pair_timeout_s a complete pair is still held: a latched info may still be in DDS discovery.
    assert kinds(p.poll(3 * S)) == [] and p.held_count == 1
    out = p.poll(11 * S)
    assert kinds(out) == [ProblemKind.MISSING_CAMERA_INFO] and p.held_count == 0 and p.dropped_unpaired == 1
    assert "waited 10 s" in out.problems[0].message


def test_late_latched_info_still_pairs_the_held_frame():
    p = StampPairer(PairingConfig(camera_info_wait_s=0.5, pair_timeout_s=2.0, camera_info_timeout_s=10.0))
    img, mask, info = msgs(Stamp(1, 0))
    p.add_image(img, 0)
    p.add_mask(mask, 0)
    p.poll(3 * S)
    out = p.add_camera_info(info, 4 * S)
    assert len(out.ready) == 1 and out.ready[0].stamp == Stamp(1, 0) and p.dropped_unpaired == 0


def test_bad_inputs_each_reported_with_topic_stamp_expectation():
    p = StampPairer(image_topic="/cam/img", mask_topic="/cam/mask", camera_info_topic="/cam/info")
    img, mask, info = msgs(Stamp(3, 7))
    img["encoding"] = "yuv422"
    out = p.add_image(img, 0)
    assert kinds(out) == [ProblemKind.WRONG_ENCODING]
    line = out.problems[0].line()
    assert line.startswith("/cam/img @ 3.000000007") and "yuv422" in line and "expected" in line
    assert kinds(p.add_mask(mask, 0)) == []  # the refused frame's other half goes quietly
    img, _, _ = msgs(Stamp(4, 0))
    _, small, _ = msgs(Stamp(4, 0), w=16, h=12)
    p.add_image(img, 0)
    assert kinds(p.add_mask(small, 0)) == [ProblemKind.SIZE_MISMATCH]
    info["k"][4] = float("nan")
    assert kinds(p.add_camera_info(info, 0)) == [ProblemKind.BAD_CAMERA_INFO]
    _, mask, _ = msgs(Stamp(9, 0))
    p.add_mask(mask, 0)
    out = p.poll(5 * S)
    assert kinds(out) == [ProblemKind.MASK_WITHOUT_IMAGE] and "no image with the identical header.stamp" in out.problems[0].message


def test_buffer_bounded_by_count_and_bytes_oldest_dropped():
    p = StampPairer(PairingConfig(buffer_size=3, buffer_mb=1.0))
    for sec in range(10):
        img, _, _ = msgs(Stamp(sec, 0))
        p.add_image(img, sec)
        assert p.held_count <= 3
    assert p.dropped_unpaired == 7
    big = image_from_array(np.zeros((600, 800, 3), np.uint8), "rgb8", Stamp(100, 0), "c")  # 1.4 MB > 1 MiB cap
    p.add_image(big, 11)
    assert p.held_count == 1  # only the newest survives the byte bound
