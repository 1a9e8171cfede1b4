"""Pose / PoseStamped / PoseArray <-> 4x4: quaternion order, sign, normalisation, refusals."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from msg_conventions.pose import (
    matrices_from_pose_array,
    matrix_from_pose,
    matrix_from_pose_stamped,
    pose_array_from_matrices,
    pose_from_matrix,
    pose_stamped_from_matrix,
)
from poseprobe_ros.core.errors import MessageConversionError
from poseprobe_ros.core.types import Stamp

coord = st.floats(-100, 100, allow_nan=False)
quat = st.lists(st.floats(-1, 1), min_size=4, max_size=4)


def pose_dict(t, q):
    return {"position": dict(zip("xyz", t)), "orientation": dict(zip("xyzw", q))}


@settings(max_examples=150, deadline=None)
@given(st.lists(coord, min_size=3, max_size=3), quat, st.floats(0.1, 10))
def test_sign_and_scale_do_not_matter(t, q, scale):
    assume(np.linalg.norm(q) > 1e-3)
    T = matrix_from_pose(pose_dict(t, q))
    np.testing.assert_allclose(T, matrix_from_pose(pose_dict(t, [-v for v in q])), atol=1e-12)
    np.testing.assert_allclose(T, matrix_from_pose(pose_dict(t, [scale * v for v in q])), atol=1e-12)
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
    back = pose_from_matrix(T)
    qb = [back["orientation"][c] for c in "xyzw"]
    assert qb[3] >= 0 and abs(np.linalg.norm(qb) - 1) < 1e-12
    np.testing.assert_allclose(matrix_from_pose(back), T, atol=1e-12)


def test_convention_xyzw_order():
    s = np.sqrt(0.5)
    T = matrix_from_pose(pose_dict([1, 2, 3], [0, 0, s, s]))  # +90 deg about z
    np.testing.assert_allclose(T[:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_array_equal(T[:3, 3], [1, 2, 3])


def test_pose_stamped_and_array_round_trip():
    stamp = Stamp(1_700_000_000, 999_999_999)
    T = matrix_from_pose(pose_dict([0.5, -1, 2], [0.1, 0.2, 0.3, 0.4]))
    got_stamp, frame_id, got = matrix_from_pose_stamped(pose_stamped_from_matrix(T, stamp, "world"))
    assert got_stamp == stamp and frame_id == "world"
    np.testing.assert_allclose(got, T, atol=1e-12)
    arr = pose_array_from_matrices([T, np.eye(4)], stamp, "probe")
    assert arr["header"]["frame_id"] == "probe"
    for a, b in zip(matrices_from_pose_array(arr), [T, np.eye(4)]):
        np.testing.assert_allclose(a, b, atol=1e-12)


@pytest.mark.parametrize(
    "t,q,match",
    [
        ([float("nan"), 0, 0], [0, 0, 0, 1], "Pose.position: non-finite"),
        ([0, 0, 0], [0, float("inf"), 0, 1], "Pose.orientation: quaternion has non-finite"),
        ([0, 0, 0], [0, 0, 0, 0], "Pose.orientation: quaternion has zero norm"),
    ],
)
def test_non_finite_and_zero_rejected(t, q, match):
    with pytest.raises(MessageConversionError, match=match):
        matrix_from_pose(pose_dict(t, q))


@pytest.mark.parametrize(
    "T,match",
    [
        (np.diag([2.0, 2, 2, 1]), "not a rigid transform"),
        (np.diag([1.0, 1, -1, 1]), "reflection"),
        (np.full((4, 4), np.nan), "non-finite"),
        (np.eye(3), "shape"),
    ],
)
def test_pose_from_matrix_refuses_non_rigid(T, match):
    with pytest.raises(MessageConversionError, match=match):
        pose_from_matrix(T)
