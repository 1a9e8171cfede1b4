"""Keyframe colour blending on an analytic scene: a textured ground plane seen by three cameras."""
from __future__ import annotations

import numpy as np
import torch

from poseprobe_ros.core.geometry.camera import camera_rays
from poseprobe_ros.core.scene.keyframe_blend import KeyframeBlendConfig, KeyframeView, blend_colours

W, H = 64, 48
K = torch.tensor([[60.0, 0.0, 31.5], [0.0, 60.0, 23.5], [0.0, 0.0, 1.0]])


def look_at(centre, target=(0.0, 0.0, 0.0)) -> torch.Tensor:
    """T_probe_camera of a camera at `centre` looking at `target` (OpenCV axes, world z up)."""
    c, t = np.asarray(centre, float), np.asarray(target, float)
    z = (t - c) / np.linalg.norm(t - c)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
    T[:3, 3] = c
    return torch.tensor(T, dtype=torch.float32)


def texture(xy: torch.Tensor) -> torch.Tensor:
    """Smooth colour pattern [N,3] on the plane z = 0."""
    x, y = xy[:, 0], xy[:, 1]
    return torch.stack([0.5 + 0.4 * torch.sin(3 * x), 0.5 + 0.4 * torch.cos(2 * y), 0.5 + 0.2 * torch.sin(x + y)], -1)


def plane_hits(T: torch.Tensor):
    """(points [HW,3], unit dirs [HW,3], camera z [HW]) where the camera's pixel rays meet z = 0."""
    v, u = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
    uv = torch.stack([u.reshape(-1), v.reshape(-1)], -1).float()
    o, d = camera_rays(T, K, uv)
    t = -o[:, 2] / d[:, 2]
    p = o + t[:, None] * d
    return p, d, (p - T[:3, 3]) @ T[:3, 2]


def keyframe(T: torch.Tensor) -> KeyframeView:
    p, _, z = plane_hits(T)
    return KeyframeView(texture(p).T.reshape(3, H, W).contiguous(), z.reshape(1, H, W), T, K)


KEYFRAMES = [look_at((2.0, -1.0, 1.5)), look_at((-1.5, -2.0, 1.5)), look_at((0.5, 2.2, 1.5))]


def test_blend_reproduces_the_texture_at_a_new_view():
    points, dirs, _ = plane_hits(look_at((0.3, -2.0, 1.8)))
    rgb, weight = blend_colours(points, dirs, [keyframe(T) for T in KEYFRAMES], KeyframeBlendConfig())
    seen = weight > 0
    assert seen.float().mean() > 0.9  # the keyframes cover the new view's ground
    err = (rgb[seen] - texture(points[seen])).abs()
    assert err.mean() < 0.01 and err.max() < 0.08  # bilinear lookup error only


def test_an_occluded_keyframe_gives_no_colour():
    points, dirs, _ = plane_hits(look_at((0.3, -2.0, 1.8)))
    views = [keyframe(T) for T in KEYFRAMES]
    wrong = KeyframeView(torch.full_like(views[0].rgb, 1.0), views[0].depth * 0.8, views[0].T, K)  # a nearer, white wall
    rgb, weight = blend_colours(points, dirs, [wrong, *views[1:]], KeyframeBlendConfig())
    _, weight_others = blend_colours(points, dirs, views[1:], KeyframeBlendConfig())
    assert torch.allclose(weight, weight_others)  # the occluded keyframe adds no weight anywhere
    seen = weight > 0
    assert (rgb[seen] - texture(points[seen])).abs().mean() < 0.01  # and none of its white


def test_the_keyframe_closest_in_angle_weighs_most():
    T = KEYFRAMES[0]
    points, dirs, _ = plane_hits(T)
    views = [keyframe(k) for k in KEYFRAMES]
    views[0] = KeyframeView(views[0].rgb * 0.0, views[0].depth, T, K)  # black, but seen from the rendered pose
    rgb, weight = blend_colours(points, dirs, views, KeyframeBlendConfig(angle_power=2.0))
    # At zero angle its weight is 1 / 1^2, the others' <= 1 / (1 + ~40)^2: where it sees (weight > 0.9; float
    # error puts a few border pixels outside it) the blend is nearly all black.
    own = weight > 0.9
    assert own.float().mean() > 0.9 and rgb[own].max() < 0.01
