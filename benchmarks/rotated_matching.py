"""Matches under in-plane rotation: for each view pair of fresh synthetic captures, LightGlue's matches at each
quarter turn of image b, how many of them are right (ground-truth Sampson distance < 2 px), how many agree with one
fundamental matrix (the search's score, `fundamental_support`), and the turn the matcher's search picks, with and
without its coarse pass (`MatcherConfig.coarse_keypoints`) and the time of each.

Usage:
    .venv/bin/python benchmarks/rotated_matching.py [--kinds box can toy] [--seeds 101 102 103] [--wide-seeds 1000 ...]
        [--regions probe scene] [--bags A.mcap ...] [--out benchmarks/results_rotated_matching.json]

The captures are rendered in memory (`poseprobe_ros.synth`, 3 views, 480x360); their seeds are none of the
bundled bags'. `--wide-seeds` adds the trust benchmark's wide captures (`trust_scenes.wide_capture_config`: low
and high elevations, plain probes, repetitive tables and walls, lens distortion). Ground truth is used only to
count right matches. The support of the wrong turns is what `MatcherConfig.accept_expected_support` must stay
above.
"""
from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from poseprobe_ros.bagio.reader import read_capture_bag  # noqa: E402
from poseprobe_ros.core.config import PipelineConfig  # noqa: E402
from poseprobe_ros.core.init.matching import Matcher, fundamental_support  # noqa: E402
from poseprobe_ros.core.geometry.camera import undistort_uv  # noqa: E402
from poseprobe_ros.core.geometry.epipolar import sampson_px  # noqa: E402
from poseprobe_ros.synth.capture import CaptureConfig, make_capture  # noqa: E402
from run_header import git_commit, run_header  # noqa: E402
from trust_scenes import wide_capture_config  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def capture_views(kind: str, seed: int) -> tuple[str, list[tuple]]:
    """(name, [(rgb, mask, camera, T_world_camera)]) of a fresh synthetic capture, rendered in memory."""
    cap = make_capture(CaptureConfig(seed=seed, probe_kind=kind, n_views=3, n_eval=0))
    return f"{kind}_{seed}", [(v.image.rgb, v.image.mask, cap.camera, v.T_world_camera) for v in cap.train]


def wide_views(seed: int) -> tuple[str, list[tuple]]:
    """The same for a capture of the trust benchmark's wide ranges (distorted images where its camera is)."""
    cap = make_capture(wide_capture_config(seed, 3))
    return f"wide_{seed}", [(v.image.rgb, v.image.mask, cap.camera, v.T_world_camera) for v in cap.train]


def bag_views(path: Path) -> tuple[str, list[tuple]]:
    """The same for a capture bag with ground truth."""
    bag = read_capture_bag(path)
    return path.stem, [(f.rgb, f.mask, f.camera, bag.ground_truth.T_world_camera[f.stamp]) for f in bag.frames]


def count_right(m, camera_a, T_a, camera_b, T_b) -> int:
    """Matches within 2 px (Sampson, undistorted pixels) of the ground truth's epipolar geometry."""
    if len(m) == 0:
        return 0
    uv_a, uv_b = undistort_uv(m.uv_a, camera_a), undistort_uv(m.uv_b, camera_b)
    return int((sampson_px(T_a, camera_a.K, T_b, camera_b.K, uv_a, uv_b) < 2.0).sum())


