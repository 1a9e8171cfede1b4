"""Renders of the probe's current SDF from any camera, coloured from the registered view that saw it most alike."""
from __future__ import annotations

from typing import Callable

import numpy as np
import torch

from ..geometry.camera import camera_rays, pixel_grid, project, undistort_image
from ..probe.raycast import raycast_surface
from ..types import CameraIntrinsics
from .views import ViewSet


def render_probe(sdf_fn: Callable[[torch.Tensor], torch.Tensor], aabb: np.ndarray, views: ViewSet,
                 T_probe_camera: np.ndarray, camera: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """rgb uint8 [H,W,3] and depth float32 [H,W] (camera z, 0 = no probe) of the probe from a camera.

    Colour is borrowed from the registered view whose direction to the probe is closest (surface points projected
    into it); black where no view is registered.
    """
    H, W = camera.height, camera.width
    uv = pixel_grid(H, W)
    T = torch.as_tensor(T_probe_camera, dtype=torch.float32)
    with torch.no_grad():
        o, d = camera_rays(T, torch.as_tensor(camera.K, dtype=torch.float32), torch.as_tensor(uv, dtype=torch.float32))
        far = float(np.linalg.norm(T_probe_camera[:3, 3]) + 2 * np.abs(aabb).max())
        pts, _, hit = raycast_surface(sdf_fn, o, d, 0.0, far, 128,
                                      aabb=torch.as_tensor(aabb, dtype=torch.float32), n_secant=2)
    pts = pts.double().numpy()
    hit = hit.numpy()
    _, z = project(pts, T_probe_camera, camera.K)
    depth = np.where(hit, z, 0.0).astype(np.float32).reshape(H, W)
    rgb = np.zeros((H * W, 3), np.uint8)
    reg = views.registered()
    if reg and hit.any():
        rgb[hit] = _colour_from_nearest_view(pts[hit], T_probe_camera, views, reg)
    return rgb.reshape(H, W, 3), depth


def _colour_from_nearest_view(pts: np.ndarray, T_probe_camera: np.ndarray, views: ViewSet,
                              reg: list[int]) -> np.ndarray:
    """[N,3] uint8 colours of probe points [N,3] in the undistorted image of the registered view seen from the
    direction closest to the camera's."""
    c = T_probe_camera[:3, 3] / max(np.linalg.norm(T_probe_camera[:3, 3]), 1e-9)
    best = max(reg, key=lambda k: float(c @ views[k].estimate.T_probe_camera[:3, 3]
                                        / np.linalg.norm(views[k].estimate.T_probe_camera[:3, 3])))
    src = views[best]
    uv_s, _ = project(pts, src.estimate.T_probe_camera, src.K)
    hs, ws = src.frame.rgb.shape[:2]
    cc = np.clip(np.round(uv_s[:, 0]).astype(int), 0, ws - 1)
    rr = np.clip(np.round(uv_s[:, 1]).astype(int), 0, hs - 1)
    return undistort_image(src.frame.rgb, src.frame.camera)[rr, cc]
