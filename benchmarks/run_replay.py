"""The product path end to end: `replay_bag BAG --scene-budget-s S` on a bundled bag, timed.

Usage:
    .venv/bin/python benchmarks/run_replay.py [--bag BAG] [--scene-budget-s 600] [--scene-refine-poses]
        [--out results_scene_replay.json]

Runs replay_bag in a child process (estimated poses, then the scene stage with its joint pose
refinement, held-out evaluation and renders), measures the whole command's wall time and peak
RSS, and writes them with the run's metrics.json (poses, stage times, `scene`) into the results file.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from run_header import run_header

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_BAG = ROOT.parent / "shared" / "bags" / "dtu_scan37_3view.mcap"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bag", type=Path, default=DEFAULT_BAG)
    ap.add_argument("--scene-budget-s", type=float, default=600.0)
    ap.add_argument("--scene-refine-poses", action="store_true", help="passed on to replay_bag")
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("results_scene_replay.json"))
    args = ap.parse_args(argv)
    replay = Path(sys.executable).with_name("replay_bag")
    with tempfile.TemporaryDirectory(prefix="poseprobe_replay_") as tmp:
        out_dir = Path(tmp) / "results"
        command = [str(replay), str(args.bag), "--out", str(out_dir), "--scene-budget-s", str(args.scene_budget_s),
                   "--no-progress"] + (["--scene-refine-poses"] if args.scene_refine_poses else [])
        t0 = time.perf_counter()
        subprocess.run(command, check=True, env={**os.environ, "HF_HUB_OFFLINE": "1"})
        wall = time.perf_counter() - t0
        metrics = json.loads((out_dir / "metrics.json").read_text())
    rss_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0  # Linux: kilobytes
    result = {
        "command": f"replay_bag {args.bag.name} --out DIR --scene-budget-s {args.scene_budget_s:g} --no-progress"
                   + (" --scene-refine-poses" if args.scene_refine_poses else ""),
        **run_header(load=True),  # taken at the end of the replay
        "wall_s_total": round(wall, 1),
        "max_rss_mb": round(rss_mb),
        "pose_errors": metrics.get("pose_errors"),
        "stage_times_s": metrics.get("stage_times_s"),
        "scene": metrics.get("scene"),
    }
    args.out.write_text(json.dumps(result, indent=1))
    nv = (metrics.get("scene") or {}).get("novel_view") or {}
    if nv:
        print(f"held-out PSNR {nv['without_refinement']['psnr']:.2f} / {nv['with_refinement']['psnr']:.2f}, "
              f"SSIM {nv['without_refinement']['ssim']:.3f} / {nv['with_refinement']['ssim']:.3f}; "
              f"{wall:.0f} s, peak RSS {rss_mb:.0f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
