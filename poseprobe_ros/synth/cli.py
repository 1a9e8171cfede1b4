"""`make_synthetic_bags`: render synthetic tabletop captures and write capture bags + scene JSON."""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from poseprobe_ros.core.errors import PoseProbeError
from poseprobe_ros.synth.capture import CaptureConfig, SynthCapture, make_capture, write_capture_bag, write_scene_json
from poseprobe_ros.synth.render import RenderConfig
from poseprobe_ros.synth.scene import PROBE_KINDS, SceneConfig
from poseprobe_ros.synth.views import ViewConfig

# The bags committed in bags/ (`--preset NAME` or `--all` regenerates them bit for bit).
PRESETS: dict[str, dict] = {
    "synth_can_3view": dict(kind="can", views=3, seed=11, n_eval=3),
    "synth_can_6view": dict(kind="can", views=6, seed=12, n_eval=5),
    "synth_toy_3view": dict(kind="toy", views=3, seed=21, n_eval=3),
    "synth_box_sweep": dict(kind="box", sweep=40, seed=31, n_eval=3, width=400, height=300),
}


def add_scene_arguments(p: argparse.ArgumentParser) -> None:
    """The scene and camera flags (shared with `make_arm_bags`)."""
    p.add_argument("--out", type=Path, default=Path("bags"), help="output folder (default: bags/)")
    p.add_argument("--kind", choices=PROBE_KINDS, default="box", help="probe shape")
    p.add_argument("--views", type=int, default=3, help="training views of a views bag")
    p.add_argument("--eval", dest="n_eval", type=int, default=3, help="held-out /eval views (0 = none)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--width", type=int, default=480)
    p.add_argument("--height", type=int, default=360)
    p.add_argument("--distortion", action="store_true", help="random non-zero plumb_bob distortion")
    p.add_argument("--baseline", type=float, nargs=2, default=(25.0, 60.0), metavar=("LO", "HI"),
                   help="range of the angle between consecutive training views (deg)")
    p.add_argument("--elevation", type=float, nargs=2, default=(35.0, 70.0), metavar=("LO", "HI"),
                   help="range of the camera elevation above the table (deg)")
    p.add_argument("--distractors", type=int, nargs=2, default=(2, 4), metavar=("LO", "HI"))
    p.add_argument("--no-shadows", action="store_true")
    p.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="make_synthetic_bags", description=__doc__)
    add_scene_arguments(p)
    p.add_argument("--sweep", type=int, default=0, metavar="N", help="write a sweep bag of N frames instead")
    p.add_argument("--name", help="bag file stem (default synth_<kind>_<N>view / synth_<kind>_sweep)")
    p.add_argument("--contact", action="store_true", help="also write <name>_contact.jpg (thumbnails)")
    p.add_argument("--preset", choices=sorted(PRESETS), help="one of the committed bags (overrides the scene flags)")
    p.add_argument("--all", action="store_true", help="regenerate every committed bag into --out")
    return p


def config_from_args(a: argparse.Namespace) -> CaptureConfig:
    return CaptureConfig(
        seed=a.seed, probe_kind=a.kind, mode="sweep" if a.sweep else "views", n_views=a.views,
        sweep_frames=a.sweep or 40, n_eval=a.n_eval,
        scene=SceneConfig(probe_kind=a.kind, n_distractors=tuple(a.distractors)),
        views=ViewConfig(width=a.width, height=a.height, distortion=a.distortion,
                         baseline_deg=tuple(a.baseline), elevation_deg=tuple(a.elevation)),
        render=RenderConfig(shadows=not a.no_shadows),
    )


def contact_sheet(capture: SynthCapture, thumb_w: int = 200) -> np.ndarray:
    """Rows of thumbnails (BGR uint8): training images, their masks, eval images."""
    h = int(round(thumb_w * capture.camera.height / capture.camera.width))

    def row(images: list[np.ndarray]) -> np.ndarray:
        return np.concatenate([cv2.resize(im, (thumb_w, h), interpolation=cv2.INTER_AREA) for im in images], axis=1)

    train = capture.train[:: max(1, len(capture.train) // 8)][:8]
    rows = [row([v.image.rgb for v in train]), row([np.repeat(v.image.mask[:, :, None] * 255, 3, 2).astype(np.uint8) for v in train])]
    if capture.eval:
        rows.append(row([v.image.rgb for v in capture.eval]))
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0)), constant_values=40) for r in rows]
    return cv2.cvtColor(np.concatenate(rows, axis=0), cv2.COLOR_RGB2BGR)


def generate(config: CaptureConfig, out: Path, name: str, compression: str = "zstd", contact: bool = False) -> str:
    """Render, write `<out>/<name>.mcap` and `<out>/<name>.json`; returns a one-line summary."""
    t0 = time.perf_counter()
    capture = make_capture(config)
    bag = write_capture_bag(capture, out / f"{name}.mcap", compression=compression)
    write_scene_json(capture, out / f"{name}.json", bag.name)
    if contact:
        cv2.imwrite(str(out / f"{name}_contact.jpg"), contact_sheet(capture), [cv2.IMWRITE_JPEG_QUALITY, 88])
    per_view = np.mean([v.render_s for v in capture.views])
    base = ", ".join(f"{b:.1f}" for b in capture.baselines_deg()) if config.mode == "views" else "sweep"
    return (f"{bag}: {len(capture.train)} train + {len(capture.eval)} eval views, probe {config.probe_kind} "
            f"{np.round(capture.scene.probe_size_m, 3).tolist()} m, baselines [{base}] deg, "
            f"{bag.stat().st_size / 1e6:.2f} MB, {per_view:.2f} s/view, {time.perf_counter() - t0:.1f} s total")


def _preset_args(parser: argparse.ArgumentParser, name: str, out: Path) -> argparse.Namespace:
    p = PRESETS[name]
    argv = ["--out", str(out), "--kind", p["kind"], "--seed", str(p["seed"]), "--eval", str(p["n_eval"]),
            "--width", str(p.get("width", 480)), "--height", str(p.get("height", 360))]
    argv += ["--sweep", str(p["sweep"])] if "sweep" in p else ["--views", str(p["views"])]
    return parser.parse_args(argv)


def run_reporting_errors(prog: str, job: Callable[[], None]) -> int:
    """Run a CLI's job: 0, or 1 with the PoseProbeError as one line on stderr (bad input is said, not raised)."""
    try:
        job()
    except PoseProbeError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 1
    return 0


def _run(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    args.out.mkdir(parents=True, exist_ok=True)
    jobs: list[tuple[str, argparse.Namespace]]
    if args.all or args.preset:
        names = sorted(PRESETS) if args.all else [args.preset]
        jobs = [(n, _preset_args(parser, n, args.out)) for n in names]
    else:
        default = f"synth_{args.kind}_sweep" if args.sweep else f"synth_{args.kind}_{args.views}view"
        jobs = [(args.name or default, args)]
    for name, a in jobs:
        print(generate(config_from_args(a), args.out, name, args.compression, args.contact), flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return run_reporting_errors("make_synthetic_bags", lambda: _run(parser, args))


if __name__ == "__main__":
    sys.exit(main())
