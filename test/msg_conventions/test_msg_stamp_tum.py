"""Stamps stay integer pairs: builtin_interfaces/Time, nanoseconds, and TUM lines."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from msg_conventions.stamp import header_stamp, stamp_from_msg, stamp_from_ns, stamp_to_msg, stamp_to_ns
from msg_conventions.tum import TumFormatError, format_tum, format_tum_line, parse_stamp, parse_tum, parse_tum_line
from poseprobe_ros.core.errors import MessageConversionError
from poseprobe_ros.core.geometry.quaternion import pose_to_matrix
from poseprobe_ros.core.types import Stamp

secs = st.integers(-(2**31), 2**31 - 1)
nanos = st.integers(0, 999_999_999)


@settings(max_examples=200, deadline=None)
@given(secs, nanos)
def test_stamp_round_trips(sec, nanosec):
    stamp = Stamp(sec, nanosec)
    assert stamp_from_ns(stamp_to_ns(stamp)) == stamp
    assert stamp_to_ns(stamp) == sec * 1_000_000_000 + nanosec
    assert stamp_from_msg(stamp_to_msg(stamp)) == stamp
    assert stamp_from_msg(SimpleNamespace(sec=sec, nanosec=nanosec)) == stamp


def test_convention_negative_ns():
    assert stamp_from_ns(-1) == Stamp(-1, 999_999_999)


def test_stamp_refusals():
    with pytest.raises(TypeError):
        stamp_from_ns(1.5)
    with pytest.raises(MessageConversionError, match="Time.nanosec"):
        stamp_from_msg({"sec": 1, "nanosec": 1_000_000_000})
    with pytest.raises(MessageConversionError, match="integers"):
        stamp_from_msg({"sec": 1.5, "nanosec": 0})
    with pytest.raises(MessageConversionError, match="missing field 'header'"):
        header_stamp({"stamp": {}})


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 2**40), nanos, st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3), st.lists(st.floats(-1, 1), min_size=4, max_size=4))
def test_tum_line_round_trip(sec, nanosec, t, q):
    if np.linalg.norm(q) < 1e-3:
        q = [0, 0, 0, 1]
    stamp, T = Stamp(sec, nanosec), pose_to_matrix(t, q)
    line = format_tum_line(stamp, T)
    assert line.split()[0] == f"{sec}.{nanosec:09d}"
    got_stamp, got_T = parse_tum_line(line)
    assert got_stamp == stamp
    np.testing.assert_array_equal(got_T[:3, 3], T[:3, 3])  # repr floats read back exactly
    np.testing.assert_allclose(got_T, T, atol=1e-12)


def test_stamp_text_is_never_a_float():
    # 1700000000.123456789 is not representable as a float64 to the nanosecond
    assert parse_stamp("1700000000.123456789") == Stamp(1_700_000_000, 123_456_789)
    assert parse_stamp("12.5") == Stamp(12, 500_000_000)
    assert parse_stamp("7") == Stamp(7, 0)


@pytest.mark.parametrize(
    "line,match",
    [
        ("1.0 0 0 0 0 0 0", "expected 8 fields"),
        ("1.0 0 0 x 0 0 0 1", "non-numeric"),
        ("1.0123456789 0 0 0 0 0 0 1", "at most 9 fraction digits"),
        ("1e9 0 0 0 0 0 0 1", "stamp '1e9'"),
        ("1.0 0 0 0 0 0 0 0", "zero norm"),
        ("1.0 nan 0 0 0 0 0 1", "non-finite"),
    ],
)
def test_malformed_lines_name_the_line(line, match):
    text = "# header\n0.000000001 0 0 0 0 0 0 1\n\n" + line + "\n"
    with pytest.raises(TumFormatError, match=f"line 4: .*{match}"):
        parse_tum(text)


def test_whole_file_round_trip():
    entries = [(Stamp(5, 1), np.eye(4)), (Stamp(6, 999_999_999), pose_to_matrix([1, 2, 3], [0, 1, 0, 0]))]
    text = format_tum(entries)
    assert text.splitlines()[0].startswith("5.000000001 0.0 0.0 0.0 0.0 0.0 0.0 1.0")
    got = parse_tum(text)
    assert [s for s, _ in got] == [s for s, _ in entries]
    for (_, a), (_, b) in zip(got, entries):
        np.testing.assert_allclose(a, b, atol=1e-15)