def run_views(name: str, views, matchers: dict[str, Matcher]) -> list[dict]:
    """One row per view pair and region: each turn's matches, right ones and support, the search's pick."""
    rows = []
    for (a, b), (region, matcher) in itertools.product(itertools.combinations(range(len(views)), 2), matchers.items()):
        (rgb_a, mask_a, cam_a, T_a), (rgb_b, mask_b, cam_b, T_b) = views[a], views[b]
        args = ((name, a), rgb_a, mask_a, (name, b), rgb_b, mask_b, region)
        per_turn = {}
        for k in range(4):
            m = matcher.match(*args, quarter_turns=(k,))
            per_turn[str(k)] = {"matches": len(m), "right": count_right(m, cam_a, T_a, cam_b, T_b),
                                "support": fundamental_support(m.uv_a, m.uv_b, matcher.config.epipolar_px)}
        # the search as configured and without its coarse pass (every turn short of accept_support matched in
        # full), in alternating order; features are cached by then: the times are matching and scoring only
        coarse = matcher.config.coarse_keypoints
        searches = {}
        for n in ((coarse, 0) if len(rows) % 2 == 0 else (0, coarse)):
            matcher.config.coarse_keypoints = n
            t0 = time.perf_counter()
            searches[n] = (matcher.match(*args).quarter_turns, time.perf_counter() - t0)
        matcher.config.coarse_keypoints = coarse
        (picked, search_s), (picked_full, search_full_s) = searches[coarse], searches[0]
        best = max(range(4), key=lambda k: per_turn[str(k)]["right"])
        rows.append({"capture": name, "pair": [a, b], "region": region, "per_turn": per_turn, "picked": picked,
                     "most_right": best, "search_s": search_s, "picked_without_coarse": picked_full,
                     "search_without_coarse_s": search_full_s})
        line = " ".join(f"{int(k) * 90:3d}:{v['matches']:4d}/{v['right']:4d}/{v['support']:4d}"
                        for k, v in per_turn.items())
        print(f"{name} {a}-{b} {region:5s} {line}  picked {picked * 90:3d} ({search_s:.2f} s; without the coarse pass "
              f"{picked_full * 90:3d}, {search_full_s:.2f} s), most right {best * 90:3d}", flush=True)
    return rows


def wrong_turn_support(rows: list[dict]) -> int:
    """The most epipolar support any turn reached whose matches are mostly wrong (under half right)."""
    return max((v["support"] for r in rows for v in r["per_turn"].values() if v["right"] < 0.5 * v["matches"]),
               default=0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kinds", nargs="*", default=["box", "can", "toy"])
    ap.add_argument("--seeds", nargs="*", type=int, default=[101, 102, 103])
    ap.add_argument("--wide-seeds", nargs="*", type=int, default=[], help="wide captures (trust_scenes.py), as well")
    ap.add_argument("--regions", nargs="*", default=["probe"], choices=["probe", "scene"])
    ap.add_argument("--bags", nargs="*", type=Path, default=[], help="capture bags with ground truth, as well")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results_rotated_matching.json")
    args = ap.parse_args(argv)
    torch.set_flush_denormal(True)
    commit = git_commit()
    print("capture pair region  turn(deg):matches/right/support ...")
    config = PipelineConfig().matcher
    matchers = {"probe": Matcher(config), "scene": Matcher(replace(config, probe_crop_px=0))}
    matchers = {region: matchers[region] for region in args.regions}
    sources = ([capture_views(kind, seed) for kind in args.kinds for seed in args.seeds]
               + [wide_views(seed) for seed in args.wide_seeds] + [bag_views(p) for p in args.bags])
    rows = [r for name, views in sources for r in run_views(name, views, matchers)]
    at_zero = sum(r["per_turn"]["0"]["right"] for r in rows)
    picked = sum(r["per_turn"][str(r["picked"])]["right"] for r in rows)
    agree = sum(r["per_turn"][str(r["picked"])]["right"] == r["per_turn"][str(r["most_right"])]["right"] for r in rows)
    summary = {"pairs": len(rows), "right_matches_unrotated": at_zero, "right_matches_at_picked_turn": picked,
               "picked_is_most_right": agree, "pairs_with_under_30_right_unrotated":
               sum(r["per_turn"]["0"]["right"] < 30 for r in rows),
               "pairs_with_under_30_right_at_picked_turn": sum(r["per_turn"][str(r["picked"])]["right"] < 30 for r in rows),
               "search_s_median": float(np.median([r["search_s"] for r in rows])),
               "search_s_total": float(sum(r["search_s"] for r in rows)),
               "search_without_coarse_s_total": float(sum(r["search_without_coarse_s"] for r in rows)),
               "right_matches_at_picked_turn_without_coarse":
                   sum(r["per_turn"][str(r["picked_without_coarse"])]["right"] for r in rows),
               "picked_differs_from_without_coarse": sum(r["picked"] != r["picked_without_coarse"] for r in rows),
               "most_support_of_a_wrong_turn": wrong_turn_support(rows)}
    print(json.dumps(summary, indent=1))
    out = {**run_header(load=True), "commit": commit, "command": "benchmarks/rotated_matching.py " + " ".join(argv or sys.argv[1:]),
           "platform": platform.platform(), "threads": torch.get_num_threads(),
           "kinds": args.kinds, "seeds": args.seeds, "wide_seeds": args.wide_seeds, "regions": args.regions,
           "bags": [p.name for p in args.bags], "summary": summary, "rows": rows}
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
