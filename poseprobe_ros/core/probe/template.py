"""Explicit template field T of the hybrid SDF (eq:qurey_sdf): a frozen voxel grid of a cuboid's SDF.

Convention: probe frame, origin at the cuboid's centre, axes along its edges; units are
probe units (metres when the user gives `probe_size`). Grid layout follows torch
grid_sample: V[z, y, x], normalised coordinates (x, y, z) in [-1, 1] over the AABB,
align_corners=True (corner voxels sit exactly on the AABB faces).
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F


def box_sdf(points: torch.Tensor, half_extents: torch.Tensor) -> torch.Tensor:
    """Exact signed distance [N] of points [N,3] to an axis-aligned box centred at 0 (negative inside).

    Differentiable in both arguments (the geometric refinement learns the half extents).
    """
    q = points.abs() - half_extents  # [N,3]
    outside = torch.linalg.norm(q.clamp_min(0.0), dim=-1)
    inside = q.max(dim=-1).values.clamp_max(0.0)
    return outside + inside


class CuboidTemplate:
    """Frozen SDF voxel grid of a cuboid, sampled trilinearly.

    Args:
        half_extents: [3] half side lengths of the cuboid (probe units).
        resolution: voxels along each axis of the grid.
        padding: the AABB is the box grown by (padding - 1) * max(half_extents) on every side
            (exactly `padding` x the half extents for a cube), room for DeformNet to grow the shape.
    """

    def __init__(self, half_extents, resolution: int = 96, padding: float = 1.5,
                 device: str | torch.device = "cpu", dtype: torch.dtype = torch.float32) -> None:
        h = np.asarray(half_extents, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(h)) or np.any(h <= 0):
            raise ValueError(f"half_extents must be 3 positive numbers, got {h.tolist()}")
        if resolution < 4:
            raise ValueError(f"resolution must be >= 4, got {resolution}")
        self.half_extents = torch.as_tensor(h, dtype=dtype, device=device)
        margin = (padding - 1.0) * float(h.max())
        bound = h + margin
        self.aabb = torch.as_tensor(np.stack([-bound, bound]), dtype=dtype, device=device)  # [2,3] min,max
        self.resolution = int(resolution)
        axes = [torch.linspace(-b, b, resolution, dtype=torch.float64) for b in bound]
        zz, yy, xx = torch.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
        pts = torch.stack([xx, yy, zz], dim=-1).reshape(-1, 3)  # [R^3,3]
        sdf = box_sdf(pts, torch.as_tensor(h)).reshape(resolution, resolution, resolution)
        self.grid = sdf.to(dtype=dtype, device=device)[None, None]  # [1,1,D,H,W] frozen

    @property
    def radius(self) -> float:
        """L of eq:inter: the largest distance from the centre to the cuboid's surface."""
        return float(torch.linalg.norm(self.half_extents))

    def sdf(self, points: torch.Tensor) -> torch.Tensor:
        """Trilinear SDF [N] of points [N,3] (probe frame); outside the AABB, the border value plus the
        distance to the AABB (keeps the sign and the growth)."""
        lo, hi = self.aabb[0].to(points), self.aabb[1].to(points)
        clamped = torch.minimum(torch.maximum(points, lo), hi)
        g = (2 * (clamped - lo) / (hi - lo) - 1).reshape(1, -1, 1, 1, 3)  # [1,N,1,1,3]
        val = F.grid_sample(self.grid.to(points), g, mode="bilinear", padding_mode="border",
                            align_corners=True).reshape(-1)  # [N]
        return val + torch.linalg.norm(points - clamped, dim=-1)

    __call__ = sdf
