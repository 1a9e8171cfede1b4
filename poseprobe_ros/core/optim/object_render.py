"""Whole-image renders of the probe's object field in an (undistorted) pinhole view: rgb, opacity and z-depth."""
from __future__ import annotations

import numpy as np
import torch

from ..fields.object_field import ObjectField
from ..geometry.camera import camera_rays
from ..render.object_renderer import render_rays
from ..types import CameraIntrinsics


@torch.no_grad()
def render_object(field: ObjectField, T_probe_camera: np.ndarray, camera: CameraIntrinsics, intervals: int,
                  shade_top_k: int, device: torch.device, chunk: int = 4096) -> dict[str, np.ndarray]:
    """rgb [H,W,3] float32 in [0,1] (black off the probe), opacity [H,W], depth [H,W] (camera z in probe units,
    expected over the rendered weights; 0 where opacity < 0.5), rendered `chunk` rays at a time."""
    h, w = camera.height, camera.width
    K = torch.as_tensor(np.asarray(camera.K, dtype=np.float64), dtype=torch.float32, device=device)
    T = torch.as_tensor(np.asarray(T_probe_camera, dtype=np.float64), dtype=torch.float32, device=device)
    v, u = torch.meshgrid(torch.arange(h, device=device), torch.arange(w, device=device), indexing="ij")
    uv = torch.stack([u.reshape(-1), v.reshape(-1)], dim=-1).float()  # [H*W,2]
    rgb = torch.zeros(h * w, 3, device=device)
    opa = torch.zeros(h * w, device=device)
    dist = torch.zeros(h * w, device=device)
    z_axis = T[:3, 2]
    for a in range(0, h * w, chunk):
        o, d = camera_rays(T, K, uv[a : a + chunk])
        out = render_rays(field, o, d, intervals, jitter=False, shade_top_k=shade_top_k)
        rgb[a : a + chunk] = out.rgb
        opa[a : a + chunk] = out.opacity
        dist[a : a + chunk] = out.distance / out.opacity.clamp_min(1e-6) * (d @ z_axis)
    depth = torch.where(opa > 0.5, dist, torch.zeros_like(dist))
    return {
        "rgb": rgb.reshape(h, w, 3).cpu().numpy(),
        "opacity": opa.reshape(h, w).cpu().numpy(),
        "depth": depth.reshape(h, w).cpu().numpy(),
    }
