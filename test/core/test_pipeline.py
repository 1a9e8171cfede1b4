"""The pose pipeline on the shared synthetic 3-view bag: every view registered, accurate after a small budget,
no ground-truth leakage (identical poses without it), bad views reported with a reason."""
from __future__ import annotations

import copy
from dataclasses import replace
import time

import numpy as np
import pytest

from pipeline_bag_loader import SHARED_BAGS, load_capture
from poseprobe_ros.core.config import PipelineConfig
from poseprobe_ros.core.errors import ConfigError
from poseprobe_ros.core.evaluation import evaluate_poses
from poseprobe_ros.core.pipeline import PoseProbePipeline, estimate_capture
from poseprobe_ros.core.types import Frame, Stamp

BAG = SHARED_BAGS / "synth_box_3view.mcap"
ROT_BOUND_DEG = 3.0  # mean rotation error (measured 1.6 deg with ALIKED: the 46-deg pair 0-1 is weakly constrained; target 0.5)

pytestmark = pytest.mark.skipif(not BAG.exists(), reason=f"{BAG} not present")


@pytest.fixture(scope="module")
def capture():
    return load_capture(BAG)


@pytest.fixture(scope="module")
def run(capture):
    t0 = time.perf_counter()
    r = estimate_capture(capture.frames, PipelineConfig(), max_steps=6, steps_per_view=3)
    r.wall = time.perf_counter() - t0
    return r


def test_all_views_registered_and_accurate(capture, run):
    assert [e.registered for e in run.estimates] == [True] * 3, [e.reason for e in run.estimates]
    ev = evaluate_poses([(e.stamp, e.T_probe_camera) for e in run.estimates], capture.ground_truth)
    assert ev is not None and ev.n_evaluated == 3
    assert ev.by_alignment["pair_anchored"].mean_rot_deg < ROT_BOUND_DEG
    assert ev.by_alignment["umeyama"].mean_rot_deg < ROT_BOUND_DEG
    assert run.stage_times["first_poses"] > 0 and run.stage_times["final_poses"] >= run.stage_times["first_poses"]
    for e in run.estimates:
        assert e.T_probe_camera.shape == (4, 4) and np.isfinite(e.T_probe_camera).all()


def test_raw_probe_matches_hold_every_kept_inlier(run):
    """raw_probe_pair_matches are the matches before the poses selected them: every pair of registered views matched
    so far (a pair may keep no inliers: a view registered against another), each holding its kept inliers."""
    raw = {(p.i, p.j): p for p in run.pipeline.raw_probe_pair_matches()}
    kept = run.pipeline.pair_matches()
    assert {frozenset(k) for k in raw} >= {frozenset((p.i, p.j)) for p in kept} and len(raw) == 3 and kept
    for p in kept:
        r = raw.get((p.i, p.j))
        uv_i, uv_j = (r.uv_i, r.uv_j) if r is not None else (raw[(p.j, p.i)].uv_j, raw[(p.j, p.i)].uv_i)
        assert len(uv_i) >= len(p.uv_i) > 0
        d = np.abs(uv_i[None, :, :] - p.uv_i[:, None, :]).sum(-1) + np.abs(uv_j[None] - p.uv_j[:, None]).sum(-1)
        assert d.min(axis=1).max() < 1e-6


def test_probe_in_front_of_every_camera(run):
    for e in run.estimates:
        centre_in_cam = np.linalg.inv(e.T_probe_camera)[:3, 3]
        assert centre_in_cam[2] > 0


def test_no_ground_truth_leak_and_deterministic(capture, run):
    """The estimator only sees frames: a copy of them without the bag's ground truth gives identical first poses."""
    frames = [Frame(f.stamp, f.rgb.copy(), f.mask.copy(), copy.deepcopy(f.camera), f.frame_id) for f in capture.frames]
    again = estimate_capture(frames, PipelineConfig(), max_steps=0, steps_per_view=3)
    for a, b in zip(run.first_estimates, again.estimates):
        assert a.registered == b.registered
        assert np.array_equal(a.T_probe_camera, b.T_probe_camera)


def test_empty_mask_view_reported_unregistered(capture, run):
    pipe = run.pipeline
    f = capture.frames[1]
    empty = Frame(f.stamp, f.rgb, np.zeros_like(f.mask), f.camera, f.frame_id)
    est = pipe.add_view(empty)
    assert not est.registered and "probe not visible" in est.reason and est.T_probe_camera is None
    # the others are unaffected
    assert all(e.registered for e in pipe.estimates()[:3])
    verts, faces = pipe.probe_mesh(32)
    assert len(verts) > 0 and len(faces) > 0
    rgb, depth = pipe.render(pipe.estimates()[0].T_probe_camera, f.camera)
    assert rgb.shape == (f.camera.height, f.camera.width, 3) and depth.dtype == np.float32
    # the rendered probe covers most of view 0's mask
    m0 = capture.frames[0].mask
    assert (depth > 0)[m0].mean() > 0.8


