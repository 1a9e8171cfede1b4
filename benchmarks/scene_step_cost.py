"""Cost of one scene-training step (ms), the real `train_scene` path, one fresh process per variant.

Each variant trains the scene branch on a bag's keyframes at their ground-truth poses for `--steps` steps (no
matches, no plane sweep: the step's fixed cost is what is timed) and reports the mean step time after the
first `--skip` steps. Variants: the glibc allocator as training sets it (`core/malloc.py`) or left at its
defaults, and any `--set SECTION.FIELD=VALUE` list of the scene config.

Usage: .venv/bin/python benchmarks/scene_step_cost.py [--bag BAG] [--steps 400] [--skip 280] [--out FILE]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

DEFAULT_BAG = str(HERE.parents[1] / "shared" / "bags" / "dtu_scan37_3view.mcap")
VARIANTS = {
    "defaults": {"allocator": True, "set": []},
    "glibc allocator defaults": {"allocator": False, "set": []},
    "colour at every sample": {"allocator": True, "set": ["sampling.color_weight_threshold=0"]},
}


def time_steps(bag_path: str, steps: int, skip: int, allocator: bool, overrides: list[str]) -> dict:
    """In this process: mean ms per step of train_scene over steps skip..steps."""
    import time

    import torch

    from config_overrides import apply_override
    from poseprobe_ros.bagio.reader import read_capture_bag
    from poseprobe_ros.core.scene import train
    from poseprobe_ros.core.scene.stage import SceneStageConfig
    from run_scene import development_poses

    torch.set_num_threads(1)
    if not allocator:
        train.keep_freed_memory = lambda: False  # the ablation: glibc as the process found it
    bag = read_capture_bag(bag_path)
    frames = bag.frames[:3]
    poses, _ = development_poses([bag.ground_truth.T_world_camera[f.stamp] for f in frames])
    config = SceneStageConfig().branch
    for item in overrides:
        apply_override(config, item)
    stamps: list[float] = []
    _, stats = train.train_scene(frames, poses, config, max_steps=steps,
                                 log=lambda _m: stamps.append(time.perf_counter()), log_every=1)
    per_step = (stamps[-1] - stamps[skip - 1]) / (len(stamps) - skip)
    return {"ms_per_step": 1e3 * per_step, "steps": stats.steps}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bag", default=DEFAULT_BAG)
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--skip", type=int, default=280,
                        help="steps left out of the mean: warm-up, and the c2f window (0.4-0.7) still opening the finest level")
    parser.add_argument("--variants", nargs="*", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--out", default=str(HERE / "results_scene_step_cost.json"))
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child is not None:  # one variant, in a fresh process
        v = VARIANTS[args.child]
        print(json.dumps(time_steps(args.bag, args.steps, args.skip, v["allocator"], v["set"])))
        return 0
    from run_header import run_header

    results = {**run_header(threads=1, load=True), "bag": Path(args.bag).name, "steps": args.steps,
               "skip": args.skip, "variants": {}}
    for name in args.variants:
        out = subprocess.run([sys.executable, __file__, "--bag", args.bag, "--steps", str(args.steps),
                              "--skip", str(args.skip), "--child", name],
                             check=True, capture_output=True, text=True)
        results["variants"][name] = json.loads(out.stdout.strip().splitlines()[-1])
        print(f"{name}: {results['variants'][name]['ms_per_step']:.0f} ms/step", flush=True)
    Path(args.out).write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
