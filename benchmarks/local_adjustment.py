"""The incremental adjustment's local solves against every view adjusted after each registration: each bag replayed
through `replay()` (the product path, default settings otherwise) with
- `all views`: both solves after a registration move every view (local_check_from_views=0, local_from_views=0);
- `local check` (the default): the matches-only check moves only the new view (local_check_from_views=4);
- `local`: both solves move only the new view, refine() all (local_from_views=4);
per run the bundle-adjustment stage time, the per-view errors, and how far each setting's final poses end from
`all views`'.

Usage:
    .venv/bin/python benchmarks/local_adjustment.py [--bags A.mcap ...] [--runs 1] [--max-steps 30]
        [--out benchmarks/results_local_adjustment.json]

The settings' order rotates per run. Poses are compared gauge-free: each view's rotation relative to the first
registered view, between two runs (deg). Ground truth is read only to score.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from msg_conventions.tum import parse_tum  # noqa: E402
from poseprobe_ros.core.errors import PoseProbeError  # noqa: E402
from poseprobe_ros.core.geometry.se3 import rotation_angle_deg  # noqa: E402
from poseprobe_ros.replay import ReplayOptions, replay  # noqa: E402
from run_header import git_commit, run_header  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BAGS = ["../shared/bags/dtu_scan37_6view.mcap", "../shared/bags/synth_box_6view.mcap"]
SETTINGS = {"all views": {"local_check_from_views": 0, "local_from_views": 0},
            "local check": {"local_check_from_views": 4, "local_from_views": 0},
            "local": {"local_check_from_views": 4, "local_from_views": 4}}
REFERENCE = "all views"


def one_replay(path: Path, setting: dict[str, int], max_steps: int) -> dict:
    """One replay with the setting; its stage times, per-view errors and final poses (stamp -> T_probe_camera)."""
    options = ReplayOptions(max_refine_steps=max_steps, progress=False, render_scale=0.25,
                            overrides=[f"pipeline.bundle_adjust.{k}={v}" for k, v in setting.items()])
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="poseprobe_local_") as tmp:
        try:
            replay(path, Path(tmp) / "out", options)
        except PoseProbeError as exc:
            return {"error": str(exc), "wall_s": time.perf_counter() - t0}
        metrics = json.loads((Path(tmp) / "out" / "metrics.json").read_text())
        poses = {str(s): T for s, T in parse_tum((Path(tmp) / "out" / "poses_tum.txt").read_text())}
    errors = (metrics.get("pose_errors") or {}).get("umeyama") or {}
    return {"wall_s": time.perf_counter() - t0, "registered": metrics["n_registered"],
            "stage_times_s": metrics["stage_times_s"], "rot_deg_per_view": errors.get("rot_deg"),
            "mean_rot_deg": errors.get("mean_rot_deg"), "poses": poses}


def relative_rotation_gap(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> float | None:
    """Largest difference (deg) between two runs' rotations of each view relative to their first common view."""
    common = sorted(set(a) & set(b))
    if len(common) < 2:
        return None
    g = common[0]
    return max(rotation_angle_deg(a[g][:3, :3].T @ a[k][:3, :3], b[g][:3, :3].T @ b[k][:3, :3]) for k in common[1:])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bags", nargs="*", type=Path, default=[ROOT / b for b in BAGS])
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--max-steps", type=int, default=ReplayOptions.max_refine_steps)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results_local_adjustment.json")
    args = ap.parse_args(argv)
    out = {"commit": git_commit(), **run_header(load=True), "command": " ".join(sys.argv), "rows": []}
    rows = out["rows"]
    for path in args.bags:
        for run in range(args.runs):
            names = list(SETTINGS)
            order = names[run % len(names):] + names[:run % len(names)]
            got = {name: one_replay(path, SETTINGS[name], args.max_steps) for name in order}
            row = {"bag": path.name, "run": run, "settings": SETTINGS, "order": order}
            for name, r in got.items():
                row[name] = {k: v for k, v in r.items() if k != "poses"}
                if "poses" in r and "poses" in got[REFERENCE]:
                    row[name]["max_rot_gap_deg"] = relative_rotation_gap(got[REFERENCE]["poses"], r["poses"])
            rows.append(row)
            ba = {n: (r.get("stage_times_s") or {}).get("bundle_adjust") for n, r in got.items()}
            print(path.name, run, "BA s", ba, "mean rot", {n: r.get("mean_rot_deg") for n, r in got.items()},
                  "gap deg", {n: row[n].get("max_rot_gap_deg") for n in got}, flush=True)
            args.out.write_text(json.dumps(out, indent=2) + "\n")  # a stopped run keeps its finished rows
    return 0


if __name__ == "__main__":
    sys.exit(main())
