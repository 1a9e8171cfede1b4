"""Baseline for the object branch's poses: the same views through COLMAP (pycolmap, its own SIFT, incremental mapping), known intrinsics.

Usage:
    .venv/bin/python benchmarks/colmap_baseline.py [--bags A.mcap ...] [--out benchmarks/results_colmap.json]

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


def run_bag(path: Path) -> dict:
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
    row = {"bag": path.name, "views": len(frames), "registered": len(poses), "wall_s": wall}
    for name in ("umeyama", "pair_anchored"):
        e = None if ev is None else ev.by_alignment.get(name)
        row[f"{name}_rot_deg"] = None if e is None else e.mean_rot_deg
        row[f"{name}_trans_x100"] = None if e is None else e.mean_trans_x100
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bags", nargs="*", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results_colmap.json")
    args = ap.parse_args(argv)
    bags = args.bags or (sorted((ROOT / "bags").glob("*.mcap")) + sorted((ROOT.parent / "shared" / "bags").glob("*.mcap")))
    rows = []
    for p in bags:
        row = run_bag(p)
        rows.append(row)
        print(json.dumps(row), flush=True)
    args.out.write_text(json.dumps({"method": "COLMAP (pycolmap 4.2.1, SIFT, exhaustive, incremental)", "rows": rows},
                                   indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
