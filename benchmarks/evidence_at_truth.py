"""Whether the probe's own evidence prefers the truth: its cost at the pipeline's poses and at the true poses.

Usage:
    .venv/bin/python benchmarks/evidence_at_truth.py --seeds 1035,1039 [--work-dir DIR] [--out FILE]

Issue 22, item 6 asks for a confidence under which views at >= 0.9 are right 99 % of the time. Its confidence is
built from the probe's matches and silhouettes (core/init/trust.py). For every trust scene (`trust_scenes.py`'s
variants) this script poses the capture, brings the true poses into the pipeline's probe frame (a similarity
fixed by the first two posed views' centres and the first one's rotation), and reports probe_evidence_cost (the
probe matches' two-view residuals and the silhouettes' epipolar tangency, each truncated) at both, with each pair's
relative rotation error. The cost is taken over every probe match computed between posed views (`raw`: the
poses did not select them) and over the inliers the pipeline kept. Where the truth costs more than a wrong answer,
no check on that evidence can refuse it.
"""
from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from poseprobe_ros.bagio.reader import read_capture_bag  # noqa: E402
from poseprobe_ros.core.config import PipelineConfig  # noqa: E402
from poseprobe_ros.core.geometry.se3 import rotation_angle_deg  # noqa: E402
from poseprobe_ros.core.optim.bundle_adjust import probe_evidence_cost  # noqa: E402
from poseprobe_ros.core.pipeline import estimate_capture  # noqa: E402
from poseprobe_ros.synth.capture import make_capture, write_capture_bag  # noqa: E402
from run_header import git_commit, run_header  # noqa: E402
from trust_scenes import describe, parse_seeds, score_views, wide_capture_config  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def truth_in_probe_frame(poses: dict[int, np.ndarray], truth: dict[int, np.ndarray]) -> dict[int, np.ndarray]:
    """The true T_world_camera moved into the pipeline's probe frame: the first posed view's pose and the first two
    views' baseline length are taken from the pipeline, the rest from the truth."""
    a, b = sorted(poses)[:2]
    scale = np.linalg.norm(poses[b][:3, 3] - poses[a][:3, 3]) / np.linalg.norm(truth[b][:3, 3] - truth[a][:3, 3])
    R = poses[a][:3, :3] @ truth[a][:3, :3].T
    out = {}
    for k, T in truth.items():
        moved = np.eye(4)
        moved[:3, :3] = R @ T[:3, :3]
        moved[:3, 3] = poses[a][:3, 3] + scale * (R @ (T[:3, 3] - truth[a][:3, 3]))
        out[k] = moved
    return out


def scene_row(seed: int, work: Path, config: PipelineConfig) -> dict:
    """One trust scene: its verdicts, the evidence's cost at the pipeline's poses and at the truth, and per pair of
    posed views the relative rotation error."""
    capture_config = wide_capture_config(seed, 3)
    bag_path = work / f"trust_{seed}_3view.mcap"
    if not bag_path.exists():
        write_capture_bag(make_capture(capture_config), bag_path)
    bag = read_capture_bag(bag_path)
    run = estimate_capture(bag.frames, replace(config))
    pipe, views = run.pipeline, run.pipeline.candidate_estimates()
    posed = {k: e.T_probe_camera for k, e in enumerate(views) if e.registered}
    row = {"seed": seed, **describe(capture_config),
           "verdicts": [(r["candidate_verdict"], r["candidate_rot_deg"], r["verdict"], r["confidence"])
                        for r in score_views(pipe, bag.ground_truth)]}
    if len(posed) < 2:
        return {**row, "posed": len(posed)}
    truth = truth_in_probe_frame(posed, {k: bag.ground_truth.T_world_camera[views[k].stamp] for k in posed})
    geometry = pipe.view_geometry()
    Ks, outlines = {k: geometry[k][0] for k in posed}, {k: geometry[k][1] for k in posed}
    inliers, raw = pipe.pair_matches(), pipe.raw_probe_pair_matches()
    cfg = config.bundle_adjust
    costs = {f"{name}_at_{at}": round(probe_evidence_cost(T, Ks, pairs, sil, cfg), 2)
             for name, pairs, sil in (("cost", raw, outlines), ("matches_cost", raw, None),
                                      ("inlier_cost", inliers, outlines))
             for at, T in (("poses", posed), ("truth", truth))}
    row.update({"posed": len(posed), **costs, "raw_matches": int(sum(len(p.uv_i) for p in raw)),
                "inlier_matches": int(sum(len(p.uv_i) for p in inliers)),
                "pair_rot_err_deg": {f"{i}-{j}": round(rotation_angle_deg(posed[i][:3, :3].T @ posed[j][:3, :3],
                                                                          truth[i][:3, :3].T @ truth[j][:3, :3]), 3)
                                     for i, j in itertools.combinations(sorted(posed), 2)}})
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", required=True)
    ap.add_argument("--work-dir", type=Path, default=None, help="where the bags are written (default: a temp dir)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results_evidence_at_truth.json")
    args = ap.parse_args(argv)
    torch.set_flush_denormal(True)
    work = args.work_dir or Path(tempfile.mkdtemp(prefix="evidence_at_truth_"))
    work.mkdir(parents=True, exist_ok=True)
    header, commit, config, rows = run_header(), git_commit(), PipelineConfig(), []
    for seed in parse_seeds(args.seeds):
        rows.append(scene_row(seed, work, config))
        r = rows[-1]
        print(f"{seed} {r['probe']:11s} {r['verdicts']} cost poses {r.get('cost_at_poses')} truth "
              f"{r.get('cost_at_truth')} pairs {r.get('pair_rot_err_deg')}", flush=True)
        args.out.write_text(json.dumps({**header, "commit": commit, "command": "benchmarks/evidence_at_truth.py "
                                        + " ".join(argv or sys.argv[1:]), "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
