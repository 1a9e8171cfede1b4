"""Probe and full-image matches between views, computed once per pair and kept in undistorted pixels.

A view that failed is retried against the same posed views when a new one arrives: its matches are reused.
"""
from __future__ import annotations

from dataclasses import replace

from ..config import PipelineConfig
from ..geometry.camera import undistort_uv
from ..geometry.epipolar import sampson_px
from ..init.geometric_refine import PairMatches
from ..init.matching import Matcher, Matches, image_angle_deg
from ..init.registration import essential_inliers
from .timing import StageTimer
from .views import ViewSet


class MatchCache:
    """The pipeline's matchers (probe crops and whole images) and every pair's matches they have produced.

    Args:
        previous: the cache of a pipeline being reset: its matchers (and loaded models) are kept, their cached
            images forgotten.
    """

    def __init__(self, config: PipelineConfig, views: ViewSet, timer: StageTimer,
                 previous: MatchCache | None = None) -> None:
        self.config = config
        self._views = views
        self._timer = timer
        self._probe: dict[tuple[int, int], Matches] = {}
        self._scene: dict[tuple[int, int], Matches] = {}
        if previous is None:
            self._matcher = Matcher(config.matcher)
            self._scene_matcher = Matcher(replace(config.matcher, probe_crop_px=0))
        else:
            self._matcher, self._scene_matcher = previous._matcher, previous._scene_matcher
            self._matcher.forget()
            self._scene_matcher.forget()

    def probe(self, a: int, b: int) -> Matches:
        """Undistorted probe matches, uv_a in view a and uv_b in view b."""
        if (a, b) not in self._probe:
            va, vb = self._views[a], self._views[b]
            with self._timer.stage("matching"):
                m = self._matcher.match(a, va.frame.rgb, va.frame.mask, b, vb.frame.rgb, vb.frame.mask,
                                        region="probe")
            self._probe[(a, b)] = Matches(undistort_uv(m.uv_a, va.frame.camera),
                                          undistort_uv(m.uv_b, vb.frame.camera), m.confidence, m.quarter_turns)
        return self._probe[(a, b)]

    def scene(self, a: int, b: int) -> Matches:
        """Undistorted full-image matches of views a and b, uv_a in view a."""
        if a > b:
            return self.scene(b, a).swapped()
        if (a, b) not in self._scene:
            va, vb = self._views[a], self._views[b]
            with self._timer.stage("matching"):
                # the in-plane rotation is searched again, not taken from the probe's matches: a low-texture
                # probe's wrong turn would make these matches agree with its wrong pose. Posed views start the
                # search at the turn their poses predict, taken at accept_expected_support where the prediction is
                # clear and the matches agree with the poses: a wrong pose predicts a wrong turn, whose matches do
                # not agree with it, and the search goes on to the turn with the most support.
                expected = None
                if va.estimate.registered and vb.estimate.registered:
                    expected = image_angle_deg(va.estimate.T_probe_camera[:3, :3], vb.estimate.T_probe_camera[:3, :3])
                m = self._scene_matcher.match(a, va.frame.rgb, va.frame.mask, b, vb.frame.rgb, vb.frame.mask,
                                              region="scene", expected_angle_deg=expected,
                                              confirm=lambda m: self._agree_with_poses(a, b, m))
            self._scene[(a, b)] = Matches(undistort_uv(m.uv_a, va.frame.camera),
                                          undistort_uv(m.uv_b, vb.frame.camera), m.confidence)
        return self._scene[(a, b)]

    def _agree_with_poses(self, a: int, b: int, m: Matches) -> bool:
        """Whether at least accept_expected_support of raw matches m (view a, view b) lie within scene_epipolar_px of
        the epipolar lines the two views' poses give: wrong matches that agree with each other do not."""
        va, vb = self._views[a], self._views[b]
        near = sampson_px(va.estimate.T_probe_camera, va.K, vb.estimate.T_probe_camera, vb.K,
                          undistort_uv(m.uv_a, va.frame.camera), undistort_uv(m.uv_b, vb.frame.camera))
        agreeing = int((near < self.config.bundle_adjust.scene_epipolar_px).sum())
        return agreeing >= self._scene_matcher.config.accept_expected_support

    def computed_probe(self) -> dict[tuple[int, int], Matches]:
        """(a, b) -> the probe matches computed so far (uv_a in view a), before any pose selected its inliers."""
        return self._probe

    def computed_scene(self) -> dict[tuple[int, int], Matches]:
        """(a, b) with a < b -> the full-image matches computed so far, in the order they were computed."""
        return self._scene

    def scene_pairs(self, reg: list[int], computed_only: bool = False) -> list[PairMatches]:
        """Full-image matches between the views `reg` that agree epipolarly with their current poses
        (computed_only: only the pairs already matched, no new matching)."""
        poses, Ks = self._views.poses(reg), self._views.intrinsics(reg)
        out = []
        for n, a in enumerate(reg):
            for b in reg[n + 1:]:
                if computed_only and (a, b) not in self._scene:
                    continue
                m = self.scene(a, b)
                if len(m) == 0:
                    continue
                # geometrically verified on their own (essential matrix), and roughly consistent with the
                # probe's poses: repetitive scene textures produce self-consistent but wrong matches
                ok = (sampson_px(poses[a], Ks[a], poses[b], Ks[b], m.uv_a, m.uv_b)
                      < self.config.bundle_adjust.scene_epipolar_px)
                ok &= essential_inliers(m.uv_a, Ks[a], m.uv_b, Ks[b])
                out.append(PairMatches(a, b, m.uv_a[ok], m.uv_b[ok], m.confidence[ok]))
        return out
