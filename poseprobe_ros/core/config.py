"""Configuration of the object branch's pose pipeline (incremental pose optimization), one dataclass per component."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import ConfigError
from .init.geometric_refine import GeometricRefineConfig
from .init.mask_align import MaskAlignConfig
from .init.matching import MatcherConfig
from .init.pnp import PnPConfig
from .init.registration import LiftConfig
from .init.trust import TrustConfig
from .optim.bundle_adjust import BundleAdjustConfig


@dataclass
class ProbeConfig:
    """The pose probe's template."""

    resolution: int = 96
    """Voxels per axis of the template SDF grid."""
    padding: float = 1.5
    """Template AABB = cuboid grown by (padding - 1) x its largest half side on every side."""
    min_mask_px: int = 64
    """A view whose probe mask has fewer pixels is reported as 'probe not visible'."""
    min_first_iou: float = 0.5
    """The first view is refused when the best cuboid silhouette has a lower IoU with its mask."""


@dataclass
class RefineConfig:
    """Budget of the anytime refinement."""

    max_steps: int = 30
    """Refinement steps per `refine()` call when no max_steps is passed."""
    geometric: GeometricRefineConfig = field(default_factory=lambda: GeometricRefineConfig(fit_poses=False))
    """The cuboid fit (eq:geo-cons on the template); poses come from the bundle adjustment (fit_poses=False)."""


@dataclass
class PipelineConfig:
    """Everything the pose pipeline needs; node parameters and CLI flags map onto these fields."""

    device: str = "cpu"
    """torch device ("cpu" or "cuda[:n]"); CUDA is never required."""
    probe_size: float | tuple[float, float, float] | None = field(default=None, metadata={"param": True, "read_only": True})
    """Probe dimensions in metres: a scalar is a cube's side, three values a box's sides. None: unknown,
    outputs are then in probe units (the initial cuboid's longest half side = 1)."""
    matcher: MatcherConfig = field(default_factory=lambda: MatcherConfig(backend="auto", probe_crop_px=640))
    """Feature matching (probe region)."""
    mask_align: MaskAlignConfig = field(default_factory=MaskAlignConfig)
    """First-view mask alignment."""
    pnp: PnPConfig = field(default_factory=PnPConfig)
    """PnP-RANSAC and its acceptance checks."""
    lift: LiftConfig = field(default_factory=LiftConfig)
    """Ray casting of matched pixels onto the probe."""
    probe: ProbeConfig = field(default_factory=ProbeConfig)
    """Template settings."""
    bundle_adjust: BundleAdjustConfig = field(default_factory=BundleAdjustConfig)
    """Incremental bundle adjustment of poses and probe surface points after each registration."""
    refine: RefineConfig = field(default_factory=RefineConfig)
    """Refinement budget and weights."""
    trust: TrustConfig = field(default_factory=TrustConfig)
    """When a registered view is reported (confidence and its acceptance threshold)."""
    seed: int = 0
    """Seed of every random choice (RANSAC, noise)."""

    def __post_init__(self) -> None:
        if self.probe_size is not None:
            dims = np.atleast_1d(np.asarray(self.probe_size, dtype=np.float64))
            if dims.size not in (1, 3) or not np.all(np.isfinite(dims)) or np.any(dims <= 0):
                raise ConfigError(f"probe_size must be a positive scalar or 3 positive values (metres), got {self.probe_size!r}")

    @property
    def metric(self) -> bool:
        """True when the probe's size is known (outputs in metres)."""
        return self.probe_size is not None

    def initial_half_extents(self) -> np.ndarray:
        """[3] starting cuboid: the given size, else a unit cube of half side 1 (its proportions are then fitted)."""
        if self.probe_size is None:
            return np.ones(3)
        dims = np.atleast_1d(np.asarray(self.probe_size, dtype=np.float64))
        return (np.repeat(dims, 3) if dims.size == 1 else dims) / 2.0
