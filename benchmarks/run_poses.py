"""Benchmark of the object branch's poses (subsec:stage_0): every capture bag through estimate_capture, errors under both alignments.

Usage:
    .venv/bin/python benchmarks/run_poses.py [--bags A.mcap ...] [--max-steps 30] [--matcher xfeat|sift] [--out benchmarks/results_poses.json]

Sweep bags (tens of frames) are skipped unless --keyframes N picks N evenly spaced frames.
Ground truth is read only to score the poses after estimation.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from poseprobe_ros.bagio.reader import read_capture_bag  # noqa: E402
from poseprobe_ros.core.config import PipelineConfig  # noqa: E402
from poseprobe_ros.core.evaluation import evaluate_poses  # noqa: E402
from poseprobe_ros.core.pipeline import estimate_capture  # noqa: E402
from config_overrides import apply_override  # noqa: E402
from run_header import git_commit  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def default_bags() -> list[Path]:
    return sorted((ROOT / "bags").glob("*.mcap")) + sorted((ROOT.parent / "shared" / "bags").glob("*.mcap"))


def run_bag(path: Path, config: PipelineConfig, max_steps: int, keyframes: int) -> dict:
    bag = read_capture_bag(path)
    frames = bag.frames
    if len(frames) > 6:
        if keyframes <= 0:
            return {"bag": path.name, "skipped": f"sweep bag with {len(frames)} frames (use --keyframes)"}
        step = (len(frames) - 1) / (keyframes - 1)
        frames = [frames[round(k * step)] for k in range(keyframes)]
    run = estimate_capture(frames, config, max_steps=max_steps)
    row = {"bag": path.name, "views": len(frames), "registered": sum(e.registered for e in run.estimates),
           "reasons": [e.reason for e in run.estimates],
           "first_pose_s": run.stage_times["first_poses"], "final_pose_s": run.stage_times["final_poses"],
           "stage_times_s": run.stage_times}
    for tag, ests in (("first", run.first_estimates), ("final", run.estimates)):
        ev = evaluate_poses([(e.stamp, e.T_probe_camera) for e in ests], bag.ground_truth)
        for name in ("umeyama", "pair_anchored"):
            e = None if ev is None else ev.by_alignment.get(name)
            row[f"{tag}_{name}_rot_deg"] = None if e is None else e.mean_rot_deg
            row[f"{tag}_{name}_trans_x100"] = None if e is None else e.mean_trans_x100
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bags", nargs="*", type=Path, default=None)
    ap.add_argument("--max-steps", type=int, default=30)
    ap.add_argument("--matcher", default=None, choices=["auto", "aliked", "xfeat", "sift"])
    ap.add_argument("--keyframes", type=int, default=0)
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                    help="override a PipelineConfig field, e.g. bundle_adjust.ray_weight=0 (repeatable)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results_poses.json")
    args = ap.parse_args(argv)
    torch.set_flush_denormal(True)
    config = PipelineConfig()
    if args.matcher:
        config.matcher.backend = args.matcher
    for item in args.set:
        apply_override(config, item)
    rows, commit = [], git_commit()
    print(f"{'bag':28s} {'views':>5s} {'reg':>4s} {'rot_um':>7s} {'tr_um':>7s} {'rot_pa':>7s} {'tr_pa':>7s} {'first_s':>7s} {'final_s':>7s}")
    for path in args.bags or default_bags():
        t0 = time.perf_counter()
        row = run_bag(path, config, args.max_steps, args.keyframes)
        rows.append(row)
        if "skipped" in row:
            print(f"{row['bag']:28s} skipped: {row['skipped']}")
            continue

        def f(v):
            return "   -   " if v is None else f"{v:7.2f}"

        print(f"{row['bag']:28s} {row['views']:5d} {row['registered']:4d} {f(row['final_umeyama_rot_deg'])} "
              f"{f(row['final_umeyama_trans_x100'])} {f(row['final_pair_anchored_rot_deg'])} "
              f"{f(row['final_pair_anchored_trans_x100'])} {row['first_pose_s']:7.1f} {row['final_pose_s']:7.1f}"
              f"   ({time.perf_counter() - t0:.0f} s)", flush=True)
    out = {"commit": commit, "command": " ".join(sys.argv),
           "machine": platform.platform(), "threads": torch.get_num_threads(), "max_steps": args.max_steps,
           "matcher": config.matcher.backend, "overrides": args.set, "rows": rows}
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
