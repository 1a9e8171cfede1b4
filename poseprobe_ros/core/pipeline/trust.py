"""Confidence in each registered view, from evidence the cuboid does not shape, and the estimates as reported with it.

A registered pose whose confidence is below trust.accept_confidence is held back from the reported estimates.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..config import PipelineConfig
from ..geometry.epipolar import sampson_px
from ..init.silhouette import worst_tangency_deg
from ..init.trust import scene_agreement, view_confidence
from ..init.visual_hull import HullView, hull_coverages
from .matches import MatchCache
from .shape import ProbeShape
from .views import ViewEstimate, ViewSet


class ViewTrust:
    """Per registered view: its confidence, why, and the evidence it was computed from (refreshed by assess())."""

    def __init__(self, config: PipelineConfig, views: ViewSet, matches: MatchCache, shape: ProbeShape) -> None:
        self.config = config
        self._views = views
        self._matches = matches
        self._shape = shape
        self._trust: dict[int, tuple[float, str]] = {}  # registered view -> (confidence, why)
        self._evidence: dict[int, dict] = {}  # registered view -> what its confidence came from
        self.scene_pull: tuple[frozenset[int], float] | None = None
        """(views, factor) of the last adjustment with the full-image matches: how much they raised the probe's
        own evidence (None: none yet)."""

    def hull_coverages(self, indices: list[int]) -> list[float]:
        """Per view, the share of its mask the visual hull of the views `indices` covers."""
        views = [HullView(self._views[k].estimate.T_probe_camera, self._views[k].K, self._views[k].mask)
                 for k in indices]
        box = self._shape.aabb() * 3.0  # loose: the carve tightens it (the probe need not fit the cuboid)
        cfg = self.config.trust
        return hull_coverages(views, box, cfg.hull_resolution, cfg.hull_tolerance_px)

    def note_scene_pull(self, views: list[int], pull: float) -> None:
        """Records how much the full-image matches raised the probe's evidence in an adjustment of these views."""
        self.scene_pull = (frozenset(views), float(pull))

    def assess(self) -> None:
        """Confidence of every registered view from the visual hull of the set, the probe and full-image matches
        that agree with the current poses, and whether the full-image matches' own essential matrix agrees."""
        reg = self._views.registered()
        cfg = self.config.trust
        poses = self._views.poses(reg)
        support = self._probe_support(reg, poses)
        conflicts = self._scene_conflicts(reg, poses, support)
        pulled, pull = self.scene_pull or (frozenset(), None)
        if pull is not None and pull > cfg.max_scene_pull:
            for k in pulled & set(reg):
                conflicts[k].append(f"the full-image matches raise the probe's own residuals {pull:.2f}x "
                                    f"(> {cfg.max_scene_pull:g}x): the two disagree about the poses")
        # a contradiction undermines both views; the others are trusted only if enough of them remain consistent
        clean = [k for k in reg if not conflicts[k]]
        coverage = min(self.hull_coverages(clean)) if len(clean) >= 2 else 0.0
        self._trust, self._evidence = {}, {}
        for k in reg:
            conf = 0.0 if conflicts[k] else view_confidence(len(clean), coverage, support[k], cfg)
            if conflicts[k]:
                why = "the full-image matches disagree with the pose (" + "; ".join(conflicts[k]) + ")"
            elif len(clean) < cfg.min_views:
                why = (f"only {len(clean)} consistent view(s) of {len(reg)} registered: fewer than "
                       f"{cfg.min_views} cannot vouch for each other")
            else:
                why = f"{len(clean)} consistent views, hull coverage {coverage:.3f}, {support[k]} matches agree"
            self._trust[k] = (conf, why)
            others = self._views.outlines([j for j in reg if j != k])
            tangency = worst_tangency_deg(poses[k], self._views[k].silhouette, others)
            self._evidence[k] = {"views": len(clean), "hull_coverage": round(coverage, 4), "support": support[k],
                                 "conflicts": conflicts[k], "tangency_deg": round(tangency, 3),
                                 "scene_pull": round(pull, 3) if pull is not None and k in pulled else None,
                                 "hypotheses": self._views[k].hypotheses}

    def _probe_support(self, reg: list[int], poses: dict[int, np.ndarray]) -> dict[int, int]:
        """Per view, the stored probe matches that agree epipolarly with its pose and its partner's."""
        eps = self.config.trust.epipolar_px
        support = {k: 0 for k in reg}
        for p in self._views.pair_matches():
            n = int((sampson_px(poses[p.i], self._views[p.i].K, poses[p.j], self._views[p.j].K, p.uv_i, p.uv_j)
                     < eps).sum())
            support[p.i] += n
            support[p.j] += n
        return support

    def _scene_conflicts(self, reg: list[int], poses: dict[int, np.ndarray],
                         support: dict[int, int]) -> dict[int, list[str]]:
        """Adds each pair's agreeing full-image matches to `support`; returns per view the contradictions that
        stand: its full-image matches' essential matrix disagrees with the poses and no third view closes them."""
        cfg = self.config.trust
        conflicts: dict[int, list[str]] = {k: [] for k in reg}
        pair_agree: dict[frozenset, int] = {}
        contradictions = []
        for (a, b), m in self._matches.computed_scene().items():
            if a not in poses or b not in poses or len(m) < 8:
                continue
            agree, n_essential = scene_agreement(poses[a], self._views[a].K, poses[b], self._views[b].K, m, cfg)
            support[a] += agree
            support[b] += agree
            pair_agree[frozenset((a, b))] = agree
            if n_essential >= cfg.min_scene_conflict_matches and agree < cfg.min_scene_agreement * n_essential:
                contradictions.append((a, b, agree, n_essential))
        for a, b, agree, n_essential in contradictions:
            # a weak contradiction (repeated texture fits an essential matrix too) gives way to a third view that
            # both views agree with strongly through their own full-image matches
            closed = [c for c in reg if c not in (a, b)
                      and min(pair_agree.get(frozenset((a, c)), 0), pair_agree.get(frozenset((b, c)), 0))
                      >= cfg.min_closing_matches]
            if n_essential < cfg.min_closing_matches and closed:
                continue
            for k in (a, b):
                conflicts[k].append(f"views {a}-{b}: {agree} of {n_essential} full-image matches agree")
        return conflicts

    def reported(self, index: int) -> ViewEstimate:
        """The view's estimate as reported: a registered pose below accept_confidence is held back (registered
        False, T None, the reason says why)."""
        est = self._views[index].estimate
        if not est.registered:
            return est
        confidence, why = self._trust.get(index, (0.0, "not assessed yet"))
        if confidence >= self.config.trust.accept_confidence:
            return replace(est, T_probe_camera=est.T_probe_camera.copy(), confidence=confidence)
        return ViewEstimate(est.stamp, False, None, f"held back: confidence {confidence:.2f} < "
                            f"{self.config.trust.accept_confidence:g} ({why}); candidate: {est.reason}",
                            est.n_inliers, confidence)

    def candidate(self, index: int) -> ViewEstimate:
        """The view's estimate whether trusted or not, with its confidence."""
        return replace(self._views[index].estimate, confidence=self._trust.get(index, (0.0, ""))[0])

    def evidence(self, index: int) -> dict | None:
        """What the view's confidence was computed from (None: not registered)."""
        return self._evidence.get(index)
