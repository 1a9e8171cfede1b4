"""The probe's current shape: the initial cuboid or its geometric fit, whichever is newest.

Lifting, rendering and the mesh all read the newest one; refinement steps move it and the registered poses together.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
import torch

from ..config import PipelineConfig
from ..init.geometric_refine import GeometricRefiner
from ..init.mask_align import MaskAlignResult
from ..probe.template import CuboidTemplate
from .views import ViewSet


class ProbeShape:
    """The probe's SDF and extents as the views have shaped them so far, and the refinement steps that fit them.

    Args:
        views: the pipeline's views (their poses move with each refinement step).
    """

    def __init__(self, config: PipelineConfig, views: ViewSet) -> None:
        self.config = config
        self._views = views
        self._half = config.initial_half_extents()
        self._template: CuboidTemplate | None = None
        self._refiner: GeometricRefiner | None = None

    @property
    def half_extents(self) -> np.ndarray:
        """[3] current cuboid half extents (probe units or metres)."""
        if self._refiner is not None:
            return self._refiner.half_extents()
        return self._half.copy()

    @property
    def radius(self) -> float:
        """The cuboid's half diagonal: L of eq:inter."""
        return float(np.linalg.norm(self.half_extents))

    def aabb(self) -> np.ndarray:
        """[2,3] box around the probe (the cuboid grown by the template's padding)."""
        h = self.half_extents
        margin = (self.config.probe.padding - 1.0) * h.max()
        return np.stack([-(h + margin), h + margin])

    def sdf_fn(self) -> Callable[[torch.Tensor], torch.Tensor]:
        """The newest SDF: the fitted cuboid's, else the initial cuboid template's."""
        if self._refiner is not None:
            return self._refiner.sdf
        if self._template is None:
            self._template = CuboidTemplate(self._half, self.config.probe.resolution, self.config.probe.padding,
                                            device=self.config.device)
        return self._template.sdf

    def take_first_view_fit(self, alignment: MaskAlignResult) -> None:
        """The first view's mask alignment fitted the cuboid's proportions: adopt them unless the size was given."""
        if not self.config.metric:
            self._half = alignment.half_extents / alignment.half_extents.max()
        self._template = None

    def drop_refiner(self) -> None:
        """The problem changed: keep the fitted cuboid, rebuild the refiner lazily from the current poses."""
        if self._refiner is not None:
            self._half = self._refiner.half_extents()
            self._template = None
        self._refiner = None

    def ready_to_refine(self) -> bool:
        """Builds the cuboid fit from the registered views when there is none; False while fewer than two, or
        once the fit has converged (until the problem changes: drop_refiner())."""
        if self._refiner is None:
            self._refiner = self._build_refiner()
        return self._refiner is not None and not self._refiner.converged

    def _build_refiner(self) -> GeometricRefiner | None:
        reg = self._views.registered()
        if len(reg) < 2:
            return None
        return GeometricRefiner(self._views.poses(reg), self._views.intrinsics(reg), self._views.pair_matches(),
                                self.half_extents, self.config.metric, self.config.refine.geometric)

    def step(self) -> dict[str, float]:
        """One refinement step of the cuboid fit (needs ready_to_refine()); the views take the poses it leaves.
        Returns the loss terms."""
        terms = self._refiner.step()
        self._views.set_poses(self._refiner.poses())
        return terms
