"""Stream keyframes that cover the motion (issue 24, item 7): generator sweeps replayed in stream mode with
keyframe replacement off (`selection.coverage_margin=0`, the default) and on (1.5), scored against the sweep's
ground truth.

Usage:
    .venv/bin/python benchmarks/stream_coverage.py [--seeds 300-302] [--work-dir DIR]
        [--out benchmarks/results_stream_coverage.json]
    .venv/bin/python benchmarks/stream_coverage.py --report benchmarks/results_stream_coverage.json

Each seed draws a 40-frame sweep (`make_synthetic_bags --sweep`: an arc of 150-210 deg around the probe, elevation,
distance and roll varying along it), the probe kind cycling box / can / toy. Both settings replay the same bag with
`replay_bag --keyframe-mode stream` as fast as the worker takes frames (every frame judged). Per run:
- span: the share of the sweep's arc between the first and the last keyframe kept, the arc measured as the angle
  the camera turns about the point its optical axes aim at (issue 24's target: at least 80 %);
- the kept keyframes' rotation errors (similarity alignment of the registered ones to the truth, metrics.json);
- replacements, the replay's wall seconds and its matching seconds.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from poseprobe_ros.bagio.reader import read_capture_bag  # noqa: E402
from poseprobe_ros.synth.capture import CaptureConfig, make_capture, write_capture_bag  # noqa: E402
from poseprobe_ros.synth.views import ViewConfig  # noqa: E402
from run_header import git_commit, run_header  # noqa: E402
from trust_scenes import parse_seeds  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
KINDS = ["box", "can", "toy"]
SETTINGS = {"fixed": ["--set", "selection.coverage_margin=0"], "coverage": ["--set", "selection.coverage_margin=1.5"]}
"""replay_bag's extra arguments per setting (at af88217, the first run, 1.5 was the default and "coverage" had none)."""


def sweep_bag(seed: int, work: Path) -> Path:
    """The seed's 40-frame sweep bag (written once)."""
    path = work / f"sweep_{seed}.mcap"
    if not path.exists():
        config = CaptureConfig(seed=seed, probe_kind=KINDS[seed % len(KINDS)], mode="sweep", sweep_frames=40,
                               n_eval=0, views=ViewConfig(width=400, height=300))
        write_capture_bag(make_capture(config), path)
    return path


def aim_point(T_world_camera: list[np.ndarray]) -> np.ndarray:
    """The point nearest to every camera's optical axis (least squares): what the sweep turns about."""
    A, b = np.zeros((3, 3)), np.zeros(3)
    for T in T_world_camera:
        d = T[:3, 2] / np.linalg.norm(T[:3, 2])
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ T[:3, 3]
    return np.linalg.solve(A, b)


def arc_positions(T_world_camera: list[np.ndarray]) -> np.ndarray:
    """Per frame, the angle (deg) the camera has turned about the aim point since the first frame (cumulative)."""
    centre = aim_point(T_world_camera)
    dirs = np.array([(T[:3, 3] - centre) / np.linalg.norm(T[:3, 3] - centre) for T in T_world_camera])
    steps = np.degrees(np.arccos(np.clip((dirs[1:] * dirs[:-1]).sum(1), -1.0, 1.0)))
    return np.r_[0.0, np.cumsum(steps)]


def replay(bag: Path, out: Path, extra: list[str]) -> tuple[dict, float]:
    """(metrics.json, wall seconds) of one stream-mode replay of the bag."""
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    command = [sys.executable, "-m", "poseprobe_ros.replay", str(bag), "--out", str(out), "--keyframe-mode", "stream",
               "--no-progress", *extra]
    t0 = time.perf_counter()
    done = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if not (out / "metrics.json").is_file():
        raise RuntimeError(f"replay of {bag} failed: {(done.stderr or done.stdout).strip()[-400:]}")
    return json.loads((out / "metrics.json").read_text()), wall


def score(bag: Path, metrics: dict, wall_s: float) -> dict:
    """Span, per-keyframe arc positions and rotation errors of one run."""
    frames = read_capture_bag(bag)
    stamps = [f.stamp.to_tum() for f in frames.frames]
    arc = arc_positions([frames.ground_truth.T_world_camera[f.stamp] for f in frames.frames])
    kept = [v for v in metrics["views"] if not v.get("removed")]
    at = sorted(float(arc[stamps.index(v["stamp"])]) for v in kept)
    errors = ((metrics.get("pose_errors") or {}).get("umeyama") or {}).get("rot_deg") or {}
    rot = [round(errors[v["stamp"]], 3) for v in kept if v["registered"] and errors.get(v["stamp"]) is not None]
    counters = metrics.get("session", {}).get("counters", {})
    return {"arc_deg": round(float(arc[-1]), 1), "keyframes_at_deg": [round(a, 1) for a in at],
            "span": round((at[-1] - at[0]) / arc[-1], 3) if at else 0.0, "kept": len(kept),
            "registered": sum(v["registered"] for v in kept), "rot_deg": rot,
            "mean_rot_deg": round(float(np.mean(rot)), 3) if rot else None,
            "max_rot_deg": round(float(np.max(rot)), 3) if rot else None,
            "replaced": counters.get("replaced_keyframes", 0), "wall_s": round(wall_s, 1),
            "matching_s": round(metrics.get("stage_times_s", {}).get("matching", 0.0), 1)}


def markdown_table(results: dict) -> str:
    head = ["seed", "probe", "arc deg", "setting", "keyframes at (deg along the arc)", "span", "registered / kept",
            "rot err mean / max deg", "replaced", "replay s", "matching s"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in results["runs"]:
        r = row["score"]
        err = "-" if r["mean_rot_deg"] is None else f"{r['mean_rot_deg']:.2f} / {r['max_rot_deg']:.2f}"
        lines.append(f"| {row['seed']} | {row['probe']} | {r['arc_deg']:.0f} | {row['setting']} | "
                     f"{', '.join(f'{a:.0f}' for a in r['keyframes_at_deg'])} | {100 * r['span']:.0f} % | "
                     f"{r['registered']} / {r['kept']} | {err} | {r['replaced']} | {r['wall_s']:.0f} | "
                     f"{r['matching_s']:.0f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="300-302")
    ap.add_argument("--work-dir", type=Path, default=Path("/tmp/stream_coverage"))
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results_stream_coverage.json")
    ap.add_argument("--report", type=Path, default=None, help="print the table of a results file and exit")
    args = ap.parse_args(argv)
    if args.report is not None:
        print(markdown_table(json.loads(args.report.read_text())))
        return 0
    args.work_dir.mkdir(parents=True, exist_ok=True)
    header = {**run_header(), "commit": git_commit(), "command": " ".join(sys.argv), "runs": []}
    for seed in parse_seeds(args.seeds):
        bag = sweep_bag(seed, args.work_dir)
        for setting, extra in SETTINGS.items():
            metrics, wall = replay(bag, args.work_dir / f"run_{seed}_{setting}", extra)
            row = {"seed": seed, "probe": KINDS[seed % len(KINDS)], "setting": setting,
                   "score": score(bag, metrics, wall)}
            header["runs"].append(row)
            print(json.dumps(row), flush=True)
            args.out.write_text(json.dumps(header, indent=1) + "\n")
    print(markdown_table(header))
    return 0


if __name__ == "__main__":
    sys.exit(main())
