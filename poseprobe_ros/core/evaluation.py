"""Pose metrics after similarity alignment (rotation error in degrees, translation error x100 in ground-truth units), as in the paper's Metrics.

Ground truth enters here only, after estimation. Two alignments: "umeyama" (Sim(3) on camera
centres) and "pair_anchored" (view 0 + the view0-view1 distance).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .geometry.alignment import Sim3, pair_anchored, umeyama
from .geometry.se3 import rotation_angle_deg
from .types import GroundTruth, Stamp

ALIGNMENTS = ("umeyama", "pair_anchored")


@dataclass
class AlignedErrors:
    """Errors of one alignment."""

    alignment: str
    rot_deg: dict[str, float] = field(default_factory=dict)
    """stamp (TUM string) -> rotation error in degrees."""
    trans_x100: dict[str, float] = field(default_factory=dict)
    """stamp -> camera-centre error x100 (ground-truth units)."""
    mean_rot_deg: float = float("nan")
    mean_trans_x100: float = float("nan")
    scale: float = float("nan")
    """Estimate-to-ground-truth scale of the alignment."""


@dataclass
class PoseEvaluation:
    """Errors of every evaluated view under both alignments ("umeyama" only with >= 3 evaluated views)."""

    n_views: int
    n_evaluated: int
    """Registered views that have ground truth."""
    by_alignment: dict[str, AlignedErrors]
    missing: list[str] = field(default_factory=list)
    """Stamps not evaluated (unregistered or without ground truth)."""

    def to_dict(self) -> dict:
        return {
            "n_views": self.n_views, "n_evaluated": self.n_evaluated, "missing": self.missing,
            **{name: {"rot_deg": e.rot_deg, "trans_x100": e.trans_x100, "mean_rot_deg": e.mean_rot_deg,
                      "mean_trans_x100": e.mean_trans_x100, "scale": e.scale}
               for name, e in self.by_alignment.items()},
        }


def _errors(name: str, sim: Sim3, stamps, est, gt) -> AlignedErrors:
    out = AlignedErrors(name, scale=sim.s)
    for s, Te, Tg in zip(stamps, est, gt):
        Ta = sim.apply_pose(Te)
        out.rot_deg[s.to_tum()] = rotation_angle_deg(Tg[:3, :3], Ta[:3, :3])
        out.trans_x100[s.to_tum()] = 100.0 * float(np.linalg.norm(Tg[:3, 3] - Ta[:3, 3]))
    out.mean_rot_deg = float(np.mean(list(out.rot_deg.values())))
    out.mean_trans_x100 = float(np.mean(list(out.trans_x100.values())))
    return out


def evaluate_poses(estimates: list[tuple[Stamp, np.ndarray | None]], ground_truth: GroundTruth) -> PoseEvaluation | None:
    """Errors of estimated T_probe_camera against ground-truth T_world_camera.

    Args:
        estimates: (stamp, T_probe_camera or None) in add order; the first evaluable view anchors pair_anchored.
        ground_truth: the bag's ground truth.
    Returns:
        None when fewer than 2 registered views have ground truth.
    """
    stamps, est, gt, missing = [], [], [], []
    for stamp, T in estimates:
        Tg = ground_truth.T_world_camera.get(stamp)
        if T is None or Tg is None:
            missing.append(stamp.to_tum())
            continue
        stamps.append(stamp)
        est.append(np.asarray(T, dtype=np.float64))
        gt.append(np.asarray(Tg, dtype=np.float64))
    if len(stamps) < 2:
        return None
    c_est = np.stack([T[:3, 3] for T in est])
    c_gt = np.stack([T[:3, 3] for T in gt])
    sims = {"pair_anchored": pair_anchored(est[0], est[1], gt[0], gt[1])}
    if len(stamps) >= 3:  # two centres leave the rotation about their baseline free
        sims["umeyama"] = umeyama(c_est, c_gt, with_scale=True)
    return PoseEvaluation(n_views=len(estimates), n_evaluated=len(stamps),
                          by_alignment={k: _errors(k, sims[k], stamps, est, gt) for k in ALIGNMENTS if k in sims},
                          missing=missing)
