"""Session outputs -> ROS messages (plain dicts), one layer shared by the node (publishers) and the replay (output.mcap).

Convention: poses are T_probe_camera of the optical frame, `header.frame_id` = the
probe frame, `header.stamp` = the keyframe image's stamp; renders carry the stamp
of the pose they were rendered at and the camera's optical frame_id; depth is
32FC1 metres-or-scene-units along the optical axis (z), 0 where nothing was hit.
/tf_static (when enabled) carries flange -> camera optical frame (X = T_flange_camera)
and base -> probe (T_base_probe), as easy_handeye2 publishes a calibration.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from msg_conventions import topics
from msg_conventions.camera_info import camera_info_from_intrinsics
from msg_conventions.image import image_from_array
from msg_conventions.pose import (
    pose_array_from_matrices,
    pose_from_matrix,
    pose_stamped_from_matrix,
    transform_stamped_from_matrix,
)
from msg_conventions.qos import LATCHED, RELIABLE, RESULTS, QosSpec
from msg_conventions.stamp import header_to_msg, stamp_from_ns
from poseprobe_ros.core.types import Stamp
from poseprobe_ros.session import KeyframePose, RenderOutput, SessionStatus

POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_ARRAY = "geometry_msgs/msg/PoseArray"
IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
MARKER = "visualization_msgs/msg/Marker"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"

# DiagnosticStatus levels.
LEVEL_OK, LEVEL_WARN, LEVEL_ERROR = 0, 1, 2


@dataclass(frozen=True)
class OutputTopic:
    """One published topic: default (node-relative) name, message type and QoS."""

    name: str
    msgtype: str
    qos: QosSpec


# Keys are what `MessageOutputs` emits; names resolve under the node (`~/` = /<node>/).
OUTPUT_TOPICS: dict[str, OutputTopic] = {
    "camera_pose": OutputTopic(topics.CAMERA_POSE, POSE_STAMPED, RESULTS),
    "keyframe_poses": OutputTopic(topics.KEYFRAME_POSES, POSE_ARRAY, LATCHED),
    "rendered_image": OutputTopic(topics.RENDERED_IMAGE, IMAGE, RELIABLE),
    "rendered_depth": OutputTopic(topics.RENDERED_DEPTH, IMAGE, RELIABLE),
    "rendered_camera_info": OutputTopic(topics.RENDERED_CAMERA_INFO, CAMERA_INFO, RELIABLE),
    "probe_marker": OutputTopic(topics.PROBE_MARKER, MARKER, LATCHED),
    "diagnostics": OutputTopic(topics.DIAGNOSTICS, DIAGNOSTIC_ARRAY, RELIABLE),
    "hand_eye": OutputTopic(topics.HAND_EYE, POSE_STAMPED, LATCHED),
    "probe_pose": OutputTopic(topics.PROBE_POSE, POSE_STAMPED, LATCHED),
    "keyframe_poses_base": OutputTopic(topics.KEYFRAME_POSES_BASE, POSE_ARRAY, LATCHED),
    # tf2_ros StaticTransformBroadcaster's QoS (reliable, transient local, depth 1); only with `tf_static`.
    "tf_static": OutputTopic(topics.TF_STATIC, TF_MESSAGE, LATCHED),
}


def resolve_topic(name: str, node_name: str) -> str:
    """Absolute name of a node-relative topic as rclpy resolves it in the root namespace."""
    if name.startswith("~/"):
        return f"/{node_name}/{name[2:]}"
    return name if name.startswith("/") else f"/{name}"


def camera_pose_msg(pose: KeyframePose, probe_frame: str) -> dict:
    """PoseStamped of one keyframe: T_probe_camera, stamp = its image's."""
    return pose_stamped_from_matrix(pose.T_probe_camera, pose.stamp, probe_frame)


def keyframe_poses_msg(poses: list[KeyframePose], probe_frame: str, stamp: Stamp) -> dict:
    """PoseArray of every published keyframe pose, in keyframe order."""
    return pose_array_from_matrices([p.T_probe_camera for p in poses], stamp, probe_frame)


