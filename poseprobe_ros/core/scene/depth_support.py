"""Which of the scene field's rendered depths the keyframes back, so that an unsupported depth is published as NaN.

A pixel's depth is valid where at least `min_keyframes` keyframes see the same surface point: projected into the
keyframe, the point lies in its image and at the depth that keyframe renders there (within `rel_tol`), and the
render is opaque. A surface that only one keyframe saw (the table right in front of a camera) has nothing to
fix its depth along the ray, so the field's number there is a guess; REP 118 marks such readings NaN.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..types import CameraIntrinsics
from .view_render import rgb_to_uint8


@dataclass
class DepthSupportConfig:
    """When a rendered depth counts as measured."""

    min_keyframes: int = 2
    """Keyframes that must see the surface point at its depth (the keyframe rendered from counts)."""
    rel_tol: float = 0.05
    """Agreement between the point's depth in a keyframe and that keyframe's rendered depth, relative."""
    min_opacity: float = 0.5
    """A ray whose accumulated opacity is below this has no surface to speak of."""
    stride: int = 2
    """The keyframes' own depth maps are rendered at 1/stride of their resolution (looked up nearest)."""


@dataclass
class _KeyframeDepth:
    T_camera_probe: np.ndarray  # [4,4]
    K: np.ndarray  # [3,3] of the full-resolution pinhole camera
    depth: np.ndarray  # [h,w] camera z at 1/stride, NaN where the keyframe's own render is not opaque
    stride: int
    width: int  # of the full-resolution image
    height: int


class KeyframeDepths:
    """The keyframes' depth maps, rendered once from a trained SceneBranch, and the check of any render against them.

    Args:
        branch: a trained `SceneBranch` (its `views`, `cameras`, `pose_fn`, `render_float` are used).
    """

    def __init__(self, branch, config: DepthSupportConfig | None = None) -> None:
        self.branch = branch
        self.config = config or DepthSupportConfig()
        self.keyframes: list[_KeyframeDepth] = []
        for index, camera in sorted(branch.cameras.items()):
            T = branch.pose_fn(index).detach().double().cpu().numpy()
            _, depth, opacity = branch.render_float(T, camera, self.config.stride)
            depth = np.where(opacity.cpu().numpy() >= self.config.min_opacity, depth.cpu().numpy(), np.nan)
            self.keyframes.append(_KeyframeDepth(np.linalg.inv(T), np.asarray(camera.K, np.float64),
                                                 depth.astype(np.float64), self.config.stride,
                                                 camera.width, camera.height))

    def support(self, depth: np.ndarray, T_probe_camera: np.ndarray, K: np.ndarray) -> np.ndarray:
        """[H,W] int: how many keyframes see each pixel's surface point (camera z `depth` of camera K) at its depth."""
        h, w = depth.shape
        v, u = np.mgrid[0:h, 0:w]
        rays = np.linalg.solve(np.asarray(K, np.float64), np.stack([u.ravel() + 0.0, v.ravel(), np.ones(h * w)]))
        z = np.asarray(depth, np.float64).ravel()
        finite = np.isfinite(z) & (z > 0)
        points = rays * np.where(finite, z, 0.0)  # [3,HW] camera frame
        T = np.asarray(T_probe_camera, np.float64)
        X = T[:3, :3] @ points + T[:3, 3:4]  # probe frame
        count = np.zeros(h * w, np.int32)
        for kf in self.keyframes:
            count += finite & self._agrees(kf, X)
        return count.reshape(h, w)

    def _agrees(self, kf: _KeyframeDepth, X: np.ndarray) -> np.ndarray:
        """[N] bool: the probe-frame points X [3,N] lie in keyframe `kf`'s image at the depth it renders there."""
        Xc = kf.T_camera_probe[:3, :3] @ X + kf.T_camera_probe[:3, 3:4]
        z = Xc[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.clip(np.nan_to_num(kf.K[:2] @ (Xc / z), nan=-1.0), -1.0, 1e7)
        h, w = kf.depth.shape
        inside = (z > 0) & (uv[0] >= -0.5) & (uv[0] < kf.width - 0.5) & (uv[1] >= -0.5) & (uv[1] < kf.height - 0.5)
        # the nearest of the stride-th pixels that render_float cast
        col = np.minimum(np.rint(uv[0] / kf.stride), w - 1).astype(np.int64)
        row = np.minimum(np.rint(uv[1] / kf.stride), h - 1).astype(np.int64)
        seen = np.full(z.shape, np.nan)
        seen[inside] = kf.depth[row[inside], col[inside]]
        with np.errstate(invalid="ignore"):
            return inside & (np.abs(seen - z) <= self.config.rel_tol * z)

    def validate(self, depth: np.ndarray, T_probe_camera: np.ndarray, K: np.ndarray,
                 opacity: np.ndarray | None = None) -> np.ndarray:
        """`depth` (float32) with NaN wherever fewer than `min_keyframes` keyframes back it (or the ray is not opaque)."""
        valid = self.support(depth, T_probe_camera, K) >= self.config.min_keyframes
        if opacity is not None:
            valid &= np.asarray(opacity) >= self.config.min_opacity
        return np.where(valid, depth, np.nan).astype(np.float32)

    def render(self, T_probe_camera: np.ndarray, camera: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
        """(rgb uint8 [H,W,3], depth float32 [H,W] camera z, NaN where not backed by the keyframes) of a view."""
        with torch.no_grad():
            rgb, depth, opacity = self.branch.render_float(T_probe_camera, camera)
        depth = self.validate(depth.cpu().numpy(), T_probe_camera, camera.K, opacity.cpu().numpy())
        return rgb_to_uint8(rgb), depth


def valid_fraction(depth: np.ndarray) -> float:
    """Share of the pixels with a (finite) depth."""
    return float(np.isfinite(depth).mean()) if depth.size else 0.0
