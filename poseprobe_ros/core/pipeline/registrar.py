"""Registration of one view against the posed ones: mask alignment for the first, probe matches + lifting + PnP for
later ones, and full-image matches for a view whose probe matches are too few."""
from __future__ import annotations

import numpy as np

from ..config import PipelineConfig
from ..errors import RegistrationError
from ..geometry.epipolar import sampson_px
from ..init.mask_align import align_first_view
from ..init.matching import Matches
from ..init.registration import LiftFn, epipolar_support, register_view, scene_relative_candidate
from ..init.silhouette import Silhouette, worst_tangency_deg
from .matches import MatchCache
from .shape import ProbeShape
from .timing import StageTimer
from .views import ViewEstimate, ViewSet


class ViewRegistrar:
    """Poses a view from its frame and the registered views; raises RegistrationError with the reason otherwise.

    Args:
        lift_fn: lifting of a posed view's pixels onto the probe (the pose adjuster's, which knows its points).
    """

    def __init__(self, config: PipelineConfig, views: ViewSet, matches: MatchCache, shape: ProbeShape,
                 lift_fn: LiftFn, timer: StageTimer) -> None:
        self.config = config
        self._views = views
        self._matches = matches
        self._shape = shape
        self._lift = lift_fn
        self._timer = timer

    def register(self, index: int) -> list[ViewEstimate]:
        """The view's pose hypotheses (registered estimates) from the probe's mask and the other registered views,
        the preferred first: one, or two where its PnP and relative-pose candidates disagree and both fit."""
        view = self._views[index]
        stamp = view.frame.stamp
        n_px = int(view.mask.sum())
        if n_px < self.config.probe.min_mask_px:
            raise RegistrationError(f"view {stamp}: probe not visible (mask has {n_px} pixels, "
                                    f"need {self.config.probe.min_mask_px})")
        if view.frame.rgb.shape[:2] != view.mask.shape:
            raise RegistrationError(f"view {stamp}: mask {view.mask.shape} and image {view.frame.rgb.shape[:2]} "
                                    f"differ in size")
        posed = [k for k in self._views.registered() if k != index]
        if not posed:
            return [self._register_first(index)]
        return self._register_by_probe(index, posed)

    def register_by_scene(self, index: int, why: str) -> ViewEstimate:
        """The view's second hypothesis after its probe-based pose was taken back (`why`): the full-image matches'."""
        posed = [k for k in self._views.registered() if k != index]
        why = why.removeprefix(f"view {self._views[index].frame.stamp}: ")
        return self._register_by_scene(index, posed, {k: self._matches.probe(k, index) for k in posed}, why)

    def _register_first(self, index: int) -> ViewEstimate:
        view = self._views[index]
        with self._timer.stage("mask_align"):
            res = align_first_view(view.mask, view.K, self._shape.half_extents, self.config.mask_align,
                                   fit_aspect=None if not self.config.metric else False)
        if res.iou < self.config.probe.min_first_iou:
            raise RegistrationError(f"view {view.frame.stamp}: degenerate probe, best cuboid silhouette IoU "
                                    f"{res.iou:.2f} < {self.config.probe.min_first_iou}")
        self._shape.take_first_view_fit(res)
        return ViewEstimate(view.frame.stamp, True, res.T_probe_camera, f"mask alignment (IoU {res.iou:.3f})",
                            0, float(res.iou))

    def _register_by_probe(self, index: int, posed: list[int]) -> list[ViewEstimate]:
        view = self._views[index]
        matches = {k: self._matches.probe(k, index) for k in posed}
        with self._timer.stage("pnp"):
            reg = register_view(view.K, self._views.posed_views(posed), matches, self._shape.sdf_fn(),
                                self._shape.aabb(), self._shape.radius, self.config.pnp, self.config.lift,
                                seed=self.config.seed + index, lift_fn=self._lift,
                                silhouettes={k: self._views[k].silhouette for k in posed},
                                new_silhouette=view.silhouette)
        if not reg.pnp.ok:
            why = f"{reg.pnp.reason} ({reg.n_matches} probe matches, {reg.n_lifted} on the probe)"
            return [self._register_by_scene(index, posed, matches, why)]
        view.matches = {k: matches[k].subset(reg.per_view_inliers[k]) for k in posed}
        preferred = ViewEstimate(view.frame.stamp, True, reg.pnp.T_probe_camera,
                                 f"{reg.pnp.reason}: {reg.pnp.n_inliers} inliers, {reg.pnp.median_px:.2f} px median",
                                 reg.pnp.n_inliers, reg.pnp.inlier_ratio)
        if reg.rival is None:
            return [preferred]
        T_rival, how = reg.rival
        return [preferred, ViewEstimate(view.frame.stamp, True, T_rival, f"registered by {how}", reg.pnp.n_inliers,
                                        reg.pnp.inlier_ratio)]

    def _register_by_scene(self, index: int, posed: list[int], matches: dict[int, Matches], why: str) -> ViewEstimate:
        """A view the probe's matches could not pose: the full-image matches with a posed view give its rotation and
        baseline direction, the probe the baseline's length; the silhouettes must agree, as for every view."""
        view = self._views[index]
        if not self.config.trust.scene_registration or view.silhouette is None:
            raise RegistrationError(f"view {view.frame.stamp}: {why}")
        rows, cols = np.nonzero(view.mask)
        centre = np.array([cols.mean(), rows.mean()])
        outlines = self._views.outlines(posed)
        best: tuple[int, np.ndarray, int] | None = None
        for posed_view in self._views.posed_views(posed):
            k = posed_view.index
            T, n = scene_relative_candidate(posed_view, self._matches.scene(k, index), view.K, centre,
                                            self.config.pnp.min_support)
            if T is None:
                continue
            T = _best_baseline_scale(T, posed_view.T_probe_camera[:3, 3], view.silhouette, outlines)
            if worst_tangency_deg(T, view.silhouette, outlines) > self.config.pnp.max_tangency_deg:
                continue
            if best is None or n > best[2]:
                best = (k, T, n)
        if best is None:
            raise RegistrationError(f"view {view.frame.stamp}: {why}; full-image matches gave no pose that agrees "
                                    f"with the silhouettes")
        k, T, n = best
        pv = self._views.posed_views(posed)
        view.matches = {j: matches[j].subset(sampson_px(pv_j.T_probe_camera, pv_j.K, T, view.K, matches[j].uv_a,
                                                        matches[j].uv_b) < 1.5)
                        for j, pv_j in zip(posed, pv) if j in matches}
        view.by_scene = True
        n_probe = epipolar_support(T, view.K, pv, matches)
        return ViewEstimate(view.frame.stamp, True, T, f"registered by full-image matches with view {k} ({n} essential "
                            f"inliers, {n_probe} probe matches agree; probe alone: {why})", n, 0.0)


def _best_baseline_scale(T: np.ndarray, C_posed: np.ndarray, silhouette: Silhouette, outlines) -> np.ndarray:
    """The pose with its baseline to the posed view scaled (x0.5-2) to agree best with the other views'
    silhouettes: the mask's centre fixes the scale only roughly, the other views' silhouettes depend on it."""
    def scaled(f: float) -> np.ndarray:
        out = T.copy()
        out[:3, 3] = C_posed + f * (T[:3, 3] - C_posed)
        return out

    factors = np.geomspace(0.5, 2.0, 29)  # ties (one posed view: no dependence) keep the mask's scale
    return scaled(min(factors, key=lambda f: (round(worst_tangency_deg(scaled(f), silhouette, outlines), 2),
                                              abs(np.log(f)))))
