"""Where the held-out views' error is: a check of the evaluation poses, and the error's concentration in the renders.

Usage:
    .venv/bin/python benchmarks/heldout_errors.py --bag BAG.mcap --renders DIR [--out results_heldout_errors.json]

DIR is the `renders/` folder of a ground-truth-pose run of `benchmarks/run_scene.py` on that bag
(`<--renders>/<bag stem>/renders`).

1. Evaluation poses. Each keyframe's plane-sweep depths (the stage's own, ground-truth poses) are warped into
   every held-out view through its ground-truth pose and intrinsics, and the mean absolute colour difference is
   compared with the same warp shifted by 4 px. If the held-out poses or intrinsics were off, the unshifted
   warp would be no better than the shifted one.
2. Concentration. Per held-out render: the share of pixels whose grey level is off by more than 0.4 (colour at
   the wrong place: white table against black background, silhouettes), the share of the squared error they
   carry, and the PSNR of the other pixels.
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

import cv2  # noqa: E402

from poseprobe_ros.bagio.reader import read_capture_bag  # noqa: E402
from poseprobe_ros.core.geometry.camera import undistort_image  # noqa: E402
from poseprobe_ros.core.scene.stage import SceneStageConfig, keyframe_depth_priors, stage_matches  # noqa: E402
from run_header import run_header  # noqa: E402

GROSS_LUMA = 0.4
SHIFT_PX = 4


def splat(src: np.ndarray, K_src: np.ndarray, T_src: np.ndarray, depth: np.ndarray, K_dst: np.ndarray,
          T_dst: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """src's colours [N,3] at its pixels with a depth, and their nearest pixels (u [N], v [N]) in the other view."""
    v, u = np.nonzero(depth > 0)
    X = np.linalg.inv(K_src) @ np.stack([u, v, np.ones_like(u)]).astype(np.float64) * depth[v, u]
    T = np.linalg.inv(T_dst) @ T_src
    p = K_dst @ (T[:3, :3] @ X + T[:3, 3:4])
    in_front = p[2] > 0
    uv = np.round(p[:2, in_front] / p[2, in_front]).astype(int)
    return src[v[in_front], u[in_front]].astype(np.float64), uv[0], uv[1]


def splat_mae(colours: np.ndarray, uu: np.ndarray, vv: np.ndarray, dst: np.ndarray,
              shift: tuple[int, int] = (0, 0)) -> tuple[float, int]:
    """Mean |colour difference| (0-1) of splatted colours against dst, pixels moved by `shift`, and their count."""
    uu, vv = uu + shift[0], vv + shift[1]
    ok = (uu >= 0) & (uu < dst.shape[1]) & (vv >= 0) & (vv < dst.shape[0])
    diff = np.abs(colours[ok] - dst[vv[ok], uu[ok]].astype(np.float64)) / 255.0
    return float(diff.mean()) if ok.any() else float("nan"), int(ok.sum())


def error_concentration(render: np.ndarray, reference: np.ndarray) -> dict:
    """PSNR, share of grossly wrong pixels, their share of the squared error, PSNR of the rest (images 0-1)."""
    se = ((render - reference) ** 2).mean(-1)
    gross = np.abs(render.mean(-1) - reference.mean(-1)) > GROSS_LUMA
    rest = se[~gross]
    return {"psnr": float(-10 * np.log10(se.mean())), "gross_pixels": float(gross.mean()),
            "gross_share_of_squared_error": float(se[gross].sum() / se.sum()),
            "psnr_without_gross": float(-10 * np.log10(rest.mean())) if rest.size else None}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bag", required=True)
    ap.add_argument("--renders", type=Path, required=True)
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("results_heldout_errors.json"))
    args = ap.parse_args(argv)
    bag = read_capture_bag(args.bag)
    frames, gt = bag.frames, bag.ground_truth
    poses = [gt.T_world_camera[f.stamp] for f in frames]
    stage = SceneStageConfig()  # the stage's own matches and sweep, as at full resolution
    matches, _ = stage_matches(frames, poses, stage)
    priors, note = keyframe_depth_priors(frames, poses, matches, stage.plane_sweep)
    print(note, flush=True)
    keyframes = [undistort_image(f.rgb, f.camera)[..., :3] for f in frames]
    rows = []
    for k, ev in enumerate(gt.eval_views):
        reference = undistort_image(ev.rgb, ev.camera)[..., :3]
        row: dict = {"stamp": str(ev.stamp), "warps": []}
        for i, f in enumerate(frames):
            splatted = splat(keyframes[i], np.asarray(f.camera.K), poses[i], priors[i], np.asarray(ev.camera.K),
                             ev.T_world_camera)
            mae, n = splat_mae(*splatted, reference)
            shifted = [splat_mae(*splatted, reference, shift=s)[0]
                       for s in ((SHIFT_PX, 0), (-SHIFT_PX, 0), (0, SHIFT_PX), (0, -SHIFT_PX))]
            row["warps"].append({"keyframe": i, "pixels": n, "mae": mae, f"mae_shifted_{SHIFT_PX}px": float(np.mean(shifted))})
        found = sorted(args.renders.glob(f"eval_{k:02d}_*_rgb.png"))
        if found:
            render = cv2.imread(str(found[0]), cv2.IMREAD_COLOR)[..., ::-1].astype(np.float64) / 255.0
            row["render"] = error_concentration(render, reference.astype(np.float64) / 255.0)
        best = min(row["warps"], key=lambda w: w["mae"])
        line = f"eval {k}: warp from keyframe {best['keyframe']}: MAE {best['mae']:.3f} ({best[f'mae_shifted_{SHIFT_PX}px']:.3f} shifted)"
        if "render" in row:
            r = row["render"]
            line += (f"; render {r['psnr']:.2f} dB, {100 * r['gross_pixels']:.1f} % of the pixels carry "
                     f"{100 * r['gross_share_of_squared_error']:.0f} % of the squared error, rest {r['psnr_without_gross']:.2f} dB")
        print(line, flush=True)
        rows.append(row)
    result = {**run_header(), "bag": Path(args.bag).name, "renders": str(args.renders), "sweep": note,
              "gross_luma": GROSS_LUMA, "views": rows}
    existing = json.loads(args.out.read_text()) if args.out.exists() else {}
    existing[Path(args.bag).stem] = result
    args.out.write_text(json.dumps(existing, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
