"""Test helper: an analytically rendered textured box (probe frame), its masks and exact correspondences."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from poseprobe_ros.core.geometry.se3 import se3_exp
from poseprobe_ros.core.types import CameraIntrinsics, Frame, Stamp


@dataclass
class BoxScene:
    half_extents: np.ndarray  # [3]
    frames: list[Frame]
    T_probe_camera: list[np.ndarray]  # ground truth [4,4] each


def look_at(centre: np.ndarray) -> np.ndarray:
    """T_probe_camera [4,4] of an OpenCV camera at `centre` looking at the origin, image-down = -z."""
    z = -centre / np.linalg.norm(centre)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = centre
    return T


def _ray_box(o: np.ndarray, d: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Entry distance [N] and hit [N] of rays o + t d with the box |p| <= h."""
    safe = np.where(np.abs(d) < 1e-12, 1e-12, d)
    t0, t1 = (-h - o) / safe, (h - o) / safe
    te = np.minimum(t0, t1).max(-1)
    tx = np.maximum(t0, t1).min(-1)
    return te, (tx > te) & (te > 0)


def texture(p: np.ndarray) -> np.ndarray:
    """Smooth procedural colour [N,3] in [0,1] of surface points [N,3] (distinct per face)."""
    f = np.array([[31.0, 17.0, 23.0], [13.0, 29.0, 19.0], [21.0, 11.0, 37.0]])
    return 0.5 + 0.4 * np.sin(p @ f.T + np.array([0.3, 1.7, 2.9]))


def render_box(T: np.ndarray, K: np.ndarray, w: int, h: int, half: np.ndarray):
    """(rgb uint8 [H,W,3], mask bool [H,W], hit distance [H*W]) of the textured box on grey."""
    v, u = np.mgrid[0:h, 0:w]
    uv1 = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], 1).astype(np.float64)
    d = (np.linalg.solve(K, uv1.T).T) @ T[:3, :3].T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.broadcast_to(T[:3, 3], d.shape)
    te, hit = _ray_box(o, d, half)
    rgb = np.full((u.size, 3), 0.35)
    p = o[hit] + te[hit, None] * d[hit]
    rgb[hit] = texture(p)
    return (rgb.reshape(h, w, 3) * 255).astype(np.uint8), hit.reshape(h, w), np.where(hit, te, np.inf)


def make_box_scene(half_extents=(0.05, 0.035, 0.08), n_views: int = 3, dist: float = 0.45,
                   width: int = 160, height: int = 120, az_step_deg: float = 40.0,
                   elevation_deg: float = 25.0) -> BoxScene:
    """n_views cameras on a ring around the box, az_step_deg apart, all looking at its centre."""
    half = np.asarray(half_extents, dtype=np.float64)
    f = 1.1 * width
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
    cam = CameraIntrinsics(K=K, width=width, height=height)
    frames, poses = [], []
    el = np.radians(elevation_deg)
    for k in range(n_views):
        az = np.radians(20.0 + az_step_deg * k)
        c = dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        T = look_at(c)
        rgb, mask, _ = render_box(T, K, width, height, half)
        frames.append(Frame(Stamp(100 + k, 0), rgb, mask, cam))
        poses.append(T)
    return BoxScene(half, frames, poses)


def box_correspondences(scene: BoxScene, i: int, j: int, n: int, noise_px: float = 0.0,
                        seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(uv_i [M,2], uv_j [M,2]) exact matches of box points visible in both views, plus noise."""
    rng = np.random.default_rng(seed)
    fi, fj = scene.frames[i], scene.frames[j]
    K = fi.camera.K
    Ti, Tj = scene.T_probe_camera[i], scene.T_probe_camera[j]
    rows, cols = np.nonzero(fi.mask)
    pick = rng.choice(len(rows), size=min(4 * n, len(rows)), replace=False)
    uv_i = np.stack([cols[pick], rows[pick]], 1).astype(np.float64) + rng.uniform(-0.5, 0.5, (len(pick), 2))
    d = np.linalg.solve(K, np.c_[uv_i, np.ones(len(uv_i))].T).T @ Ti[:3, :3].T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.broadcast_to(Ti[:3, 3], d.shape)
    te, hit = _ray_box(o, d, scene.half_extents)
    p = o + te[:, None] * d
    pc = (p - Tj[:3, 3]) @ Tj[:3, :3]
    uv_j = (pc / pc[:, 2:3]) @ K.T
    # visible in j: the ray from j towards p first meets the box at p
    dj = p - Tj[:3, 3]
    dist_j = np.linalg.norm(dj, axis=1)
    tej, hitj = _ray_box(np.broadcast_to(Tj[:3, 3], dj.shape), dj / dist_j[:, None], scene.half_extents)
    inside = (uv_j[:, 0] >= 0) & (uv_j[:, 0] < fj.camera.width) & (uv_j[:, 1] >= 0) & (uv_j[:, 1] < fj.camera.height)
    ok = hit & hitj & (np.abs(tej - dist_j) < 1e-6) & inside
    uv_i, uv_j = uv_i[ok][:n], uv_j[ok, :2][:n]
    if noise_px > 0:
        uv_j = uv_j + rng.normal(0, noise_px, uv_j.shape)
    return uv_i, uv_j


def perturb(T: np.ndarray, rot_deg: float, trans_frac: float, rng: np.random.Generator) -> np.ndarray:
    """T @ exp(xi) with a rotation of rot_deg about a random axis and a translation of trans_frac |t|."""
    a = rng.normal(size=3)
    b = rng.normal(size=3)
    xi = np.r_[np.radians(rot_deg) * a / np.linalg.norm(a), trans_frac * np.linalg.norm(T[:3, 3]) * b / np.linalg.norm(b)]
    return T @ se3_exp(xi)
