"""The object branch's pose pipeline: incremental pose optimization (mask alignment, match + lift + PnP) and anytime refinement.

Convention: world = probe frame (origin at the probe's centre, axes along the initial cuboid's
edges); every pose is T_probe_camera of the OpenCV optical frame, 4x4 float64. Units: metres
when `probe_size` is given, else probe units (initial cuboid's longest half side = 1).
Only frames (image, mask, intrinsics) go in; ground truth never does.

Not thread-safe by design: one worker thread owns a PoseProbePipeline.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Callable, Protocol

import numpy as np
import torch
from scipy.spatial import cKDTree

from .config import PipelineConfig
from .errors import RegistrationError
from .geometry import se3
from .geometry.camera import camera_rays, pixel_grid, project, undistort_image, undistort_uv
from .init.geometric_refine import GeometricRefiner, PairMatches
from .init.mask_align import align_first_view
from .init.matching import Matcher, Matches, predicted_quarter_turns, turns_starting_with
from .geometry.epipolar import sampson_px
from .init.registration import (PosedView, epipolar_support, essential_inliers, lift_pixels, register_view,
                                scene_relative_candidate)
from .init.silhouette import Silhouette, silhouette_outline, worst_tangency_deg
from .init.trust import scene_agreement, view_confidence
from .init.visual_hull import HullView, hull_coverages
from .optim.bundle_adjust import bundle_adjust
from .probe.mesh import extract_mesh
from .probe.raycast import raycast_surface
from .probe.template import CuboidTemplate
from .types import CameraIntrinsics, Frame, Stamp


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


class ObjectBranch(Protocol):
    """What the pipeline needs from a learned object branch (DeformNet SDF + colour field)."""

    def add_view(self, index: int, frame: Frame, T_init: np.ndarray) -> None: ...

    def set_matches(self, pairs: list[PairMatches]) -> None: ...

    def step(self) -> dict[str, float]: ...

    def T_probe_camera(self, index: int) -> np.ndarray: ...

    def sdf(self, points: torch.Tensor) -> torch.Tensor: ...


ObjectBranchFactory = Callable[[PipelineConfig, np.ndarray], ObjectBranch]
"""(config, initial cuboid half extents [3]) -> object branch."""


@dataclass
class _View:
    frame: Frame
    mask: np.ndarray  # undistorted [H,W] bool
    K: np.ndarray
    estimate: ViewEstimate
    matches: dict[int, Matches] = field(default_factory=dict)  # registered index -> inlier matches (a=that view)
    silhouette: Silhouette | None = None  # outline of the undistorted mask (epipolar tangency)
    by_scene: bool = False  # registered from full-image matches (too few probe matches)


class PoseProbePipeline:
    """Poses of a few unposed views from a probe object seen in all of them.

    Args:
        config: PipelineConfig.
        object_branch_factory: optional learned object branch; refine() steps it after the geometric refinement.
    """

    def __init__(self, config: PipelineConfig | None = None,
                 object_branch_factory: ObjectBranchFactory | None = None) -> None:
        self.config = config or PipelineConfig()
        self._factory = object_branch_factory
        self.reset()

    # -- state ----------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget every view (keeps the config and the matcher's model)."""
        self._views: list[_View] = []
        self._half = self.config.initial_half_extents()
        self._template: CuboidTemplate | None = None
        self._refiner: GeometricRefiner | None = None
        self._branch: ObjectBranch | None = None
        self._branch_views: set[int] = set()
        self._times: dict[str, float] = {}
        self._structure: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # view -> (uv, probe points) from bundle adjustment
        self._adjusted_views: frozenset[int] = frozenset()  # registered views at the last full bundle adjustment
        self._scene_matches: dict[tuple[int, int], Matches] = {}  # full-image matches (undistorted)
        self._probe_matches: dict[tuple[int, int], Matches] = {}  # probe matches (undistorted): a retry reuses them
        self._trust: dict[int, tuple[float, str]] = {}  # registered view -> (confidence, why), from _assess()
        self._evidence: dict[int, dict] = {}  # registered view -> what its confidence came from
        if getattr(self, "_matcher", None) is None:
            self._matcher = Matcher(self.config.matcher)
            self._scene_matcher = Matcher(replace(self.config.matcher, probe_crop_px=0))
        else:
            self._matcher.forget()
            self._scene_matcher.forget()

    def _tick(self, stage: str, t0: float) -> None:
        self._times[stage] = self._times.get(stage, 0.0) + time.perf_counter() - t0

    def stage_times(self) -> dict[str, float]:
        """Wall seconds spent per stage so far (mask_align, matching, pnp, refine, ...)."""
        return dict(self._times)

    def estimates(self) -> list[ViewEstimate]:
        """Current estimate per view, in add order, as reported: a registered pose whose confidence is below
        trust.accept_confidence is held back (registered False, T None, the reason says why)."""
        return [self._reported(k) for k in range(len(self._views))]

    def candidate_estimates(self) -> list[ViewEstimate]:
        """Every pose the pipeline holds, trusted or not (diagnostics and evaluation of the trust check)."""
        return [replace(v.estimate, confidence=self._trust.get(k, (0.0, ""))[0]) for k, v in enumerate(self._views)]

    def _reported(self, index: int) -> ViewEstimate:
        est = self._views[index].estimate
        if not est.registered:
            return est
        confidence, why = self._trust.get(index, (0.0, "not assessed yet"))
        if confidence >= self.config.trust.accept_confidence:
            return replace(est, T_probe_camera=est.T_probe_camera.copy(), confidence=confidence)
        return ViewEstimate(est.stamp, False, None, f"held back: confidence {confidence:.2f} < "
                            f"{self.config.trust.accept_confidence:g} ({why}); candidate: {est.reason}",
                            est.n_inliers, confidence)

    def _hull_coverages(self, indices: list[int]) -> list[float]:
        """Per view, the share of its mask the visual hull of the views `indices` covers."""
        views = [HullView(self._views[k].estimate.T_probe_camera, self._views[k].K, self._views[k].mask) for k in indices]
        box = self._aabb() * 3.0  # loose: the carve tightens it (the probe need not fit the cuboid)
        cfg = self.config.trust
        return hull_coverages(views, box, cfg.hull_resolution, cfg.hull_tolerance_px)

    def _assess(self) -> None:
        """Confidence of every registered view from evidence the cuboid does not shape: the visual hull of the
        set, the probe and full-image matches that agree with the current poses, and whether the full-image
        matches' own essential matrix agrees with them."""
        reg = self._registered()
        cfg = self.config.trust
        poses = {k: self._views[k].estimate.T_probe_camera for k in reg}
        support = {k: 0 for k in reg}
        conflicts: dict[int, list[str]] = {k: [] for k in reg}
        for p in self.pair_matches():
            n = int((sampson_px(poses[p.i], self._views[p.i].K, poses[p.j], self._views[p.j].K, p.uv_i, p.uv_j)
                     < cfg.epipolar_px).sum())
            support[p.i] += n
            support[p.j] += n
        pair_agree: dict[frozenset, int] = {}
        contradictions = []
        for (a, b), m in self._scene_matches.items():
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
        # a contradiction undermines both views; the others are trusted only if enough of them remain consistent
        clean = [k for k in reg if not conflicts[k]]
        coverage = min(self._hull_coverages(clean)) if len(clean) >= 2 else 0.0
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
            self._evidence[k] = {"views": len(clean), "hull_coverage": round(coverage, 4), "support": support[k],
                                 "conflicts": conflicts[k]}

    def trust_evidence(self) -> list[dict | None]:
        """Per view, what its confidence was computed from (None: not registered)."""
        return [self._evidence.get(k) for k in range(len(self._views))]

    @property
    def half_extents(self) -> np.ndarray:
        """[3] current cuboid half extents (probe units or metres)."""
        if self._refiner is not None:
            return self._refiner.half_extents()
        return self._half.copy()

    def _registered(self) -> list[int]:
        return [k for k, v in enumerate(self._views) if v.estimate.registered]

    def _aabb(self) -> np.ndarray:
        h = self.half_extents
        margin = (self.config.probe.padding - 1.0) * h.max()
        return np.stack([-(h + margin), h + margin])

    def _sdf_fn(self) -> Callable[[torch.Tensor], torch.Tensor]:
        if self._branch is not None:
            return self._branch.sdf
        if self._refiner is not None:
            return self._refiner.sdf
        if self._template is None:
            self._template = CuboidTemplate(self._half, self.config.probe.resolution, self.config.probe.padding,
                                            device=self.config.device)
        return self._template.sdf

    # -- adding views ---------------------------------------------------------------------
    def add_view(self, frame: Frame) -> ViewEstimate:
        """Register one view (first: mask alignment; later: match + lift + PnP). Never raises on bad input."""
        index = len(self._views)
        cam = frame.camera
        mask = undistort_image(np.asarray(frame.mask, dtype=bool), cam, nearest=True)
        view = _View(frame=frame, mask=mask, K=np.asarray(cam.K, dtype=np.float64),
                     estimate=ViewEstimate(frame.stamp, False, None, "not processed", 0, 0.0))
        view.silhouette = silhouette_outline(mask, view.K) if mask.any() else None
        self._views.append(view)
        try:
            view.estimate = self._register(index)
        except RegistrationError as exc:
            view.estimate = ViewEstimate(frame.stamp, False, None, str(exc), 0, 0.0)
        if view.estimate.registered:
            self._adjust_with(index, view.estimate)
        self._assess()
        return self._reported(index)

    def _adjust_with(self, index: int, estimate: ViewEstimate) -> None:
        """Incremental bundle adjustment with a newly registered view. The view is taken back (and every
        pose restored) when, adjusted, it still disagrees with the posed views' silhouettes: its matches
        were wrong as a set. Checked after the adjustment because PnP poses can be several degrees off
        and right. Measured (max tangency error after it): right views of the bundled bags 0.00-0.07
        deg, views from wrong match sets (synth_toy_3view) 6.7 and 10 deg."""
        view = self._views[index]
        saved = {k: self._views[k].estimate.T_probe_camera.copy() for k in self._registered() if k != index}
        state = (self._structure, self._adjusted_views)
        view.estimate = estimate
        self._drop_refiner()
        check = view.silhouette is not None and bool(saved)
        with_scene = self.config.bundle_adjust.scene_in_incremental or view.by_scene
        if check:
            # first on the matches alone: started from the PnP pose, the joint adjustment can bend a
            # wrong match set into agreement with the silhouettes; from the matches' own optimum it cannot
            self._bundle_adjust(with_scene=with_scene, silhouettes=False)
        self._bundle_adjust(with_scene=with_scene)
        if not check:
            return
        worst = worst_tangency_deg(view.estimate.T_probe_camera, view.silhouette,
                                   [(self._views[k].estimate.T_probe_camera, self._views[k].silhouette) for k in saved])
        why = ""
        if worst > self.config.pnp.max_tangency_deg:
            why = (f"pose inconsistent with the probe's silhouettes after adjustment (epipolar tangency off by "
                   f"{worst:.1f} deg > {self.config.pnp.max_tangency_deg} deg): wrong matches?")
        elif len(saved) >= 2:
            # the visual hull of all the views: a check across views that pairs of silhouettes cannot make
            covered = self._hull_coverages([*saved, index])
            if min(covered) < self.config.trust.min_hull_coverage:
                why = (f"the visual hull of the registered views with this one covers only {min(covered):.3f} of a "
                       f"mask (< {self.config.trust.min_hull_coverage:g}): pose inconsistent with the others")
        if why:
            for k, T_old in saved.items():
                self._views[k].estimate.T_probe_camera = T_old
            self._structure, self._adjusted_views = state
            view.matches, view.by_scene = {}, False
            view.estimate = ViewEstimate(view.frame.stamp, False, None, f"view {view.frame.stamp}: {why} ({estimate.reason})",
                                         estimate.n_inliers, 0.0)

    def _drop_refiner(self) -> None:
        """The problem changed: keep the fitted cuboid, rebuild the refiner lazily from the current poses."""
        if self._refiner is not None:
            self._half = self._refiner.half_extents()
            self._template = None
        self._refiner = None

    def retry_unregistered(self) -> list[ViewEstimate]:
        """Try again every view that failed (more views may be posed now); returns the estimates."""
        for k, v in enumerate(self._views):
            if not v.estimate.registered and self._registered():
                try:
                    est = self._register(k)
                except RegistrationError as exc:
                    est = ViewEstimate(v.frame.stamp, False, None, str(exc), 0, 0.0)
                if est.registered:
                    self._adjust_with(k, est)
        self._assess()
        return self.estimates()

    def _bundle_adjust(self, with_scene: bool = True, silhouettes: bool = True) -> None:
        """All registered poses by eq:geo-cons (optim/bundle_adjust.py).

        Incremental steps (after each registration) use the probe matches and silhouettes only, so that
        first poses come fast; refine() adds the full-image matches (with_scene), which need a whole-image
        matching pass per pair.
        """
        reg = self._registered()
        if len(reg) < 2:
            return
        poses = {k: self._views[k].estimate.T_probe_camera for k in reg}
        Ks = {k: self._views[k].K for k in reg}
        with_scene = with_scene and self.config.bundle_adjust.scene_matches
        if with_scene or not self.config.bundle_adjust.scene_matches:
            self._adjusted_views = frozenset(reg)
        scene = self._scene_pairs(reg, poses, Ks) if with_scene else []
        t0 = time.perf_counter()
        probe_pairs, radius = self.pair_matches(), float(np.linalg.norm(self.half_extents))
        outlines = {k: self._views[k].silhouette for k in reg} if silhouettes else None
        res = bundle_adjust(poses, Ks, probe_pairs, radius, self.config.bundle_adjust, scene_pairs=scene,
                            silhouettes=outlines)
        for k in reg:
            self._views[k].estimate.T_probe_camera = res.poses[k]
        self._structure = res.points
        self._tick("bundle_adjust", t0)

    def scene_pair_matches(self) -> list[PairMatches]:
        """The full-image matches already computed between registered views that agree with the current poses (the
        arm cell uses them and must not add a whole-image matching to a keyframe's path)."""
        reg = self._registered()
        poses = {k: self._views[k].estimate.T_probe_camera for k in reg}
        return self._scene_pairs(reg, poses, {k: self._views[k].K for k in reg}, computed_only=True)

    def _scene_pairs(self, reg: list[int], poses: dict[int, np.ndarray], Ks: dict[int, np.ndarray],
                     computed_only: bool = False) -> list[PairMatches]:
        """Full-image matches between registered views that agree epipolarly with the current poses."""
        out = []
        for n, a in enumerate(reg):
            for b in reg[n + 1:]:
                if computed_only and (a, b) not in self._scene_matches:
                    continue
                m = self._scene_match(a, b)
                if len(m) == 0:
                    continue
                # geometrically verified on their own (essential matrix), and roughly consistent with the
                # probe's poses: repetitive scene textures produce self-consistent but wrong matches
                ok = sampson_px(poses[a], Ks[a], poses[b], Ks[b], m.uv_a, m.uv_b) < self.config.bundle_adjust.scene_epipolar_px
                ok &= essential_inliers(m.uv_a, Ks[a], m.uv_b, Ks[b])
                out.append(PairMatches(a, b, m.uv_a[ok], m.uv_b[ok], m.confidence[ok]))
        return out

    def _scene_match(self, a: int, b: int) -> Matches:
        """Undistorted full-image matches of views a and b, uv_a in view a (computed once per pair)."""
        if a > b:
            return self._scene_match(b, a).swapped()
        if (a, b) not in self._scene_matches:
            va, vb = self._views[a], self._views[b]
            t0 = time.perf_counter()
            # the in-plane rotation is searched again, not taken from the probe's matches: a low-texture probe's
            # wrong turn would make these matches agree with its wrong pose. Posed views start the search at the turn
            # their poses predict: only the order changes, a turn is still taken early only at accept_support.
            turns = None
            if va.estimate.registered and vb.estimate.registered:
                first = predicted_quarter_turns(va.estimate.T_probe_camera[:3, :3], vb.estimate.T_probe_camera[:3, :3])
                turns = turns_starting_with(first, tuple(self._scene_matcher.config.quarter_turns))
            m = self._scene_matcher.match(a, va.frame.rgb, va.frame.mask, b, vb.frame.rgb, vb.frame.mask,
                                          region="scene", quarter_turns=turns)
            self._tick("matching", t0)
            self._scene_matches[(a, b)] = Matches(undistort_uv(m.uv_a, va.frame.camera),
                                                  undistort_uv(m.uv_b, vb.frame.camera), m.confidence)
        return self._scene_matches[(a, b)]

    def _lift(self, index: int, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Surface points of pixels of a posed view: the bundle-adjusted probe points near each pixel
        (median depth of those within lift_radius_px), else ray casting on the current SDF."""
        v = self._views[index]
        T = v.estimate.T_probe_camera
        pts, hit = lift_pixels(self._sdf_fn(), T, v.K, uv, self._aabb(), self.config.lift)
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

    def _register(self, index: int) -> ViewEstimate:
        view = self._views[index]
        stamp = view.frame.stamp
        n_px = int(view.mask.sum())
        if n_px < self.config.probe.min_mask_px:
            raise RegistrationError(f"view {stamp}: probe not visible (mask has {n_px} pixels, "
                                    f"need {self.config.probe.min_mask_px})")
        if view.frame.rgb.shape[:2] != view.mask.shape:
            raise RegistrationError(f"view {stamp}: mask {view.mask.shape} and image {view.frame.rgb.shape[:2]} differ in size")
        posed = [k for k in self._registered() if k != index]
        if not posed:
            return self._register_first(index)
        return self._register_pnp(index, posed)

    def _register_first(self, index: int) -> ViewEstimate:
        view = self._views[index]
        t0 = time.perf_counter()
        res = align_first_view(view.mask, view.K, self._half, self.config.mask_align,
                               fit_aspect=None if not self.config.metric else False)
        self._tick("mask_align", t0)
        if res.iou < self.config.probe.min_first_iou:
            raise RegistrationError(f"view {view.frame.stamp}: degenerate probe, best cuboid silhouette IoU "
                                    f"{res.iou:.2f} < {self.config.probe.min_first_iou}")
        if not self.config.metric:
            self._half = res.half_extents / res.half_extents.max()
        self._template = None
        return ViewEstimate(view.frame.stamp, True, res.T_probe_camera, f"mask alignment (IoU {res.iou:.3f})",
                            0, float(res.iou))

    def _match(self, a: int, b: int) -> Matches:
        """Undistorted probe matches, uv_a in view a and uv_b in view b (computed once per pair: a view that
        failed is retried against the same posed views when a new one arrives)."""
        if (a, b) not in self._probe_matches:
            va, vb = self._views[a], self._views[b]
            t0 = time.perf_counter()
            m = self._matcher.match(a, va.frame.rgb, va.frame.mask, b, vb.frame.rgb, vb.frame.mask, region="probe")
            self._tick("matching", t0)
            self._probe_matches[(a, b)] = Matches(undistort_uv(m.uv_a, va.frame.camera),
                                                  undistort_uv(m.uv_b, vb.frame.camera), m.confidence, m.quarter_turns)
        return self._probe_matches[(a, b)]

    def _register_pnp(self, index: int, posed: list[int]) -> ViewEstimate:
        view = self._views[index]
        stamp = view.frame.stamp
        matches = {k: self._match(k, index) for k in posed}
        t0 = time.perf_counter()
        reg = register_view(view.K, [PosedView(k, self._views[k].estimate.T_probe_camera, self._views[k].K) for k in posed],
                            matches, self._sdf_fn(), self._aabb(), float(np.linalg.norm(self.half_extents)),
                            self.config.pnp, self.config.lift, seed=self.config.seed + index, lift_fn=self._lift,
                            silhouettes={k: self._views[k].silhouette for k in posed}, new_silhouette=view.silhouette)
        self._tick("pnp", t0)
        if not reg.pnp.ok:
            why = f"{reg.pnp.reason} ({reg.n_matches} probe matches, {reg.n_lifted} on the probe)"
            return self._register_by_scene(index, posed, matches, why)
        view.matches = {k: matches[k].subset(reg.per_view_inliers[k]) for k in posed}
        return ViewEstimate(stamp, True, reg.pnp.T_probe_camera,
                            f"{reg.pnp.reason}: {reg.pnp.n_inliers} inliers, {reg.pnp.median_px:.2f} px median",
                            reg.pnp.n_inliers, reg.pnp.inlier_ratio)

    def _register_by_scene(self, index: int, posed: list[int], matches: dict[int, Matches], why: str) -> ViewEstimate:
        """A view the probe's matches could not pose: the full-image matches with a posed view give its rotation and
        baseline direction, the probe the baseline's length; the silhouettes must agree, as for every view."""
        view = self._views[index]
        if not self.config.trust.scene_registration or view.silhouette is None:
            raise RegistrationError(f"view {view.frame.stamp}: {why}")
        rows, cols = np.nonzero(view.mask)
        centre = np.array([cols.mean(), rows.mean()])
        outlines = [(self._views[k].estimate.T_probe_camera, self._views[k].silhouette) for k in posed]
        best: tuple[int, np.ndarray, int] | None = None
        for k in posed:
            posed_view = PosedView(k, self._views[k].estimate.T_probe_camera, self._views[k].K)
            T, n = scene_relative_candidate(posed_view, self._scene_match(k, index), view.K, centre,
                                            self.config.pnp.min_support)
            if T is None:
                continue
            T = self._best_baseline_scale(T, posed_view.T_probe_camera[:3, 3], view.silhouette, outlines)
            if worst_tangency_deg(T, view.silhouette, outlines) > self.config.pnp.max_tangency_deg:
                continue
            if best is None or n > best[2]:
                best = (k, T, n)
        if best is None:
            raise RegistrationError(f"view {view.frame.stamp}: {why}; full-image matches gave no pose that agrees "
                                    f"with the silhouettes")
        k, T, n = best
        pv = [PosedView(j, self._views[j].estimate.T_probe_camera, self._views[j].K) for j in posed]
        view.matches = {j: matches[j].subset(sampson_px(pv_j.T_probe_camera, pv_j.K, T, view.K, matches[j].uv_a,
                                                        matches[j].uv_b) < 1.5)
                        for j, pv_j in zip(posed, pv) if j in matches}
        view.by_scene = True
        n_probe = epipolar_support(T, view.K, pv, matches)
        return ViewEstimate(view.frame.stamp, True, T, f"registered by full-image matches with view {k} ({n} essential "
                            f"inliers, {n_probe} probe matches agree; probe alone: {why})", n, 0.0)

    @staticmethod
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

    def view_geometry(self) -> list[tuple[np.ndarray, Silhouette | None, np.ndarray]]:
        """(undistorted K, probe silhouette, undistorted mask) per view, in add order: the arm cell fits the same
        residuals."""
        return [(v.K, v.silhouette, v.mask) for v in self._views]

    # -- refinement -----------------------------------------------------------------------
    def pair_matches(self) -> list[PairMatches]:
        """All stored (inlier) probe matches between registered views."""
        reg = set(self._registered())
        out = []
        for j in sorted(reg):
            for i, m in self._views[j].matches.items():
                if i in reg and len(m):
                    out.append(PairMatches(i, j, m.uv_a, m.uv_b, m.confidence))
        return out

    def _build_refiner(self) -> GeometricRefiner | None:
        reg = self._registered()
        if len(reg) < 2:
            return None
        poses = {k: self._views[k].estimate.T_probe_camera for k in reg}
        Ks = {k: self._views[k].K for k in reg}
        return GeometricRefiner(poses, Ks, self.pair_matches(), self.half_extents, self.config.metric,
                                self.config.refine.geometric)

    def refine(self, max_steps: int | None = None, should_stop: Callable[[], bool] | None = None,
               on_progress: Callable[[list[ViewEstimate], dict], None] | None = None) -> None:
        """Anytime refinement; callable repeatedly.

        Bundle adjustment of every registered pose with the full-image matches (when the view set
        changed since the last one), then steps of the cuboid fit (the probe's proportions, used for
        lifting and the mesh) and of the learned object branch when one was given.

        Checks should_stop() before every step; on_progress(estimates, losses) after every step.
        """
        steps = self.config.refine.max_steps if max_steps is None else int(max_steps)
        if steps > 0 and frozenset(self._registered()) != self._adjusted_views:
            self._bundle_adjust()
            self._assess()
        if self._refiner is None:
            self._refiner = self._build_refiner()
        if self._refiner is None:
            return
        for _ in range(steps):
            if should_stop is not None and should_stop():
                break
            t0 = time.perf_counter()
            terms = self._refiner.step()
            for k, T in self._refiner.poses().items():
                self._views[k].estimate.T_probe_camera = T
            if self._factory is not None:
                terms.update(self._step_branch())
            self._tick("refine", t0)
            if on_progress is not None:
                on_progress(self.estimates(), terms)
        if steps > 0 and self._factory is not None:
            self._assess()  # the learned branch moves the poses

    def _step_branch(self) -> dict[str, float]:
        if self._branch is None:
            self._branch = self._factory(self.config, self.half_extents)
        for k in self._registered():
            if k not in self._branch_views:
                self._branch.add_view(k, self._views[k].frame, self._views[k].estimate.T_probe_camera)
                self._branch_views.add(k)
        self._branch.set_matches(self.pair_matches())
        terms = {f"object/{k}": v for k, v in self._branch.step().items()}
        for k in self._branch_views:
            self._views[k].estimate.T_probe_camera = np.asarray(self._branch.T_probe_camera(k), dtype=np.float64)
        return terms

    # -- outputs --------------------------------------------------------------------------
    def probe_mesh(self, resolution: int = 96) -> tuple[np.ndarray, np.ndarray]:
        """verts [V,3], faces [F,3] of the probe's current SDF, probe frame."""
        t0 = time.perf_counter()
        out = extract_mesh(self._sdf_fn(), self._aabb(), resolution)
        self._tick("mesh", t0)
        return out

    def render(self, T_probe_camera: np.ndarray, camera: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
        """rgb uint8 [H,W,3] and depth float32 [H,W] (camera z, 0 = no probe) of the probe from a camera.

        Colour is borrowed from the registered view whose direction to the probe is closest
        (surface points projected into it); the learned object branch, when present, renders instead.
        """
        if self._branch is not None and hasattr(self._branch, "render"):
            return self._branch.render(T_probe_camera, camera)
        H, W = camera.height, camera.width
        uv = pixel_grid(H, W)
        T = torch.as_tensor(T_probe_camera, dtype=torch.float32)
        with torch.no_grad():
            o, d = camera_rays(T, torch.as_tensor(camera.K, dtype=torch.float32), torch.as_tensor(uv, dtype=torch.float32))
            far = float(np.linalg.norm(T_probe_camera[:3, 3]) + 2 * np.abs(self._aabb()).max())
            pts, t, hit = raycast_surface(self._sdf_fn(), o, d, 0.0, far, 128,
                                          aabb=torch.as_tensor(self._aabb(), dtype=torch.float32), n_secant=2)
        pts = pts.double().numpy()
        hit = hit.numpy()
        _, z = project(pts, T_probe_camera, camera.K)
        depth = np.where(hit, z, 0.0).astype(np.float32).reshape(H, W)
        rgb = np.zeros((H * W, 3), np.uint8)
        reg = self._registered()
        if reg and hit.any():
            c = T_probe_camera[:3, 3] / max(np.linalg.norm(T_probe_camera[:3, 3]), 1e-9)
            best = max(reg, key=lambda k: float(c @ self._views[k].estimate.T_probe_camera[:3, 3]
                                                / np.linalg.norm(self._views[k].estimate.T_probe_camera[:3, 3])))
            src = self._views[best]
            uv_s, _ = project(pts[hit], src.estimate.T_probe_camera, src.K)
            hs, ws = src.frame.rgb.shape[:2]
            cc = np.clip(np.round(uv_s[:, 0]).astype(int), 0, ws - 1)
            rr = np.clip(np.round(uv_s[:, 1]).astype(int), 0, hs - 1)
            rgb[hit] = undistort_image(src.frame.rgb, src.frame.camera)[rr, cc]
        return rgb.reshape(H, W, 3), depth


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
                     object_branch_factory: ObjectBranchFactory | None = None,
                     max_steps: int | None = None, steps_per_view: int = 0) -> PipelineRun:
    """Run add_view on every frame (each registration is followed by the incremental bundle adjustment;
    steps_per_view > 0 adds refinement steps there; failures retried once), then refine; returns
    estimates and stage times."""
    pipe = PoseProbePipeline(config, object_branch_factory)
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
