"""A whole capture through the pipeline in one call: every view added, failures retried, then refined."""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

from ..config import PipelineConfig
from ..types import Frame
from .facade import PoseProbePipeline
from .views import ViewEstimate


@dataclass
class PipelineRun:
    """Result of estimate_capture."""

    estimates: list[ViewEstimate]
    stage_times: dict[str, float]
    """Wall seconds per stage, plus first_poses (all add_view calls) and final_poses (through refinement)."""
    pipeline: PoseProbePipeline
    first_estimates: list[ViewEstimate] = field(default_factory=list)
    """Estimates right after add_view (before refinement)."""


def estimate_capture(frames: list[Frame], config: PipelineConfig | None = None,
                     progress: Callable[[list[ViewEstimate], dict], None] | None = None,
                     max_steps: int | None = None, steps_per_view: int = 0) -> PipelineRun:
    """Run add_view on every frame (each registration is followed by the incremental bundle adjustment;
    steps_per_view > 0 adds refinement steps there; failures retried once), then refine; returns
    estimates and stage times."""
    pipe = PoseProbePipeline(config)
    t0 = time.perf_counter()
    for f in frames:
        est = pipe.add_view(f)
        if est.registered and steps_per_view > 0:
            pipe.refine(max_steps=steps_per_view)
    pipe.retry_unregistered()
    t_first = time.perf_counter() - t0
    first = [ViewEstimate(e.stamp, e.registered, None if e.T_probe_camera is None else e.T_probe_camera.copy(),
                          e.reason, e.n_inliers, e.confidence) for e in pipe.estimates()]
    pipe.refine(max_steps=max_steps, on_progress=progress)
    times = pipe.stage_times()
    times["first_poses"] = t_first
    times["final_poses"] = time.perf_counter() - t0
    return PipelineRun(estimates=pipe.estimates(), stage_times=times, pipeline=pipe, first_estimates=first)
