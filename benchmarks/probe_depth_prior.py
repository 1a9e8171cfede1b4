"""The probe's shape as the scene's depth prior (`replay_bag --scene-probe-depth`): held-out views with and without it.

Usage:
    .venv/bin/python benchmarks/probe_depth_prior.py [--bags A.mcap ...] [--steps 1400] [--out results_probe_depth.json]

Per bag: the pose pipeline (`estimate_capture`) gives the keyframe poses and the probe's shape; the probe's
depth maps are ray-cast from those poses (`PoseProbePipeline.render`); then the scene stage trains twice on the
same poses with a fixed number of steps (so a shared box changes the wall time, not the result), once with the
probe depth maps (`run_scene_stage(probe_depths=...)`) and once without, and scores the held-out views
(Sim(3) from the estimated to the ground-truth training poses, with and without test-time refinement).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from poseprobe_ros.core.scene.stage import SceneStageConfig, render_probe_depths, run_scene_stage  # noqa: E402
from estimated_keyframes import held_out_line, registered_keyframes  # noqa: E402
from run_header import run_header  # noqa: E402

DEFAULT_BAGS = [str(Path(__file__).resolve().parents[2] / "shared" / "bags" / b)
                for b in ("synth_box_3view.mcap", "dtu_scan37_3view.mcap")]


def summary(metrics: dict) -> dict:
    nv = metrics["novel_view"]
    return {"train_steps": metrics["train_steps"], "train_wall_s": round(metrics["train_wall_s"], 1),
            "priors": metrics["matches"], "keyframe_psnr": [round(p, 2) for p in metrics["train_view_psnr"]],
            "held_out": {k: {m: nv[k][m] for m in ("psnr", "ssim")} for k in ("without_refinement", "with_refinement")},
            "held_out_per_view_psnr_with": [round(v["with_refinement"]["psnr"], 2) for v in nv["per_view"]]}


def run_bag(bag_path: str, steps: int, log) -> dict:
    bag, run, frames, poses = registered_keyframes(bag_path)
    probe_depths = render_probe_depths(run.pipeline.render, frames, poses, SceneStageConfig().downscale)
    out = {"bag": Path(bag_path).name, "registered": len(frames), "steps": steps}
    for name, depths in (("with_probe_depth", probe_depths), ("without", None)):
        with tempfile.TemporaryDirectory() as tmp:
            metrics, _ = run_scene_stage(frames, poses, Path(tmp), SceneStageConfig(max_steps=steps),
                                         ground_truth=bag.ground_truth, log=log, probe_depths=depths)
        out[name] = summary(metrics)
        log(held_out_line(out["bag"], name, out[name]["held_out"]))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bags", nargs="+", default=DEFAULT_BAGS)
    ap.add_argument("--steps", type=int, default=1400)
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("results_probe_depth.json"))
    args = ap.parse_args(argv)
    torch.manual_seed(0)
    torch.set_num_threads(1)
    results = {**run_header(threads=1), "runs": []}
    for bag in args.bags:
        results["runs"].append(run_bag(bag, args.steps, lambda s: print(s, flush=True)))
        args.out.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
