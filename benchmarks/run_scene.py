"""Benchmark of the scene branch (subsec:stage_1): train within a budget, PSNR/SSIM on held-out views with/without test-time pose refinement.

Usage:
    .venv/bin/python benchmarks/run_scene.py [--bags A.mcap B.mcap] [--budget-s 600] [--poses-tum DIR_OR_FILE ...]

Without --poses-tum the TRAINING POSES ARE GROUND TRUTH (development mode; the JSON says so).
With estimated poses (poses_tum.txt, T_probe_camera per keyframe) the held-out poses are
mapped into the estimated frame by the Sim(3) between estimated and ground-truth training poses.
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
from poseprobe_ros.core.geometry.quaternion import pose_to_matrix  # noqa: E402
from poseprobe_ros.core.novel_view_eval import (  # noqa: E402
    NovelViewEvalConfig, align_training_poses, identity_sim3, probe_from_world)
from poseprobe_ros.core.scene.branch import SceneBranchConfig  # noqa: E402
from poseprobe_ros.core.scene.plane_sweep import PlaneSweepConfig  # noqa: E402
from poseprobe_ros.core.scene.stage import SceneStageConfig, run_scene_stage  # noqa: E402
from config_overrides import apply_override  # noqa: E402
from run_header import run_header  # noqa: E402

DEFAULT_BAGS = [str(Path(__file__).resolve().parents[2] / "shared" / "bags" / b) for b in ("dtu_scan37_3view.mcap", "synth_box_3view.mcap")]


def look_at_point(T_world_camera_list: list[np.ndarray]) -> np.ndarray:
    """Least-squares point closest to all optical axes (the common fixation point), world frame."""
    A, b = np.zeros((3, 3)), np.zeros(3)
    for T in T_world_camera_list:
        c, z = T[:3, 3], T[:3, 2]
        P = np.eye(3) - np.outer(z, z)
        A += P
        b += P @ c
    return np.linalg.solve(A, b)


def development_poses(T_world_camera_list: list[np.ndarray]) -> tuple[list[np.ndarray], Sim3]:
    """Development mode: ground-truth poses re-centred at the cameras' fixation point (it stands in for the
    probe frame, whose origin is the probe centre). Returns the poses and the world -> that frame Sim(3)."""
    sim3 = identity_sim3(look_at_point(T_world_camera_list))
    return [probe_from_world(sim3, T) for T in T_world_camera_list], sim3


def read_tum(path: Path) -> dict[str, np.ndarray]:
    """{stamp string: T_probe_camera} from a poses_tum.txt."""
    poses = {}
    for line in path.read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        stamp, *vals = line.split()
        tx, ty, tz, qx, qy, qz, qw = map(float, vals)
        poses[stamp] = pose_to_matrix(np.array([tx, ty, tz]), np.array([qx, qy, qz, qw]))
    return poses


def run_bag(bag_path: str, budget_s: float, downscale: int, poses_tum: Path | None, out_root: Path,
            eval_cfg: NovelViewEvalConfig, config: SceneBranchConfig, log, max_steps: int | None = None,
            pose_lr: float = SceneStageConfig.pose_lr, refine_poses: bool | None = None,
            plane_sweep: PlaneSweepConfig | None = None) -> dict:
    bag = read_capture_bag(bag_path)
    frames = bag.frames
    gt = bag.ground_truth
    gt_train = [gt.T_world_camera[f.stamp] for f in frames]
    if poses_tum is None:
        poses, sim3 = development_poses(gt_train)
        pose_source = "GROUND TRUTH training poses (development mode)"
    else:
        est = read_tum(poses_tum)
        poses = [est[f.stamp.to_tum()] for f in frames]
        sim3 = align_training_poses(poses, gt_train)
        pose_source = f"estimated poses from {poses_tum}"
    log(f"{Path(bag_path).name}: {pose_source}")
    # Ground-truth poses are never refined (the held-out views are placed by the identity Sim(3) then).
    refine = poses_tum is not None and (SceneStageConfig.refine_poses if refine_poses is None else refine_poses)
    stage_cfg = SceneStageConfig(budget_s=budget_s, downscale=downscale, branch=config, evaluation=eval_cfg,
                                 refine_poses=refine, pose_lr=pose_lr, max_steps=max_steps,
                                 plane_sweep=plane_sweep or PlaneSweepConfig())
    metrics, _ = run_scene_stage(bag.frames, poses, out_root / Path(bag_path).stem, stage_cfg, ground_truth=gt,
                                 sim3=sim3, log=log)
    return {
        "bag": Path(bag_path).name,
        "pose_source": pose_source,
        "matches": metrics["matches"],
        "resolution": metrics["resolution"],
        "n_train_views": len(frames),
        "n_eval_views": len(gt.eval_views),
        "budget_s": budget_s,
        "train_wall_s": metrics["train_wall_s"],
        "train_steps": metrics["train_steps"],
        "ms_per_step": metrics["ms_per_step"],
        "config": {"n_rays": config.n_rays, "view_dependent": config.grid.view_dependent,
                   "weights": {k: getattr(config.losses, k) for k in ("geo_weight", "fea_weight", "dist_weight",
                                                                      "depth_weight", "mvs_depth_weight",
                                                                      "tv_weight", "tv_feature_weight")}, "n_samples": config.sampling.n_samples,
                   "representation": config.representation,
                   "mlp": f"{config.field.depth}x{config.field.width}", "grid_resolution": config.grid.resolution,
                   "grid_coarse_levels": config.grid.coarse_levels, "tv_points": config.losses.tv_points,
                   "c2f": [config.field.c2f_start, config.field.c2f_end],
                   "losses": {k[4:]: v for k, v in vars(config.losses).items() if k.startswith("use_")},
                   "total_steps": metrics["train_steps"]},
        "final_losses": metrics["final_losses"],
        "poses_refined": metrics["poses_refined"],
        "pose_error": metrics.get("pose_error"),
        "train_view_psnr": metrics["train_view_psnr"],
        "novel_view": metrics["novel_view"],
    }


def scene_config(args) -> SceneBranchConfig:
    cfg = SceneBranchConfig(n_rays=args.n_rays, representation=args.representation)
    cfg.grid.resolution = args.grid_resolution
    cfg.losses.use_geo, cfg.losses.use_fea, cfg.losses.use_dist = not args.no_geo, not args.no_fea, not args.no_dist
    for item in args.set:
        apply_override(cfg, item)
    if args.c2f is not None:
        cfg.field.c2f_start, cfg.field.c2f_end = args.c2f
        cfg.grid.c2f_start, cfg.grid.c2f_end = args.c2f
    return cfg


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bags", nargs="+", default=DEFAULT_BAGS)
    parser.add_argument("--budget-s", type=float, default=600.0, help="training wall-clock budget per bag")
    parser.add_argument("--downscale", type=int, default=1)
    parser.add_argument("--poses-tum", nargs="*", default=None, help="one poses_tum.txt per bag (estimated poses)")
    parser.add_argument("--test-time-steps", type=int, default=NovelViewEvalConfig.test_time_steps)
    parser.add_argument("--threads", type=int, default=0,
                        help="torch threads; 0: 1 when the machine is busier than its cores (OpenMP stalls), else torch's default")
    parser.add_argument("--n-rays", type=int, default=512, help="rays per step (paper 1024; CPU budget)")
    parser.add_argument("--c2f", type=float, nargs=2, default=None, metavar=("START", "END"),
                        help="c2f window as training fractions (default: the paper's 0.4 0.7)")
    parser.add_argument("--representation", choices=("mlp", "grid"), default="grid")
    parser.add_argument("--grid-resolution", type=int, default=128)
    for term in ("geo", "fea", "dist"):
        parser.add_argument(f"--no-{term}", action="store_true", help=f"ablation: switch L_{term} off")
    parser.add_argument("--max-steps", type=int, default=None,
                        help="train this many steps instead of filling the budget (reproducible on a shared box)")
    parser.add_argument("--pose-lr", type=float, default=SceneStageConfig.pose_lr)
    parser.add_argument("--refine-poses", choices=("default", "on", "off"), default="default",
                        help="joint pose refinement of estimated poses (ground-truth poses are never refined)")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                        help="override a SceneBranchConfig field, e.g. grid.view_dependent=false (repeatable)")
    parser.add_argument("--out", default=str(Path(__file__).with_name("results_scene.json")))
    parser.add_argument("--renders", default=str(Path(__file__).with_name("out_scene")))
    args = parser.parse_args(argv)
    torch.manual_seed(0)
    threads = args.threads or (1 if os.getloadavg()[0] > (os.cpu_count() or 1) else torch.get_num_threads())
    torch.set_num_threads(threads)
    eval_cfg = NovelViewEvalConfig(test_time_steps=args.test_time_steps)
    results = {**run_header(threads=threads, load=True),
               "overrides": args.set, "max_steps": args.max_steps, "runs": []}
    for k, bag in enumerate(args.bags):
        tum = Path(args.poses_tum[k]) if args.poses_tum else None
        if tum is not None and tum.is_dir():
            tum = tum / "poses_tum.txt"
        res = run_bag(bag, args.budget_s, args.downscale, tum, Path(args.renders), eval_cfg,
                      scene_config(args), lambda s: print(s, flush=True), max_steps=args.max_steps,
                      pose_lr=args.pose_lr, refine_poses={"default": None, "on": True, "off": False}[args.refine_poses])
        nv = res["novel_view"]
        print(f"{res['bag']}: PSNR {nv['without_refinement']['psnr']:.2f} / {nv['with_refinement']['psnr']:.2f} "
              f"(without/with test-time refinement), SSIM {nv['without_refinement']['ssim']:.3f} / "
              f"{nv['with_refinement']['ssim']:.3f}", flush=True)
        results["runs"].append(res)
        Path(args.out).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
