"""Keyframe colour blending: a view's colours fetched from the keyframes that, by the scene field's depth, see each pixel.

Image-based rendering on the scene field's geometry (the unstructured-lumigraph idea, Buehler et al. 2001):
the field gives the view's depth; each pixel's surface point is projected into every keyframe, kept where
the keyframe's own rendered depth agrees (it is not occluded there), and the keyframes' pixel colours are
blended, the keyframes whose rays are closest in angle weighted most. Pixels no keyframe sees (or with too
little opacity for a depth) keep the field's colour.

Why it was tried: with 3 keyframes the CPU budget buys a field whose voxels are ~10 pixels wide on the
objects, so even the keyframes render blurred (about 20 dB on DTU scan37), while the keyframes themselves
hold the sharp colours. Measured (`benchmarks/scene_geometry.py`): the blend is no better than the field's
colours on the held-out views, because the field's depth is not good enough to fetch the right pixels, so
the product renders with the field's colours and this stays a diagnostic of the field's geometry.

Convention: poses T_probe_camera, depth camera z in probe units (as `SceneBranch.render`), undistorted
pinhole views.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from ..geometry.camera import camera_rays, project
from ..types import CameraIntrinsics
from .branch import SceneBranch


@dataclass
class KeyframeBlendConfig:
    """When a keyframe's colour may stand in for the field's, and how the keyframes are weighted."""

    depth_tolerance: float = 0.03
    """A keyframe sees a point when its rendered depth there is within this fraction of the point's depth."""
    min_opacity: float = 0.5
    """Pixels whose rendered opacity is below this have no usable depth and keep the field's colour."""
    angle_power: float = 2.0
    """Keyframe weight 1 / (angle between its ray and the view's ray at the point + 1 deg) ** angle_power."""


@dataclass
class KeyframeView:
    """A keyframe as the blend uses it: its undistorted colours, the field's depth of it, its pose and K."""

    rgb: torch.Tensor  # [3,H,W] in [0,1]
    depth: torch.Tensor  # [1,H,W] camera z (probe units), rendered by the field
    T: torch.Tensor  # [4,4] T_probe_camera
    K: torch.Tensor  # [3,3]


def _sample(image: torch.Tensor, uv: torch.Tensor, mode: str) -> torch.Tensor:
    """[C,N] values of a [C,H,W] image at pixel coordinates uv [N,2] (pixel centres at integers)."""
    _, h, w = image.shape
    grid = torch.stack([uv[:, 0] * 2 / max(w - 1, 1) - 1, uv[:, 1] * 2 / max(h - 1, 1) - 1], -1)
    return F.grid_sample(image[None], grid[None, None], mode=mode, align_corners=True)[0, :, 0]


def blend_colours(points: torch.Tensor, view_dirs: torch.Tensor, keyframes: list[KeyframeView],
                  config: KeyframeBlendConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Keyframe colour of each surface point and the sum of the keyframe weights behind it.

    Args:
        points: [N,3] surface points, probe frame.
        view_dirs: [N,3] unit directions of the rendered view's rays through them.
    Returns:
        rgb [N,3] (the weighted mean of the keyframes that see the point; 0 where none does) and weight [N]
        (0 where no keyframe sees the point).
    """
    colour_sum = torch.zeros_like(points)
    weight_sum = torch.zeros(len(points), device=points.device)
    for kf in keyframes:
        uv, z = project(points, kf.T, kf.K)  # pixels [N,2], camera z [N]
        _, h, w = kf.rgb.shape
        inside = (z > 1e-6) & (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
        # Nearest, not bilinear: across a depth edge an interpolated depth matches neither surface.
        seen = _sample(kf.depth, uv, "nearest")[0]
        visible = inside & ((seen - z).abs() <= config.depth_tolerance * z)
        ray = points - kf.T[:3, 3]
        cos = (ray * view_dirs).sum(-1) / ray.norm(dim=-1).clamp_min(1e-9)
        angle_deg = torch.rad2deg(torch.arccos(cos.clamp(-1.0, 1.0)))
        weight = visible.float() / (angle_deg + 1.0) ** config.angle_power
        colour_sum += weight[:, None] * _sample(kf.rgb, uv, "bilinear").T
        weight_sum += weight
    return colour_sum / weight_sum.clamp_min(1e-12)[:, None], weight_sum


class KeyframeBlender:
    """Renders views of a trained `SceneBranch` with the keyframes' colours where they see the surface."""

    def __init__(self, branch: SceneBranch, config: KeyframeBlendConfig | None = None) -> None:
        self.branch = branch
        self.config = config or KeyframeBlendConfig()
        self.keyframes: list[KeyframeView] = []
        with torch.no_grad():
            for i in sorted(branch.views):
                v = branch.views[i]
                T = branch.pose_fn(i).detach().to(branch.device, torch.float32)
                _, depth, _ = branch.render_float(T, branch.cameras[i])
                self.keyframes.append(KeyframeView(v.rgb.permute(2, 0, 1).contiguous(), depth[None], T, v.K))

    @torch.no_grad()
    def render(self, T_probe_camera: np.ndarray, camera: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray, dict]:
        """(rgb uint8 [H,W,3], depth float32 [H,W], stats) of the view; stats["blended"] = share of pixels
        whose colour came from keyframes."""
        dev = self.branch.device
        T = torch.as_tensor(np.asarray(T_probe_camera), dtype=torch.float32, device=dev)
        rgb, depth, opacity = self.branch.render_float(T, camera)
        h, w = depth.shape
        v, u = torch.meshgrid(torch.arange(h, device=dev), torch.arange(w, device=dev), indexing="ij")
        uv = torch.stack([u.reshape(-1), v.reshape(-1)], -1).float()  # [N,2]
        K = torch.as_tensor(np.asarray(camera.K), dtype=torch.float32, device=dev)
        origin, dirs = camera_rays(T, K, uv)  # [N,3] each, unit dirs
        z_axis = dirs @ T[:3, 2]  # cos to the optical axis [N]
        points = origin + dirs * (depth.reshape(-1) / z_axis.clamp_min(1e-6))[:, None]  # [N,3]
        colour, weight = blend_colours(points, dirs, self.keyframes, self.config)
        use = (weight > 0) & (opacity.reshape(-1) >= self.config.min_opacity)
        out = torch.where(use[:, None], colour, rgb.reshape(-1, 3))
        image = (out.reshape(h, w, 3).clamp(0, 1) * 255.0).round().byte().cpu().numpy()
        return image, depth.cpu().numpy().astype(np.float32), {"blended": float(use.float().mean())}

