"""Incremental registration: lift matched pixels of posed views onto the probe surface S(P, x), then PnP the new view.

Convention: every uv here is undistorted; poses are T_probe_camera; `sdf_fn` maps probe-frame
points [M,3] to SDF values [M] (the template, or the object branch's current SDF).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import cv2
import numpy as np
import poselib
import torch

from ..geometry import se3
from ..geometry.epipolar import sampson_px
from ..geometry.camera import camera_rays
from ..probe.raycast import raycast_surface
from .matching import Matches
from .pnp import PnPConfig, PnPResult, solve_pnp
from .silhouette import Silhouette, worst_tangency_deg

SdfFn = Callable[[torch.Tensor], torch.Tensor]
LiftFn = Callable[[int, np.ndarray], tuple[np.ndarray, np.ndarray]]
"""(posed view index, uv [N,2]) -> (surface points [N,3], hit [N] bool): lifting onto the current probe surface."""


@dataclass
class LiftConfig:
    """Ray casting used to lift pixels onto the probe."""

    n_samples: int = 128
    """Samples per ray (eq:find_t)."""
    n_secant: int = 2
    """Secant steps that shrink the sign-change bracket before the interpolation (0 = the paper's one step)."""
    structure_radius_px: float = 12.0
    """Pixels within which bundle-adjusted probe points of a posed view give a matched pixel its depth."""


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
    rival: tuple[np.ndarray, str] | None = None
    """(T_probe_camera, how it was found) of the other candidate when both fit the silhouettes and have the support
    of a registration but differ by more than pnp.hypothesis_deg: not decided here, the pipeline adjusts both."""


def register_view(K_new: np.ndarray, posed: list[PosedView], matches: dict[int, Matches], sdf_fn: SdfFn,
                  aabb: np.ndarray, probe_radius: float, pnp_config: PnPConfig | None = None,
                  lift_config: LiftConfig | None = None, seed: int = 0, use_relative_pose: bool = True,
                  lift_fn: LiftFn | None = None, silhouettes: dict[int, Silhouette] | None = None,
                  new_silhouette: Silhouette | None = None) -> Registration:
    """Pose of a new view from its matches with already posed views.

    Args:
        K_new: [3,3] intrinsics of the new view.
        posed: registered views.
        matches: posed index -> Matches with uv_a in the posed view, uv_b in the new one (undistorted).
        sdf_fn, aabb: the probe's current SDF and its bounding box [2,3].
        probe_radius: L of eq:inter.
        lift_fn: lifting onto the current surface (e.g. the bundle-adjusted probe points);
            None: ray casting on sdf_fn.
        silhouettes, new_silhouette: probe outlines of the posed views and of the new one: of the PnP and
            the relative-pose candidates, one whose epipolar tangency with them is off by more than
            max_tangency_deg gives way to the other (the pipeline checks the view again after its
            bundle adjustment).
    """
    cfg = pnp_config or PnPConfig()
    outlines = [(v.T_probe_camera, (silhouettes or {}).get(v.index)) for v in posed]

    def tangency_deg(T: np.ndarray) -> float:
        return worst_tangency_deg(T, new_silhouette, outlines)

    if lift_fn is None:
        def lift_fn(index: int, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            v = next(p for p in posed if p.index == index)
            return lift_pixels(sdf_fn, v.T_probe_camera, v.K, uv, aabb, lift_config)

    lifted = _lift_matches(posed, matches, lift_fn)
    res = solve_pnp(lifted.points, lifted.uv, K_new, probe_radius, pnp_config, seed=seed)
    rival = None
    if use_relative_pose:
        rival = _prefer_relative_pose(res, K_new, posed, matches, lift_fn, tangency_deg, cfg)
    if res.ok:
        support = epipolar_support(res.T_probe_camera, K_new, posed, matches)
        if support < cfg.min_support:
            res.ok = False
            res.reason = (f"weak registration: {support} matches agree with the pose epipolarly "
                          f"(< {cfg.min_support}); waiting for more posed views")
    if not res.ok:
        rival = None
        if lifted.n_matches == 0:
            res.reason = "no probe matches with any registered view"
    return Registration(pnp=res, n_matches=lifted.n_matches, n_lifted=len(lifted.points),
                        per_view_inliers=_per_view_inliers(res, lifted, K_new, posed, matches), rival=rival)


@dataclass
class _LiftedMatches:
    """The matches' ends in the new view whose posed-view ends hit the probe, with the 3-D points they lift to."""

    points: np.ndarray
    """[M,3] probe points."""
    uv: np.ndarray
    """[M,2] their pixels in the new view."""
    owner: np.ndarray
    """[M] posed-view index each came from."""
    local: np.ndarray
    """[M] its position among that view's matches."""
    n_matches: int
    """Probe matches with posed views before lifting."""


def _lift_matches(posed: list[PosedView], matches: dict[int, Matches], lift_fn: LiftFn) -> _LiftedMatches:
    """Lifts every posed view's match ends onto the probe and keeps those that hit it."""
    pts, uv, owner, local = [], [], [], []
    n_matches = 0
    for view in posed:
        m = matches.get(view.index)
        if m is None or len(m) == 0:
            continue
        n_matches += len(m)
        p, hit = lift_fn(view.index, m.uv_a)
        pts.append(p[hit])
        uv.append(m.uv_b[hit])
        owner.append(np.full(int(hit.sum()), view.index))
        local.append(np.nonzero(hit)[0])
    if not pts:
        return _LiftedMatches(np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0, int), np.zeros(0, int), n_matches)
    return _LiftedMatches(np.concatenate(pts), np.concatenate(uv), np.concatenate(owner), np.concatenate(local),
                          n_matches)


def _prefer_relative_pose(res: PnPResult, K_new: np.ndarray, posed: list[PosedView], matches: dict[int, Matches],
                          lift_fn: LiftFn, tangency_deg: Callable[[np.ndarray], float],
                          cfg: PnPConfig) -> tuple[np.ndarray, str] | None:
    """Replaces the PnP result in place by the relative-pose candidate when that one agrees with the silhouettes
    and explains more matches epipolarly: a shape-independent alternative for lifted points on a wrong shape (a
    can seen as a cuboid). Returns the candidate not taken when it is a live rival (Registration.rival)."""
    pnp_tangency = tangency_deg(res.T_probe_camera) if res.ok else 0.0
    pnp_consistent = res.ok and pnp_tangency <= cfg.max_tangency_deg
    # epipolar geometry with the best-matched posed view, scaled by the probe
    best = max(posed, key=lambda v: len(matches.get(v.index, ())), default=None)
    if best is None or len(matches.get(best.index, ())) < 12:
        return None
    cand = relative_pose_candidate(best, matches[best.index], K_new, lift_fn)
    if cand is None or tangency_deg(cand) > cfg.max_tangency_deg:
        return None
    n_rel = epipolar_support(cand, K_new, posed, matches)
    n_pnp = epipolar_support(res.T_probe_camera, K_new, posed, matches) if pnp_consistent else 0
    pnp = (res.T_probe_camera, f"PnP: {int(res.inliers.sum())} inliers, {n_pnp} epipolar inliers") if res.ok else None
    rel = (cand, f"relative pose with view {best.index}: {n_rel} epipolar inliers")
    if n_rel > n_pnp and n_rel >= cfg.min_inliers:
        why = "" if pnp_consistent else f"; PnP alone: {res.reason}"
        if res.ok and not pnp_consistent:
            why = f"; PnP pose off the silhouettes by {pnp_tangency:.1f} deg"
        res.ok = True
        res.T_probe_camera = cand
        res.reason = f"registered by relative pose ({n_rel} vs {n_pnp} epipolar inliers{why})"
        other, n_other = (pnp if pnp_consistent else None), n_pnp
    else:
        other, n_other = rel, n_rel
    if other is None or n_other < cfg.min_support:
        return None
    gap = se3.rotation_angle_deg(other[0][:3, :3], res.T_probe_camera[:3, :3])
    return other if gap > cfg.hypothesis_deg else None


def _per_view_inliers(res: PnPResult, lifted: _LiftedMatches, K_new: np.ndarray, posed: list[PosedView],
                      matches: dict[int, Matches]) -> dict[int, np.ndarray]:
    """Posed-view index -> [N_matches] bool: lifted PnP inliers, and (registered) matches verified by their own
    essential matrix."""
    per_view = {}
    for view in posed:
        m = matches.get(view.index)
        if m is None:
            continue
        flags = np.zeros(len(m), bool)
        sel = lifted.owner == view.index
        flags[lifted.local[sel]] = res.inliers[sel]
        if res.ok and len(m):
            # also keep matches verified by their own essential matrix: shape- and pose-independent, so the
            # bundle adjustment is not fed only the matches that agree with a possibly biased first pose
            flags |= essential_inliers(m.uv_a, view.K, m.uv_b, K_new)
        per_view[view.index] = flags
    return per_view


def epipolar_support(T_new: np.ndarray, K_new: np.ndarray, posed: list[PosedView], matches: dict[int, Matches],
                     px: float = 1.5) -> int:
    """Matches with every posed view that are epipolar-consistent (< px) with a candidate pose and
    triangulate in front of both cameras (the cheirality check tells a pose from its twisted pair,
    which has the same epipolar geometry)."""
    from ..optim.bundle_adjust import triangulate_depths  # optim builds on init, not the reverse

    n = 0
    for v in posed:
        m = matches.get(v.index)
        if m is None or len(m) == 0:
            continue
        ok = sampson_px(v.T_probe_camera, v.K, T_new, K_new, m.uv_a, m.uv_b) < px
        d_a, d_b = triangulate_depths(v.T_probe_camera, v.K, m.uv_a, T_new, K_new, m.uv_b, 0.0)
        n += int((ok & np.isfinite(d_a) & np.isfinite(d_b)).sum())
    return n


def _poselib_camera(K: np.ndarray) -> dict:
    return {"model": "PINHOLE", "width": 0, "height": 0, "params": [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]}


def essential_inliers(uv_a: np.ndarray, K_a: np.ndarray, uv_b: np.ndarray, K_b: np.ndarray,
                      max_epipolar_px: float = 1.5) -> np.ndarray:
    """[N] bool: matches consistent with the best essential matrix (poselib RANSAC)."""
    if len(uv_a) < 8:
        return np.zeros(len(uv_a), bool)
    _, info = poselib.estimate_relative_pose(uv_a, uv_b, _poselib_camera(K_a), _poselib_camera(K_b),
                                             {"max_epipolar_error": max_epipolar_px})
    inl = np.asarray(info.get("inliers", []), bool)
    return inl if len(inl) == len(uv_a) else np.zeros(len(uv_a), bool)


def relative_pose_candidate(view: PosedView, m: Matches, K_new: np.ndarray, lift_fn: LiftFn,
                            max_epipolar_px: float = 1.5) -> np.ndarray | None:
    """T_probe_camera of the new view from the essential matrix with one posed view, its baseline scaled
    so that triangulated depths match the probe surface (median ratio)."""
    pose, info = poselib.estimate_relative_pose(m.uv_a, m.uv_b, _poselib_camera(view.K), _poselib_camera(K_new),
                                                {"max_epipolar_error": max_epipolar_px})
    inl = np.asarray(info.get("inliers", []), bool)
    if inl.sum() < 12:
        return None
    R, t = pose.R, pose.t  # x_new = R x_posed + t, |t| = 1
    P_a = view.K @ np.c_[np.eye(3), np.zeros(3)]
    P_b = K_new @ np.c_[R, t]
    X = cv2.triangulatePoints(P_a, P_b, m.uv_a[inl].T, m.uv_b[inl].T)
    z_tri = X[2] / X[3]
    pts, hit = lift_fn(view.index, m.uv_a[inl])
    z_probe = ((pts - view.T_probe_camera[:3, 3]) @ view.T_probe_camera[:3, :3])[:, 2]
    ok = hit & (z_tri > 0)
    if ok.sum() < 8:
        return None
    scale = float(np.median(z_probe[ok] / z_tri[ok]))
    T_new_posed = np.eye(4)
    T_new_posed[:3, :3] = R
    T_new_posed[:3, 3] = scale * t
    return view.T_probe_camera @ se3.invert(T_new_posed)


def scene_relative_candidate(view: PosedView, m: Matches, K_new: np.ndarray, mask_centre_uv: np.ndarray,
                             min_inliers: int = 30, max_epipolar_px: float = 1.5) -> tuple[np.ndarray | None, int]:
    """(T_probe_camera or None, essential-matrix inliers) of a new view from full-image matches with one posed view:
    the rotation and baseline direction from their essential matrix, the baseline's length from the probe, whose
    centre (the probe frame's origin) must lie on the new view's ray through its mask's centre. For probes with too
    few matches of their own: the table and the background carry the relative pose, the probe only its scale."""
    if len(m) < min_inliers:
        return None, 0
    pose, info = poselib.estimate_relative_pose(m.uv_a, m.uv_b, _poselib_camera(view.K), _poselib_camera(K_new),
                                                {"max_epipolar_error": max_epipolar_px})
    n_inliers = int(np.asarray(info.get("inliers", []), bool).sum())
    if n_inliers < min_inliers:
        return None, n_inliers
    R_posed = view.T_probe_camera[:3, :3]
    R_new = R_posed @ pose.R.T  # x_new = R x_posed + t
    direction = R_posed @ (-pose.R.T @ pose.t)  # unit baseline, probe frame
    ray = R_new @ np.linalg.solve(K_new, np.r_[mask_centre_uv, 1.0])
    C_posed = view.T_probe_camera[:3, 3]
    (s, mu), *_ = np.linalg.lstsq(np.stack([direction, ray / np.linalg.norm(ray)], axis=1), -C_posed, rcond=None)
    if s <= 0 or mu <= 0:
        return None, n_inliers
    T = np.eye(4)
    T[:3, :3] = R_new
    T[:3, 3] = C_posed + s * direction
    return T, n_inliers
