"""The scene field's depth against the truth: on every pixel, and on the pixels the depth check keeps valid.

Usage:
    .venv/bin/python benchmarks/scene_depth_validity.py [--seeds 301 302 303] [--kinds box can toy]
        [--max-steps 800] [--downscale 2] [--out benchmarks/results_scene_depth_validity.json]

Per fresh synthetic capture (`poseprobe_ros.synth`, its default ranges, 3 keyframes, 3 held-out views; the
renderer gives each view's true camera-z depth): the scene stage trains at the ground-truth poses (development
mode, as `scene_geometry.py`), then every keyframe and held-out view is rendered at its true pose at full
resolution. Per view: the valid fraction (core/scene/depth_support.py: a second keyframe sees the surface at
that depth), and the depth error |z - z_true| / z_true (median, share under 10 %) on all pixels and on the
valid ones.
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

from poseprobe_ros.core.novel_view_eval import probe_from_world  # noqa: E402
from poseprobe_ros.core.scene.depth_support import KeyframeDepths, valid_fraction  # noqa: E402
from poseprobe_ros.core.scene.stage import SceneStageConfig, fit_scene  # noqa: E402
from poseprobe_ros.core.types import Frame  # noqa: E402
from poseprobe_ros.synth.capture import CaptureConfig, make_capture  # noqa: E402
from run_header import git_commit, run_header  # noqa: E402
from run_scene import development_poses  # noqa: E402


def depth_error(depth: np.ndarray, truth: np.ndarray) -> dict:
    """Median relative error and the share within 10 % on the pixels where both are finite (None when none)."""
    ok = np.isfinite(depth) & np.isfinite(truth) & (truth > 0)
    if not ok.any():
        return {"pixels": 0, "median_rel": None, "within_10pct": None}
    rel = np.abs(depth[ok] - truth[ok]) / truth[ok]
    return {"pixels": int(ok.sum()), "median_rel": float(np.median(rel)), "within_10pct": float(np.mean(rel < 0.1))}


def score_view(depths: KeyframeDepths, T_probe_camera: np.ndarray, view, camera) -> dict:
    """A synthetic view's depth scored raw (every pixel, as published before the check) and after the check."""
    with torch.no_grad():
        _, raw, opacity = depths.branch.render_float(T_probe_camera, camera)
    raw = raw.cpu().numpy()
    checked = depths.validate(raw, T_probe_camera, camera.K, opacity.cpu().numpy())
    truth = np.asarray(view.image.depth, np.float64)
    return {"role": view.role, "valid_fraction": valid_fraction(checked),
            "all_pixels": depth_error(raw, truth), "valid_pixels": depth_error(checked, truth)}


def run_capture(seed: int, kind: str, cfg: SceneStageConfig, log) -> dict:
    capture = make_capture(CaptureConfig(seed=seed, probe_kind=kind))
    train = capture.train
    frames = [Frame(v.stamp, v.image.rgb, v.image.mask, capture.camera) for v in train]
    poses, sim3 = development_poses([v.T_world_camera for v in train])
    torch.manual_seed(0)
    branch, metrics = fit_scene(frames, poses, cfg, log=log)
    branch.field.set_progress(1.0)
    depths = KeyframeDepths(branch)
    views = []
    for v in capture.views:
        views.append(score_view(depths, probe_from_world(sim3, v.T_world_camera), v, capture.camera))
    return {"seed": seed, "probe_kind": kind, "train_steps": metrics["train_steps"],
            "train_wall_s": metrics["train_wall_s"], "views": views}


def summary(views: list[dict]) -> dict:
    """Medians over views of the valid fraction and of each error figure."""
    def med(path: tuple[str, str]) -> float | None:
        vals = [v[path[0]][path[1]] for v in views if v[path[0]][path[1]] is not None]
        return float(np.median(vals)) if vals else None

    return {"views": len(views), "valid_fraction": float(np.median([v["valid_fraction"] for v in views])),
            **{f"{a}_{b}": med((a, b)) for a in ("all_pixels", "valid_pixels") for b in ("median_rel", "within_10pct")}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[301, 302, 303])
    ap.add_argument("--kinds", nargs="+", default=["box", "can", "toy"], help="probe kind per seed (cycled)")
    ap.add_argument("--max-steps", type=int, default=800)
    ap.add_argument("--downscale", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("results_scene_depth_validity.json"))
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    cfg = SceneStageConfig(max_steps=args.max_steps, downscale=args.downscale)
    results = {**run_header(threads=args.threads), "commit": git_commit(),
               "command": "benchmarks/scene_depth_validity.py " + " ".join(argv if argv is not None else sys.argv[1:]),
               "max_steps": args.max_steps, "downscale": args.downscale, "poses": "ground truth", "captures": []}
    for k, seed in enumerate(args.seeds):
        kind = args.kinds[k % len(args.kinds)]
        run = run_capture(seed, kind, cfg, lambda s: print(s, flush=True))
        results["captures"].append(run)
        for role in ("train", "eval"):
            s = summary([v for v in run["views"] if v["role"] == role])
            print(f"seed {seed} {kind} {role}: valid {s['valid_fraction']:.2f}, median rel error all "
                  f"{s['all_pixels_median_rel']:.3f} / valid {s['valid_pixels_median_rel'] or float('nan'):.3f}",
                  flush=True)
        all_views = [v for r in results["captures"] for v in r["views"]]
        results["summary"] = {role: summary([v for v in all_views if v["role"] == role]) for role in ("train", "eval")}
        args.out.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
