"""What the scene benchmarks on estimated poses share: the pose pipeline's registered keyframes, one log line."""
from __future__ import annotations

import numpy as np

from poseprobe_ros.bagio.reader import read_capture_bag
from poseprobe_ros.core.pipeline import estimate_capture


def registered_keyframes(bag_path: str):
    """(bag, pipeline run, registered frames, their T_probe_camera) of `estimate_capture` on the bag."""
    bag = read_capture_bag(bag_path)
    run = estimate_capture(bag.frames)
    registered = [(f, e.T_probe_camera) for f, e in zip(bag.frames, run.estimates) if e.registered]
    return bag, run, [f for f, _ in registered], [np.asarray(T) for _, T in registered]


def held_out_line(bag_name: str, label: str, held_out: dict) -> str:
    """'<bag> <label>: held-out PSNR <without> / <with>, SSIM <with>' of a summary's "held_out"."""
    return (f"{bag_name} {label}: held-out PSNR {held_out['without_refinement']['psnr']:.2f} / "
            f"{held_out['with_refinement']['psnr']:.2f}, SSIM {held_out['with_refinement']['ssim']:.3f}")
