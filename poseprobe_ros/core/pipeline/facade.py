"""PoseProbePipeline: the one object the session and the benchmarks drive; it wires the pipeline's parts together."""
from __future__ import annotations

from dataclasses import replace
from typing import Callable

import numpy as np

from ..config import PipelineConfig
from ..errors import RegistrationError
from ..init.geometric_refine import PairMatches
from ..init.silhouette import Silhouette
from ..probe.mesh import extract_mesh
from ..types import CameraIntrinsics, Frame, Stamp
from .adjustment import PoseAdjuster
from .matches import MatchCache
from .registrar import ViewRegistrar
from .render import render_probe
from .shape import ProbeShape
from .timing import StageTimer
from .trust import ViewTrust
from .views import ViewEstimate, ViewSet


class PoseProbePipeline:
    """Poses of a few unposed views from a probe object seen in all of them.

    Args:
        config: PipelineConfig.
    """

    def __init__(self, config: PipelineConfig | None = None) -> None:
        self.config = config or PipelineConfig()
        self._matches: MatchCache | None = None
        self.reset()

    # -- state ----------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget every view (keeps the config and the matcher's model)."""
        cfg = self.config
        self._views = ViewSet()
        self._timer = StageTimer()
        self._shape = ProbeShape(cfg, self._views)
        self._matches = MatchCache(cfg, self._views, self._timer, previous=self._matches)
        self._trust = ViewTrust(cfg, self._views, self._matches, self._shape)
        self._adjuster = PoseAdjuster(cfg, self._views, self._matches, self._shape, self._trust, self._timer)
        self._registrar = ViewRegistrar(cfg, self._views, self._matches, self._shape, self._adjuster.lift,
                                        self._timer)

    def stage_times(self) -> dict[str, float]:
        """Wall seconds spent per stage so far (mask_align, matching, pnp, refine, ...)."""
        return self._timer.totals()

    def estimates(self) -> list[ViewEstimate]:
        """Current estimate per view, in add order, as reported: a registered pose whose confidence is below
        trust.accept_confidence is held back (registered False, T None, the reason says why)."""
        return [self._trust.reported(k) for k in range(len(self._views))]

    def candidate_estimates(self) -> list[ViewEstimate]:
        """Every pose the pipeline holds, trusted or not (diagnostics and evaluation of the trust check)."""
        return [self._trust.candidate(k) for k in range(len(self._views))]

    def trust_evidence(self) -> list[dict | None]:
        """Per view, what its confidence was computed from (None: not registered)."""
        return [self._trust.evidence(k) for k in range(len(self._views))]

    @property
    def half_extents(self) -> np.ndarray:
        """[3] current cuboid half extents (probe units or metres)."""
        return self._shape.half_extents

    # -- adding views ---------------------------------------------------------------------
    def add_view(self, frame: Frame) -> ViewEstimate:
        """Register one view (first: mask alignment; later: match + lift + PnP). Never raises on bad input."""
        index = self._views.add(frame)
        estimate = self._try_register(index)
        if not estimate.registered:
            self._views[index].estimate = estimate
        self._trust.assess()
        return self._trust.reported(index)

    def retry_unregistered(self) -> list[ViewEstimate]:
        """Try again every view that failed (more views may be posed now); returns the estimates. A view found
        ambiguous waits for a change of the posed views it was weighed against (refinement alone seldom decides)."""
        for k, v in enumerate(self._views):
            posed = frozenset(self._views.registered())
            if v.estimate.registered or v.estimate.removed or not posed or v.ambiguous_among == posed:
                continue
            self._try_register(k)
        self._trust.assess()
        return self.estimates()

    def remove_view(self, stamp: Stamp, reason: str) -> bool:
        """Takes a view out (a stream keyframe that a better-spread frame replaced): its pose, matches and evidence
        stop counting (refine() adjusts the others again without it); it stays listed, `removed`, with the reason.
        False when no view has this stamp."""
        index = self._views.index_of(stamp)
        if index is None:
            return False
        self._views.remove(index, reason)
        self._shape.drop_refiner()
        self._trust.assess()  # the view set changed: the next refine() adjusts the others again
        return True

    def _try_register(self, index: int) -> ViewEstimate:
        """The view's registration, or why it failed; a registered view goes through the incremental adjustment
        (which may take it back) before this returns."""
        view = self._views[index]
        try:
            hypotheses = self._registrar.register(index)
        except RegistrationError as exc:
            return ViewEstimate(view.frame.stamp, False, None, str(exc), 0, 0.0)
        by_probe = not view.by_scene
        if self._adjuster.adjust_hypotheses(index, hypotheses):
            return view.estimate  # ambiguous: refused with the hypotheses named; retried with more views
        if view.estimate.registered or not by_probe or not self._views.registered():
            return view.estimate
        # the probe's matches gave a pose the silhouettes refuse (a probe whose faces look alike, a wrong turn): the
        # full-image matches are an independent second hypothesis, checked the same way
        first = view.estimate
        try:
            second = self._registrar.register_by_scene(index, first.reason)
        except RegistrationError as exc:
            return replace(first, reason=f"{exc}")
        self._adjuster.adjust_with(index, second)
        return view.estimate

    def view_geometry(self) -> list[tuple[np.ndarray, Silhouette | None, np.ndarray]]:
        """(undistorted K, probe silhouette, undistorted mask) per view, in add order: the arm cell fits the same
        residuals."""
        return [(v.K, v.silhouette, v.mask) for v in self._views]

    # -- refinement -----------------------------------------------------------------------
    def pair_matches(self) -> list[PairMatches]:
        """All stored (inlier) probe matches between registered views."""
        return self._views.pair_matches()

    def raw_probe_pair_matches(self) -> list[PairMatches]:
        """Every probe match computed between registered views, inliers or not: what the poses are judged against
        without the selection that they made (benchmarks/evidence_at_truth.py)."""
        reg = set(self._views.registered())
        return [PairMatches(a, b, m.uv_a, m.uv_b, m.confidence)
                for (a, b), m in self._matches.computed_probe().items() if a in reg and b in reg and len(m)]

    def scene_pair_matches(self) -> list[PairMatches]:
        """The full-image matches already computed between registered views that agree with the current poses (the
        arm cell uses them and must not add a whole-image matching to a keyframe's path)."""
        return self._matches.scene_pairs(self._views.registered(), computed_only=True)

    def refine(self, max_steps: int | None = None, should_stop: Callable[[], bool] | None = None,
               on_progress: Callable[[list[ViewEstimate], dict], None] | None = None) -> None:
        """Anytime refinement; callable repeatedly.

        Bundle adjustment of every registered pose with the full-image matches (when the view set
        changed since the last one), then steps of the cuboid fit (the probe's proportions, used for
        lifting and the mesh) until it converges (GeometricRefineConfig.min_step_gain): a converged fit makes
        no further step until the view set changes.

        Checks should_stop() before every step; on_progress(estimates, losses) after every step.
        """
        steps = self.config.refine.max_steps if max_steps is None else int(max_steps)
        if steps > 0 and self._adjuster.stale():
            self._adjuster.adjust()
            self._trust.assess()
        if not self._shape.ready_to_refine():
            return
        for _ in range(steps):
            if should_stop is not None and should_stop():
                break
            with self._timer.stage("refine"):
                terms = self._shape.step()
            if on_progress is not None:
                on_progress(self.estimates(), terms)
            if not self._shape.ready_to_refine():  # converged: the rest of the steps would gain nothing
                break

    # -- outputs --------------------------------------------------------------------------
    def probe_mesh(self, resolution: int = 96) -> tuple[np.ndarray, np.ndarray]:
        """verts [V,3], faces [F,3] of the probe's current SDF, probe frame."""
        with self._timer.stage("mesh"):
            return extract_mesh(self._shape.sdf_fn(), self._shape.aabb(), resolution)

    def render(self, T_probe_camera: np.ndarray, camera: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
        """rgb uint8 [H,W,3] and depth float32 [H,W] (camera z, 0 = no probe) of the probe from a camera.

        Colour is borrowed from the registered view whose direction to the probe is closest
        (surface points projected into it).
        """
        return render_probe(self._shape.sdf_fn(), self._shape.aabb(), self._views, T_probe_camera, camera)
