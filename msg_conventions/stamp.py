"""builtin_interfaces/Time <-> Stamp and integer nanoseconds (never through a float)."""
from __future__ import annotations

from typing import Any

from msg_conventions.fields import fill_message, get_field
from poseprobe_ros.core.errors import MessageConversionError
from poseprobe_ros.core.types import Stamp

NS_PER_SEC = 1_000_000_000


def stamp_from_msg(time_msg: Any) -> Stamp:
    """Stamp of a builtin_interfaces/Time-like object (fields `sec`, `nanosec`), checked to be integers."""
    sec = get_field(time_msg, "sec", "Time")
    nanosec = get_field(time_msg, "nanosec", "Time")
    if isinstance(sec, bool) or isinstance(nanosec, bool) or int(sec) != sec or int(nanosec) != nanosec:
        raise MessageConversionError(f"Time: sec and nanosec must be integers, got {sec!r}, {nanosec!r}")
    if not 0 <= int(nanosec) < NS_PER_SEC:
        raise MessageConversionError(f"Time.nanosec: expected 0 <= nanosec < 1e9, got {nanosec}")
    return Stamp(int(sec), int(nanosec))


def header_stamp(msg: Any) -> Stamp:
    """Stamp of `msg.header.stamp`."""
    return stamp_from_msg(get_field(get_field(msg, "header", type(msg).__name__), "stamp", "Header"))


def stamp_to_msg(stamp: Stamp, msg_class: type | None = None) -> Any:
    """A builtin_interfaces/Time as a plain dict, or an instance of `msg_class`."""
    plain = {"sec": int(stamp.sec), "nanosec": int(stamp.nanosec)}
    return fill_message(msg_class, plain) if msg_class is not None else plain


def header_to_msg(stamp: Stamp, frame_id: str) -> dict:
    """A std_msgs/Header as a plain dict."""
    return {"stamp": stamp_to_msg(stamp), "frame_id": str(frame_id)}


def stamp_to_ns(stamp: Stamp) -> int:
    """Integer nanoseconds since the epoch: sec * 1e9 + nanosec (exact)."""
    return int(stamp.sec) * NS_PER_SEC + int(stamp.nanosec)


def stamp_from_ns(ns: int) -> Stamp:
    """Stamp of integer nanoseconds; nanosec stays in [0, 1e9) also for negative times."""
    if isinstance(ns, float):
        raise TypeError("stamp_from_ns takes integer nanoseconds, not a float")
    sec, nanosec = divmod(int(ns), NS_PER_SEC)
    return Stamp(sec, nanosec)
