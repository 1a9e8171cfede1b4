"""Pose errors after alignment: zero for a similarity copy, known for a perturbation, equal to evo's APE."""
from __future__ import annotations

import numpy as np

from poseprobe_ros.core.evaluation import evaluate_poses
from poseprobe_ros.core.geometry import se3
from poseprobe_ros.core.types import GroundTruth, Stamp


def _views(n=5, seed=0):
    rng = np.random.default_rng(seed)
    stamps = [Stamp(100 + k, 123456789) for k in range(n)]
    gt = {s: se3.se3_exp(np.r_[rng.normal(size=3) * 0.5, rng.normal(size=3) * 2]) for s in stamps}
    return stamps, gt


def _to_est(gt, stamps, scale=0.3, seed=1):
    rng = np.random.default_rng(seed)
    A = se3.se3_exp(rng.normal(size=6))
    est = []
    for s in stamps:
        T = A @ gt[s]
        T[:3, 3] *= scale
        est.append((s, T))
    return est


def test_similarity_copy_has_zero_error():
    stamps, gt = _views()
    ev = evaluate_poses(_to_est(gt, stamps), GroundTruth(T_world_camera=gt))
    for name in ("umeyama", "pair_anchored"):
        e = ev.by_alignment[name]
        assert e.mean_rot_deg < 1e-6 and e.mean_trans_x100 < 1e-6, name


def test_rotation_perturbation_is_measured_and_missing_views_listed():
    stamps, gt = _views()
    est = _to_est(gt, stamps)
    s2, T2 = est[2]
    est[2] = (s2, T2 @ se3.se3_exp(np.array([0, 0, np.radians(3.0), 0, 0, 0])))  # rotate about the optical axis
    est[4] = (est[4][0], None)
    ev = evaluate_poses(est, GroundTruth(T_world_camera=gt))
    pa = ev.by_alignment["pair_anchored"]
    assert abs(pa.rot_deg[stamps[2].to_tum()] - 3.0) < 1e-6 and pa.rot_deg[stamps[1].to_tum()] < 1e-6
    assert ev.missing == [stamps[4].to_tum()] and ev.n_evaluated == 4


def test_umeyama_translation_error_matches_evo_ape():
    from evo.core import metrics, sync  # noqa: F401
    from evo.core.trajectory import PoseTrajectory3D

    stamps, gt = _views(n=6)
    est = _to_est(gt, stamps)
    rng = np.random.default_rng(5)
    est = [(s, T @ se3.se3_exp(np.r_[0, 0, 0, rng.normal(size=3) * 0.02])) for s, T in est]
    ev = evaluate_poses(est, GroundTruth(T_world_camera=gt))
    ts = np.arange(len(stamps), dtype=float)
    ref = PoseTrajectory3D(poses_se3=[gt[s] for s in stamps], timestamps=ts)
    tr = PoseTrajectory3D(poses_se3=[T for _, T in est], timestamps=ts)
    tr.align(ref, correct_scale=True)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, tr))
    assert np.isclose(ape.get_statistic(metrics.StatisticsType.mean) * 100, ev.by_alignment["umeyama"].mean_trans_x100,
                      rtol=1e-6)


def test_two_views_have_no_umeyama():
    stamps, gt = _views(n=2)
    ev = evaluate_poses(_to_est(gt, stamps), GroundTruth(T_world_camera=gt))
    assert "umeyama" not in ev.by_alignment and "pair_anchored" in ev.by_alignment
