"""sensor_msgs/Image <-> numpy arrays (the views the probe method consumes).

Convention: arrays are row-major [H,W] (one channel) or [H,W,C], pixel (row, col)
= (v, u) with u right and v down; channel order is the encoding's (bgr8 stays
B,G,R in `image_to_array`; `image_to_rgb8` reorders to R,G,B). `step` is the row
length in bytes and may exceed width * channels * bytes (row padding);
`is_bigendian` applies to 16- and 32-bit encodings.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from msg_conventions.fields import buffer_bytes, fill_message, get_field
from msg_conventions.stamp import header_to_msg
from poseprobe_ros.core.errors import MessageConversionError
from poseprobe_ros.core.types import Stamp

# encoding -> (numpy dtype kind+size, channels)
ENCODINGS: dict[str, tuple[str, int]] = {
    "rgb8": ("u1", 3),
    "bgr8": ("u1", 3),
    "rgba8": ("u1", 4),
    "bgra8": ("u1", 4),
    "mono8": ("u1", 1),
    "mono16": ("u2", 1),
    "16UC1": ("u2", 1),
    "32FC1": ("f4", 1),
}
# Encodings that can serve as a colour training view, and how to reach RGB from each.
COLOUR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8")
MASK_ENCODINGS = ("mono8", "8UC1")


def _layout(encoding: str) -> tuple[str, int]:
    if encoding not in ENCODINGS:
        raise MessageConversionError(
            f"Image.encoding: unsupported {encoding!r} (expected one of {', '.join(ENCODINGS)})"
        )
    return ENCODINGS[encoding]


def _as_count(msg: Any, name: str) -> int:
    value = get_field(msg, name, "Image")
    if isinstance(value, bool) or int(value) != value or int(value) < 0:
        raise MessageConversionError(f"Image.{name}: expected a non-negative integer, got {value!r}")
    return int(value)


def image_to_array(msg: Any) -> np.ndarray:
    """Pixel array of an Image: [H,W] for one channel, else [H,W,C]; native byte order; a copy.

    Raises MessageConversionError naming the field for an unsupported `encoding`, a
    `step` shorter than a row, or `data` whose length is not step * height.
    """
    encoding = str(get_field(msg, "encoding", "Image"))
    kind, channels = _layout(encoding)
    height, width, step = _as_count(msg, "height"), _as_count(msg, "width"), _as_count(msg, "step")
    big = _as_count(msg, "is_bigendian")
    if big not in (0, 1):
        raise MessageConversionError(f"Image.is_bigendian: expected 0 or 1, got {big}")
    itemsize = int(kind[1])
    row_bytes = width * channels * itemsize
    if step < row_bytes:
        raise MessageConversionError(
            f"Image.step: {step} is shorter than a {encoding} row of width {width} ({row_bytes} bytes)"
        )
    data = buffer_bytes(get_field(msg, "data", "Image"), "Image.data")
    if len(data) != step * height:
        raise MessageConversionError(
            f"Image.data: {len(data)} bytes, expected step * height = {step} * {height} = {step * height}"
        )
    rows = np.frombuffer(data, dtype=np.uint8).reshape(height, step)[:, :row_bytes]  # [H, row_bytes]
    dtype = np.dtype(kind).newbyteorder(">" if big else "<") if itemsize > 1 else np.dtype(kind)
    pixels = np.ascontiguousarray(rows).view(dtype).astype(np.dtype(kind), copy=True)  # [H, W*C]
    return pixels.reshape(height, width) if channels == 1 else pixels.reshape(height, width, channels)


def image_to_rgb8(msg: Any) -> np.ndarray:
    """uint8 RGB [H,W,3] of a colour training view (rgb8, bgr8, rgba8, bgra8, mono8); others refused."""
    encoding = str(get_field(msg, "encoding", "Image"))
    if encoding not in COLOUR_ENCODINGS:
        raise MessageConversionError(
            f"Image.encoding: unsupported {encoding!r} for a colour view (expected one of {', '.join(COLOUR_ENCODINGS)})"
        )
    pixels = image_to_array(msg)
    if encoding == "mono8":
        return np.repeat(pixels[:, :, None], 3, axis=2)  # [H,W,3]
    if encoding in ("bgr8", "bgra8"):
        return np.ascontiguousarray(pixels[:, :, 2::-1])  # B,G,R(,A) -> R,G,B
    return np.ascontiguousarray(pixels[:, :, :3])


def mask_from_image(msg: Any) -> np.ndarray:
    """bool [H,W] of a mono8 mask: 0 = not probe, anything else = probe."""
    encoding = str(get_field(msg, "encoding", "Image"))
    if encoding not in MASK_ENCODINGS:
        raise MessageConversionError(
            f"Image.encoding: unsupported {encoding!r} for a mask (expected one of {', '.join(MASK_ENCODINGS)})"
        )
    plain = msg if encoding == "mono8" else {**_image_fields(msg), "encoding": "mono8"}
    return image_to_array(plain) != 0


def _image_fields(msg: Any) -> dict:
    return {k: get_field(msg, k, "Image") for k in ("height", "width", "step", "is_bigendian", "data")}


def image_from_array(
    pixels: np.ndarray,
    encoding: str,
    stamp: Stamp,
    frame_id: str,
    msg_class: type | None = None,
    step: int | None = None,
    is_bigendian: bool = False,
) -> Any:
    """An Image (plain dict, or `msg_class` instance) holding `pixels` in `encoding`.

    Args:
        pixels: [H,W] or [H,W,C] array in the encoding's channel order and dtype
            (uint8 for *8, uint16 for mono16/16UC1, float32 for 32FC1; a bool mask is
            accepted for mono8 and written as 0/255).
        step: row length in bytes; larger than the packed row adds zero padding.
        is_bigendian: byte order of 16/32-bit samples.
    """
    kind, channels = _layout(encoding)
    arr = np.asarray(pixels)
    if arr.dtype == np.bool_ and encoding == "mono8":
        arr = arr.astype(np.uint8) * 255
    if arr.ndim == 3 and channels == 1 and arr.shape[2] == 1:
        arr = arr[:, :, 0]  # [H,W,1] -> [H,W]
    expected_ndim = 2 if channels == 1 else 3
    if arr.ndim != expected_ndim or (channels > 1 and arr.shape[2] != channels):
        raise MessageConversionError(
            f"Image.data: {encoding} needs shape [H,W{'' if channels == 1 else f',{channels}'}], got {list(arr.shape)}"
        )
    if arr.dtype != np.dtype(kind):
        if np.dtype(kind).kind == "f" and arr.dtype.kind == "f":
            arr = arr.astype(np.float32)
        else:
            raise MessageConversionError(f"Image.data: {encoding} needs dtype {np.dtype(kind)}, got {arr.dtype}")
    height, width = arr.shape[:2]
    itemsize = int(kind[1])
    row_bytes = width * channels * itemsize
    step = row_bytes if step is None else int(step)
    if step < row_bytes:
        raise MessageConversionError(f"Image.step: {step} is shorter than a row ({row_bytes} bytes)")
    order = ">" if is_bigendian else "<"
    packed = arr.astype(arr.dtype.newbyteorder(order) if itemsize > 1 else arr.dtype)
    rows = np.zeros((height, step), dtype=np.uint8)  # [H, step]
    rows[:, :row_bytes] = np.ascontiguousarray(packed).view(np.uint8).reshape(height, row_bytes)
    plain = {
        "header": header_to_msg(stamp, frame_id),
        "height": int(height),
        "width": int(width),
        "encoding": encoding,
        "is_bigendian": int(bool(is_bigendian)),
        "step": int(step),
        "data": rows.tobytes(),
    }
    return fill_message(msg_class, plain) if msg_class is not None else plain
