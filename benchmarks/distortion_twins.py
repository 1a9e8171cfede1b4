"""Lens distortion end to end: each scene rendered through a plumb_bob lens and, as its twin, through the same
pinhole lens without distortion (same scene, cameras and stamps); both posed by the pipeline, and compared.

Usage:
    .venv/bin/python benchmarks/distortion_twins.py [--seeds 601-606] [--out benchmarks/results_distortion_twins.json]

A seed's scene is the generator's default ranges with |k1| between 0.05 and 0.1 (its sign alternating with the
seed), probe kinds in turn. The twins' figure is gauge-free: for every pair of views posed in both, the angle
between the two relative rotations (R_i^T R_j); issue 22 asks for 0.1 deg. Each capture's rotation errors against
the ground truth (Umeyama) are beside it.

Two controls say where a difference comes from: the distorted capture remapped to the pinhole camera before it is
posed (what undistorting on arrival gives: the same input as the pinhole twin but for resampling blur), and the
pinhole twin posed a second time (the chain's run-to-run spread on identical input).
"""
from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from poseprobe_ros.bagio.reader import read_capture_bag  # noqa: E402
from poseprobe_ros.core.config import PipelineConfig  # noqa: E402
from poseprobe_ros.core.evaluation import evaluate_poses  # noqa: E402
from poseprobe_ros.core.geometry.camera import undistort_image  # noqa: E402
from poseprobe_ros.core.geometry.se3 import rotation_angle_deg  # noqa: E402
from poseprobe_ros.core.pipeline import estimate_capture  # noqa: E402
from poseprobe_ros.synth.capture import CaptureConfig, make_capture, write_capture_bag  # noqa: E402
from poseprobe_ros.synth.render import render  # noqa: E402
from poseprobe_ros.synth.views import ViewConfig  # noqa: E402
from run_header import git_commit, run_header  # noqa: E402
from trust_scenes import parse_seeds  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
KINDS = ("can", "box", "toy")


def distorted_capture(seed: int):
    """A default-range scene seen through a lens with 0.05 <= |k1| <= 0.1."""
    k1 = (0.05, 0.1) if seed % 2 else (-0.1, -0.05)
    config = CaptureConfig(seed=seed, probe_kind=KINDS[seed % len(KINDS)], n_views=3, n_eval=0,
                           views=ViewConfig(distortion=True, k1_range=k1))
    return make_capture(config)


def pinhole_twin(capture):
    """The same capture rendered without the lens's distortion (K, poses, stamps and scene unchanged)."""
    camera = replace(capture.camera, D=np.zeros_like(capture.camera.D))
    views = [replace(v, image=render(capture.scene.geometry, camera, v.spec.T_scene_camera, capture.config.render))
             for v in capture.views]
    return replace(capture, camera=camera, views=views)


def remapped_twin(capture):
    """The distorted capture's images, masks and depth remapped to the pinhole camera with the same K."""
    camera = replace(capture.camera, D=np.zeros_like(capture.camera.D))
    views = [replace(v, image=replace(v.image, **{name: undistort_image(getattr(v.image, name), capture.camera,
                                                                        nearest=name != "rgb")
                                                  for name in ("rgb", "depth", "mask")}))
             for v in capture.views]
    return replace(capture, camera=camera, views=views)


def pose_capture(capture, path: Path, config: PipelineConfig) -> dict:
    """The pipeline's reported poses (stamp -> T_probe_camera, or None) and rotation errors of one capture, read
    back from its bag as replay reads it."""
    write_capture_bag(capture, path)
    bag = read_capture_bag(path)
    t0 = time.perf_counter()
    run = estimate_capture(bag.frames, replace(config))
    poses = [(e.stamp, e.T_probe_camera if e.registered else None) for e in run.estimates]
    ev = evaluate_poses([p for p in poses if p[1] is not None], bag.ground_truth)
    errors = ev.by_alignment["umeyama"].rot_deg if ev is not None and "umeyama" in ev.by_alignment else {}
    return {"poses": poses, "seconds": round(time.perf_counter() - t0, 1),
            "rot_deg": {k: round(v, 3) for k, v in errors.items()},
            "reasons": [e.reason for e in run.estimates]}


def twin_difference_deg(a: dict, b: dict) -> list[float]:
    """Per pair of views posed in both runs: the angle (deg) between the two runs' relative rotations."""
    both = [(Ta, Tb) for (_, Ta), (_, Tb) in zip(a["poses"], b["poses"]) if Ta is not None and Tb is not None]
    return [round(rotation_angle_deg(Ai[:3, :3].T @ Aj[:3, :3], Bi[:3, :3].T @ Bj[:3, :3]), 4)
            for (Ai, Bi), (Aj, Bj) in itertools.combinations(both, 2)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="601-606")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results_distortion_twins.json")
    args = ap.parse_args(argv)
    torch.set_flush_denormal(True)
    header, commit, config = run_header(load=True), git_commit(), PipelineConfig()
    work = Path(tempfile.mkdtemp(prefix="distortion_twins_"))
    rows = []
    for seed in parse_seeds(args.seeds):
        capture = distorted_capture(seed)
        pinhole = pinhole_twin(capture)
        runs = {name: pose_capture(c, work / f"{name}_{seed}.mcap", config)
                for name, c in (("distorted", capture), ("pinhole", pinhole), ("remapped", remapped_twin(capture)),
                                ("pinhole_again", pinhole))}
        diffs = twin_difference_deg(runs["distorted"], runs["pinhole"])
        row = {"seed": seed, "probe": capture.config.probe_kind, "D": np.round(capture.camera.D, 4).tolist(),
               "pair_difference_deg": diffs,
               "remapped_vs_pinhole_deg": twin_difference_deg(runs["remapped"], runs["pinhole"]),
               "pinhole_rerun_deg": twin_difference_deg(runs["pinhole_again"], runs["pinhole"]),
               **{f"{name}_{key}": run[key] for name, run in runs.items() for key in ("rot_deg", "reasons", "seconds")}}
        rows.append(row)
        print(f"{seed} {row['probe']:4s} k1={row['D'][0]:+.3f} twin pairs {diffs} remapped "
              f"{row['remapped_vs_pinhole_deg']} rerun {row['pinhole_rerun_deg']} "
              f"distorted {list(row['distorted_rot_deg'].values())} pinhole {list(row['pinhole_rot_deg'].values())}",
              flush=True)
        diffs_all = [d for r in rows for d in r["pair_difference_deg"]]
        summary = {"scenes": len(rows), "pairs_compared": len(diffs_all),
                   "max_pair_difference_deg": max(diffs_all) if diffs_all else None,
                   "median_pair_difference_deg": float(np.median(diffs_all)) if diffs_all else None}
        args.out.write_text(json.dumps({**header, "commit": commit, "command": "benchmarks/distortion_twins.py "
                                        + " ".join(argv or sys.argv[1:]), "summary": summary, "rows": rows},
                                       indent=1) + "\n")
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