def render_msgs(render: RenderOutput) -> tuple[dict, dict, dict]:
    """(rgb8 Image, 32FC1 depth Image, CameraInfo) of one render."""
    rgb = np.ascontiguousarray(np.asarray(render.rgb, dtype=np.uint8))
    depth = np.nan_to_num(np.asarray(render.depth, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    image = image_from_array(rgb, "rgb8", render.stamp, render.camera_frame_id)
    depth_msg = image_from_array(depth, "32FC1", render.stamp, render.camera_frame_id)
    info = camera_info_from_intrinsics(render.camera, render.stamp, render.camera_frame_id)
    return image, depth_msg, info


def probe_marker_msg(
    verts: np.ndarray, faces: np.ndarray, probe_frame: str, stamp: Stamp, max_triangles: int = 20000
) -> dict:
    """visualization_msgs/Marker TRIANGLE_LIST of the probe mesh (every k-th face past `max_triangles`)."""
    verts = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(faces) > max_triangles:
        faces = faces[:: int(np.ceil(len(faces) / max_triangles))]
    corners = verts[faces].reshape(-1, 3)  # [F*3, 3] triangle corners in order
    return {
        "header": header_to_msg(stamp, probe_frame),
        "ns": "probe",
        "id": 0,
        "type": 11,  # TRIANGLE_LIST
        "action": 0,  # ADD
        "pose": pose_from_matrix(np.eye(4)),
        "scale": {"x": 1.0, "y": 1.0, "z": 1.0},
        "color": {"r": 0.9, "g": 0.6, "b": 0.1, "a": 0.8},
        "lifetime": {"sec": 0, "nanosec": 0},
        "frame_locked": False,
        "points": [{"x": float(x), "y": float(y), "z": float(z)} for x, y, z in corners],
    }


def tf_static_msg(calibration, stamp: Stamp, flange_frame: str, camera_frame: str, probe_frame: str) -> dict:
    """TFMessage of the arm calibration: flange -> camera (X), base -> probe (T_base_probe); self-loops left out."""
    transforms = [
        transform_stamped_from_matrix(T, stamp, parent, child)
        for T, parent, child in ((calibration.X, flange_frame, camera_frame),
                                 (calibration.T_base_probe, calibration.base_frame, probe_frame))
        if parent and child and parent != child  # tf2 rejects an empty frame or a self transform
    ]
    return {"transforms": transforms}


def diagnostics_msg(status: SessionStatus, stamp: Stamp, node_name: str) -> dict:
    """DiagnosticArray with one status: state, keyframes, registered views, errors, iteration, losses, counters."""
    values = {
        "state": status.state,
        "keyframes": status.keyframes,
        "registered_views": status.registered,
        "iteration": status.iteration,
        "scene_model": status.scene,
        "arm_cell": status.arm,
        "last_error": status.last_error,
        "last_bad_input": status.last_problem,
        "last_rejection": status.last_rejection,
        "input_stall": status.input_stall,
    }
    values.update({f"loss_{k}": f"{v:.6g}" for k, v in sorted(status.losses.items())})
    values.update(status.counters)
    for i, (first, refined) in enumerate(zip(status.latency_first_pose_s, status.latency_refined_s)):
        values[f"keyframe_{i}_first_pose_latency_s"] = "" if first is None else f"{first:.3f}"
        values[f"keyframe_{i}_refined_pose_latency_s"] = "" if refined is None else f"{refined:.3f}"
    return {
        "header": header_to_msg(stamp, ""),
        "status": [
            {
                "level": int(status.level),
                "name": f"{node_name}: pose probe",
                "message": status.message,
                "hardware_id": node_name,
                "values": [{"key": k, "value": str(v)} for k, v in values.items()],
            }
        ],
    }


def wall_stamp() -> Stamp:
    """Now (system clock) as a Stamp."""
    return stamp_from_ns(time.time_ns())


class MessageOutputs:
    """A `SessionOutputs` sink that turns every output into plain ROS messages and hands them to `emit`.

    Args:
        emit: `emit(key, plain_message)` with key in OUTPUT_TOPICS (called from the session's threads;
            calls are serialised here).
        probe_frame: frame_id of poses and the mesh.
        node_name: for the diagnostics status name.
        clock: stamps of messages that have no image stamp (diagnostics, marker, PoseArray).
        tf_static: also emit the arm calibration as "tf_static" (a TFMessage; needs tf2_msgs where it is published).
    """

    def __init__(
        self,
        emit: Callable[[str, dict], None],
        probe_frame: str = "probe",
        node_name: str = "probe_node",
        clock: Callable[[], Stamp] = wall_stamp,
        max_marker_triangles: int = 20000,
        tf_static: bool = False,
    ) -> None:
        self._emit = emit
        self.probe_frame = probe_frame
        self.node_name = node_name
        self._clock = clock
        self.max_marker_triangles = max_marker_triangles
        self.tf_static = tf_static
        self._lock = threading.Lock()

    def _out(self, key: str, plain: dict) -> None:
        with self._lock:
            self._emit(key, plain)

    def publish_pose(self, pose: KeyframePose) -> None:
        self._out("camera_pose", camera_pose_msg(pose, self.probe_frame))

    def publish_keyframe_poses(self, poses: list[KeyframePose]) -> None:
        stamp = poses[-1].stamp if poses else self._clock()
        self._out("keyframe_poses", keyframe_poses_msg(poses, self.probe_frame, stamp))

    def publish_render(self, render: RenderOutput) -> None:
        image, depth, info = render_msgs(render)
        with self._lock:
            self._emit("rendered_image", image)
            self._emit("rendered_depth", depth)
            self._emit("rendered_camera_info", info)

    def publish_mesh(self, verts: np.ndarray, faces: np.ndarray) -> None:
        self._out("probe_marker", probe_marker_msg(verts, faces, self.probe_frame, self._clock(), self.max_marker_triangles))

    def publish_status(self, status: SessionStatus) -> None:
        self._out("diagnostics", diagnostics_msg(status, self._clock(), self.node_name))

    def publish_arm(self, calibration, stamps: list[Stamp], flange_frame: str,
                    camera_frame: str = "camera_optical_frame") -> None:
        """The arm cell's answer: ~/hand_eye (T_flange_camera), ~/probe_pose, ~/keyframe_poses_base, /tf_static."""
        if calibration is None or not calibration.ok:
            return
        stamp, base = (stamps[-1] if stamps else self._clock()), calibration.base_frame
        with self._lock:
            self._emit("hand_eye", pose_stamped_from_matrix(calibration.X, stamp, flange_frame))
            self._emit("probe_pose", pose_stamped_from_matrix(calibration.T_base_probe, stamp, base))
            self._emit("keyframe_poses_base", pose_array_from_matrices(
                [T for _, T in sorted(calibration.T_base_camera.items())], stamp, base))
            if self.tf_static:
                self._emit("tf_static", tf_static_msg(calibration, stamp, flange_frame, camera_frame, self.probe_frame))
