"""Depth validity: a rendered depth counts only where a second keyframe sees the same surface at that depth."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from poseprobe_ros.core.scene.depth_support import DepthSupportConfig, KeyframeDepths, valid_fraction
from poseprobe_ros.core.types import CameraIntrinsics

CAMERA = CameraIntrinsics(np.array([[100.0, 0, 40.0], [0, 100.0, 30.0], [0, 0, 1]]), width=80, height=60)
DOWN = np.diag([1.0, -1.0, -1.0])  # optical axis along -Z: looking straight down at the floor Z = 0


def _looking_down(x: float, height: float = 2.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = DOWN, (x, 0.0, height)
    return T


class FloorBranch:
    """A stand-in for a trained SceneBranch whose field is exactly the floor Z = 0 (what the checks read of it)."""

    def __init__(self, poses: list[np.ndarray]) -> None:
        self.cameras = {i: CAMERA for i in range(len(poses))}
        self._poses = poses

    def pose_fn(self, index: int) -> torch.Tensor:
        return torch.as_tensor(self._poses[index])

    def render_float(self, T, camera: CameraIntrinsics, stride: int = 1):
        T = np.asarray(T, np.float64)
        v, u = np.mgrid[0:camera.height:stride, 0:camera.width:stride]
        rays = np.linalg.solve(camera.K, np.stack([u.ravel() + 0.0, v.ravel(), np.ones(u.size)]))  # camera z = 1
        dz = (T[:3, :3] @ rays)[2]
        with np.errstate(divide="ignore"):
            z = np.where(dz < 0, -T[2, 3] / dz, np.inf).reshape(u.shape)  # camera z where the ray meets the floor
        opacity = np.isfinite(z).astype(np.float32)
        return (torch.zeros(*u.shape, 3), torch.as_tensor(np.where(np.isfinite(z), z, 0.0)),
                torch.as_tensor(opacity))


@pytest.mark.parametrize("stride", [1, 2])
def test_only_the_floor_both_keyframes_see_is_valid(stride):
    """Two cameras 1 m apart, 2 m above the floor, 1.6 m footprints: they share the strip x in [0.2, 0.8],
    which is image columns 50-80 of the first camera (3/8 of its pixels); the rest only it sees."""
    support = KeyframeDepths(FloorBranch([_looking_down(0.0), _looking_down(1.0)]), DepthSupportConfig(stride=stride))
    _, depth = support.render(_looking_down(0.0), CAMERA)
    cols_valid = np.isfinite(depth).all(axis=0)
    assert not np.isfinite(depth[:, :48]).any() and cols_valid[52:].all()
    assert valid_fraction(depth) == pytest.approx(3 / 8, abs=0.03)
    assert np.allclose(depth[np.isfinite(depth)], 2.0)


def test_a_depth_no_keyframe_agrees_with_is_invalid_everywhere():
    """The same view with its depth doubled (what a field gives a pixel only one camera saw: the far shell)."""
    branch = FloorBranch([_looking_down(0.0), _looking_down(1.0)])
    support = KeyframeDepths(branch, DepthSupportConfig(stride=1))
    _, z, _ = branch.render_float(_looking_down(0.0), CAMERA)
    assert support.support(2.0 * z.numpy(), _looking_down(0.0), CAMERA.K).max() == 0
    assert valid_fraction(support.validate(2.0 * z.numpy(), _looking_down(0.0), CAMERA.K)) == 0.0


def test_a_novel_view_between_the_keyframes_is_valid_where_both_see_it():
    support = KeyframeDepths(FloorBranch([_looking_down(0.0), _looking_down(1.0)]))
    _, depth = support.render(_looking_down(0.5), CAMERA)
    # the view spans x in [-0.3, 1.3]: the shared strip [0.2, 0.8] is columns 65-95 of 80 -> 25..55
    assert np.isfinite(depth[:, 27:53]).all() and not np.isfinite(depth[:, :23]).any()
    assert not np.isfinite(depth[:, 57:]).any()


def test_a_transparent_ray_is_invalid_even_where_the_keyframes_agree():
    support = KeyframeDepths(FloorBranch([_looking_down(0.0), _looking_down(1.0)]), DepthSupportConfig(stride=1))
    z = np.full((CAMERA.height, CAMERA.width), 2.0)
    opacity = np.full_like(z, 0.2)
    assert valid_fraction(support.validate(z, _looking_down(0.0), CAMERA.K, opacity)) == 0.0
    assert valid_fraction(support.validate(z, _looking_down(0.0), CAMERA.K, opacity + 0.8)) > 0.3
