"""First-view mask alignment recovers a cuboid pose from its silhouette alone."""
from __future__ import annotations


import cv2
import numpy as np

from poseprobe_ros.core.geometry import se3
from poseprobe_ros.core.init.mask_align import MaskAlignConfig, _Silhouette, align_first_view

K = np.array([[450.0, 0, 240], [0, 450.0, 180], [0, 0, 1]])
HALF = np.array([1.0, 0.6, 0.35])


def _silhouette(T_probe_camera, half=HALF, shape=(360, 480)):
    T_cam_probe = se3.invert(T_probe_camera)
    s = _Silhouette(np.ones(shape, bool), K, max(shape))
    return s.render(T_cam_probe[:3, :3], T_cam_probe[:3, 3], half)


def _pose(rot, dist):
    T_cam_probe = np.eye(4)
    T_cam_probe[:3, :3] = se3.so3_exp(np.asarray(rot))
    T_cam_probe[:3, 3] = [0.3, -0.2, dist]
    return se3.invert(T_cam_probe)


def test_known_size_recovers_pose_with_high_iou():
    T_true = _pose([0.9, 0.4, -0.3], 6.0)
    mask = _silhouette(T_true)
    res = align_first_view(mask, K, HALF, MaskAlignConfig(), fit_aspect=False)
    assert res.iou > 0.95
    # the silhouette of the returned pose at full resolution overlaps the mask
    sil = _silhouette(res.T_probe_camera)
    iou = (sil & mask).sum() / (sil | mask).sum()
    assert iou > 0.95
    # distance within 5 % (size is known)
    assert abs(np.linalg.norm(res.T_probe_camera[:3, 3]) / np.linalg.norm(T_true[:3, 3]) - 1) < 0.05


def test_unknown_aspect_is_fitted():
    T_true = _pose([0.5, -0.7, 0.2], 7.0)
    mask = _silhouette(T_true)
    res = align_first_view(mask, K, np.ones(3), MaskAlignConfig(), fit_aspect=True)
    assert res.iou > 0.95
    assert res.half_extents.max() == 1.0 and res.half_extents.min() < 0.9


def test_empty_mask_refused():
    import pytest

    with pytest.raises(ValueError):
        align_first_view(np.zeros((360, 480), bool), K, HALF)
