"""`make_arm_bags`: synthetic arm-cell capture bags (eye-in-hand camera) with /arm/flange_pose and `<name>_arm.json`."""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from poseprobe_ros.core.errors import ConfigError
from poseprobe_ros.synth.arm import (ArmCell, ArmConfig, arm_cell_for_capture, arm_cell_from_bag, flange_messages,
                                     flange_records, write_arm_bag, write_arm_json)
from poseprobe_ros.synth.capture import make_capture, write_capture_bag, write_scene_json
from poseprobe_ros.synth.cli import add_scene_arguments, config_from_args, run_reporting_errors

VIEWS = (3, 8)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="make_arm_bags", description=__doc__)
    add_scene_arguments(p)
    p.set_defaults(sweep=0)
    p.add_argument("--name",
                   help="bag file stem (default synth_<kind>_arm<N>, or <source stem>_armcell with --from-bag)")
    p.add_argument("--from-bag", type=Path, metavar="BAG",
                   help="add the arm topic to this capture bag (its /ground_truth poses) instead of rendering")
    p.add_argument("--arm-rate-hz", type=float, default=0.0,
                   help="/arm/flange_pose stream rate (50-500 typical); 0 = one pose per image at its stamp")
    p.add_argument("--arm-rot-noise-deg", type=float, default=0.05, help="FK rotation noise, sigma per axis (deg)")
    p.add_argument("--arm-trans-noise-mm", type=float, default=0.5, help="FK translation noise, sigma per axis (mm)")
    p.add_argument("--base-frame", default="base_link", help="header.frame_id of /arm/flange_pose")
    p.add_argument("--arm-seed", type=int, help="seed of the base placement, hand-eye and noise (default --seed)")
    return p


def arm_config_from_args(a: argparse.Namespace) -> ArmConfig:
    return ArmConfig(seed=a.seed if a.arm_seed is None else a.arm_seed, base_frame=a.base_frame,
                     rate_hz=a.arm_rate_hz, rot_noise_deg=a.arm_rot_noise_deg, trans_noise_mm=a.arm_trans_noise_mm)


def _summary(bag: Path, cell: ArmCell, n_messages: int, arm: ArmConfig, t0: float) -> str:
    mode = f"stream {arm.rate_hz:g} Hz" if arm.rate_hz else "exact"
    reach = [np.linalg.norm(T[:3, 3]) for T in cell.T_base_flange]
    return (f"{bag}: {len(cell.stamps)} images, {n_messages} {mode} flange poses in {cell.base_frame}, "
            f"hand-eye {np.linalg.norm(cell.T_flange_camera[:3, 3]) * 100:.1f} cm, "
            f"flange {min(reach):.2f}-{max(reach):.2f} m from the base, "
            f"noise {arm.rot_noise_deg:g} deg / {arm.trans_noise_mm:g} mm, {time.perf_counter() - t0:.1f} s")


def generate_arm(a: argparse.Namespace) -> str:
    """Render (or read --from-bag) a capture, write `<out>/<name>.mcap` with the arm topic and its sidecars."""
    t0 = time.perf_counter()
    arm = arm_config_from_args(a)
    if a.from_bag is not None:
        name = a.name or f"{a.from_bag.stem}_armcell"
        cell = arm_cell_from_bag(a.from_bag, arm)
        messages = flange_messages(cell, arm)
        bag = write_arm_bag(a.from_bag, a.out / f"{name}.mcap", flange_records(messages, arm.base_frame),
                            a.compression)
        source = a.from_bag.name
    else:
        if not VIEWS[0] <= a.views <= VIEWS[1]:
            raise ConfigError(f"--views must be in [{VIEWS[0]}, {VIEWS[1]}] for an arm bag, got {a.views}")
        name = a.name or f"synth_{a.kind}_arm{a.views}"
        capture = make_capture(config_from_args(a))
        cell = arm_cell_for_capture(capture, arm)
        messages = flange_messages(cell, arm)
        bag = write_capture_bag(capture, a.out / f"{name}.mcap", a.compression,
                                extra=flange_records(messages, arm.base_frame))
        write_scene_json(capture, a.out / f"{name}.json", bag.name)
        source = bag.name
    write_arm_json(cell, arm, bag, source)
    return _summary(bag, cell, len(messages), arm, t0)


def _run(args: argparse.Namespace) -> None:
    args.out.mkdir(parents=True, exist_ok=True)
    print(generate_arm(args), flush=True)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_reporting_errors("make_arm_bags", lambda: _run(args))


if __name__ == "__main__":
    sys.exit(main())
