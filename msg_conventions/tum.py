"""TUM trajectory lines (`stamp tx ty tz qx qy qz qw`), the `poses_tum.txt` of the results.

Convention: the stamp is written exactly as f"{sec}.{nanosec:09d}" and read back as
that integer pair, digit by digit, never through a float (so for a negative `sec`
the text is the pair, not the decimal value). The pose is T_a_b with the quaternion
in (x, y, z, w) order, w >= 0 on output. Floats are written with `repr`, which
reads back to the same float64.
"""
from __future__ import annotations

import re
from typing import Iterable

import numpy as np

from poseprobe_ros.core.errors import MessageConversionError
from poseprobe_ros.core.geometry.quaternion import matrix_to_pose, pose_to_matrix
from poseprobe_ros.core.types import Stamp

_STAMP = re.compile(r"^(-?\d+)(?:\.(\d{1,9}))?$")


class TumFormatError(MessageConversionError):
    """A TUM line is malformed (message names the line number)."""


def format_stamp(stamp: Stamp) -> str:
    """f"{sec}.{nanosec:09d}"."""
    return f"{int(stamp.sec)}.{int(stamp.nanosec):09d}"


def parse_stamp(text: str, line_number: int = 0) -> Stamp:
    """Stamp of "sec" or "sec.fraction" (at most 9 fraction digits, right-padded with zeros)."""
    match = _STAMP.match(text)
    if not match:
        raise TumFormatError(
            f"line {line_number}: stamp {text!r} is not 'sec.nanosec' with at most 9 fraction digits"
        )
    fraction = match.group(2) or ""
    return Stamp(int(match.group(1)), int(fraction.ljust(9, "0")))


def format_tum_line(stamp: Stamp, T_a_b: np.ndarray) -> str:
    """One TUM line (no newline) for the pose T_a_b at `stamp`."""
    T_a_b = np.asarray(T_a_b, dtype=np.float64)
    if T_a_b.shape != (4, 4) or not np.all(np.isfinite(T_a_b)):
        raise TumFormatError(f"stamp {format_stamp(stamp)}: pose must be a finite 4x4 matrix")
    t, q = matrix_to_pose(T_a_b)
    return " ".join([format_stamp(stamp)] + [repr(float(v)) for v in (*t, *q)])


def parse_tum_line(line: str, line_number: int = 0) -> tuple[Stamp, np.ndarray]:
    """(stamp, T_a_b [4,4]) of one TUM line; TumFormatError naming `line_number` if malformed."""
    fields = line.split()
    if len(fields) != 8:
        raise TumFormatError(f"line {line_number}: expected 8 fields 'stamp tx ty tz qx qy qz qw', got {len(fields)}")
    stamp = parse_stamp(fields[0], line_number)
    try:
        values = [float(v) for v in fields[1:]]
    except ValueError:
        raise TumFormatError(f"line {line_number}: non-numeric pose field in {line.strip()!r}") from None
    try:
        return stamp, pose_to_matrix(values[:3], values[3:])
    except ValueError as exc:
        raise TumFormatError(f"line {line_number}: {exc}") from None


def format_tum(entries: Iterable[tuple[Stamp, np.ndarray]]) -> str:
    """A whole poses_tum.txt: one line per (stamp, T_a_b), each ending in a newline."""
    return "".join(format_tum_line(stamp, T) + "\n" for stamp, T in entries)


def parse_tum(text: str) -> list[tuple[Stamp, np.ndarray]]:
    """All (stamp, T_a_b) of a TUM text; blank lines and '#' comments are skipped."""
    out = []
    for number, line in enumerate(text.splitlines(), start=1):
        if line.strip() and not line.lstrip().startswith("#"):
            out.append(parse_tum_line(line, number))
    return out
