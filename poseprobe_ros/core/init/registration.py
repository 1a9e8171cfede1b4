"""Incremental registration: lift matched pixels of posed views onto the probe surface S(P, x), then PnP the new view.

Convention: every uv here is undistorted; poses are T_probe_camera; `sdf_fn` maps probe-frame
points [M,3] to SDF values [M] (the template, or the object branch's current SDF).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import torch

from ..geometry.camera import camera_rays
from ..probe.raycast import raycast_surface
from .matching import Matches
from .pnp import PnPConfig, PnPResult, solve_pnp

SdfFn = Callable[[torch.Tensor], torch.Tensor]


@dataclass
class LiftConfig:
    """Ray casting used to lift pixels onto the probe."""

    n_samples: int = 128
    """Samples per ray (eq:find_t)."""
    n_secant: int = 2
    """Secant steps that shrink the sign-change bracket before the interpolation (0 = the paper's one step)."""


def lift_pixels(sdf_fn: SdfFn, T_probe_camera: np.ndarray, K: np.ndarray, uv: np.ndarray, aabb: np.ndarray,
                config: LiftConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Surface points [N,3] and hit flags [N] of pixels uv [N,2] seen from a posed camera."""
    cfg = config or LiftConfig()
    if len(uv) == 0:
        return np.zeros((0, 3)), np.zeros(0, bool)
    with torch.no_grad():
        T = torch.as_tensor(T_probe_camera, dtype=torch.float32)
        o, d = camera_rays(T, torch.as_tensor(K, dtype=torch.float32), torch.as_tensor(uv, dtype=torch.float32))
        far = float(np.linalg.norm(T_probe_camera[:3, 3]) + np.linalg.norm(aabb, axis=1).max() * 2)
        pts, _, hit = raycast_surface(sdf_fn, o, d, 0.0, far, cfg.n_samples,
                                      aabb=torch.as_tensor(aabb, dtype=torch.float32), n_secant=cfg.n_secant)
    return pts.double().numpy(), hit.numpy()


@dataclass
class PosedView:
    """A registered view as registration needs it."""

    index: int
    T_probe_camera: np.ndarray
    K: np.ndarray


@dataclass
class Registration:
    """Result of registering one view against the posed ones."""

    pnp: PnPResult
    n_matches: int
    """Probe matches with posed views (before lifting)."""
    n_lifted: int
    """Of those, the ones whose ray hit the probe."""
    per_view_inliers: dict[int, np.ndarray] = field(default_factory=dict)
    """Posed-view index -> [N_matches] bool: match was a lifted PnP inlier."""


def register_view(K_new: np.ndarray, posed: list[PosedView], matches: dict[int, Matches], sdf_fn: SdfFn,
                  aabb: np.ndarray, probe_radius: float, pnp_config: PnPConfig | None = None,
                  lift_config: LiftConfig | None = None, seed: int = 0) -> Registration:
    """Pose of a new view from its matches with already posed views.

    Args:
        K_new: [3,3] intrinsics of the new view.
        posed: registered views.
        matches: posed index -> Matches with uv_a in the posed view, uv_b in the new one (undistorted).
        sdf_fn, aabb: the probe's current SDF and its bounding box [2,3].
        probe_radius: L of eq:inter.
    """
    pts, uv, owner, local = [], [], [], []
    n_matches = 0
    for view in posed:
        m = matches.get(view.index)
        if m is None or len(m) == 0:
            continue
        n_matches += len(m)
        p, hit = lift_pixels(sdf_fn, view.T_probe_camera, view.K, m.uv_a, aabb, lift_config)
        pts.append(p[hit])
        uv.append(m.uv_b[hit])
        owner.append(np.full(int(hit.sum()), view.index))
        local.append(np.nonzero(hit)[0])
    if pts:
        pts_all, uv_all = np.concatenate(pts), np.concatenate(uv)
        owner_all, local_all = np.concatenate(owner), np.concatenate(local)
    else:
        pts_all, uv_all = np.zeros((0, 3)), np.zeros((0, 2))
        owner_all, local_all = np.zeros(0, int), np.zeros(0, int)
    res = solve_pnp(pts_all, uv_all, K_new, probe_radius, pnp_config, seed=seed)
    if not res.ok and n_matches == 0:
        res.reason = "no probe matches with any registered view"
    per_view = {}
    for view in posed:
        m = matches.get(view.index)
        if m is None:
            continue
        flags = np.zeros(len(m), bool)
        sel = owner_all == view.index
        flags[local_all[sel]] = res.inliers[sel]
        per_view[view.index] = flags
    return Registration(pnp=res, n_matches=n_matches, n_lifted=len(pts_all), per_view_inliers=per_view)
