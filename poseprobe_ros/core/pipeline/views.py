"""The pipeline's views: what each added view holds, the estimate it reports, and the look-ups shared by the parts."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..geometry.camera import undistort_image
from ..init.geometric_refine import PairMatches
from ..init.matching import Matches
from ..init.registration import PosedView
from ..init.silhouette import Silhouette, silhouette_outline
from ..types import Frame, Stamp


@dataclass
class ViewEstimate:
    """Current best estimate of one view."""

    stamp: Stamp
    registered: bool
    T_probe_camera: np.ndarray | None
    """[4,4] optical frame in the probe frame, or None when not registered."""
    reason: str
    """How it was registered, or why not."""
    n_inliers: int
    """PnP inliers (mask-aligned first view: 0)."""
    confidence: float
    """Trust in the pose, 0-1 (core/init/trust.py): a view is reported registered only at
    trust.accept_confidence or above."""
    removed: bool = False
    """The view was taken out (a stream keyframe that a better-spread frame replaced): listed for the record, used
    by nothing."""


@dataclass
class PipelineView:
    """One added view in undistorted form, with its current estimate and the inlier matches that posed it."""

    frame: Frame
    mask: np.ndarray  # undistorted [H,W] bool
    K: np.ndarray
    estimate: ViewEstimate
    matches: dict[int, Matches] = field(default_factory=dict)  # registered index -> inlier matches (a=that view)
    silhouette: Silhouette | None = None  # outline of the undistorted mask (epipolar tangency)
    by_scene: bool = False  # registered from full-image matches (too few probe matches)
    hypotheses: list[dict] = field(default_factory=list)  # competing poses last weighed (adjust_hypotheses)
    ambiguous_among: frozenset[int] | None = None  # posed views the hypotheses last tied against (None: no tie)


class ViewSet:
    """The views in add order (an index is a view's position) and the per-view look-ups every part needs."""

    def __init__(self) -> None:
        self._views: list[PipelineView] = []

    def __len__(self) -> int:
        return len(self._views)

    def __getitem__(self, index: int) -> PipelineView:
        return self._views[index]

    def __iter__(self):
        return iter(self._views)

    def add(self, frame: Frame) -> int:
        """Appends a frame, not yet processed, with its mask undistorted and outlined; returns its index."""
        cam = frame.camera
        mask = undistort_image(np.asarray(frame.mask, dtype=bool), cam, nearest=True)
        view = PipelineView(frame=frame, mask=mask, K=np.asarray(cam.K, dtype=np.float64),
                            estimate=ViewEstimate(frame.stamp, False, None, "not processed", 0, 0.0))
        view.silhouette = silhouette_outline(mask, view.K) if mask.any() else None
        self._views.append(view)
        return len(self._views) - 1

    def index_of(self, stamp: Stamp) -> int | None:
        """The index of the view with this stamp (None: no such view)."""
        return next((k for k, v in enumerate(self._views) if v.frame.stamp == stamp), None)

    def remove(self, index: int, reason: str) -> None:
        """Takes a view out for good: no pose, no matches, never retried; its index stays (the others keep theirs)."""
        view = self._views[index]
        view.estimate = ViewEstimate(view.frame.stamp, False, None, reason, 0, 0.0, removed=True)
        view.matches, view.by_scene = {}, False

    def registered(self) -> list[int]:
        """Indices of the views that hold a pose, trusted or not."""
        return [k for k, v in enumerate(self._views) if v.estimate.registered]

    def poses(self, indices) -> dict[int, np.ndarray]:
        """index -> current T_probe_camera (not copies)."""
        return {k: self._views[k].estimate.T_probe_camera for k in indices}

    def set_poses(self, poses: dict[int, np.ndarray]) -> None:
        """Replaces the current pose of each view given."""
        for k, T in poses.items():
            self._views[k].estimate.T_probe_camera = T

    def intrinsics(self, indices) -> dict[int, np.ndarray]:
        """index -> undistorted K."""
        return {k: self._views[k].K for k in indices}

    def posed_views(self, indices) -> list[PosedView]:
        """The views as registration takes posed ones."""
        return [PosedView(k, self._views[k].estimate.T_probe_camera, self._views[k].K) for k in indices]

    def outlines(self, indices) -> list[tuple[np.ndarray, Silhouette | None]]:
        """(pose, silhouette) per view, for the epipolar tangency checks."""
        return [(self._views[k].estimate.T_probe_camera, self._views[k].silhouette) for k in indices]

    def pair_matches(self) -> list[PairMatches]:
        """All stored (inlier) probe matches between registered views."""
        reg = set(self.registered())
        out = []
        for j in sorted(reg):
            for i, m in self._views[j].matches.items():
                if i in reg and len(m):
                    out.append(PairMatches(i, j, m.uv_a, m.uv_b, m.confidence))
        return out
