"""Vectorised CPU ray caster: nearest hit over analytic primitives, Lambertian shading, probe mask.

Convention: the camera is a pinhole with the OpenCV optical axes (x right, y down,
z forward) and pixel centres at integer (u, v); `T_scene_camera` maps camera
coordinates into the scene frame. With plumb_bob distortion the rendered image is
the *distorted* image: each pixel's ray is found by undistorting its (u, v).
Ray bundles are column-major: origins [3] (shared) or [3,N], directions [3,N].
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from poseprobe_ros.core.types import CameraIntrinsics
from poseprobe_ros.synth.primitives import EPS, Primitive


@dataclass
class RenderConfig:
    """How a view is rendered."""

    supersample: int = 2
    """Samples per pixel side (2 = 2x2 anti-aliasing); the mask uses the pixel centre only."""
    ambient: float = 0.45
    """Ambient light term added to every surface."""
    diffuse: float = 0.7
    """Strength of the directional light (Lambert, n . l)."""
    shadows: bool = True
    """Cast shadow rays towards the light against every object but the room."""


@dataclass
class Render:
    """One rendered view."""

    rgb: np.ndarray  # [H,W,3] uint8
    mask: np.ndarray  # [H,W] bool, True where the centre ray's nearest hit is the probe
    depth: np.ndarray  # [H,W] float32 z-depth (camera z) of the centre ray's hit


@dataclass
class SceneGeometry:
    """What the renderer needs: primitives, which of them make the probe, and the light."""

    objects: list[Primitive]
    probe_ids: tuple[int, ...]
    light_dir: np.ndarray  # [3] unit vector in the scene frame pointing towards the light
    room_ids: tuple[int, ...] = ()


def camera_rays(camera: CameraIntrinsics, uv: np.ndarray) -> np.ndarray:
    """Unit ray directions [3,N] in the camera's optical frame through pixel coordinates uv [N,2]."""
    K = np.asarray(camera.K, np.float64)
    if camera.has_distortion:
        pts = cv2.undistortPointsIter(
            uv.reshape(-1, 1, 2).astype(np.float64), K, np.asarray(camera.D, np.float64), None, None,
            (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10),
        ).reshape(-1, 2).T
    else:
        pts = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1]])
    inv = 1.0 / np.sqrt(pts[0] ** 2 + pts[1] ** 2 + 1.0)
    return np.stack([pts[0] * inv, pts[1] * inv, inv]).astype(np.float32)


def to_scene(dirs_cam: np.ndarray, T_scene_camera: np.ndarray) -> np.ndarray:
    """Directions [3,N] from the camera frame into the scene frame."""
    R = np.asarray(T_scene_camera[:3, :3], np.float32)
    return np.stack([R[k, 0] * dirs_cam[0] + R[k, 1] * dirs_cam[1] + R[k, 2] * dirs_cam[2] for k in range(3)])


def _pixel_grid(width: int, height: int, s: int) -> np.ndarray:
    """uv [H*W*s*s, 2] of an s x s sample grid centred on each pixel centre, row-major pixels."""
    offs = (np.arange(s) + 0.5) / s - 0.5
    vv, uu, oy, ox = np.meshgrid(np.arange(height), np.arange(width), offs, offs, indexing="ij")  # [H,W,s,s]
    return np.stack([(uu + ox).ravel(), (vv + oy).ravel()], axis=1)


_RAY_CACHE: dict[tuple, np.ndarray] = {}


def cached_camera_rays(camera: CameraIntrinsics, s: int) -> np.ndarray:
    """camera_rays of the s x s sample grid, cached per intrinsics (all views of a capture share them)."""
    key = (camera.width, camera.height, s, np.asarray(camera.K).tobytes(), np.asarray(camera.D).tobytes())
    if key not in _RAY_CACHE:
        if len(_RAY_CACHE) > 8:
            _RAY_CACHE.clear()
        _RAY_CACHE[key] = camera_rays(camera, _pixel_grid(camera.width, camera.height, s))
    return _RAY_CACHE[key]