def test_first_view_with_empty_mask_then_good_views():
    cap = load_capture(BAG)
    f0 = cap.frames[0]
    pipe = PoseProbePipeline(PipelineConfig(matcher=PipelineConfig().matcher))
    bad = pipe.add_view(Frame(f0.stamp, f0.rgb, np.zeros_like(f0.mask), f0.camera))
    assert not bad.registered and bad.reason
    good = pipe.add_view(cap.frames[1])
    # posed by mask alignment, but a lone view is held back until other views confirm it
    assert not good.registered and "held back" in good.reason and "mask alignment" in good.reason
    assert pipe.candidate_estimates()[1].registered


def test_config_validation():
    with pytest.raises(ConfigError):
        PipelineConfig(probe_size=(0.1, -1.0, 0.2))
    assert np.allclose(PipelineConfig(probe_size=0.2).initial_half_extents(), [0.1, 0.1, 0.1])


def test_full_image_matches_are_judged_by_the_probe(run):
    """The final adjustment records how much the full-image matches raised the probe's own residuals (below the
    limit on this bag); where they raise them past trust.max_scene_pull, no view of it is trusted, with the reason."""
    pipeline = run.pipeline
    posed = [k for k, e in enumerate(pipeline.trust_evidence()) if e is not None]  # another test adds a bad view
    pulls = {pipeline.trust_evidence()[k]["scene_pull"] for k in posed}
    assert len(posed) == 3 and len(pulls) == 1 and 1.0 <= pulls.pop() < pipeline.config.trust.max_scene_pull
    limit = pipeline.config.trust.max_scene_pull
    try:
        pipeline.config.trust.max_scene_pull = 1.0  # as if the matches had pulled the poses off the probe
        held = [pipeline.retry_unregistered()[k] for k in posed]
        assert not any(e.registered for e in held)
        assert all("raise the probe's own residuals" in e.reason for e in held), [e.reason for e in held]
    finally:
        pipeline.config.trust.max_scene_pull = limit
        assert all(pipeline.retry_unregistered()[k].registered for k in posed)


def test_a_view_taken_back_gets_the_full_image_matches_hypothesis(capture, monkeypatch):
    """When the probe-based pose of a view is taken back (here: forced, once), its full-image matches give a second
    hypothesis, checked the same way; the reason keeps what the first one was refused for."""
    from poseprobe_ros.core.pipeline.adjustment import PoseAdjuster

    real = PoseAdjuster._disagreement
    refused = []

    def probe_poses_refused(self, index, others):
        if index == 2 and not self._views[index].by_scene:  # every probe-based hypothesis of view 2
            refused.append(index)
            return "refused for the test"
        return real(self, index, others)

    monkeypatch.setattr(PoseAdjuster, "_disagreement", probe_poses_refused)
    run = estimate_capture(capture.frames, PipelineConfig(), max_steps=0)
    view = run.pipeline.candidate_estimates()[2]
    assert refused and view.registered, view.reason
    assert view.reason.startswith("registered by full-image matches") and "refused for the test" in view.reason
    ev = evaluate_poses([(e.stamp, e.T_probe_camera) for e in run.pipeline.candidate_estimates()], capture.ground_truth)
    assert ev.by_alignment["umeyama"].rot_deg[view.stamp.to_tum()] < ROT_BOUND_DEG


def test_a_removed_view_stays_listed_and_counts_for_nothing(capture, run):
    """remove_view (a replaced stream keyframe): the view is listed as removed with the reason, is not retried, the
    others keep their poses through a refinement without it, and metrics.json neither counts nor scores it."""
    from poseprobe_ros.results import metrics_dict

    pipeline = run.pipeline
    stamp = capture.frames[2].stamp
    assert not pipeline.remove_view(Stamp(1, 2), "no such view")
    assert pipeline.remove_view(stamp, "replaced by keyframe X: more spread")
    pipeline.retry_unregistered()
    pipeline.refine(max_steps=1)
    gone = pipeline.estimates()[2]  # views in add order (another test adds a view with view 1's stamp after them)
    assert gone.stamp == stamp and gone.removed and not gone.registered and gone.T_probe_camera is None
    assert gone.reason.startswith("replaced")
    for kept in pipeline.candidate_estimates()[:2]:
        assert not kept.removed and kept.registered and np.isfinite(kept.T_probe_camera).all()
    metrics = metrics_dict(pipeline.estimates(), {}, ground_truth=capture.ground_truth)
    row = next(v for v in metrics["views"] if v["stamp"] == stamp.to_tum())
    assert row["removed"] and metrics["n_views"] == len(pipeline.estimates()) - 1
    assert stamp.to_tum() not in (metrics["pose_errors"] or {}).get("missing", [])


