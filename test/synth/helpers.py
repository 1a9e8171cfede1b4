"""Shared helpers for the synthetic-scene tests: small captures and analytic probe projections."""
from __future__ import annotations

import cv2
import numpy as np

from poseprobe_ros.synth.capture import CaptureConfig, SynthCapture
from poseprobe_ros.synth.primitives import Box, Cylinder
from poseprobe_ros.synth.render import RenderConfig
from poseprobe_ros.synth.scene import SceneConfig
from poseprobe_ros.synth.views import ViewConfig


def small_config(seed: int = 0, kind: str = "box", n_views: int = 3, n_eval: int = 0, width: int = 64,
                 height: int = 48, distractors: tuple[int, int] = (2, 4), **view_kw) -> CaptureConfig:
    return CaptureConfig(seed=seed, probe_kind=kind, n_views=n_views, n_eval=n_eval,
                         scene=SceneConfig(probe_kind=kind, n_distractors=distractors, texture_px=64),
                         views=ViewConfig(width=width, height=height, **view_kw), render=RenderConfig())


def probe_part_points_world(capture: SynthCapture, n: int = 3000, seed: int = 0,
                            extremes: bool = True) -> list[np.ndarray]:
    """Surface samples [n(+M),3] of each probe part (plus its outline points), in the *world* frame."""
    rng = np.random.default_rng(seed)
    T_probe_scene = np.linalg.inv(capture.scene.T_scene_probe)
    out = []
    for part in capture.scene.probe_primitives():
        p_scene = part.sample_surface(rng, n)
        if extremes:
            p_scene = np.concatenate([p_scene, _extreme_points(part)])
        p_probe = p_scene @ T_probe_scene[:3, :3].T + T_probe_scene[:3, 3]
        T = capture.scene.T_world_probe
        out.append(p_probe @ T[:3, :3].T + T[:3, 3])
    return out


def _extreme_points(part) -> np.ndarray:
    """Points [M,3] (scene frame) where silhouettes have their corners: box corners, cylinder rims,
    and a dense sphere sample, so the hull of the samples reaches the true outline."""
    if isinstance(part, Box):
        local = part.corners_local()
    elif isinstance(part, Cylinder):
        a = np.linspace(0, 2 * np.pi, 720, endpoint=False)
        ring = np.stack([part.radius * np.cos(a), part.radius * np.sin(a)], axis=1)
        local = np.concatenate([np.c_[ring, np.full(len(a), z)] for z in (-part.half_height, part.half_height)])
    else:
        v = np.random.default_rng(1).normal(size=(20000, 3))
        local = v / np.linalg.norm(v, axis=1, keepdims=True) * part.radius
    return local @ part.R.T + part.p


def project_world(points_world: np.ndarray, capture: SynthCapture, T_world_camera: np.ndarray) -> np.ndarray:
    """Pixel uv [N,2] of world points through the ground-truth pose, K and D (OpenCV model)."""
    T_camera_world = np.linalg.inv(T_world_camera)
    cam = capture.camera
    uv, _ = cv2.projectPoints(points_world.reshape(-1, 1, 3), cv2.Rodrigues(T_camera_world[:3, :3])[0],
                              T_camera_world[:3, 3], cam.K, cam.D if cam.D.size else np.zeros(5))
    return uv.reshape(-1, 2)


def silhouette_from_hulls(parts_uv: list[np.ndarray], width: int, height: int) -> np.ndarray:
    """Union of the convex hulls of each (convex) part's projected points, bool [H,W]."""
    img = np.zeros((height, width), np.uint8)
    for uv in parts_uv:
        hull = cv2.convexHull(np.round(uv * 16).astype(np.int32))  # 4 fractional bits
        cv2.fillConvexPoly(img, hull, 1, lineType=cv2.LINE_8, shift=4)
    return img.astype(bool)
