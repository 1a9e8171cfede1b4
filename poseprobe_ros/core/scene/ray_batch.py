"""The rays of one scene training step: random photometric pixels split evenly across the views, then both ends of
matches sampled in proportion to each pair's size, all rendered in one batch."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..geometry.camera import camera_rays
from .training_views import ScenePairMatches, SceneView


@dataclass
class MatchSample:
    """`n` matches of one pair (rows `sel`), each rendered as two rays: the pair's n rays in view a, then n in b."""

    pair: ScenePairMatches
    sel: torch.Tensor
    n: int


@dataclass
class RayBatch:
    """One step's rays in normalised units: the photometric rays first, then the matched rays of each sample."""

    per_view: np.ndarray  # [V] photometric rays per view, in sorted view order
    ray_view: list[int]  # view index of each photometric ray
    uv: torch.Tensor  # [R,2] undistorted pixels
    rgb: torch.Tensor  # [R,3] target colours
    origins: list[torch.Tensor]  # per view, then per matched end: [n,3] normalised
    dirs: list[torch.Tensor]  # same order: [n,3] unit
    matched: list[MatchSample]

    @property
    def n_photo(self) -> int:
        """How many of the rays are photometric ones."""
        return int(self.per_view.sum())

    def rays(self) -> tuple[torch.Tensor, torch.Tensor]:
        """All origins [R,3] and dirs [R,3], concatenated afresh for each caller: the renderer and the loss terms
        each have their own graph node, which fixes the order in which the poses' gradients are summed."""
        return torch.cat(self.origins), torch.cat(self.dirs)


def draw_ray_batch(views: dict[int, SceneView], matches: list[ScenePairMatches], poses: dict[int, torch.Tensor],
                   scale: float, n_rays: int, n_match_rays: int, generator: torch.Generator,
                   device: torch.device) -> RayBatch:
    """`n_rays` photometric rays over the posed `views` and `n_match_rays` matched pairs over `matches` (drawn with
    `generator`, in that order); origins scaled into the normalised frame by `scale`."""
    indices = sorted(views)
    per_view = np.full(len(indices), n_rays // len(indices))
    per_view[: n_rays % len(indices)] += 1
    ray_view, ray_uv, ray_rgb, origins, dirs = [], [], [], [], []
    for i, n in zip(indices, per_view):
        uv, rgb = _random_pixels(views[i], int(n), generator, device)
        o, d = camera_rays(poses[i], views[i].K, uv)
        ray_view += [i] * int(n)
        ray_uv.append(uv), ray_rgb.append(rgb), origins.append(o * scale), dirs.append(d)
    matched = []
    for pm, n in zip(matches, split_proportionally(n_match_rays, [len(m.confidence) for m in matches])):
        if n == 0:
            continue
        sel = torch.randint(0, len(pm.confidence), (n,), generator=generator).to(device)
        for index, uv in ((pm.index_a, pm.uv_a[sel]), (pm.index_b, pm.uv_b[sel])):
            o, d = camera_rays(poses[index], views[index].K, uv)
            ray_rgb.append(_lookup_rgb(views[index], uv))
            ray_uv.append(uv), origins.append(o * scale), dirs.append(d)
        matched.append(MatchSample(pm, sel, n))
    return RayBatch(per_view, ray_view, torch.cat(ray_uv), torch.cat(ray_rgb), origins, dirs, matched)


def split_proportionally(total: int, sizes: list[int]) -> list[int]:
    """`total` samples shared across groups in proportion to their size."""
    n = sum(sizes)
    if n == 0:
        return [0] * len(sizes)
    return [int(round(total * s / n)) for s in sizes]


def _random_pixels(v: SceneView, n: int, generator: torch.Generator,
                   device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    flat = torch.randint(0, v.width * v.height, (n,), generator=generator).to(device)
    uv = torch.stack([flat % v.width, flat // v.width], dim=-1).float()  # [n,2]
    return uv, v.rgb.reshape(-1, 3)[flat]  # [n,2], [n,3]


def _lookup_rgb(v: SceneView, uv: torch.Tensor) -> torch.Tensor:
    u = uv[:, 0].round().long().clamp(0, v.width - 1)
    r = uv[:, 1].round().long().clamp(0, v.height - 1)
    return v.rgb[r, u]  # [N,3]
