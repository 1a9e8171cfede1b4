"""Bundle adjustment's cost against the number of views: the product path once per bag (`replay()`, default
settings), every bundle_adjust call's inputs recorded, then each call solved again by scipy's finite differences
over every residual (per_view_jacobian=False, the solver before) and as the product called it, interleaved.

Usage:
    .venv/bin/python benchmarks/bundle_adjust_scaling.py [--bags A.mcap ...] [--max-steps 1]
        [--out benchmarks/results_bundle_adjust_scaling.json]

--max-steps: cuboid-fit steps after the last keyframe; they come after the last adjustment, so the poses and the
bundle_adjust stage do not depend on them (the total does). Per call the row gives both solvers' seconds and how
far apart their poses end (rotation in degrees, camera centre in probe-frame units x 1000: mm where the probe
frame is metric). Ground truth is read only to score the poses after estimation.
"""
from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from poseprobe_ros.core.errors import PoseProbeError  # noqa: E402
from poseprobe_ros.core.geometry.se3 import rotation_angle_deg  # noqa: E402
from poseprobe_ros.core.optim.bundle_adjust import bundle_adjust  # noqa: E402
from poseprobe_ros.core.pipeline import adjustment  # noqa: E402
from poseprobe_ros.replay import ReplayOptions, replay  # noqa: E402
from run_header import git_commit, run_header  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BAGS = ["../shared/bags/synth_box_3view.mcap", "../shared/bags/synth_box_6view.mcap",
        "../shared/bags/dtu_scan37_3view.mcap", "../shared/bags/dtu_scan37_6view.mcap",
        "bags/synth_can_3view.mcap", "bags/synth_can_6view.mcap"]


def recorded_replay(path: Path, options: ReplayOptions) -> tuple[dict, list[tuple[tuple, dict]]]:
    """One replay through the product path; its metrics row and the (args, kwargs) of every bundle_adjust call."""
    calls = []

    def recording(*args, **kwargs):
        calls.append(copy.deepcopy((args, kwargs)))
        return bundle_adjust(*args, **kwargs)

    adjustment.bundle_adjust = recording
    t0 = time.perf_counter()
    try:
        with tempfile.TemporaryDirectory(prefix="poseprobe_ba_") as tmp:
            replay(path, Path(tmp) / "out", options)
            metrics = json.loads((Path(tmp) / "out" / "metrics.json").read_text())
    finally:
        adjustment.bundle_adjust = bundle_adjust
    errors = (metrics.get("pose_errors") or {}).get("umeyama") or {}
    row = {"bag": path.name, "views": metrics["n_views"], "registered": metrics["n_registered"],
           "wall_s": time.perf_counter() - t0, "bundle_adjust_s": metrics["stage_times_s"].get("bundle_adjust"),
           "stage_times_s": metrics["stage_times_s"], "rot_deg_per_view": errors.get("rot_deg"),
           "mean_rot_deg": errors.get("mean_rot_deg")}
    return row, calls


def solve(args: tuple, kwargs: dict, reference: bool) -> tuple[dict[int, np.ndarray], float]:
    """One recorded call solved again (reference: scipy's differences over every residual); poses and seconds."""
    args = list(args)
    cfg = args[4] if len(args) > 4 else kwargs.pop("config")
    args[4:5] = [dataclasses.replace(cfg, per_view_jacobian=False) if reference else cfg]
    t0 = time.perf_counter()
    res = bundle_adjust(*args, **kwargs)
    return res.poses, time.perf_counter() - t0


def compare(calls: list[tuple[tuple, dict]]) -> list[dict]:
    """Both solvers on every call, their order alternating (the machine is shared: drift hits both alike)."""
    out = []
    for n, (args, kwargs) in enumerate(calls):
        order = (True, False) if n % 2 == 0 else (False, True)
        got = {ref: solve(args, dict(kwargs), ref) for ref in order}
        (old, old_s), (new, new_s) = got[True], got[False]
        out.append({"views": len(args[0]), "probe_pairs": len(args[2]), "scene_pairs": len(kwargs.get("scene_pairs") or []),
                    "silhouettes": kwargs.get("silhouettes") is not None, "old_s": old_s, "new_s": new_s,
                    "max_rot_diff_deg": max(rotation_angle_deg(old[k][:3, :3], new[k][:3, :3]) for k in old),
                    "max_centre_diff_x1000": 1000 * max(float(np.linalg.norm(old[k][:3, 3] - new[k][:3, 3])) for k in old)})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bags", nargs="*", type=Path, default=[ROOT / b for b in BAGS])
    ap.add_argument("--max-steps", type=int, default=1)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results_bundle_adjust_scaling.json")
    args = ap.parse_args(argv)
    options = ReplayOptions(max_refine_steps=args.max_steps, progress=False, render_scale=0.25)
    out = {"commit": git_commit(), **run_header(load=True), "command": " ".join(sys.argv),
           "path": "replay() (replay_bag's entry point); each recorded bundle_adjust call re-solved", "rows": []}
    print(f"{'bag':24s} {'views':>5s} {'calls':>5s} {'BA_s':>7s} {'old_s':>7s} {'new_s':>7s} {'rot_diff':>9s} {'wall_s':>7s}")
    for path in args.bags:
        try:
            row, calls = recorded_replay(path, options)
        except PoseProbeError as exc:
            out["rows"].append({"bag": path.name, "error": str(exc)})
            continue
        row["calls"] = compare(calls)
        row["old_s"] = sum(c["old_s"] for c in row["calls"])
        row["new_s"] = sum(c["new_s"] for c in row["calls"])
        row["max_rot_diff_deg"] = max((c["max_rot_diff_deg"] for c in row["calls"]), default=0.0)
        row["max_centre_diff_x1000"] = max((c["max_centre_diff_x1000"] for c in row["calls"]), default=0.0)
        out["rows"].append(row)
        print(f"{row['bag']:24s} {row['views']:5d} {len(calls):5d} {row['bundle_adjust_s'] or 0:7.1f} {row['old_s']:7.1f} "
              f"{row['new_s']:7.1f} {row['max_rot_diff_deg']:9.5f} {row['wall_s']:7.1f}", flush=True)
        args.out.write_text(json.dumps(out, indent=2) + "\n")
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
