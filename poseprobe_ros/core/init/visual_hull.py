"""Visual-hull consistency of posed views: a shape-free check that does not trust the cuboid.

Whatever the probe's shape, it lies inside the intersection of the cones its masks cut from space. With right
poses that hull, projected into any view, covers the view's whole mask; a wrong pose carves away part of the
object, and some view's mask is left uncovered. Convention: poses are T_probe_camera, masks are undistorted
[H, W] bool, the grid spans a probe-frame box [2, 3].
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..geometry.camera import project


@dataclass
class HullView:
    """One posed view as the hull needs it."""

    T_probe_camera: np.ndarray
    K: np.ndarray
    mask: np.ndarray


def _disc(radius_px: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))


def voxel_centres(box: np.ndarray, resolution: int) -> tuple[np.ndarray, float]:
    """Centres [N, 3] of a resolution^3 grid over box [2, 3] (lo, hi), and the largest voxel side."""
    axes = [np.linspace(lo + (hi - lo) / (2 * resolution), hi - (hi - lo) / (2 * resolution), resolution)
            for lo, hi in zip(box[0], box[1])]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return grid, float(np.max(box[1] - box[0]) / resolution)


def carve(views: list[HullView], points: np.ndarray, tolerance_px: int, outside_keeps: bool = True) -> np.ndarray:
    """[N] bool: points inside every view's mask (dilated by tolerance_px). A point outside a view's image is
    not carved by that view (its mask says nothing there) unless outside_keeps is False (the probe is known to be
    wholly in view); a point behind a camera is."""
    keep = np.ones(len(points), bool)
    for v in views:
        mask = cv2.dilate(v.mask.astype(np.uint8), _disc(tolerance_px)) > 0 if tolerance_px > 0 else v.mask
        h, w = mask.shape
        uv, z = project(points, v.T_probe_camera, v.K)
        u, r = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
        inside = (u >= 0) & (u < w) & (r >= 0) & (r < h)
        hit = np.zeros(len(points), bool)
        hit[inside] = mask[r[inside], u[inside]]
        keep &= (z > 0) & (hit | (~inside & outside_keeps))
    return keep


def coverage(view: HullView, hull: np.ndarray, voxel: float, tolerance_px: int) -> float:
    """Share of the view's mask (eroded by tolerance_px) that the hull's projection covers."""
    h, w = view.mask.shape
    core = cv2.erode(view.mask.astype(np.uint8), _disc(tolerance_px)) > 0 if tolerance_px > 0 else view.mask
    if not core.any():
        return 1.0
    if len(hull) == 0:
        return 0.0
    uv, z = project(hull, view.T_probe_camera, view.K)
    front = z > 0
    uv, z = uv[front], z[front]
    splat = np.zeros((h, w), np.uint8)
    u, r = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
    inside = (u >= 0) & (u < w) & (r >= 0) & (r < h)
    splat[r[inside], u[inside]] = 1
    # a voxel covers about its projected size: close the gaps between the projected centres
    f = float(view.K[0, 0])
    radius = int(np.clip(np.ceil(0.5 * voxel * f / max(float(np.median(z)), 1e-9)), 1, 12)) if len(z) else 1
    splat = cv2.dilate(splat, _disc(radius))
    return float((splat[core] > 0).mean())


def hull_coverages(views: list[HullView], box: np.ndarray, resolution: int = 64,
                   tolerance_px: int = 3) -> list[float]:
    """Per view, the share of its mask covered by the visual hull of all the views (1.0 = consistent).

    `box` only has to contain the probe: a coarse carve over it finds the hull's bounds, the fine carve runs
    over those (so a loose box costs no resolution)."""
    coarse, step = voxel_centres(box, max(resolution // 2, 8))
    kept = coarse[carve(views, coarse, tolerance_px)]
    if len(kept):
        box = np.stack([np.maximum(kept.min(axis=0) - step, box[0]), np.minimum(kept.max(axis=0) + step, box[1])])
    points, voxel = voxel_centres(box, resolution)
    hull = points[carve(views, points, tolerance_px)]
    return [coverage(v, hull, voxel, tolerance_px) for v in views]
