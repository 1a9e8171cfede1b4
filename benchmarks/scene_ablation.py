"""Ablation of the scene branch's losses (the paper's ablation table, plus this project's few-view priors).

Usage:
    .venv/bin/python benchmarks/scene_ablation.py [--bags A.mcap ...] [--steps 400] [--downscale 2]
        [--variants NAME ...] [--extra "NAME:SECTION.FIELD=VALUE,..."]

`--extra` adds a variant of its own (development runs): SceneBranchConfig fields as in run_scene's
`--set`, and `plane_sweep.FIELD=VALUE` for the stage's PlaneSweepConfig.

Each variant switches one term off (SceneLossConfig's use_* switches) and trains from scratch for the
same number of steps (not seconds: the variants' step costs differ and the box is shared) on
ground-truth training poses; held-out PSNR/SSIM without test-time refinement (it is the
scene model that is compared). Writes benchmarks/results_scene_ablation.json.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import torch  # noqa: E402

from config_overrides import apply_override  # noqa: E402
from poseprobe_ros.core.novel_view_eval import NovelViewEvalConfig  # noqa: E402
from poseprobe_ros.core.scene.branch import SceneBranchConfig  # noqa: E402
from poseprobe_ros.core.scene.plane_sweep import PlaneSweepConfig  # noqa: E402
from run_scene import run_bag  # noqa: E402
from run_header import run_header  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_BAGS = [str(ROOT.parent / "shared" / "bags" / "dtu_scan37_3view.mcap")]
VARIANTS: dict[str, list[str]] = {
    "full (defaults)": [],
    "w/o L_GeoSce": ["losses.use_geo=false"],
    "w/o L_Fea": ["losses.use_fea=false"],
    "w/o L_Dist": ["losses.use_dist=false"],
    "w/o depth prior (matches)": ["losses.use_depth=false"],
    "w/o depth prior (plane sweep)": ["losses.use_mvs_depth=false"],
    "w/o TV": ["losses.use_tv=false"],
    "w/o grid pyramid (128^3 only)": ["grid.coarse_levels=0"],
    "paper's losses only": ["losses.use_depth=false", "losses.use_mvs_depth=false", "losses.use_tv=false"],
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bags", nargs="+", default=DEFAULT_BAGS)
    ap.add_argument("--steps", type=int, default=400, help="training steps of every variant")
    ap.add_argument("--downscale", type=int, default=2)
    ap.add_argument("--variants", nargs="*", default=None, help=f"subset of: {list(VARIANTS)}")
    ap.add_argument("--extra", action="append", default=[], metavar="NAME:SECTION.FIELD=VALUE,...",
                    help="an extra variant (repeatable)")
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("results_scene_ablation.json"))
    ap.add_argument("--seed", type=int, default=0,
                    help="torch's global seed: the grids' initial values and the samples' jitter (run-to-run spread)")
    ap.add_argument("--renders", type=Path, default=Path("/tmp/poseprobe_scene_ablation"))
    args = ap.parse_args(argv)
    torch.set_num_threads(1)  # comparable step costs on a shared box
    results = {**run_header(threads=1), "seed": args.seed, "steps": args.steps,
               "downscale": args.downscale, "poses": "ground truth", "rows": []}
    variants = {name: VARIANTS[name] for name in (args.variants if args.variants is not None else VARIANTS)}
    for spec in args.extra:
        name, _, items = spec.partition(":")
        variants[name] = [i for i in items.split(",") if i]
    for bag in args.bags:
        for name, overrides in variants.items():
            # Every variant starts from the same RNG state, so that a row does not depend on which variants
            # ran before it in the same process (the table is run split over processes).
            torch.manual_seed(args.seed)
            cfg, sweep = SceneBranchConfig(n_rays=512), PlaneSweepConfig()
            for item in overrides:
                if item.startswith("plane_sweep."):
                    apply_override(sweep, item[len("plane_sweep."):])
                else:
                    apply_override(cfg, item)
            res = run_bag(bag, 0.0, args.downscale, None, args.renders / name.replace(" ", "_"),
                          NovelViewEvalConfig(test_time_steps=0), cfg, lambda s: None, max_steps=args.steps,
                          plane_sweep=sweep)
            nv = res["novel_view"]["without_refinement"]
            row = {"bag": res["bag"], "variant": name, "overrides": overrides, "steps": res["train_steps"],
                   "train_s": res["train_wall_s"], "psnr": nv["psnr"], "ssim": nv["ssim"],
                   "train_view_psnr": res["train_view_psnr"]}
            print(f"{row['bag']:24s} {name:32s} steps {row['steps']:5d}  PSNR {row['psnr']:.2f}  SSIM {row['ssim']:.3f}",
                  flush=True)
            results["rows"].append(row)
            base = res["novel_view"]["model_free_baselines"]  # the same for every variant of a bag
            results.setdefault("model_free_baselines", {})[res["bag"]] = {
                "mean_colour_psnr": base["mean_colour_psnr"], "nearest_view_psnr": base["nearest_view_psnr"]}
            args.out.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