def candidates(obj: Primitive, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray | None:
    """Indices of the rays that meet the primitive's bounding sphere, or None for all rays."""
    if obj.inside:
        return None
    rho = np.float32(obj.bounding_radius)
    c = obj.p.astype(np.float32)
    if origins.ndim == 1:  # a shared origin: the rays that can hit form a cone
        w = c - origins
        L = float(np.linalg.norm(w))
        if L <= rho:
            return None
        w = (w / L).astype(np.float32)
        cos = dirs[0] * w[0] + dirs[1] * w[1] + dirs[2] * w[2]
        return np.flatnonzero(cos >= np.float32(np.sqrt(1.0 - (rho / L) ** 2)))
    w = [c[k] - origins[k] for k in range(3)]
    proj = w[0] * dirs[0] + w[1] * dirs[1] + w[2] * dirs[2]
    d2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2] - proj * proj
    return np.flatnonzero((d2 <= rho * rho) & (proj > -rho))


def _subset(origins: np.ndarray, dirs: np.ndarray, sel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return (origins[:, sel] if origins.ndim == 2 else origins), dirs[:, sel]


def trace(objects: list[Primitive], origins: np.ndarray, dirs: np.ndarray,
          subset: tuple[int, ...] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Nearest hit: ray parameter t [N] (inf = none) and object index [N] (-1 = none)."""
    n = dirs.shape[1]
    t_best = np.full(n, np.inf, np.float32)
    id_best = np.full(n, -1, np.int64)
    for i in range(len(objects)) if subset is None else subset:
        sel = candidates(objects[i], origins, dirs)
        if sel is None:
            t = objects[i].intersect(origins, dirs)
            closer = t < t_best
            t_best = np.where(closer, t, t_best)
            id_best[closer] = i
        elif sel.size:
            t = objects[i].intersect(*_subset(origins, dirs, sel))
            closer = t < t_best[sel]
            t_best[sel[closer]] = t[closer]
            id_best[sel[closer]] = i
    return t_best, id_best


def occluded(objects: list[Primitive], origins: np.ndarray, dirs: np.ndarray, subset: tuple[int, ...]) -> np.ndarray:
    """Whether each ray [N] hits any object of `subset` (shadow test, any hit suffices)."""
    n = dirs.shape[1]
    hit = np.zeros(n, bool)
    for i in subset:
        sel = candidates(objects[i], origins, dirs)
        sel = np.arange(n) if sel is None else sel
        sel = sel[~hit[sel]]
        if sel.size:
            hit[sel] = np.isfinite(objects[i].intersect(*_subset(origins, dirs, sel)))
    return hit


def bilinear(tex: np.ndarray, uv: np.ndarray, wrap: bool) -> np.ndarray:
    """Bilinear texture lookup [N,3] at uv [2,N] (u right, v down, texel centres at (i+0.5)/size).

    cv2.remap does the filtering (1/32-texel weights); `wrap` repeats the texture, else edges clamp.
    """
    h, w = tex.shape[:2]
    x = uv[0] * np.float32(w) - np.float32(0.5)
    y = uv[1] * np.float32(h) - np.float32(0.5)
    if wrap:
        x = np.mod(x, np.float32(w))
        y = np.mod(y, np.float32(h))
    n, cols = len(x), 1024
    rows = -(-n // cols)
    pad = rows * cols - n
    map_x = np.pad(x, (0, pad)).reshape(rows, cols)  # remap wants 2-D maps below 32767 a side
    map_y = np.pad(y, (0, pad)).reshape(rows, cols)
    border = cv2.BORDER_WRAP if wrap else cv2.BORDER_REPLICATE
    out = cv2.remap(tex, map_x, map_y, cv2.INTER_LINEAR, borderMode=border)
    return out.reshape(-1, 3)[:n]


def shade(scene: SceneGeometry, origin: np.ndarray, dirs: np.ndarray, t: np.ndarray, ids: np.ndarray,
          config: RenderConfig) -> np.ndarray:
    """Colour [N,3] in [0,1] of the nearest hits: albedo x (ambient + diffuse * max(0, n.l) * lit)."""
    colour = np.zeros((dirs.shape[1], 3), np.float32)
    light = np.asarray(scene.light_dir, np.float32)
    casters = tuple(i for i in range(len(scene.objects)) if i not in scene.room_ids)
    for i in np.unique(ids[ids >= 0]):
        sel = np.flatnonzero(ids == i)
        obj = scene.objects[int(i)]
        pts = origin[:, None] + dirs[:, sel] * t[sel]  # [3,n]
        normals, uv, face = obj.surface(pts)
        albedo = np.zeros((len(sel), 3), np.float32)
        for f in np.unique(face):
            fs = face == f
            albedo[fs] = bilinear(obj.material.texture(int(f)), uv[:, fs], wrap=obj.material.tile_m is not None)
        lambert = np.maximum(normals[0] * light[0] + normals[1] * light[1] + normals[2] * light[2], 0.0)
        if config.shadows and casters:
            lit = np.flatnonzero(lambert > 0)
            starts = pts[:, lit] + normals[:, lit] * np.float32(20 * EPS)
            to_light = np.broadcast_to(light[:, None], starts.shape)
            lambert[lit[occluded(scene.objects, starts, to_light, casters)]] = 0.0
        colour[sel] = albedo * (config.ambient + config.diffuse * lambert)[:, None]
    return np.clip(colour, 0.0, 1.0)


def render(scene: SceneGeometry, camera: CameraIntrinsics, T_scene_camera: np.ndarray,
           config: RenderConfig | None = None) -> Render:
    """Render one view: anti-aliased colour, the probe mask and the depth of the centre rays."""
    config = config or RenderConfig()
    W, H, s = camera.width, camera.height, config.supersample
    origin = np.asarray(T_scene_camera[:3, 3], np.float32)
    dirs = to_scene(cached_camera_rays(camera, s), T_scene_camera)
    t, ids = trace(scene.objects, origin, dirs)
    colour = shade(scene, origin, dirs, t, ids, config).reshape(H, W, s * s, 3).mean(axis=2)  # [H,W,3]
    # the mask and depth come from the pixel-centre ray alone
    dirs_c_cam = cached_camera_rays(camera, 1)
    t_c, ids_c = trace(scene.objects, origin, to_scene(dirs_c_cam, T_scene_camera))
    mask = np.isin(ids_c, scene.probe_ids).reshape(H, W)
    depth = (t_c * dirs_c_cam[2]).reshape(H, W).astype(np.float32)  # z = t * cos(angle to the axis)
    rgb = np.round(colour * 255.0).astype(np.uint8)
    return Render(rgb=rgb, mask=mask, depth=depth)


def probe_visibility(scene: SceneGeometry, camera: CameraIntrinsics, T_scene_camera: np.ndarray,
                     step: int = 4) -> float:
    """Fraction of the probe's silhouette (centre rays on a step-px grid) not hidden by other objects."""
    vc, uc = np.mgrid[0:camera.height:step, 0:camera.width:step]
    uv = np.stack([uc.ravel(), vc.ravel()], axis=1).astype(np.float64)
    dirs = to_scene(camera_rays(camera, uv), T_scene_camera)
    origin = np.asarray(T_scene_camera[:3, 3], np.float32)
    t_probe, _ = trace(scene.objects, origin, dirs, subset=scene.probe_ids)
    silhouette = np.isfinite(t_probe)
    if not np.any(silhouette):
        return 0.0
    _, ids = trace(scene.objects, origin, dirs[:, silhouette])
    return float(np.isin(ids, scene.probe_ids).mean())
