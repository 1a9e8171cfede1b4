"""Field access that works on any message-like object: rclpy messages, bag-decoded ones, dicts, stand-ins.

Convention: a "plain" message is nested dicts/lists of Python scalars, with `bytes`
for uint8[] fields; that is what the builders return and what the bag writer encodes.
"""
from __future__ import annotations

import array
import importlib
from typing import Any

import numpy as np

from poseprobe_ros.core.errors import MessageConversionError

_MISSING = object()


def get_field(msg: Any, name: str, what: str = "message") -> Any:
    """`msg.name` or `msg[name]`; MessageConversionError naming the field when absent."""
    if isinstance(msg, dict):
        value = msg.get(name, _MISSING)
    else:
        value = getattr(msg, name, _MISSING)
    if value is _MISSING:
        raise MessageConversionError(f"{what}: missing field '{name}'")
    return value


def field_names(msg: Any) -> list[str]:
    """Field names of an rclpy message, an mcap_ros2-decoded message, a dict or a plain object."""
    if isinstance(msg, dict):
        return list(msg)
    getter = getattr(type(msg), "get_fields_and_field_types", None)
    if getter is not None:  # rclpy message
        return list(getter())
    slots = getattr(type(msg), "__slots__", None)
    if slots:
        return [s for s in slots if not s.startswith("_")]
    return [k for k in vars(msg) if not k.startswith("_")]


def buffer_bytes(value: Any, what: str = "data") -> bytes | memoryview:
    """The raw bytes of a uint8[] field (bytes, bytearray, memoryview, array('B'), list, uint8 ndarray)."""
    if isinstance(value, (bytes, bytearray)):
        return value
    if isinstance(value, memoryview):
        return value.cast("B") if value.format != "B" else value
    if isinstance(value, array.array):
        return memoryview(value).cast("B")
    if isinstance(value, np.ndarray):
        return np.ascontiguousarray(value, dtype=np.uint8).tobytes()
    if isinstance(value, (list, tuple)):
        try:
            return bytes(value)
        except (TypeError, ValueError) as exc:
            raise MessageConversionError(f"{what}: expected bytes in 0..255 ({exc})") from None
    raise MessageConversionError(f"{what}: expected a byte buffer, got {type(value).__name__}")


def to_plain(msg: Any) -> Any:
    """Nested dicts/lists/scalars (bytes for byte buffers) from any message-like object."""
    if msg is None or isinstance(msg, (bool, int, float, str, bytes)):
        return msg
    if isinstance(msg, (bytearray, memoryview)):
        return bytes(msg)
    if isinstance(msg, np.generic):
        return msg.item()
    if isinstance(msg, np.ndarray):
        return msg.tobytes() if msg.dtype == np.uint8 else msg.tolist()
    if isinstance(msg, array.array):
        return msg.tobytes() if msg.typecode == "B" else msg.tolist()
    if isinstance(msg, (list, tuple)):
        return [to_plain(v) for v in msg]
    if isinstance(msg, dict):
        return {k: to_plain(v) for k, v in msg.items()}
    types = _rclpy_field_types(msg)
    out = {}
    for name in field_names(msg):
        value = getattr(msg, name)
        if types.get(name) == "octet" and isinstance(value, bytes) and len(value) == 1:
            out[name] = value[0]  # rclpy holds a `byte` field as bytes of length 1; CDR wants the integer
        elif types.get(name, "").startswith("sequence<octet") and isinstance(value, list):
            out[name] = b"".join(value)
        else:
            out[name] = to_plain(value)
    return out


def _rclpy_field_types(msg: Any) -> dict[str, str]:
    getter = getattr(type(msg), "get_fields_and_field_types", None)
    return getter() if getter is not None else {}


def _sequence_element_class(msg_class: type, name: str) -> type | None:
    """rclpy class of the elements of a sequence-of-messages field, e.g. Pose for PoseArray.poses."""
    types = getattr(msg_class, "get_fields_and_field_types", lambda: {})()
    spec = types.get(name, "")
    inner = spec[len("sequence<"):-1] if spec.startswith("sequence<") else spec.split("[", 1)[0]
    inner = inner.split(",", 1)[0]
    if "/" not in inner:
        return None
    pkg, type_name = inner.split("/", 1)
    return getattr(importlib.import_module(f"{pkg}.msg"), type_name)


def fill_message(msg_class: type, plain: dict) -> Any:
    """An instance of `msg_class` (e.g. rclpy's sensor_msgs.msg.Image) with the values of a plain dict."""
    msg = msg_class()
    _fill(msg, plain)
    return msg


def _fill(msg: Any, plain: dict) -> None:
    types = _rclpy_field_types(msg)
    for name, value in plain.items():
        if types.get(name) == "octet" and isinstance(value, int):
            setattr(msg, name, bytes([value]))
        elif isinstance(value, dict):
            _fill(getattr(msg, name), value)
        elif isinstance(value, list) and value and isinstance(value[0], dict):
            cls = _sequence_element_class(type(msg), name)
            if cls is None:
                raise MessageConversionError(f"{type(msg).__name__}.{name}: cannot tell the element type")
            setattr(msg, name, [fill_message(cls, v) for v in value])
        else:
            setattr(msg, name, value)
