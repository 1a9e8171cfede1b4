"""The arm's flange poses T_base_flange over time, and the pose at an image's stamp.

Exact stamps are taken as they are; between the messages of a stream the pose is interpolated
(rotation by slerp, translation linearly). An image outside the stream, in a gap longer than
`max_gap_s` (default: `gap_periods` times the stream's median period), or between messages of
different base frames gets no pose and a reason: a guessed flange pose would corrupt the hand-eye.
"""
from __future__ import annotations

import bisect
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation, Slerp


@dataclass
class FlangeTrackConfig:
    """How far the track may interpolate."""

    gap_periods: float = field(default=3.0, metadata={"param": "arm_gap_periods", "above": 0.0})
    """A gap between neighbouring messages longer than this many median periods is not interpolated."""
    max_gap_s: float | None = field(default=None, metadata={"above": 0.0})
    """An explicit gap limit in seconds; overrides gap_periods when set."""
    max_messages: int = 100_000
    """The oldest messages are dropped beyond this (a 500 Hz stream: 200 s)."""


@dataclass(frozen=True)
class ArmPose:
    """The flange pose at one image stamp, or the reason there is none."""

    T_base_flange: np.ndarray | None
    base_frame: str
    how: str
    """'exact', 'interpolated', or why there is no pose."""

    @property
    def ok(self) -> bool:
        return self.T_base_flange is not None


class FlangeTrack:
    """Time-ordered flange poses; `add` refuses bad messages with a reason, `at` looks a stamp up."""

    def __init__(self, config: FlangeTrackConfig | None = None) -> None:
        self.config = config or FlangeTrackConfig()
        self._stamps: list[int] = []
        self._poses: list[np.ndarray] = []
        self._frames: list[str] = []

    def __len__(self) -> int:
        return len(self._stamps)

    def clear(self) -> None:
        self._stamps, self._poses, self._frames = [], [], []

    def add(self, stamp_ns: int, base_frame: str, T_base_flange: np.ndarray) -> str | None:
        """Store one message; returns why it was refused (None when stored). A stamp older than the newest
        is refused: the arm's clock must not run backwards. A repeated stamp replaces the stored pose."""
        T = np.asarray(T_base_flange, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            return f"flange pose at {stamp_ns} ns: non-finite or not 4x4"
        if not base_frame:
            return f"flange pose at {stamp_ns} ns: empty header.frame_id (expected the robot's base frame)"
        if self._stamps and stamp_ns < self._stamps[-1]:
            return (f"flange pose at {stamp_ns} ns is older than the newest ({self._stamps[-1]} ns): "
                    f"out-of-order stamps are refused")
        if self._stamps and stamp_ns == self._stamps[-1]:
            self._poses[-1], self._frames[-1] = T, base_frame
            return None
        self._stamps.append(int(stamp_ns))
        self._poses.append(T)
        self._frames.append(base_frame)
        if len(self._stamps) > self.config.max_messages:
            del self._stamps[0], self._poses[0], self._frames[0]
        return None

    def max_gap_ns(self) -> float:
        """The longest gap interpolated across, in ns."""
        if self.config.max_gap_s is not None:
            return self.config.max_gap_s * 1e9
        if len(self._stamps) < 2:
            return 0.0
        return self.config.gap_periods * float(np.median(np.diff(self._stamps)))

    def at(self, stamp_ns: int) -> ArmPose:
        """The flange pose at `stamp_ns`: exact, interpolated, or none with the reason."""
        if not self._stamps:
            return ArmPose(None, "", "no flange pose received")
        k = bisect.bisect_left(self._stamps, stamp_ns)
        if k < len(self._stamps) and self._stamps[k] == stamp_ns:
            return ArmPose(self._poses[k].copy(), self._frames[k], "exact")
        if k == 0 or k == len(self._stamps):
            first, last = self._stamps[0], self._stamps[-1]
            return ArmPose(None, self._frames[0], f"image stamp {stamp_ns} ns outside the flange poses' range "
                                                  f"[{first}, {last}] ns")
        a, b = k - 1, k
        if self._frames[a] != self._frames[b]:
            return ArmPose(None, self._frames[b], f"base frame changed from '{self._frames[a]}' to "
                                                  f"'{self._frames[b]}' around the image stamp")
        gap = self._stamps[b] - self._stamps[a]
        if gap > self.max_gap_ns():
            return ArmPose(None, self._frames[a], f"flange poses have a {gap / 1e9:.3f} s gap around the image "
                                                  f"stamp (limit {self.max_gap_ns() / 1e9:.3f} s)")
        return ArmPose(interpolate(self._poses[a], self._poses[b], (stamp_ns - self._stamps[a]) / gap),
                       self._frames[a], "interpolated")

    def base_frames(self) -> list[str]:
        """The base frame names seen, in order of first appearance."""
        return list(dict.fromkeys(self._frames))


def interpolate(T_a: np.ndarray, T_b: np.ndarray, w: float) -> np.ndarray:
    """SE(3) between T_a (w=0) and T_b (w=1): slerp of the rotation, linear translation."""
    slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([T_a[:3, :3], T_b[:3, :3]])))
    T = np.eye(4)
    T[:3, :3] = slerp([w]).as_matrix()[0]
    T[:3, 3] = (1.0 - w) * T_a[:3, 3] + w * T_b[:3, 3]
    return T
