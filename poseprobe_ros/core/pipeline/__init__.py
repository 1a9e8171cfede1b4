"""The object branch's pose pipeline: incremental pose optimization (mask alignment, match + lift + PnP) and anytime refinement.

Convention: world = probe frame (origin at the probe's centre, axes along the initial cuboid's
edges); every pose is T_probe_camera of the OpenCV optical frame, 4x4 float64. Units: metres
when `probe_size` is given, else probe units (initial cuboid's longest half side = 1).
Only frames (image, mask, intrinsics) go in; ground truth never does.

Not thread-safe by design: one worker thread owns a PoseProbePipeline.

Parts: views (the per-view records), matches (match cache), registrar (one view's registration),
adjustment (bundle adjustment and take-back), trust (confidence and reported estimates), shape (the probe's SDF
and its refinement), render, facade (PoseProbePipeline) and capture (estimate_capture).
"""
from .capture import PipelineRun, estimate_capture
from .facade import PoseProbePipeline
from .views import ViewEstimate

__all__ = ["PipelineRun", "PoseProbePipeline", "ViewEstimate", "estimate_capture"]
