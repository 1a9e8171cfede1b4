"""Plain data types shared by the core, the bag reader, the replay and the node.

Convention: every pose is a 4x4 float64 `T_<to>_<from>` matrix; cameras use the
OpenCV optical axes (x right, y down, z forward). Stamps are integer pairs.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, order=True)
class Stamp:
    """A ROS time stamp kept as integers; never converted through a float."""

    sec: int
    nanosec: int

    def __post_init__(self) -> None:
        if not (0 <= int(self.nanosec) < 1_000_000_000):
            raise ValueError(f"nanosec must be in [0, 1e9), got {self.nanosec}")

    def to_tum(self) -> str:
        """Seconds as TUM writes them, exactly: f"{sec}.{nanosec:09d}"."""
        return f"{self.sec}.{self.nanosec:09d}"

    @classmethod
    def from_msg(cls, stamp) -> "Stamp":
        """From any object with `sec` and `nanosec` fields (builtin_interfaces/Time)."""
        return cls(int(stamp.sec), int(stamp.nanosec))

    def __str__(self) -> str:
        return self.to_tum()


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of one image.

    Convention: K is row-major 3x3 with fx=K[0,0], fy=K[1,1], cx=K[0,2], cy=K[1,2]
    in pixels, pixel centres at integer coordinates (OpenCV). D holds plumb_bob
    coefficients (k1, k2, t1, t2, k3) or is empty.
    """

    K: np.ndarray
    width: int
    height: int
    D: np.ndarray = field(default_factory=lambda: np.zeros(0))
    distortion_model: str = "plumb_bob"

    @property
    def has_distortion(self) -> bool:
        return self.D.size > 0 and bool(np.any(self.D != 0))


@dataclass
class Frame:
    """One training view: the estimation input. Holds no ground truth by design."""

    stamp: Stamp
    rgb: np.ndarray  # [H,W,3] uint8
    mask: np.ndarray  # [H,W] bool, True = probe
    camera: CameraIntrinsics
    frame_id: str = "camera_optical_frame"


@dataclass
class EvalView:
    """A held-out view with its ground-truth pose (evaluation only)."""

    stamp: Stamp
    rgb: np.ndarray  # [H,W,3] uint8
    camera: CameraIntrinsics
    T_world_camera: np.ndarray  # [4,4]


@dataclass
class GroundTruth:
    """Everything the estimator must never see: training poses and /eval views."""

    T_world_camera: dict[Stamp, np.ndarray] = field(default_factory=dict)
    eval_views: list[EvalView] = field(default_factory=list)
    frame_id: str = "world"

    @property
    def empty(self) -> bool:
        return not self.T_world_camera and not self.eval_views


@dataclass
class CaptureBag:
    """What a capture bag holds, split so that `frames` can go to the estimator alone."""

    frames: list[Frame]
    ground_truth: GroundTruth
    notes: list[str] = field(default_factory=list)  # what was kept, dropped, and why
