"""sensor_msgs/Image <-> numpy: every encoding, padded rows, byte order, refusals naming the field."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from msg_conventions.image import ENCODINGS, image_from_array, image_to_array, image_to_rgb8, mask_from_image
from poseprobe_ros.core.errors import MessageConversionError
from poseprobe_ros.core.types import Stamp

STAMP = Stamp(1_700_000_000, 1)


@st.composite
def image_case(draw):
    encoding = draw(st.sampled_from(sorted(ENCODINGS)))
    kind, channels = ENCODINGS[encoding]
    h, w = draw(st.integers(1, 6)), draw(st.integers(1, 7))
    shape = (h, w) if channels == 1 else (h, w, channels)
    elements = st.floats(-1e6, 1e6, width=32) if kind == "f4" else None
    pixels = draw(arrays(np.dtype(kind), shape, elements=elements))
    pad = draw(st.integers(0, 9))
    big = draw(st.booleans()) if int(kind[1]) > 1 else False
    return encoding, pixels, pad, big


@settings(max_examples=150, deadline=None)
@given(image_case())
def test_round_trip_every_encoding(case):
    encoding, pixels, pad, big = case
    kind, channels = ENCODINGS[encoding]
    row = pixels.shape[1] * channels * int(kind[1])
    msg = image_from_array(pixels, encoding, STAMP, "cam", step=row + pad, is_bigendian=big)
    assert msg["step"] == row + pad and len(msg["data"]) == msg["step"] * msg["height"]
    assert msg["is_bigendian"] == int(big)
    back = image_to_array(SimpleNamespace(**msg))
    assert back.dtype == np.dtype(kind)
    np.testing.assert_array_equal(back, pixels)


def test_convention_byte_order_of_16uc1():
    pixels = np.array([[0x0102, 0x0304]], dtype=np.uint16)
    assert image_from_array(pixels, "16UC1", STAMP, "c", is_bigendian=True)["data"] == b"\x01\x02\x03\x04"
    assert image_from_array(pixels, "16UC1", STAMP, "c", is_bigendian=False)["data"] == b"\x02\x01\x04\x03"


def test_hand_built_padded_bigendian_32fc1():
    # written independently of image_from_array: 2 rows of 2 floats, 3 padding bytes per row
    values = np.array([[1.5, -2.0], [3.25, 1e-3]], dtype=np.float32)
    data = b"".join(values[r].astype(">f4").tobytes() + b"\xaa\xbb\xcc" for r in range(2))
    msg = SimpleNamespace(height=2, width=2, encoding="32FC1", is_bigendian=1, step=11, data=data)
    np.testing.assert_array_equal(image_to_array(msg), values)


def test_convention_colour_orders():
    px = np.array([[[10, 20, 30]]], dtype=np.uint8)  # as stored in the message
    make = lambda enc, arr: SimpleNamespace(**image_from_array(arr, enc, STAMP, "c"))  # noqa: E731
    assert image_to_rgb8(make("rgb8", px)).tolist() == [[[10, 20, 30]]]
    assert image_to_rgb8(make("bgr8", px)).tolist() == [[[30, 20, 10]]]
    px4 = np.array([[[10, 20, 30, 99]]], dtype=np.uint8)
    assert image_to_rgb8(make("rgba8", px4)).tolist() == [[[10, 20, 30]]]
    assert image_to_rgb8(make("bgra8", px4)).tolist() == [[[30, 20, 10]]]
    assert image_to_rgb8(make("mono8", np.array([[7]], np.uint8))).tolist() == [[[7, 7, 7]]]


def test_mask_nonzero_is_probe():
    raw = np.array([[0, 1, 255], [0, 0, 3]], dtype=np.uint8)
    msg = image_from_array(raw, "mono8", STAMP, "c", step=5)
    assert mask_from_image(msg).tolist() == [[False, True, True], [False, False, True]]
    assert mask_from_image({**msg, "encoding": "8UC1"}).tolist() == [[False, True, True], [False, False, True]]
    with pytest.raises(MessageConversionError, match="'rgb8' for a mask"):
        mask_from_image({**msg, "encoding": "rgb8"})


def base_msg(**over):
    msg = dict(height=2, width=3, encoding="rgb8", is_bigendian=0, step=9, data=bytes(18))
    msg.update(over)
    return msg


@pytest.mark.parametrize(
    "over,match",
    [
        (dict(encoding="yuv422"), r"Image\.encoding: unsupported 'yuv422'"),
        (dict(step=8), r"Image\.step: 8 is shorter than a rgb8 row of width 3"),
        (dict(data=bytes(17)), r"Image\.data: 17 bytes, expected step \* height = 9 \* 2 = 18"),
        (dict(is_bigendian=2), r"Image\.is_bigendian"),
        (dict(height=-1), r"Image\.height"),
        (dict(width=2.5), r"Image\.width"),
    ],
)
def test_refusals_name_the_field(over, match):
    with pytest.raises(MessageConversionError, match=match):
        image_to_array(base_msg(**over))


def test_missing_field_named():
    msg = base_msg()
    del msg["step"]
    with pytest.raises(MessageConversionError, match="missing field 'step'"):
        image_to_array(msg)


def test_colour_view_refuses_depth_encodings():
    msg = image_from_array(np.zeros((2, 2), np.uint16), "mono16", STAMP, "c")
    with pytest.raises(MessageConversionError, match="'mono16' for a colour view"):
        image_to_rgb8(msg)


def test_builder_refuses_wrong_shape_or_dtype():
    with pytest.raises(MessageConversionError, match=r"rgb8 needs shape \[H,W,3\]"):
        image_from_array(np.zeros((2, 2), np.uint8), "rgb8", STAMP, "c")
    with pytest.raises(MessageConversionError, match="needs dtype uint16"):
        image_from_array(np.zeros((2, 2), np.int32), "16UC1", STAMP, "c")
    with pytest.raises(MessageConversionError, match="Image.step"):
        image_from_array(np.zeros((2, 2), np.uint8), "mono8", STAMP, "c", step=1)
