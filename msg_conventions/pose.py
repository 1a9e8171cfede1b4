"""geometry_msgs Pose / PoseStamped / PoseArray (/ TransformStamped) <-> 4x4 T_<to>_<from> matrices.

Convention: a Pose in frame `header.frame_id` = a is T_a_b of the frame b it
describes: `position` is b's origin in a, `orientation` is the quaternion in ROS
order (x, y, z, w), normalised on read; on write the sign is canonical (w >= 0).
A TransformStamped of T_a_b is tf2's parent a (`header.frame_id`) -> child b (`child_frame_id`).
"""
from __future__ import annotations

from typing import Any, Iterable

import numpy as np

from msg_conventions.fields import fill_message, get_field
from msg_conventions.stamp import header_stamp, header_to_msg
from poseprobe_ros.core.errors import MessageConversionError
from poseprobe_ros.core.geometry.quaternion import matrix_to_pose, pose_to_matrix
from poseprobe_ros.core.types import Stamp

# Tolerance on R^T R = I when a matrix is turned into a Pose.
ORTHONORMAL_TOL = 1e-6


def matrix_from_pose(pose: Any) -> np.ndarray:
    """T_a_b [4,4] float64 of a Pose-like object (position x,y,z; orientation x,y,z,w)."""
    position = get_field(pose, "position", "Pose")
    orientation = get_field(pose, "orientation", "Pose")
    t = [float(get_field(position, c, "Pose.position")) for c in "xyz"]
    q = [float(get_field(orientation, c, "Pose.orientation")) for c in "xyzw"]
    if not np.all(np.isfinite(t)):
        raise MessageConversionError(f"Pose.position: non-finite {t}")
    try:
        return pose_to_matrix(t, q)
    except ValueError as exc:
        raise MessageConversionError(f"Pose.orientation: {exc}") from None


def matrix_from_pose_stamped(msg: Any) -> tuple[Stamp, str, np.ndarray]:
    """(header.stamp, header.frame_id, T_frameid_b [4,4]) of a PoseStamped-like object."""
    header = get_field(msg, "header", "PoseStamped")
    return header_stamp(msg), str(get_field(header, "frame_id", "Header")), matrix_from_pose(
        get_field(msg, "pose", "PoseStamped")
    )


def _check_rigid(T: np.ndarray) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise MessageConversionError(f"pose matrix: expected shape [4,4], got {list(T.shape)}")
    if not np.all(np.isfinite(T)):
        raise MessageConversionError("pose matrix: non-finite entries")
    R = T[:3, :3]
    if not np.allclose(T[3], [0, 0, 0, 1]) or not np.allclose(R.T @ R, np.eye(3), atol=ORTHONORMAL_TOL):
        raise MessageConversionError("pose matrix: not a rigid transform (R^T R != I or last row != [0,0,0,1])")
    if np.linalg.det(R) < 0:
        raise MessageConversionError("pose matrix: rotation has determinant -1 (a reflection)")
    return T


def pose_from_matrix(T_a_b: np.ndarray) -> dict:
    """A Pose as a plain dict from a rigid T_a_b [4,4]."""
    t, q = matrix_to_pose(_check_rigid(T_a_b))
    return {
        "position": {"x": float(t[0]), "y": float(t[1]), "z": float(t[2])},
        "orientation": {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])},
    }


def pose_stamped_from_matrix(
    T_a_b: np.ndarray, stamp: Stamp, frame_id: str, msg_class: type | None = None
) -> Any:
    """A PoseStamped (plain dict, or `msg_class` instance) of T_a_b with header.frame_id = a."""
    plain = {"header": header_to_msg(stamp, frame_id), "pose": pose_from_matrix(T_a_b)}
    return fill_message(msg_class, plain) if msg_class is not None else plain


def pose_array_from_matrices(
    Ts_a_b: Iterable[np.ndarray], stamp: Stamp, frame_id: str, msg_class: type | None = None
) -> Any:
    """A PoseArray (plain dict, or `msg_class` instance) of several T_a_b in frame a."""
    plain = {"header": header_to_msg(stamp, frame_id), "poses": [pose_from_matrix(T) for T in Ts_a_b]}
    return fill_message(msg_class, plain) if msg_class is not None else plain


def transform_stamped_from_matrix(
    T_a_b: np.ndarray, stamp: Stamp, parent: str, child: str, msg_class: type | None = None
) -> Any:
    """A TransformStamped (plain dict, or `msg_class` instance) of T_a_b: header.frame_id a (parent), child_frame_id b."""
    pose = pose_from_matrix(T_a_b)
    plain = {
        "header": header_to_msg(stamp, parent),
        "child_frame_id": child,
        "transform": {"translation": pose["position"], "rotation": pose["orientation"]},
    }
    return fill_message(msg_class, plain) if msg_class is not None else plain


def matrices_from_pose_array(msg: Any) -> list[np.ndarray]:
    """T_a_b [4,4] of every pose in a PoseArray-like object."""
    return [matrix_from_pose(p) for p in get_field(msg, "poses", "PoseArray")]
