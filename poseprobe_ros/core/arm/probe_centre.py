"""The probe's centre in the base frame from its visual hull, carved with the arm-posed (metric) cameras.

The pose chain's probe frame sits at the centre of its fitted cuboid, which can be off the object's
by a good part of its size; once the cameras are metric and accurate, the centroid of the masks'
visual hull is a shape-free estimate of the object's centre (BENCHMARKS.md, "Arm cell").
"""
from __future__ import annotations

import numpy as np

from ..init.visual_hull import HullView, carve, voxel_centres


def hull_centroid(views: list[HullView], centre: np.ndarray, radius: float, resolution: int = 64,
                  tolerance_px: int = 1) -> tuple[np.ndarray | None, int]:
    """(centroid [3], voxels kept) of the visual hull inside the cube of `radius` around `centre`; a point
    outside any view's image is carved (the probe is in every keyframe). (None, 0) when nothing survives."""
    box = np.stack([centre - radius, centre + radius])
    for _ in range(2):  # shrink the box to the hull's bounds, then carve finely
        points, step = voxel_centres(box, max(resolution // 2, 8))
        kept = points[carve(views, points, tolerance_px + 1, outside_keeps=False)]
        if not len(kept):
            return None, 0
        box = np.stack([kept.min(axis=0) - step, kept.max(axis=0) + step])
    points, _ = voxel_centres(box, resolution)
    kept = points[carve(views, points, tolerance_px, outside_keeps=False)]
    return (kept.mean(axis=0), len(kept)) if len(kept) else (None, 0)
