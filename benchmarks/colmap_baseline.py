"""Baseline for the object branch's poses: the same views through COLMAP (pycolmap incremental mapping, known intrinsics), with its own SIFT or with our matches.

Usage:
    .venv/bin/python benchmarks/colmap_baseline.py [--bags A.mcap ...] [--features sift|ours|both] [--out benchmarks/results_colmap.json]

"ours": the matches our pipeline uses (ALIKED + LightGlue, core/init/matching.py), every pair, both
the probe-crop matches and the full-image ones, written into COLMAP's database in place of its SIFT
matches; COLMAP then verifies them geometrically and maps as usual.

Needs `pycolmap==4.2.1` in .venv (not in requirements.txt). cv2 is imported BEFORE pycolmap
(the other order made cv2.imwrite of a PNG crash here).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import cv2  # noqa: F401  (must precede pycolmap)
import numpy as np

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from poseprobe_ros.bagio.reader import read_capture_bag  # noqa: E402
from poseprobe_ros.core.evaluation import evaluate_poses  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _T_world_camera(image) -> np.ndarray:
    cfw = image.cam_from_world() if callable(image.cam_from_world) else image.cam_from_world
    M = np.eye(4)
    M[:3, :4] = cfw.matrix()
    return np.linalg.inv(M)


def _our_matches(frames) -> tuple[list[np.ndarray], dict[tuple[int, int], np.ndarray]]:
    """Per image the keypoints [N,2] (pixel centres at integers) of all our matches, and per pair the index pairs."""
    from poseprobe_ros.core.config import PipelineConfig
    from poseprobe_ros.core.init.matching import Matcher

    cfg = PipelineConfig().matcher
    matchers = {"probe": Matcher(cfg), "scene": Matcher(replace(cfg, probe_crop_px=0))}
    keypoints: list[dict[tuple[float, float], int]] = [dict() for _ in frames]
    pairs: dict[tuple[int, int], list[tuple[int, int]]] = {}

    def index(k: int, uv: np.ndarray) -> int:
        key = (round(float(uv[0]), 3), round(float(uv[1]), 3))
        return keypoints[k].setdefault(key, len(keypoints[k]))

    for region, matcher in matchers.items():
        for a in range(len(frames)):
            for b in range(a + 1, len(frames)):
                fa, fb = frames[a], frames[b]
                m = matcher.match(a, fa.rgb, fa.mask, b, fb.rgb, fb.mask, region=region)
                ids = pairs.setdefault((a, b), [])
                ids += [(index(a, ua), index(b, ub)) for ua, ub in zip(m.uv_a, m.uv_b)]
    kps = [np.array(sorted(d, key=d.get), dtype=np.float64).reshape(-1, 2) for d in keypoints]
    return kps, {ab: np.unique(np.array(v, dtype=np.uint32).reshape(-1, 2), axis=0) for ab, v in pairs.items()}


def _write_our_matches(pycolmap, db_path: Path, names: list[str], frames, tmp: Path) -> None:
    """Replace COLMAP's SIFT keypoints and matches in the database by ours (COLMAP's keypoints are
    pixel-corner based: +0.5), then run its geometric verification on every pair."""
    kps, pairs = _our_matches(frames)
    db = pycolmap.Database.open(str(db_path)) if hasattr(pycolmap.Database, "open") else pycolmap.Database(str(db_path))
    images = {img.name: img.image_id for img in db.read_all_images()}
    db.clear_keypoints()
    db.clear_descriptors()
    db.clear_matches()
    db.clear_two_view_geometries()
    for k, name in enumerate(names):
        db.write_keypoints(images[name], (kps[k] + 0.5).astype(np.float32))
    for (a, b), ids in pairs.items():
        db.write_matches(images[names[a]], images[names[b]], ids)
    db.close()
    pairs_txt = tmp / "pairs.txt"
    pairs_txt.write_text("".join(f"{names[a]} {names[b]}\n" for a, b in pairs))
    pycolmap.verify_matches(db_path, pairs_txt)


def run_bag(path: Path, features: str = "sift") -> dict:
    import pycolmap

    bag = read_capture_bag(path)
    frames = bag.frames
    if len(frames) > 6:
        return {"bag": path.name, "skipped": f"sweep bag with {len(frames)} frames"}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        img_dir = tmp / "images"
        img_dir.mkdir()
        names = []
        for k, f in enumerate(frames):
            name = f"{k:02d}.png"
            cv2.imwrite(str(img_dir / name), cv2.cvtColor(f.rgb, cv2.COLOR_RGB2BGR))
            names.append(name)
        K = frames[0].camera.K
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = "PINHOLE"
        reader.camera_params = ",".join(str(v) for v in (K[0, 0], K[1, 1], K[0, 2], K[1, 2]))
        db = tmp / "db.db"
        pycolmap.extract_features(db, img_dir, camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader,
                                  device=pycolmap.Device.cpu)
        if features == "ours":
            _write_our_matches(pycolmap, db, names, frames, tmp)
        else:
            pycolmap.match_exhaustive(db, device=pycolmap.Device.cpu)
        opts = pycolmap.IncrementalPipelineOptions()
        opts.ba_refine_focal_length = False
        opts.ba_refine_principal_point = False
        opts.ba_refine_extra_params = False
        recs = pycolmap.incremental_mapping(db, img_dir, tmp / "sparse", options=opts)
        best = max(recs.values(), key=lambda r: r.num_reg_images(), default=None)
        poses = {}
        if best is not None:
            for img in best.images.values():
                poses[names.index(img.name)] = _T_world_camera(img)
    wall = time.perf_counter() - t0
    ests = [(f.stamp, poses.get(k)) for k, f in enumerate(frames)]
    ev = evaluate_poses(ests, bag.ground_truth) if len(poses) >= 2 else None
    row = {"bag": path.name, "features": features, "views": len(frames), "registered": len(poses), "wall_s": wall}
    for name in ("umeyama", "pair_anchored"):
        e = None if ev is None else ev.by_alignment.get(name)
        row[f"{name}_rot_deg"] = None if e is None else e.mean_rot_deg
        row[f"{name}_trans_x100"] = None if e is None else e.mean_trans_x100
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bags", nargs="*", type=Path, default=None)
    ap.add_argument("--features", choices=("sift", "ours", "both"), default="both")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results_colmap.json")
    args = ap.parse_args(argv)
    kinds = ("sift", "ours") if args.features == "both" else (args.features,)
    bags = args.bags or (sorted((ROOT / "bags").glob("*.mcap")) + sorted((ROOT.parent / "shared" / "bags").glob("*.mcap")))
    rows = []
    for p in bags:
        for kind in kinds:
            row = run_bag(p, kind)
            rows.append(row)
            print(json.dumps(row), flush=True)
    args.out.write_text(json.dumps({"method": "COLMAP (pycolmap 4.2.1, incremental mapping; features 'sift': its own "
                                              "SIFT + exhaustive matching, 'ours': our ALIKED + LightGlue matches)",
                                    "rows": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