def _with_rival(monkeypatch, degrees: float) -> None:
    """View 2's registration offers as its rival its own pose orbited about the probe's x axis by `degrees`; the
    other views' registrations offer no rival."""
    from scipy.spatial.transform import Rotation

    from poseprobe_ros.core.pipeline.registrar import ViewRegistrar

    real = ViewRegistrar._register_by_probe

    def with_rival(self, index, posed):
        hypotheses = real(self, index, posed)
        if index != 2:
            return hypotheses[:1]
        orbit = np.eye(4)
        orbit[:3, :3] = Rotation.from_rotvec([np.radians(degrees), 0.0, 0.0]).as_matrix()
        rival = replace(hypotheses[0], T_probe_camera=orbit @ hypotheses[0].T_probe_camera, reason="the test's rival")
        return [hypotheses[0], rival]

    monkeypatch.setattr(ViewRegistrar, "_register_by_probe", with_rival)


def test_competing_hypotheses_are_adjusted_and_the_evidence_decides(capture, monkeypatch):
    """A view with two pose hypotheses (issue 22, item 4): both go through the adjustment and the one that explains
    the probe's evidence best is kept (a rival 10 deg off is taken back, costlier, or adjusted to the same pose);
    the reason and the evidence name both, and the kept pose is right."""
    _with_rival(monkeypatch, 10.0)
    run = estimate_capture(capture.frames, PipelineConfig(), max_steps=0)
    view = run.pipeline.candidate_estimates()[2]
    assert view.registered and "the test's rival" in view.reason and "rival" in view.reason.split(";", 1)[1]
    weighed = run.pipeline.trust_evidence()[2]["hypotheses"]
    assert len(weighed) == 2 and sum(h["chosen"] for h in weighed) == 1, weighed
    kept, other = sorted(weighed, key=lambda h: not h["chosen"])
    assert kept["cost"] is not None and (other["cost"] is None or kept["cost"] <= other["cost"]), weighed
    ev = evaluate_poses([(e.stamp, e.T_probe_camera) for e in run.pipeline.candidate_estimates()], capture.ground_truth)
    # not the rival's 10 deg: before refinement (max_steps=0) this bag's view 2 is 3.9 deg off with or without it
    assert ev.by_alignment["umeyama"].rot_deg[view.stamp.to_tum()] < 5.0


def test_hypotheses_that_stay_apart_at_equal_cost_refuse_the_view(capture, monkeypatch):
    """Where neither hypothesis wins (forced: any gap counts as apart, no cost ratio suffices), the view is refused
    as ambiguous with both costs in the reason, and the other views keep their poses."""
    _with_rival(monkeypatch, 0.5)
    config = PipelineConfig()
    config.pnp.hypothesis_deg, config.pnp.hypothesis_cost_ratio = -1.0, 0.0
    run = estimate_capture(capture.frames, config, max_steps=0)
    views = run.pipeline.candidate_estimates()
    assert not views[2].registered and "ambiguous: 2 pose hypotheses" in views[2].reason, views[2].reason
    assert " vs " in views[2].reason and "waiting for more posed views" in views[2].reason
    assert all(e.registered and np.isfinite(e.T_probe_camera).all() for e in views[:2]), [e.reason for e in views]


def test_an_ambiguous_view_is_weighed_again_only_when_the_posed_views_change(capture, monkeypatch):
    """A tie found against views 0 and 1 is not re-weighed by retries while those stay the posed set (the retry in
    estimate_capture included); once the posed set changes, the view is weighed again."""
    from poseprobe_ros.core.pipeline.registrar import ViewRegistrar

    _with_rival(monkeypatch, 0.5)
    tied = ViewRegistrar._register_by_probe
    weighed = []

    def counted(self, index, posed):
        weighed.extend([index] if index == 2 else [])
        return tied(self, index, posed)

    monkeypatch.setattr(ViewRegistrar, "_register_by_probe", counted)
    config = PipelineConfig()
    config.pnp.hypothesis_deg, config.pnp.hypothesis_cost_ratio = -1.0, 0.0
    run = estimate_capture(capture.frames, config, max_steps=0)
    pipe = run.pipeline
    assert "ambiguous" in pipe.candidate_estimates()[2].reason and len(weighed) == 1
    pipe.retry_unregistered()
    assert len(weighed) == 1
    assert pipe.remove_view(pipe.candidate_estimates()[1].stamp, "the test takes view 1 out")
    pipe.retry_unregistered()
    assert len(weighed) == 2
