"""Benchmark of the poses users get: every capture bag through `replay_bag`'s own entry point (`replay()`, the
session, its keyframe selection and trust check, default settings), errors under both alignments.

Usage:
    .venv/bin/python benchmarks/run_poses.py [--bags A.mcap ...] [--max-steps 30] [--set key.path=value ...]
        [--out benchmarks/results_poses.json]

`--set` takes replay_bag's keys (any leaf of SessionConfig, e.g. pipeline.bundle_adjust.ray_weight=0). The figures
are read back from the metrics.json replay writes, so they are what `replay_bag BAG --out DIR` reports.
Ground truth is read only to score the poses after estimation.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from poseprobe_ros.core.errors import PoseProbeError  # noqa: E402
from poseprobe_ros.replay import ReplayOptions, replay  # noqa: E402
from run_header import git_commit  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def default_bags() -> list[Path]:
    return sorted((ROOT / "bags").glob("*.mcap")) + sorted((ROOT.parent / "shared" / "bags").glob("*.mcap"))


def run_bag(path: Path, options: ReplayOptions) -> dict:
    """One replay; the row holds what its metrics.json says (or the one-line refusal)."""
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="poseprobe_poses_") as tmp:
        try:
            replay(path, Path(tmp) / "out", options)
        except PoseProbeError as exc:
            return {"bag": path.name, "error": str(exc), "wall_s": time.perf_counter() - t0}
        metrics = json.loads((Path(tmp) / "out" / "metrics.json").read_text())
    row = {"bag": path.name, "views": metrics["n_views"], "registered": metrics["n_registered"],
           "reasons": [v["reason"] for v in metrics["views"]], "confidences": [v["confidence"] for v in metrics["views"]],
           "first_pose_latency_s": metrics["latency_s"]["first_pose"], "wall_s": time.perf_counter() - t0,
           "stage_times_s": metrics["stage_times_s"]}
    errors = metrics.get("pose_errors") or {}
    for name in ("umeyama", "pair_anchored"):
        e = errors.get(name) or {}
        row[f"{name}_rot_deg"] = e.get("mean_rot_deg")
        row[f"{name}_trans_x100"] = e.get("mean_trans_x100")
        row[f"{name}_rot_deg_per_view"] = e.get("rot_deg")
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bags", nargs="*", type=Path, default=None)
    ap.add_argument("--max-steps", type=int, default=ReplayOptions.max_refine_steps)
    ap.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE",
                    help="replay_bag's --set (repeatable)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results_poses.json")
    args = ap.parse_args(argv)
    options = ReplayOptions(max_refine_steps=args.max_steps, progress=False, render_scale=0.25,
                            overrides=list(args.set))
    rows, commit = [], git_commit()
    print(f"{'bag':28s} {'views':>5s} {'reg':>4s} {'rot_um':>7s} {'tr_um':>7s} {'rot_pa':>7s} {'tr_pa':>7s} {'wall_s':>7s}")
    for path in args.bags or default_bags():
        row = run_bag(path, options)
        rows.append(row)
        if "error" in row:
            print(f"{row['bag']:28s} refused: {row['error'][:160]}", flush=True)
            continue

        def f(v):
            return "   -   " if v is None else f"{v:7.2f}"

        print(f"{row['bag']:28s} {row['views']:5d} {row['registered']:4d} {f(row['umeyama_rot_deg'])} "
              f"{f(row['umeyama_trans_x100'])} {f(row['pair_anchored_rot_deg'])} "
              f"{f(row['pair_anchored_trans_x100'])} {row['wall_s']:7.1f}", flush=True)
    out = {"commit": commit, "command": " ".join(sys.argv), "path": "replay() (replay_bag's entry point)",
           "machine": platform.platform(), "threads": torch.get_num_threads(), "max_steps": args.max_steps,
           "overrides": args.set, "rows": rows}
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
