"""Which dominant planes the plane sweep finds, and on how many pixels, for given depth ranges and resolutions.

Why: on the synthetic box the full-resolution scene stage's sweep found no floor plane while the
half-resolution one did. The stage takes the sweep's depth range from its matches, which differ between the
two; this script separates the range from the resolution by sweeping the same keyframes (ground-truth poses)
with each range at each downscale factor.

Usage:
    .venv/bin/python benchmarks/sweep_range_planes.py [--bag BAG] [--ranges 0.16:1.57 0.30:3.64]
        [--downscales 1 2] [--out benchmarks/results_sweep_range_planes.json]

The default ranges are the two the box's stage logged (half / full resolution, `results_scene_session11.json`).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import numpy as np  # noqa: E402

from poseprobe_ros.bagio.reader import read_capture_bag  # noqa: E402
from poseprobe_ros.core.scene.plane_sweep import (PlaneSweepConfig, hypothesis_count,  # noqa: E402
                                                  parallax_range_px, plane_sweep_priors)
from poseprobe_ros.core.scene.train import downscale_frame  # noqa: E402
from run_header import run_header  # noqa: E402
from run_scene import development_poses  # noqa: E402

DEFAULT_BAG = str(HERE.parents[1] / "shared" / "bags" / "synth_box_3view.mcap")


def sweep_row(frames, poses, z_range: tuple[float, float], config: PlaneSweepConfig) -> dict:
    """The sweep's hypothesis count and step at its working resolution, the planes found, the pixel shares."""
    Ks = [np.asarray(f.camera.K, np.float64) for f in frames]
    factor = max(1, -(-max(max(f.rgb.shape[:2]) for f in frames) // config.max_side))
    Ks_work = [K / np.array([[factor], [factor], [1.0]]) for K in Ks]  # the step count's scale (pixels)
    count = hypothesis_count(Ks_work, poses, z_range, config)
    start = time.perf_counter()
    priors = plane_sweep_priors([f.rgb for f in frames], Ks, poses, z_range, config)
    return {"z_range": list(z_range), "hypotheses": count,
            "px_per_step": parallax_range_px(Ks_work, poses, z_range) / max(count - 1, 1),
            "plane_normals": [np.round(p.normal, 3).tolist() for p in priors[0].planes],
            "pixels_with_depth": [float(p.valid.mean()) for p in priors],
            "sweep_s": time.perf_counter() - start}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bag", default=DEFAULT_BAG)
    parser.add_argument("--ranges", nargs="+", default=["0.16:1.57", "0.30:3.64"], metavar="ZMIN:ZMAX")
    parser.add_argument("--downscales", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--out", default=str(HERE / "results_sweep_range_planes.json"))
    args = parser.parse_args(argv)
    bag = read_capture_bag(args.bag)
    frames = bag.frames[:3]
    poses, _ = development_poses([bag.ground_truth.T_world_camera[f.stamp] for f in frames])
    results = {**run_header(), "bag": Path(args.bag).name, "poses": "ground truth", "rows": []}
    for factor in args.downscales:
        scaled = [downscale_frame(f, factor) if factor > 1 else f for f in frames]
        for spec in args.ranges:
            lo, hi = (float(v) for v in spec.split(":"))
            row = {"downscale": factor, "resolution": list(scaled[0].rgb.shape[1::-1]),
                   **sweep_row(scaled, poses, (lo, hi), PlaneSweepConfig())}
            results["rows"].append(row)
            shares = ", ".join(f"{s * 100:.0f}%" for s in row["pixels_with_depth"])
            print(f"downscale {factor} z {lo}-{hi}: {row['hypotheses']} hypotheses, {row['px_per_step']:.2f} px a "
                  f"step, planes {row['plane_normals']}, depth on {shares}", flush=True)
    Path(args.out).write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
