"""What a view pair's matches say about its relative pose, at each in-plane turn: how many matches there are, how many
are right (ground-truth Sampson distance < 2 px), how many one fundamental matrix and one homography explain, and
how far the essential matrix's relative rotation is from the truth, from the probe's matches alone, from all
matches of the probe's crops (the probe and the background around it) and from the whole images' matches (the
pipeline's full-image matcher, which its final bundle adjustment uses), with the median Sampson distance of the
right ones (their noise).

Usage:
    .venv/bin/python benchmarks/pair_geometry.py BAG.mcap [BAG.mcap ...] [--out benchmarks/results_pair_geometry.json]

Why: a set of matches can be wrong and self-consistent (a print repeated on two faces), and a right set on a
small probe can still leave the relative pose ill-conditioned; this separates the two. Ground truth is used only
to score. Assumes no lens distortion (the synthetic bags; DTU's images are undistorted).
"""
from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from poseprobe_ros.bagio.reader import read_capture_bag  # noqa: E402
from poseprobe_ros.core.geometry.se3 import rotation_angle_deg  # noqa: E402
from poseprobe_ros.core.config import PipelineConfig  # noqa: E402
from poseprobe_ros.core.init.matching import Matcher, fundamental_support  # noqa: E402
from poseprobe_ros.core.geometry.epipolar import sampson_px  # noqa: E402
from run_header import run_header  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def essential_rotation_error_deg(uv_a: np.ndarray, uv_b: np.ndarray, K: np.ndarray, R_true: np.ndarray) -> float | None:
    """Relative rotation error of the essential matrix (RANSAC, 1 px) of the matches; None when too few."""
    if len(uv_a) < 8:
        return None
    E, inl = cv2.findEssentialMat(uv_a, uv_b, K, cv2.RANSAC, 0.999, 1.0)
    if E is None or E.shape != (3, 3):
        return None
    _, R, _, _ = cv2.recoverPose(E, uv_a, uv_b, K, mask=inl)
    return rotation_angle_deg(R, R_true)


def _deg(region: dict) -> str:
    e = region["essential_rotation_error_deg"]
    return "-" if e is None else f"{e:.1f}"


def pair_rows(path: Path) -> list[dict]:
    bag = read_capture_bag(path)
    frames = bag.frames
    T_world = [bag.ground_truth.T_world_camera[f.stamp] for f in frames]
    matcher = Matcher(PipelineConfig().matcher)
    whole = Matcher(replace(PipelineConfig().matcher, probe_crop_px=0))  # the pipeline's full-image matcher
    rows = []
    for a, b in itertools.combinations(range(len(frames)), 2):
        fa, fb = frames[a], frames[b]
        K_a, K_b = np.asarray(fa.camera.K, float), np.asarray(fb.camera.K, float)
        R_true = (np.linalg.inv(T_world[b]) @ T_world[a])[:3, :3]  # x_b = R x_a + t
        for k in range(4):
            row = {"bag": path.name, "pair": [a, b], "turn_deg": 90 * k, "true_rotation_deg": rotation_angle_deg(np.eye(3), R_true)}
            # "scene": every match of the probe crops, background included; "full": of the whole images, as the
            # pipeline's final adjustment gets them
            for region, source in (("probe", matcher), ("scene", matcher), ("full", whole)):
                m = source.match(a, fa.rgb, fa.mask, b, fb.rgb, fb.mask, region="probe" if region == "probe" else "scene",
                                 quarter_turns=(k,))
                n = len(m)
                sampson = sampson_px(T_world[a], K_a, T_world[b], K_b, m.uv_a, m.uv_b) if n else np.zeros(0)
                right = int((sampson < 2.0).sum())
                h_support = 0
                if n >= 8:
                    H, inl = cv2.findHomography(m.uv_a, m.uv_b, cv2.RANSAC, 3.0)
                    h_support = 0 if inl is None else int(inl.sum())
                row[region] = {"matches": n, "right": right,
                               "right_median_px": float(np.median(sampson[sampson < 2.0])) if right else None,
                               "fundamental_support": fundamental_support(m.uv_a, m.uv_b, 3.0),
                               "homography_support": h_support,
                               "essential_rotation_error_deg": essential_rotation_error_deg(m.uv_a, m.uv_b, K_a, R_true)
                               if K_a.tobytes() == K_b.tobytes() else None}
            rows.append(row)
            p, s, w = row["probe"], row["scene"], row["full"]
            print(f"{path.stem} {a}-{b} ({row['true_rotation_deg']:.0f} deg apart) {90 * k:3d} deg  probe {p['matches']:4d} right {p['right']:4d} F {p['fundamental_support']:4d}"
                  f" H {p['homography_support']:4d} E-err {_deg(p):>6}  |  crops {s['matches']:4d} right {s['right']:4d}"
                  f" E-err {_deg(s):>6}  |  full {w['matches']:4d} right {w['right']:4d} E-err {_deg(w):>6}"
                  f"  right's median px: probe {p['right_median_px'] or 0:.2f} full {w['right_median_px'] or 0:.2f}", flush=True)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bags", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results_pair_geometry.json")
    args = ap.parse_args(argv)
    torch.set_flush_denormal(True)
    rows = [r for bag in args.bags for r in pair_rows(bag)]
    args.out.write_text(json.dumps({**run_header(), "rows": rows}, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
