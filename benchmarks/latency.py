"""First-pose latency per keyframe, frames arriving as recorded: `replay_bag BAG --rate 1` and over DDS.

Usage:
    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=77 .venv/bin/python benchmarks/latency.py \
        [--bag BAG ...] [--runs 3] [--checkout LABEL=PATH ...] [--paths replay,dds] [--out benchmarks/results_latency.json]
    .venv/bin/python benchmarks/latency.py --report benchmarks/results_latency.json

Each checkout (a git worktree of this repository; default: this one) runs with its own package on
PYTHONPATH and this venv's interpreter. Runs are interleaved (checkout A, B, A, B, ... per bag) so that a
before/after pair sees the same machine. Per keyframe, the latency is what the session measures: from the
keyframe's arrival (image and mask paired) to its first published pose. The DDS path starts `probe_node` with
its default parameters and the DDS tests' publisher (reliable, the bag's 1 s between frames), and reads the
latencies from /diagnostics; it needs the loopback-only environment above. Issue 24's targets: every
keyframe < 5 s, the last < 10 s, a 3-view replay < 60 s and a 6-view one < 120 s.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from run_header import git_commit, run_header

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_BAGS = [ROOT / "bags" / "synth_can_3view.mcap", ROOT / "bags" / "synth_can_6view.mcap"]


def replay_once(checkout: Path, bag: Path) -> dict:
    """One `replay_bag BAG --rate 1` of `checkout`'s package: wall seconds, per-keyframe latencies, accuracy."""
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "PYTHONPATH": str(checkout)}
    with tempfile.TemporaryDirectory(prefix="poseprobe_latency_") as tmp:
        out_dir = Path(tmp) / "results"
        command = [sys.executable, "-m", "poseprobe_ros.replay", str(bag), "--out", str(out_dir), "--rate", "1",
                   "--no-progress"]
        t0 = time.perf_counter()
        done = subprocess.run(command, cwd=checkout, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if not (out_dir / "metrics.json").is_file():
            return {"wall_s": round(wall, 1), "error": (done.stderr or done.stdout).strip().splitlines()[-1:]}
        metrics = json.loads((out_dir / "metrics.json").read_text())
    first = metrics["latency_s"]["first_pose"]
    errors = (metrics.get("pose_errors") or {}).get("umeyama") or {}
    return {
        "wall_s": round(wall, 1),
        "first_pose_s": [None if first[s] is None else round(first[s], 2) for s in sorted(first)],
        "n_registered": metrics.get("n_registered"),
        "mean_rot_deg": errors.get("mean_rot_deg"),
        "stage_times_s": {k: round(v, 2) for k, v in (metrics.get("stage_times_s") or {}).items()},
    }


PUBLISHER = ROOT / "test" / "ros" / "fixtures" / "bag_publisher.py"
NODE_REMAPS = ["-r", "image:=/camera/image_raw", "-r", "probe_mask:=/probe/mask", "-r", "camera_info:=/camera/camera_info"]


def dds_once(checkout: Path, bag: Path, n_keyframes: int, timeout_s: float = 900.0) -> dict:
    """One `probe_node` (default parameters) fed by the bag publisher over loopback DDS: per-keyframe latencies
    from /diagnostics once every keyframe has its first pose (or at the timeout)."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray

    if os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") != "LOCALHOST" or not os.environ.get("ROS_DOMAIN_ID"):
        raise SystemExit("the DDS path needs ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a ROS_DOMAIN_ID")
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "PYTHONPATH": str(checkout), "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp"}
    values: dict[str, str] = {}
    rclpy.init()
    listener = rclpy.create_node("latency_listener")
    listener.create_subscription(DiagnosticArray, "/diagnostics",
                                 lambda msg: values.update({kv.key: kv.value for kv in msg.status[0].values}), 10)
    keys = [f"keyframe_{i}_first_pose_latency_s" for i in range(n_keyframes)]
    with tempfile.TemporaryDirectory(prefix="poseprobe_latency_") as tmp:
        node_cmd = [sys.executable, "-m", "poseprobe_ros.node", "--ros-args", "--params-file",
                    str(checkout / "config" / "probe_node.yaml"), "-p", f"output_dir:={tmp}", *NODE_REMAPS]
        node = subprocess.Popen(node_cmd, cwd=checkout, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                start_new_session=True)
        publisher = None
        t0 = time.perf_counter()
        try:
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline and not values:  # the node is up once it publishes diagnostics
                rclpy.spin_once(listener, timeout_sec=0.1)
            publisher = subprocess.Popen([sys.executable, str(PUBLISHER), str(bag), "--gap", "1.0", "--latched-info"],
                                         cwd=checkout, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            t0 = time.perf_counter()
            while time.monotonic() < deadline and not all(values.get(k) for k in keys):
                rclpy.spin_once(listener, timeout_sec=0.1)
        finally:
            wall = time.perf_counter() - t0
            for proc in (publisher, node):
                if proc is not None and proc.poll() is None:
                    proc.send_signal(signal.SIGINT)
                    try:
                        proc.wait(30)
                    except subprocess.TimeoutExpired:
                        proc.kill()
            listener.destroy_node()
            rclpy.try_shutdown()
    first = [float(values[k]) if values.get(k) else None for k in keys]
    return {"wall_s": round(wall, 1), "first_pose_s": [None if v is None else round(v, 2) for v in first],
            "keyframes": values.get("keyframes"), "registered_views": values.get("registered_views")}


def count_frames(bag: Path) -> int:
    """Image messages on the capture topic: the keyframes a views bag gives."""
    sys.path.insert(0, str(ROOT))
    from poseprobe_ros.bagio import iter_bag_messages

    return sum(m.topic == "/camera/image_raw" for m in iter_bag_messages(bag))


def summarise(runs: list[dict]) -> dict:
    """Medians over the runs that finished: wall, each keyframe's latency, the worst one."""
    ok = [r for r in runs if "first_pose_s" in r]
    if not ok:
        return {"runs": len(runs), "finished": 0}
    n = max(len(r["first_pose_s"]) for r in ok)

    def med(values):
        values = [v for v in values if v is not None]
        return round(statistics.median(values), 2) if values else None

    per_keyframe = [med([r["first_pose_s"][i] if i < len(r["first_pose_s"]) else None for r in ok]) for i in range(n)]
    return {
        "runs": len(runs), "finished": len(ok),
        "wall_s": med([r["wall_s"] for r in ok]),
        "first_pose_s": per_keyframe,
        "worst_first_pose_s": med([max((v for v in r["first_pose_s"] if v is not None), default=None) for r in ok]),
        "unposed_keyframes": max(sum(v is None for v in r["first_pose_s"]) for r in ok),
        "mean_rot_deg": med([r.get("mean_rot_deg") for r in ok]),  # DDS runs read no accuracy
    }


def report(result: dict) -> str:
    """The markdown table BENCHMARKS.md quotes."""
    lines = [f"`{Path(result['out']).name}`: {result['machine']}, {result['date']}; `{result['command']}`", "",
             "| bag | path | checkout | runs | wall s | first pose per keyframe s (median) | worst s | unposed | "
             "rot err deg |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for row in result["summary"]:
        s = row["summary"]
        per = ", ".join("-" if v is None else f"{v:.1f}" for v in s.get("first_pose_s", []))
        rot = "-" if s.get("mean_rot_deg") is None else f"{s['mean_rot_deg']:.2f}"
        lines.append(f"| {row['bag']} | {row['path']} | {row['checkout']} ({row['commit']}) | {s['finished']}/{s['runs']} | "
                     f"{s.get('wall_s', '-')} | {per} | {s.get('worst_first_pose_s', '-')} | "
                     f"{s.get('unposed_keyframes', '-')} | {rot} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bag", type=Path, action="append", help="capture bag (repeatable); default: the bundled can")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--checkout", action="append", default=[], metavar="LABEL=PATH",
                    help="a worktree to time (repeatable); default: this checkout as 'head'")
    ap.add_argument("--paths", default="replay", help="comma-separated: replay (replay_bag --rate 1), dds (probe_node)")
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("results_latency.json"))
    ap.add_argument("--report", type=Path, help="print the table of a results file and exit")
    args = ap.parse_args(argv)
    if args.report:
        print(report(json.loads(args.report.read_text())))
        return 0
    checkouts = [(c.split("=", 1)[0], Path(c.split("=", 1)[1]).resolve()) for c in args.checkout] or [("head", ROOT)]
    bags = args.bag or DEFAULT_BAGS
    commits = {label: git_commit(path) for label, path in checkouts}
    result = {"command": "benchmarks/latency.py " + " ".join(argv if argv is not None else sys.argv[1:]),
              **run_header(load=True), "out": str(args.out), "runs": []}
    paths = [p.strip() for p in args.paths.split(",") if p.strip()]
    for bag in bags:
        n_keyframes = count_frames(bag)
        for i in range(args.runs):
            for path_name in paths:
                for label, checkout in checkouts:
                    timed = replay_once(checkout, bag) if path_name == "replay" else dds_once(checkout, bag, n_keyframes)
                    run = {"bag": bag.name, "path": path_name, "checkout": label, "commit": commits[label], "run": i,
                           **timed}
                    print(json.dumps(run), flush=True)
                    result["runs"].append(run)
                    args.out.write_text(json.dumps(result, indent=1))  # kept as it goes: a stopped run loses nothing
    result["summary"] = [{"bag": bag.name, "path": p, "checkout": label, "commit": commits[label],
                          "summary": summarise([r for r in result["runs"] if r["bag"] == bag.name
                                                and r["path"] == p and r["checkout"] == label])}
                         for bag in bags for p in paths for label, _ in checkouts]
    args.out.write_text(json.dumps(result, indent=1))
    print(report(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
