"""Joint training (L = lambda L_Obj + L_Sce, `replay_bag --scene-joint`) against the scene's losses alone: poses and views.

Usage:
    .venv/bin/python benchmarks/joint_training.py [--bags A.mcap ...] [--steps 1400] [--downscale 1]
        [--modes fixed scene_refine joint] [--weight 1.0] [--warmup-steps 0] [--out results_joint.json] [--merge]

Per bag: the pose pipeline (`estimate_capture`, the product's defaults) gives the keyframe poses; then the
scene stage trains on them for a fixed number of steps (a shared box changes the wall time, not the result)
in each mode:
  fixed         poses held (the product's default);
  scene_refine  poses refined by the scene's losses alone (`--scene-refine-poses`);
  joint         a fresh learned object branch on the pipeline's result trains with the scene, both on its
                poses (`--scene-joint`, `core/scene/joint.py`).
Reported: the poses' error before / after the stage (Umeyama Sim(3) on the keyframes, rotation deg and
translation x100) -- the paper's "the joint training must not make the poses worse" -- and the held-out
views' PSNR / SSIM with and without test-time refinement. Modes can run as separate processes (`--modes`,
`--merge`) on a shared box.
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

from poseprobe_ros.core.scene.joint import joint_object_from_pipeline  # noqa: E402
from poseprobe_ros.core.scene.stage import SceneStageConfig, run_scene_stage  # noqa: E402
from estimated_keyframes import held_out_line, registered_keyframes  # noqa: E402
from run_header import run_header  # noqa: E402

DEFAULT_BAGS = [str(Path(__file__).resolve().parents[2] / "shared" / "bags" / b)
                for b in ("dtu_scan37_3view.mcap", "synth_box_3view.mcap")]
MODES = ("fixed", "scene_refine", "joint")


def summary(metrics: dict) -> dict:
    nv = metrics["novel_view"]
    out = {"train_steps": metrics["train_steps"], "train_wall_s": round(metrics["train_wall_s"], 1),
           "keyframe_psnr": [round(p, 2) for p in metrics["train_view_psnr"]],
           "pose_error": metrics.get("pose_error"),
           "held_out": {k: {m: nv[k][m] for m in ("psnr", "ssim")} for k in ("without_refinement", "with_refinement")}}
    if "joint_object" in metrics:
        out["object_final_losses"] = {k: v for k, v in metrics["final_losses"].items() if k.startswith("object/")}
    return out


def run_bag(bag_path: str, modes, steps: int, downscale: int, weight: float, warmup: int, log) -> dict:
    bag, run, frames, poses = registered_keyframes(bag_path)
    out = {"bag": Path(bag_path).name, "registered": len(frames), "steps": steps, "downscale": downscale,
           "object_weight": weight, "object_warmup_steps": warmup}
    for mode in modes:
        torch.manual_seed(0)
        cfg = SceneStageConfig(max_steps=steps, downscale=downscale, refine_poses=(mode == "scene_refine"))
        joint = joint_object_from_pipeline(run.pipeline, frames, poses, weight, warmup) if mode == "joint" else None
        with tempfile.TemporaryDirectory() as tmp:
            metrics, _ = run_scene_stage(frames, poses, Path(tmp), cfg, ground_truth=bag.ground_truth, log=log,
                                         joint=joint)
        out[mode] = summary(metrics)
        h, e = out[mode]["held_out"], out[mode]["pose_error"]
        poses_note = "" if e is None else (f", poses {e['before_scene']['rot_deg']:.2f} -> {e['after_scene']['rot_deg']:.2f}"
                                           f" deg, {e['before_scene']['trans_x100']:.2f} -> {e['after_scene']['trans_x100']:.2f}")
        log(held_out_line(out["bag"], mode, h) + poses_note)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bags", nargs="+", default=DEFAULT_BAGS)
    ap.add_argument("--steps", type=int, default=1400)
    ap.add_argument("--downscale", type=int, default=1)
    ap.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    ap.add_argument("--weight", type=float, default=1.0, help="lambda of L_Obj in the joint mode")
    ap.add_argument("--warmup-steps", type=int, default=0,
                    help="object-branch steps with the poses held before the joint training")
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("results_joint.json"))
    ap.add_argument("--merge", action="store_true",
                    help="keep the other bags' runs already in --out (one process per bag on a shared box)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    for bag in args.bags:
        run = run_bag(bag, args.modes, args.steps, args.downscale, args.weight, args.warmup_steps,
                      lambda s: print(s, flush=True))
        old = json.loads(args.out.read_text()) if args.merge and args.out.exists() else {"runs": []}
        results = {**run_header(threads=1),
                   "runs": [r for r in old["runs"] if r["bag"] != run["bag"]] + [run]}
        args.out.write_text(json.dumps(results, indent=1))
        args.merge = True  # the next bag of this process keeps this one
    return 0


if __name__ == "__main__":
    sys.exit(main())
