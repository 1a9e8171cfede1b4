"""Bundle adjustment of the registered poses (eq:geo-cons), the probe points it leaves for lifting, and the
take-back of a newly registered view that still disagrees with the others after it."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.spatial import cKDTree

from ..config import PipelineConfig
from ..init.registration import lift_pixels
from ..init.silhouette import worst_tangency_deg
from ..geometry.se3 import rotation_angle_deg
from ..optim.bundle_adjust import adjust_with_scene_pull, bundle_adjust, probe_evidence_cost
from .matches import MatchCache
from .shape import ProbeShape
from .timing import StageTimer
from .trust import ViewTrust
from .views import ViewEstimate, ViewSet


class PoseAdjuster:
    """Adjusts every registered pose jointly and remembers the view set and probe points of the last adjustment."""

    def __init__(self, config: PipelineConfig, views: ViewSet, matches: MatchCache, shape: ProbeShape,
                 trust: ViewTrust, timer: StageTimer) -> None:
        self.config = config
        self._views = views
        self._matches = matches
        self._shape = shape
        self._trust = trust
        self._timer = timer
        self._structure: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # view -> (uv, probe points)
        self._adjusted_views: frozenset[int] = frozenset()  # registered views at the last full adjustment

    def stale(self) -> bool:
        """Whether the registered views changed since the last adjustment with the full-image matches."""
        return frozenset(self._views.registered()) != self._adjusted_views

    def adjust(self, with_scene: bool = True, silhouettes: bool = True, only: int | None = None,
               structure: dict[int, tuple[np.ndarray, np.ndarray]] | None = None) -> None:
        """All registered poses by eq:geo-cons (optim/bundle_adjust.py), or only view `only` against the others held
        (a local adjustment, whose probe points are added to `structure`, the others' points before it).

        Incremental steps (after each registration) use the probe matches and silhouettes only, so that first
        poses come fast; refine() adds the full-image matches (with_scene), which need a whole-image matching
        pass per pair.
        """
        reg = self._views.registered()
        if len(reg) < 2:
            return
        poses, Ks = self._views.poses(reg), self._views.intrinsics(reg)
        with_scene = with_scene and self.config.bundle_adjust.scene_matches
        if only is None and (with_scene or not self.config.bundle_adjust.scene_matches):
            self._adjusted_views = frozenset(reg)
        scene = self._matches.scene_pairs(reg) if with_scene else []
        cfg, pairs = self.config.bundle_adjust, self._views.pair_matches()
        free = None if only is None else [only]
        with self._timer.stage("bundle_adjust"):
            outlines = {k: self._views[k].silhouette for k in reg} if silhouettes else None
            if scene and silhouettes:
                res, pull = adjust_with_scene_pull(poses, Ks, pairs, scene, outlines, self._shape.radius, cfg, free)
                self._trust.note_scene_pull(reg, pull)
            else:
                res = bundle_adjust(poses, Ks, pairs, self._shape.radius, cfg, scene_pairs=scene, silhouettes=outlines,
                                    free=free)
            self._views.set_poses({k: res.poses[k] for k in reg})
            self._structure = res.points if only is None else _with_points(structure or {}, res.points)

    def adjust_with(self, index: int, estimate: ViewEstimate) -> None:
        """Incremental bundle adjustment with a newly registered view. The view is taken back (and every pose
        restored) when, adjusted, it still disagrees with the posed views: its matches were wrong as a set."""
        view = self._views[index]
        others = [k for k in self._views.registered() if k != index]
        start = self._snapshot(index)
        view.estimate = estimate
        self._shape.drop_refiner()
        check = view.silhouette is not None and bool(others)
        cfg = self.config.bundle_adjust
        with_scene = cfg.scene_in_incremental or view.by_scene
        n_views = len(others) + 1
        only = index if _local(cfg.local_from_views, n_views) else None
        if check:
            # first on the matches alone: started from the PnP pose, the joint adjustment can bend a
            # wrong match set into agreement with the silhouettes; from the matches' own optimum it cannot
            alone = index if only is not None or _local(cfg.local_check_from_views, n_views) else None
            self.adjust(with_scene=with_scene, silhouettes=False, only=alone, structure=start["structure"])
        self.adjust(with_scene=with_scene, only=only, structure=start["structure"])
        if not check:
            return
        why = self._disagreement(index, others)
        if why:
            self._restore(start)
            view.matches, view.by_scene = {}, False
            view.estimate = ViewEstimate(view.frame.stamp, False, None,
                                         f"view {view.frame.stamp}: {why} ({estimate.reason})",
                                         estimate.n_inliers, 0.0)

    def adjust_hypotheses(self, index: int, hypotheses: list[ViewEstimate]) -> bool:
        """adjust_with for each of a view's competing poses, from the same start; keeps the one the adjustments
        clearly prefer, else takes the view back as ambiguous (it is tried again when more views are posed) and
        returns True.

        Clearly: the only one the adjustment does not take back; or, both kept, they end within pnp.hypothesis_deg
        of each other (one answer; the lower cost is kept), or one's cost over the probe's own evidence is at most
        pnp.hypothesis_cost_ratio times the other's. A single hypothesis is adjust_with. The view's `hypotheses`
        record what was weighed, its `ambiguous_among` the posed views it was ambiguous against."""
        view = self._views[index]
        view.hypotheses, view.ambiguous_among = [], None
        if len(hypotheses) == 1:
            self.adjust_with(index, hypotheses[0])
            return False
        start = self._snapshot(index)
        outcomes = []
        for hypothesis in hypotheses:
            self._restore(start)
            self.adjust_with(index, hypothesis)
            cost = self._probe_cost() if view.estimate.registered else float("inf")
            outcomes.append((self._snapshot(index), cost))
        kept = [k for k, (_, cost) in enumerate(outcomes) if np.isfinite(cost)]
        order = sorted(kept, key=lambda k: outcomes[k][1]) or [0]
        best = order[0]
        gap = _largest_rotation_gap(outcomes[order[0]][0], outcomes[order[1]][0]) if len(order) > 1 else 0.0
        cfg = self.config.pnp
        ambiguous = (len(order) > 1 and gap > cfg.hypothesis_deg
                     and outcomes[best][1] > cfg.hypothesis_cost_ratio * outcomes[order[1]][1])
        view.hypotheses = [{"reason": h.reason, "cost": round(c, 1) if np.isfinite(c) else None,
                            "adjusted": bool(np.isfinite(c)), "chosen": k == best and bool(np.isfinite(c))
                            and not ambiguous}
                           for k, (h, (_, c)) in enumerate(zip(hypotheses, outcomes))]
        if not ambiguous:
            self._restore(outcomes[best][0])
            if len(order) > 1:
                other = order[1]
                view.estimate.reason += (f"; chosen over its rival ({hypotheses[other].reason}): probe evidence cost "
                                         f"{outcomes[best][1]:.1f} vs {outcomes[other][1]:.1f}, adjusted poses "
                                         f"{gap:.1f} deg apart")
            elif view.estimate.registered:
                rival = next(k for k in range(len(hypotheses)) if k != best)
                view.estimate.reason += (f"; its rival ({hypotheses[rival].reason}) was taken back: "
                                         f"{outcomes[rival][0]['estimates'][index].reason}")
            return False
        self._restore(start)
        view.ambiguous_among = frozenset(self._views.registered())
        costs = " vs ".join(f"{outcomes[k][1]:.1f}" for k in order)
        view.matches, view.by_scene = {}, False
        view.estimate = ViewEstimate(view.frame.stamp, False, None,
                                     f"view {view.frame.stamp}: ambiguous: {len(order)} pose hypotheses adjust to "
                                     f"poses {gap:.1f} deg apart (> {cfg.hypothesis_deg:g}) that explain the probe's "
                                     f"matches and silhouettes about equally (cost {costs}; the better must be <= "
                                     f"{cfg.hypothesis_cost_ratio:g}x the other): waiting for more posed views",
                                     hypotheses[0].n_inliers, 0.0)
        return True

    def _probe_cost(self) -> float:
        """probe_evidence_cost of the registered poses: their probe matches and silhouettes, each truncated."""
        reg = self._views.registered()
        return probe_evidence_cost(self._views.poses(reg), self._views.intrinsics(reg), self._views.pair_matches(),
                                   {k: self._views[k].silhouette for k in reg}, self.config.bundle_adjust)

    def _snapshot(self, index: int) -> dict:
        """Everything adjust_with changes: every view's estimate (pose copied), the new view's matches, and the
        adjuster's and the trust's state."""
        view = self._views[index]
        estimates = {k: replace(v.estimate, T_probe_camera=None if v.estimate.T_probe_camera is None
                                else v.estimate.T_probe_camera.copy()) for k, v in enumerate(self._views)}
        return {"estimates": estimates, "matches": dict(view.matches), "by_scene": view.by_scene, "index": index,
                "structure": self._structure, "adjusted": self._adjusted_views, "pull": self._trust.scene_pull}

    def _restore(self, snapshot: dict) -> None:
        """Puts back a _snapshot (copies again, so that a snapshot can be restored more than once)."""
        for k, est in snapshot["estimates"].items():
            self._views[k].estimate = replace(est, T_probe_camera=None if est.T_probe_camera is None
                                              else est.T_probe_camera.copy())
        view = self._views[snapshot["index"]]
        view.matches, view.by_scene = dict(snapshot["matches"]), snapshot["by_scene"]
        self._structure, self._adjusted_views = snapshot["structure"], snapshot["adjusted"]
        self._trust.scene_pull = snapshot["pull"]

    def _disagreement(self, index: int, others: list[int]) -> str:
        """Why the adjusted view disagrees with the other registered views ('' when it does not): its silhouette's
        epipolar tangency with theirs, then (three views or more) the visual hull of them all."""
        # checked after the adjustment because PnP poses can be several degrees off and right; the threshold's
        # measurements are in pnp.PnPConfig.max_tangency_deg
        view = self._views[index]
        worst = worst_tangency_deg(view.estimate.T_probe_camera, view.silhouette, self._views.outlines(others))
        max_deg = self.config.pnp.max_tangency_deg
        if worst > max_deg:
            return (f"pose inconsistent with the probe's silhouettes after adjustment (epipolar tangency off by "
                    f"{worst:.1f} deg > {max_deg} deg): wrong matches?")
        if len(others) >= 2:
            # the visual hull of all the views: a check across views that pairs of silhouettes cannot make
            covered = self._trust.hull_coverages([*others, index])
            if min(covered) < self.config.trust.min_hull_coverage:
                return (f"the visual hull of the registered views with this one covers only {min(covered):.3f} of "
                        f"a mask (< {self.config.trust.min_hull_coverage:g}): pose inconsistent with the others")
        return ""

    def lift(self, index: int, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Surface points of pixels of a posed view: the bundle-adjusted probe points near each pixel
        (median depth of those within structure_radius_px), else ray casting on the current SDF."""
        v = self._views[index]
        T = v.estimate.T_probe_camera
        pts, hit = lift_pixels(self._shape.sdf_fn(), T, v.K, uv, self._shape.aabb(), self.config.lift)
        known = self._structure.get(index)
        if known is None or len(known[0]) == 0 or len(uv) == 0:
            return pts, hit
        suv, sX = known
        z = ((sX - T[:3, 3]) @ T[:3, :3])[:, 2]  # depth of the known points in this camera
        k = min(8, len(suv))
        dist, idx = cKDTree(suv).query(uv, k=k, distance_upper_bound=self.config.lift.structure_radius_px)
        dist, idx = dist.reshape(len(uv), k), idx.reshape(len(uv), k)
        valid = np.isfinite(dist)
        zz = np.where(valid, z[np.minimum(idx, len(z) - 1)], np.nan)
        ok = valid.any(axis=1)
        depth = np.nanmedian(np.where(ok[:, None], zz, 1.0), axis=1)
        rays = np.c_[uv, np.ones(len(uv))] @ np.linalg.inv(v.K).T @ T[:3, :3].T
        pts = np.where(ok[:, None], T[:3, 3] + depth[:, None] * rays, pts)
        return pts, hit | ok


def _largest_rotation_gap(a: dict, b: dict) -> float:
    """The largest rotation (deg) between two snapshots' poses of the views posed in both."""
    gaps = [rotation_angle_deg(ea.T_probe_camera[:3, :3], b["estimates"][k].T_probe_camera[:3, :3])
            for k, ea in a["estimates"].items()
            if ea.registered and b["estimates"][k].registered]
    return max(gaps, default=0.0)


def _local(from_views: int, n_views: int) -> bool:
    """Whether an adjustment after a registration moves only the new view: from `from_views` registered views on
    (0: never), and only where it holds at least two others."""
    return from_views > 0 and n_views >= max(from_views, 3)


def _with_points(structure: dict[int, tuple[np.ndarray, np.ndarray]],
                 added: dict[int, tuple[np.ndarray, np.ndarray]]) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Probe points per view: those of a local adjustment's pairs joined to the ones the held views already had."""
    out = dict(structure)
    for k, (uv, X) in added.items():
        out[k] = (np.concatenate([out[k][0], uv]), np.concatenate([out[k][1], X])) if k in out else (uv, X)
    return out
