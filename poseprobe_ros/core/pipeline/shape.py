"""The probe's current shape: the initial cuboid, its geometric fit, or the learned object branch, whichever is newest.

Lifting, rendering and the mesh all read the newest one; refinement steps move it and the registered poses together.
"""
from __future__ import annotations

from typing import Callable, Protocol

import numpy as np
import torch

from ..config import PipelineConfig
from ..init.geometric_refine import GeometricRefiner, PairMatches
from ..init.mask_align import MaskAlignResult
from ..probe.template import CuboidTemplate
from ..types import Frame
from .views import ViewSet


class ObjectBranch(Protocol):
    """What the pipeline needs from a learned object branch (DeformNet SDF + colour field)."""

    def add_view(self, index: int, frame: Frame, T_init: np.ndarray) -> None: ...

    def set_matches(self, pairs: list[PairMatches]) -> None: ...

    def step(self) -> dict[str, float]: ...

    def T_probe_camera(self, index: int) -> np.ndarray: ...

    def sdf(self, points: torch.Tensor) -> torch.Tensor: ...


ObjectBranchFactory = Callable[[PipelineConfig, np.ndarray], ObjectBranch]
"""(config, initial cuboid half extents [3]) -> object branch."""


class ProbeShape:
    """The probe's SDF and extents as the views have shaped them so far, and the refinement steps that fit them.

    Args:
        views: the pipeline's views (their poses move with each refinement step).
        factory: optional learned object branch, stepped after the geometric fit.
    """

    def __init__(self, config: PipelineConfig, views: ViewSet, factory: ObjectBranchFactory | None) -> None:
        self.config = config
        self._views = views
        self._factory = factory
        self._half = config.initial_half_extents()
        self._template: CuboidTemplate | None = None
        self._refiner: GeometricRefiner | None = None
        self._branch: ObjectBranch | None = None
        self._branch_views: set[int] = set()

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

    @property
    def learned(self) -> bool:
        """Whether refinement steps a learned object branch as well."""
        return self._factory is not None

    def aabb(self) -> np.ndarray:
        """[2,3] box around the probe (the cuboid grown by the template's padding)."""
        h = self.half_extents
        margin = (self.config.probe.padding - 1.0) * h.max()
        return np.stack([-(h + margin), h + margin])

    def sdf_fn(self) -> Callable[[torch.Tensor], torch.Tensor]:
        """The newest SDF: the learned branch's, else the fitted cuboid's, else the initial cuboid template's."""
        if self._branch is not None:
            return self._branch.sdf
        if self._refiner is not None:
            return self._refiner.sdf
        if self._template is None:
            self._template = CuboidTemplate(self._half, self.config.probe.resolution, self.config.probe.padding,
                                            device=self.config.device)
        return self._template.sdf

    def branch_renderer(self):
        """The learned branch when it renders itself (it has a colour field), else None."""
        if self._branch is not None and hasattr(self._branch, "render"):
            return self._branch
        return None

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
        """Builds the cuboid fit from the registered views when there is none; False while fewer than two."""
        if self._refiner is None:
            self._refiner = self._build_refiner()
        return self._refiner is not None

    def _build_refiner(self) -> GeometricRefiner | None:
        reg = self._views.registered()
        if len(reg) < 2:
            return None
        return GeometricRefiner(self._views.poses(reg), self._views.intrinsics(reg), self._views.pair_matches(),
                                self.half_extents, self.config.metric, self.config.refine.geometric)

    def step(self) -> dict[str, float]:
        """One refinement step (needs ready_to_refine()): the cuboid fit, then the learned branch; the views take
        the poses they leave. Returns the loss terms."""
        terms = self._refiner.step()
        self._views.set_poses(self._refiner.poses())
        if self._factory is not None:
            terms.update(self._step_branch())
        return terms

    def _step_branch(self) -> dict[str, float]:
        if self._branch is None:
            self._branch = self._factory(self.config, self.half_extents)
        for k in self._views.registered():
            if k not in self._branch_views:
                self._branch.add_view(k, self._views[k].frame, self._views[k].estimate.T_probe_camera)
                self._branch_views.add(k)
        self._branch.set_matches(self._views.pair_matches())
        terms = {f"object/{k}": v for k, v in self._branch.step().items()}
        self._views.set_poses({k: np.asarray(self._branch.T_probe_camera(k), dtype=np.float64)
                               for k in self._branch_views})
        return terms
