"""Poses on synthetic scenes none of the bundled bags come from: the check that the pose pipeline is not tuned to them.

Usage:
    .venv/bin/python benchmarks/fresh_scenes.py [--captures box:101 can:111 ...] [--views 3] [--work-dir DIR]
                                                [--set KEY.PATH=VALUE ...] [--out benchmarks/results_fresh_scenes.json]

Each capture (probe kind and seed) is rendered by `poseprobe_ros.synth` (480x360, its default scene and view
ranges), written as a capture bag and read back, then scored exactly like `run_poses.py` scores the bundled bags.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from poseprobe_ros.replay import ReplayOptions  # noqa: E402
from poseprobe_ros.synth.capture import CaptureConfig, make_capture, write_capture_bag  # noqa: E402
from run_poses import run_bag  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CAPTURES = ["box:101", "box:102", "box:103", "can:111", "can:112", "can:113", "toy:121", "toy:122", "toy:123"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--captures", nargs="*", default=DEFAULT_CAPTURES, metavar="KIND:SEED")
    ap.add_argument("--views", type=int, default=3)
    ap.add_argument("--max-steps", type=int, default=30)
    ap.add_argument("--work-dir", type=Path, default=None, help="where the bags are written (default: a temp dir)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE", help="replay_bag's --set")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results_fresh_scenes.json")
    args = ap.parse_args(argv)
    options = ReplayOptions(max_refine_steps=args.max_steps, progress=False, render_scale=0.25,
                            overrides=list(args.set))
    work = args.work_dir or Path(tempfile.mkdtemp(prefix="fresh_scenes_"))
    work.mkdir(parents=True, exist_ok=True)
    rows = []
    print(f"{'capture':12s} {'reg':>5s} {'rot_um':>7s} {'tr_um':>7s} {'wall_s':>7s}")
    for spec in args.captures:
        kind, seed = spec.split(":")
        bag = work / f"fresh_{kind}_{seed}_{args.views}view.mcap"
        if not bag.exists():
            write_capture_bag(make_capture(CaptureConfig(seed=int(seed), probe_kind=kind, n_views=args.views,
                                                         n_eval=0)), bag)
        row = {"capture": spec, **run_bag(bag, options)}
        rows.append(row)
        if "error" in row:
            print(f"{spec:12s} refused: {row['error'][:160]}", flush=True)
            continue

        def f(v):
            return "   -   " if v is None else f"{v:7.2f}"

        print(f"{spec:12s} {row['registered']:2d}/{row['views']:<2d} {f(row['umeyama_rot_deg'])} "
              f"{f(row['umeyama_trans_x100'])} {row['wall_s']:7.1f}", flush=True)
    scored = [r for r in rows if r.get("umeyama_rot_deg") is not None]
    summary = {"captures": len(rows), "views": args.views * len(rows),
               "registered": sum(r.get("registered", 0) for r in rows),
               "all_registered": sum(r.get("registered", 0) == args.views for r in rows),
               "rot_um_deg_per_capture": [r["umeyama_rot_deg"] for r in scored],
               "over_2_deg": sum(r["umeyama_rot_deg"] > 2.0 for r in scored)}
    print(json.dumps(summary))
    out = {"machine": platform.platform(), "threads": torch.get_num_threads(), "views": args.views,
           "max_steps": args.max_steps, "path": "replay() (replay_bag's entry point)", "overrides": args.set,
           "summary": summary, "rows": rows}
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
