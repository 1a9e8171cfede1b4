"""Probe matches under in-plane rotation: for each view pair of fresh synthetic captures, LightGlue's matches at each
quarter turn of image b, how many of them are right (ground-truth Sampson distance < 2 px), and the turn the
matcher's search (`Matcher.match`: the most matches agreeing with one fundamental matrix) picks.

Usage:
    .venv/bin/python benchmarks/rotated_matching.py [--kinds box can toy] [--seeds 101 102 103] [--out benchmarks/results_rotated_matching.json]

The captures are rendered in memory (`poseprobe_ros.synth`, 3 views, 480x360); their seeds are none of the
bundled bags'. Ground truth is used only to count right matches.
"""
from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from poseprobe_ros.bagio.reader import read_capture_bag  # noqa: E402
from poseprobe_ros.core.config import PipelineConfig  # noqa: E402
from poseprobe_ros.core.init.matching import Matcher  # noqa: E402
from poseprobe_ros.core.geometry.epipolar import sampson_px  # noqa: E402
from poseprobe_ros.synth.capture import CaptureConfig, make_capture  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def capture_views(kind: str, seed: int) -> tuple[str, list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]]:
    """(name, [(rgb, mask, K, T_world_camera)]) of a fresh synthetic capture, rendered in memory."""
    cap = make_capture(CaptureConfig(seed=seed, probe_kind=kind, n_views=3, n_eval=0))
    return f"{kind}_{seed}", [(v.image.rgb, v.image.mask, cap.camera.K, v.T_world_camera) for v in cap.train]


def bag_views(path: Path) -> tuple[str, list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]]:
    """The same for a capture bag with ground truth (no lens distortion assumed: the Sampson test is on raw pixels)."""
    bag = read_capture_bag(path)
    return path.stem, [(f.rgb, f.mask, f.camera.K, bag.ground_truth.T_world_camera[f.stamp]) for f in bag.frames]


def run_views(name: str, views) -> list[dict]:
    matcher = Matcher(PipelineConfig().matcher)
    rows = []
    for a, b in itertools.combinations(range(len(views)), 2):
        (rgb_a, mask_a, K_a, T_a), (rgb_b, mask_b, K_b, T_b) = views[a], views[b]
        args = (a, rgb_a, mask_a, b, rgb_b, mask_b)
        per_turn = {}
        for k in range(4):
            m = matcher.match(*args, quarter_turns=(k,))
            right = int((sampson_px(T_a, K_a, T_b, K_b, m.uv_a, m.uv_b) < 2.0).sum()) if len(m) else 0
            per_turn[str(k)] = {"matches": len(m), "right": right}
        t0 = time.perf_counter()
        picked = matcher.match(*args).quarter_turns
        search_s = time.perf_counter() - t0  # features cached by then: the search's matching and scoring
        best = max(range(4), key=lambda k: per_turn[str(k)]["right"])
        rows.append({"capture": name, "pair": [a, b], "per_turn": per_turn, "picked": picked,
                     "most_right": best, "search_s": search_s})
        line = " ".join(f"{k * 90:3d}:{v['matches']:4d}/{v['right']:4d}" for k, v in
                        ((int(k), v) for k, v in per_turn.items()))
        print(f"{name} {a}-{b}  {line}  picked {picked * 90:3d}, most right {best * 90:3d}", flush=True)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kinds", nargs="*", default=["box", "can", "toy"])
    ap.add_argument("--seeds", nargs="*", type=int, default=[101, 102, 103])
    ap.add_argument("--bags", nargs="*", type=Path, default=[], help="capture bags with ground truth, as well")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results_rotated_matching.json")
    args = ap.parse_args(argv)
    torch.set_flush_denormal(True)
    print("capture pair  turn(deg):matches/right ...")
    sources = [capture_views(kind, seed) for kind in args.kinds for seed in args.seeds] + [bag_views(p) for p in args.bags]
    rows = [r for name, views in sources for r in run_views(name, views)]
    at_zero = sum(r["per_turn"]["0"]["right"] for r in rows)
    picked = sum(r["per_turn"][str(r["picked"])]["right"] for r in rows)
    agree = sum(r["per_turn"][str(r["picked"])]["right"] == r["per_turn"][str(r["most_right"])]["right"] for r in rows)
    summary = {"pairs": len(rows), "right_matches_unrotated": at_zero, "right_matches_at_picked_turn": picked,
               "picked_is_most_right": agree, "pairs_with_under_30_right_unrotated":
               sum(r["per_turn"]["0"]["right"] < 30 for r in rows),
               "pairs_with_under_30_right_at_picked_turn": sum(r["per_turn"][str(r["picked"])]["right"] < 30 for r in rows),
               "search_s_median": float(np.median([r["search_s"] for r in rows]))}
    print(json.dumps(summary, indent=1))
    out = {"machine": platform.platform(), "threads": torch.get_num_threads(), "kinds": args.kinds,
           "seeds": args.seeds, "bags": [p.name for p in args.bags], "summary": summary, "rows": rows}
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
