"""Whole-image renders of the scene field at a pose: colour, z-depth and opacity of an undistorted pinhole camera."""
from __future__ import annotations

import math

import numpy as np
import torch

from ..geometry.camera import camera_rays
from ..types import CameraIntrinsics
from .sampling import SamplingConfig, render_rays


def rgb_to_uint8(rgb: torch.Tensor) -> np.ndarray:
    """A render's float colour [H,W,3] in [0,1] as the uint8 image that is published and written."""
    return (rgb.clamp(0, 1) * 255.0).round().byte().cpu().numpy()


@torch.no_grad()
def render_view(field, T_probe_camera, camera: CameraIntrinsics, scale: float, sampling: SamplingConfig,
                chunk: int, device: torch.device, stride: int = 1) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(rgb [H,W,3] float in [0,1], z-depth [H,W] probe units, opacity [H,W]) as torch tensors, rendered `chunk`
    rays at a time; `stride` > 1 renders every stride-th pixel (a smaller image)."""
    T = torch.as_tensor(np.asarray(T_probe_camera), dtype=torch.float32, device=device) \
        if not isinstance(T_probe_camera, torch.Tensor) else T_probe_camera.to(device, torch.float32)
    K = torch.as_tensor(np.asarray(camera.K), dtype=torch.float32, device=device)
    h, w = math.ceil(camera.height / stride), math.ceil(camera.width / stride)
    v, u = torch.meshgrid(torch.arange(0, camera.height, stride), torch.arange(0, camera.width, stride),
                          indexing="ij")
    uv = torch.stack([u.reshape(-1), v.reshape(-1)], dim=-1).float().to(device)  # [HW,2]
    rgbs, depths, opac = [], [], []
    for start in range(0, len(uv), chunk):
        o, d = camera_rays(T, K, uv[start: start + chunk])
        out = render_rays(field, o * scale, d, sampling, stratified=False)
        z_cam = (d @ T[:3, 2])  # cos between ray and optical axis [n]
        rgbs.append(out.rgb), depths.append(out.depth * z_cam / scale), opac.append(out.opacity)
    return (torch.cat(rgbs).reshape(h, w, 3), torch.cat(depths).reshape(h, w),
            torch.cat(opac).reshape(h, w))
