"""The anytime pose-probe session (no rclpy): `ProbeSession` and the records it exchanges with its users."""
from poseprobe_ros.session.config import (
    DEVICES,
    KEYFRAME_MODES,
    KeyframePose,
    RenderOutput,
    SessionConfig,
    SessionOutputs,
    SessionState,
    SessionStatus,
)
from poseprobe_ros.session.geometry import pose_moved, scaled_camera
from poseprobe_ros.session.inputs import frame_from_pair
from poseprobe_ros.session.session import ProbeSession, default_pipeline_factory

__all__ = [
    "DEVICES",
    "KEYFRAME_MODES",
    "KeyframePose",
    "ProbeSession",
    "RenderOutput",
    "SessionConfig",
    "SessionOutputs",
    "SessionState",
    "SessionStatus",
    "default_pipeline_factory",
    "frame_from_pair",
    "pose_moved",
    "scaled_camera",
]
