"""The probe's centre from its silhouettes (core/arm/probe_centre.py): a box and a two-part probe standing on a
tilted table, seen only from above, as an arm's wrist camera sees them."""
from __future__ import annotations

import cv2
import numpy as np

from arm_scene import K, look_at, rigid
from poseprobe_ros.core.arm.probe_centre import fit_slab, hull_voxels, pair_frontier_points, probe_centre
from poseprobe_ros.core.geometry.camera import project
from poseprobe_ros.core.init.silhouette import silhouette_outline
from poseprobe_ros.core.init.visual_hull import HullView

TOLERANCE = 0.003
# the table frame: z is the table's normal, the table top at z = 0; tilted and moved in the base frame
T_BASE_TABLE = rigid([0.3, -0.2, 0.9], [0.5, -0.2, 0.05])


def _box_surface(centre, half, n: int = 60) -> np.ndarray:
    """Dense samples of an axis-aligned box's faces (table frame)."""
    g = np.linspace(-1.0, 1.0, n)
    a, b = (x.ravel() for x in np.meshgrid(g, g))
    faces = []
    for axis in range(3):
        others = [k for k in range(3) if k != axis]
        for sign in (-1.0, 1.0):
            p = np.zeros((a.size, 3))
            p[:, axis], p[:, others[0]], p[:, others[1]] = sign, a, b
            faces.append(centre + p * half)
    return np.concatenate(faces)


def _views(surface: np.ndarray, target: np.ndarray, n_views: int):
    """(poses T_base_camera, masks) of cameras above the table around `target` (table frame), over a 100-degree arc
    at elevations 25-60 deg in no order (an arm's keyframes)."""
    poses, masks = {}, {}
    points = surface @ T_BASE_TABLE[:3, :3].T + T_BASE_TABLE[:3, 3]
    elevations = [35, 60, 25, 50, 30, 45][:n_views]
    for k, (az, el, r) in enumerate(zip(np.linspace(-50, 50, n_views), elevations, np.linspace(0.45, 0.6, n_views))):
        az, el = np.radians(az), np.radians(el)
        c = target + r * np.array([-np.cos(el) * np.cos(az), -np.cos(el) * np.sin(az), np.sin(el)])
        T = T_BASE_TABLE @ look_at(c, target)
        uv, _ = project(points, T, K)
        m = np.zeros((360, 480), np.uint8)
        u, v = np.round(uv).astype(int).T
        m[v, u] = 1
        poses[k], masks[k] = T, cv2.morphologyEx(m, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8)) > 0
    return poses, masks


def _centre(poses, masks, guess):
    """probe_centre's answer (the hull searched within 0.3 m of `guess`, base frame), the hull views, outlines."""
    hull = [HullView(T, K, masks[k]) for k, T in poses.items()]
    silhouettes = {k: silhouette_outline(m, K) for k, m in masks.items()}
    return probe_centre(hull, silhouettes, poses, guess, 0.3, TOLERANCE), hull, silhouettes


def _in_base(p_table: np.ndarray) -> np.ndarray:
    return T_BASE_TABLE[:3, :3] @ p_table + T_BASE_TABLE[:3, 3]


def test_a_box_on_a_tilted_table_is_centred_within_millimetres():
    centre, half = np.array([0.01, -0.02, 0.06]), np.array([0.05, 0.035, 0.06])
    poses, masks = _views(_box_surface(centre, half), centre, 6)
    (found, how), hull, silhouettes = _centre(poses, masks, _in_base(centre))
    assert "support plane" in how, how
    error = found - _in_base(centre)
    table_normal = T_BASE_TABLE[:3, 2]
    assert abs(table_normal @ error) < 0.002 and np.linalg.norm(error) < 0.008, (1e3 * error, how)
    slab = fit_slab(pair_frontier_points(poses, silhouettes), np.array([T[:3, 3] for T in poses.values()]), TOLERANCE)
    assert np.degrees(np.arccos(min(1.0, slab.normal @ table_normal))) < 2.0
    foot, head = _in_base(centre - [0, 0, half[2]]), _in_base(centre + [0, 0, half[2]])
    assert abs(slab.normal @ foot - slab.bottom) < 0.002 and abs(slab.normal @ head - slab.top) < 0.002
    # what the frontier points fix: cameras above the table do not carve under the box, the hull's centroid sinks
    sunk = hull_voxels(hull, _in_base(centre), 0.3).mean(axis=0)
    assert table_normal @ (sunk - _in_base(centre)) < -0.005


def test_a_two_part_probe_is_centred_on_its_bounding_box_not_its_mass():
    # a tall block with a wide low slab beside it: the mass sits in the block, the bounding box's centre does not
    block_c, block_h = np.array([0.03, 0.0, 0.07]), np.array([0.025, 0.025, 0.07])
    slab_c, slab_h = np.array([-0.04, 0.0, 0.015]), np.array([0.045, 0.03, 0.015])
    surface = np.concatenate([_box_surface(block_c, block_h), _box_surface(slab_c, slab_h)])
    lo, hi = surface.min(axis=0), surface.max(axis=0)
    bbox_centre = 0.5 * (lo + hi)
    poses, masks = _views(surface, bbox_centre, 6)
    (found, how), hull, _ = _centre(poses, masks, _in_base(bbox_centre))
    error_mm = 1e3 * np.linalg.norm(found - _in_base(bbox_centre))
    mass_mm = 1e3 * np.linalg.norm(hull_voxels(hull, _in_base(bbox_centre), 0.3).mean(axis=0) - _in_base(bbox_centre))
    assert error_mm < 8.0 and error_mm < 0.5 * mass_mm, (error_mm, mass_mm, how)


def test_without_a_pair_of_planes_the_hull_centroid_is_the_fallback_and_says_so():
    centre, half = np.array([0.0, 0.0, 0.05]), np.array([0.04, 0.04, 0.05])
    poses, masks = _views(_box_surface(centre, half), centre, 2)  # one pair: two frontier points
    (found, how), _, _ = _centre(poses, masks, _in_base(centre))
    assert found is not None and "no support plane" in how, how
