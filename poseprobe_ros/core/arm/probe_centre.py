"""The probe's centre in the base frame, from its silhouettes seen by the arm-posed (metric) cameras.

The pose chain's probe frame sits at the centre of its fitted cuboid, which can be off the object's by a good part
of its size. The masks' visual hull is shape-free but, with every camera above the table, it is not carved under the
object and its centroid sinks (BENCHMARKS.md, "Arm cell"). The pairs' frontier points fix that: they lie on the
object, the lower ones on its footprint (so on the support plane), the upper ones on its top. The centre is half-way
between the two planes, at the centre of the frontier points' smallest rectangle across; the hull's centroid is the
fallback where the frontier points give no pair of planes.
"""
from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import cv2
import numpy as np

from ..init.silhouette import Silhouette, extreme_rays
from ..init.visual_hull import HullView, carve, voxel_centres
from ..optim.bundle_adjust import ray_depths


@dataclass
class ProbeSlab:
    """The support plane and the probe's top: n . p = bottom and n . p = top (n unit, towards the cameras)."""

    normal: np.ndarray
    bottom: float
    top: float
    n_bottom: int
    """Frontier points on the support plane."""
    n_top: int
    """Frontier points on the top."""


def hull_voxels(views: list[HullView], centre: np.ndarray, radius: float, resolution: int = 64,
                tolerance_px: int = 1) -> np.ndarray:
    """[N,3] voxel centres of the visual hull inside the cube of `radius` around `centre` (empty when nothing
    survives); a point outside any view's image is carved (the probe is in every keyframe)."""
    box = np.stack([centre - radius, centre + radius])
    for _ in range(2):  # shrink the box to the hull's bounds, then carve finely
        points, step = voxel_centres(box, max(resolution // 2, 8))
        kept = points[carve(views, points, tolerance_px + 1, outside_keeps=False)]
        if not len(kept):
            return kept
        box = np.stack([kept.min(axis=0) - step, kept.max(axis=0) + step])
    points, _ = voxel_centres(box, resolution)
    return points[carve(views, points, tolerance_px, outside_keeps=False)]


def pair_frontier_points(poses: dict[int, np.ndarray], silhouettes: dict[int, Silhouette]) -> np.ndarray:
    """[N,3] frontier points of every pair of posed views with an outline: the midpoints of each extreme epipolar
    plane's two outline rays (for cameras above a table, the lower on the object's footprint, the upper on its top)."""
    keys = sorted(k for k in poses if silhouettes.get(k) is not None)
    points = []
    for a, b in combinations(keys, 2):
        ca, cb = poses[a][:3, 3], poses[b][:3, 3]
        for da, db in extreme_rays(poses[a], silhouettes[a], poses[b], silhouettes[b]):
            s, t = ray_depths(ca, da[None], cb, db[None], 0.0)
            if np.isfinite(s[0]) and np.isfinite(t[0]):
                points.append(0.5 * (ca + s[0] * da + cb + t[0] * db))
    return np.array(points).reshape(-1, 3)


def fit_slab(frontier: np.ndarray, cameras: np.ndarray, tolerance: float, max_outside: float = 0.1,
             max_samples: int = 4000, max_tries: int = 20) -> ProbeSlab | None:
    """Two parallel planes holding the most frontier points, with (almost) all of them between the planes and every
    camera above both; None when no such pair exists (fewer than 6 points, no second plane, or points that do not
    span a plane: a box seen from similar heights puts every frontier point on two of its corners).

    Each triple of points proposes one plane; the other plane is the densest band of the points beyond it. Why a
    pair: one plane alone may be a side of a box, whose edges also hold many frontier points."""
    if len(frontier) < 6:
        return None
    triples = np.array(list(combinations(range(len(frontier)), 3)))
    if len(triples) > max_samples:
        triples = triples[np.random.default_rng(0).choice(len(triples), max_samples, replace=False)]
    a, b, c = frontier[triples[:, 0]], frontier[triples[:, 1]], frontier[triples[:, 2]]
    n = np.cross(b - a, c - a)
    length = np.linalg.norm(n, axis=1)
    n, a = n[length > 1e-12] / length[length > 1e-12, None], a[length > 1e-12]
    offset = np.einsum("ij,ij->i", n, a)
    flip = np.median(cameras @ n.T - offset, axis=0) < 0
    n[flip], offset[flip] = -n[flip], -offset[flip]
    h = frontier @ n.T - offset  # [N, planes]: heights above each proposed plane
    # the other plane: the densest band of the points beyond the proposed one
    beyond = np.abs(h) > 3 * tolerance
    band = (np.abs(h[:, None, :] - h[None, :, :]) < tolerance) & beyond[:, None, :] & beyond[None, :, :]
    density = band.sum(axis=1)
    other = np.take_along_axis(h, np.argmax(density, axis=0)[None], axis=0)[0]
    lo, hi = np.minimum(0.0, other), np.maximum(0.0, other)
    outside = np.mean((h < lo - tolerance) | (h > hi + tolerance), axis=0)
    camera_height = (cameras @ n.T - offset).min(axis=0)
    score = (np.abs(h) < tolerance).sum(axis=0) + density.max(axis=0)
    valid = (density.max(axis=0) >= 2) & (outside <= max_outside) & (camera_height > hi + tolerance)
    for k in np.argsort(-np.where(valid, score, -1))[:max_tries]:
        if not valid[k]:
            break
        slab = _refined_slab(frontier, n[k], float(offset[k] + lo[k]), float(offset[k] + hi[k]), tolerance)
        if slab is not None:
            return slab
    return None


def _refined_slab(frontier: np.ndarray, n: np.ndarray, bottom: float, top: float,
                  tolerance: float) -> ProbeSlab | None:
    """The two planes' common normal and offsets by least squares over their inliers; None when the inliers spread
    less than the tolerance across their weaker direction (nearly on a line: the normal is not determined)."""
    h = frontier @ n
    low, high = frontier[np.abs(h - bottom) < tolerance], frontier[np.abs(h - top) < tolerance]
    centred = np.concatenate([low - low.mean(axis=0), high - high.mean(axis=0)])
    _, spread, axes = np.linalg.svd(centred)
    if spread[1] / np.sqrt(len(centred)) < tolerance:
        return None
    normal = axes[2]
    normal = normal if normal @ n > 0 else -normal
    return ProbeSlab(normal, float(low.mean(axis=0) @ normal), float(high.mean(axis=0) @ normal), len(low), len(high))


def slab_centre(frontier: np.ndarray, slab: ProbeSlab, tolerance: float) -> np.ndarray:
    """Half-way up the slab, at the centre of the smallest rectangle in the support plane that holds the frontier
    points between its planes (they lie on the object: its outline's extremes, like a bounding box's)."""
    n = slab.normal
    e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    h = frontier @ n
    inside = frontier[(h > slab.bottom - tolerance) & (h < slab.top + tolerance)]
    (u, v), _, _ = cv2.minAreaRect((1e3 * np.column_stack([inside @ e1, inside @ e2])).astype(np.float32))
    return 1e-3 * (u * e1 + v * e2) + 0.5 * (slab.bottom + slab.top) * n


def probe_centre(views: list[HullView], silhouettes: dict[int, Silhouette], poses: dict[int, np.ndarray],
                 centre: np.ndarray, radius: float, tolerance: float) -> tuple[np.ndarray | None, str]:
    """The probe's centre (poses' frame, metres) and how it was found, or (None, why): from the frontier points
    when they give a support plane and a top (slab_centre), else the centroid of the visual hull."""
    frontier = pair_frontier_points(poses, silhouettes)
    slab = fit_slab(frontier, np.array([T[:3, 3] for T in poses.values()]), tolerance)
    if slab is not None:
        return (slab_centre(frontier, slab, tolerance),
                f"frontier points of {len(views)} views: {slab.n_bottom} on the support plane, {slab.n_top} on the "
                f"top, {1e3 * (slab.top - slab.bottom):.0f} mm apart, of {len(frontier)}")
    hull = hull_voxels(views, centre, radius)
    if not len(hull):
        return None, f"probe frame (no support plane in {len(frontier)} frontier points, the visual hull is empty)"
    return (hull.mean(axis=0),
            f"visual hull of {len(views)} views ({len(hull)} voxels; no support plane in {len(frontier)} frontier points)")
