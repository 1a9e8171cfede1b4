"""The probe's surface as a triangle mesh: marching cubes of its SDF (zero level set), in the probe frame."""
from __future__ import annotations

from typing import Callable

import numpy as np
import torch
from skimage.measure import marching_cubes


def extract_mesh(sdf_fn: Callable[[torch.Tensor], torch.Tensor], aabb: np.ndarray, resolution: int = 96,
                 chunk: int = 262144) -> tuple[np.ndarray, np.ndarray]:
    """Vertices [V,3] (float64, probe frame) and faces [F,3] (int64, outward normals) of SDF = 0.

    Args:
        sdf_fn: points [M,3] -> SDF [M], negative inside.
        aabb: [2,3] box to mesh (min row, max row).
        resolution: samples per axis.
    Returns:
        Empty arrays when the level set does not cross the box.
    """
    aabb = np.asarray(aabb, dtype=np.float64)
    axes = [np.linspace(aabb[0, k], aabb[1, k], resolution) for k in range(3)]
    xx, yy, zz = np.meshgrid(*axes, indexing="ij")
    pts = torch.as_tensor(np.stack([xx, yy, zz], axis=-1).reshape(-1, 3), dtype=torch.float32)
    with torch.no_grad():
        vals = torch.cat([sdf_fn(pts[k:k + chunk]).float() for k in range(0, len(pts), chunk)])
    vol = vals.numpy().reshape(resolution, resolution, resolution)
    if not (vol.min() < 0 < vol.max()):
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    spacing = tuple((aabb[1] - aabb[0]) / (resolution - 1))
    verts, faces, _, _ = marching_cubes(vol, level=0.0, spacing=spacing)
    verts = verts + aabb[0]
    # default gradient_direction="descent": values fall towards the inside, as an SDF's do -> outward normals
    return verts.astype(np.float64), faces.astype(np.int64)
