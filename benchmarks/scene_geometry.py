"""What the scene field's geometry is worth: its held-out views, and its depth of the table.

Usage:
    .venv/bin/python benchmarks/scene_geometry.py [--bags A.mcap ...] [--max-steps 1400] [--model-dir DIR]
        [--out benchmarks/results_scene_geometry.json]

Per bag, the scene stage's training with GROUND-TRUTH training poses (development mode, as `run_scene.py`
without --poses-tum; `--model-dir` keeps the trained field as DIR/<bag stem>/branch.pt and reuses it), then:

1. Held-out views (test-time refined poses, as the benchmark's "with" column) rendered with the field's
   colours: PSNR / SSIM per view and their mean.
2. Synthetic bags whose scene description (`<bag stem minus _3view/_6view>_scene.json` beside the bag) gives
   the table height: per keyframe, the field's depth of the table in the image's bottom 30 % rows (the table
   between the camera and the objects, seen by that keyframe alone) against the true depth there.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from poseprobe_ros.bagio.reader import read_capture_bag  # noqa: E402
from poseprobe_ros.core.geometry.alignment import Sim3  # noqa: E402
from poseprobe_ros.core.geometry.camera import undistort_image  # noqa: E402
from poseprobe_ros.core.novel_view_eval import NovelViewEvalConfig, probe_from_world, refine_eval_pose  # noqa: E402
from poseprobe_ros.core.scene.branch import SceneBranch  # noqa: E402
from poseprobe_ros.core.scene.metrics import psnr, ssim  # noqa: E402
from poseprobe_ros.core.scene.stage import SceneStageConfig, fit_scene  # noqa: E402
from poseprobe_ros.core.scene.train import fixed_pose_fn  # noqa: E402
from run_header import run_header  # noqa: E402
from run_scene import DEFAULT_BAGS, development_poses  # noqa: E402

NEAR_ROWS = 0.7  # the table's bottom rows: below 70 % of the image height


def trained_branch(bag, max_steps: int, model_file: Path | None, log) -> tuple[SceneBranch, Sim3, str]:
    """The scene branch trained on the bag's keyframes at their ground-truth poses (or loaded from model_file)."""
    poses, sim3 = development_poses([bag.ground_truth.T_world_camera[f.stamp] for f in bag.frames])
    if model_file is not None and model_file.exists():
        saved = torch.load(model_file, weights_only=False)
        branch = SceneBranch(fixed_pose_fn(saved["poses"]), saved["config"])
        for i, f in enumerate(bag.frames):
            branch.add_view(i, f)
        branch.field.load_state_dict(saved["field"])
        branch.scale = saved["scale"]
        branch.field.set_progress(1.0)
        return branch, Sim3(*saved["sim3"]), f"loaded from {model_file} ({saved['steps']} steps)"
    torch.manual_seed(0)
    branch, _ = fit_scene(bag.frames, poses, SceneStageConfig(max_steps=max_steps), log=log)
    branch.field.set_progress(1.0)
    if model_file is not None:
        model_file.parent.mkdir(parents=True, exist_ok=True)
        torch.save({"field": branch.field.state_dict(), "scale": branch.scale, "poses": poses, "steps": max_steps,
                    "sim3": (sim3.s, sim3.R, sim3.t), "config": branch.config}, model_file)
    return branch, sim3, f"trained, {max_steps} steps"


def held_out(branch: SceneBranch, bag, sim3: Sim3) -> dict:
    """PSNR / SSIM of the held-out views with the field's colours, per view and their mean."""
    rows = []
    for k, ev in enumerate(bag.ground_truth.eval_views):
        reference = undistort_image(ev.rgb, ev.camera)[..., :3]
        T = refine_eval_pose(branch, probe_from_world(sim3, ev.T_world_camera), reference, ev.camera.K,
                             NovelViewEvalConfig(), k)
        field_rgb, _ = branch.render(T, ev.camera)
        rows.append({"stamp": ev.stamp.to_tum(),
                     "field": {"psnr": psnr(field_rgb, reference), "ssim": ssim(field_rgb, reference)}})
    mean = {"field": {m: float(np.mean([r["field"][m] for r in rows])) for m in ("psnr", "ssim")}}
    return {"mean": mean, "per_view": rows}


def scene_description(bag_path: Path) -> dict | None:
    """The synthetic scene's JSON beside the bag (synth_box_3view.mcap -> synth_box_scene.json), or None."""
    stem = bag_path.stem.rsplit("_", 1)[0]
    path = bag_path.with_name(f"{stem}_scene.json")
    return json.loads(path.read_text()) if path.exists() else None


def table_depth(branch: SceneBranch, bag, table_z: float) -> list[dict]:
    """Per keyframe: the field's depth over the true depth of the table in the bottom rows (ground-truth world
    frame; the development frame is the world shifted, unscaled, so depths compare directly)."""
    out = []
    for i, f in enumerate(bag.frames):
        T_world = np.asarray(bag.ground_truth.T_world_camera[f.stamp])
        h, w = f.camera.height, f.camera.width
        v, u = np.mgrid[0:h, 0:w]
        rays = np.linalg.solve(np.asarray(f.camera.K), np.stack([u.ravel(), v.ravel(), np.ones(h * w)])).T  # z = 1
        dz = (rays @ T_world[:3, :3].T)[:, 2]
        with np.errstate(divide="ignore"):
            true_z = ((table_z - T_world[2, 3]) / dz).reshape(h, w)  # camera z where the ray meets the table
        _, depth = branch.render(branch.pose_fn(i).detach().cpu().numpy(), f.camera)
        near = (true_z > 0) & np.isfinite(true_z) & (v > NEAR_ROWS * h)
        ratio = depth[near] / true_z[near]
        out.append({"keyframe": i, "pixels": int(near.sum()), "median_ratio": float(np.median(ratio)),
                    "share_over_1_3": float(np.mean(ratio > 1.3)), "share_under_0_77": float(np.mean(ratio < 1 / 1.3))})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bags", nargs="+", default=DEFAULT_BAGS)
    ap.add_argument("--max-steps", type=int, default=1400)
    ap.add_argument("--model-dir", type=Path, default=None, help="save / reuse the trained fields here")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("results_scene_geometry.json"))
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    results = {**run_header(threads=args.threads), "max_steps": args.max_steps, "poses": "ground truth", "runs": []}
    for bag_path in map(Path, args.bags):
        bag = read_capture_bag(bag_path)
        model_file = None if args.model_dir is None else args.model_dir / bag_path.stem / "branch.pt"
        branch, sim3, how = trained_branch(bag, args.max_steps, model_file, lambda s: print(s, flush=True))
        run = {"bag": bag_path.name, "model": how, "held_out": held_out(branch, bag, sim3)}
        desc = scene_description(bag_path)
        if desc is not None and "table_top_z" in desc:
            run["table_depth"] = table_depth(branch, bag, float(desc["table_top_z"]))
        m = run["held_out"]["mean"]
        print(f"{bag_path.name}: held-out " + ", ".join(f"{k} {v['psnr']:.2f} / {v['ssim']:.3f}" for k, v in m.items())
              + "".join(f"; table depth x{t['median_ratio']:.2f}" for t in run.get("table_depth", [])),
              flush=True)
        results["runs"].append(run)
        args.out.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
