"""The results folder of the contract (section 2): poses_tum.txt, metrics.json, probe_mesh.ply, each written atomically."""
from __future__ import annotations

import dataclasses
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Callable

import numpy as np
import trimesh

from msg_conventions.tum import format_tum
from poseprobe_ros.core.evaluation import evaluate_poses
from poseprobe_ros.core.types import GroundTruth


def atomic_write(path: Path, write: Callable[[Path], None]) -> None:
    """Write through a temporary directory in the destination folder, then rename into place."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp_dir = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        tmp = tmp_dir / path.name
        write(tmp)
        os.replace(tmp, path)
    finally:
        shutil.rmtree(tmp_dir, ignore_errors=True)


def write_poses_tum(path: Path, estimates) -> int:
    """poses_tum.txt: one line per registered view, exact stamps, T_probe_camera (optical frame); returns lines written."""
    entries = [(e.stamp, e.T_probe_camera) for e in estimates if e.registered and e.T_probe_camera is not None]
    text = format_tum(entries)
    if text and not text.endswith("\n"):
        text += "\n"
    atomic_write(Path(path), lambda p: p.write_text(text))
    return len(entries)


def write_mesh_ply(path: Path, verts: np.ndarray, faces: np.ndarray) -> None:
    """probe_mesh.ply (binary PLY via trimesh), probe frame."""
    mesh = trimesh.Trimesh(vertices=np.asarray(verts, dtype=np.float64), faces=np.asarray(faces, dtype=np.int64),
                           process=False)
    atomic_write(Path(path), lambda p: mesh.export(p, file_type="ply"))


def _jsonable(obj):
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {k: _jsonable(v) for k, v in dataclasses.asdict(obj).items()}
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def metrics_dict(estimates, stage_times: dict[str, float], config=None, ground_truth: GroundTruth | None = None,
                 extra: dict | None = None, evidence: list[dict | None] | None = None) -> dict:
    """The metrics.json content: per-view registration, inliers, confidence (and, given `evidence`, what the
    confidence came from: a confidently wrong view is diagnosed from it); pose errors under both alignments when
    ground truth exists; stage wall times; the config."""
    views = [{"stamp": e.stamp.to_tum(), "registered": bool(e.registered), "reason": e.reason,
              "n_inliers": int(e.n_inliers), "confidence": float(e.confidence)} for e in estimates]
    if evidence is not None:
        for view, why in zip(views, evidence):
            view["trust"] = why
    for view, e in zip(views, estimates):
        if e.removed:  # a replaced stream keyframe: listed, not a view any more
            view["removed"] = True
    kept = [e for e in estimates if not e.removed]
    out = {"n_views": len(kept), "n_registered": sum(bool(e.registered) for e in kept), "views": views,
           "stage_times_s": {k: float(v) for k, v in stage_times.items()}}
    if ground_truth is not None and ground_truth.T_world_camera:
        ev = evaluate_poses([(e.stamp, e.T_probe_camera if e.registered else None) for e in kept], ground_truth)
        out["pose_errors"] = None if ev is None else ev.to_dict()
    if config is not None:
        out["config"] = _jsonable(config)
    if extra:
        out.update(_jsonable(extra))
    return _jsonable(out)


def write_metrics(path: Path, metrics: dict) -> None:
    """metrics.json, indented, NaN/inf written as null."""
    text = json.dumps(metrics, indent=2, sort_keys=False, allow_nan=False)
    atomic_write(Path(path), lambda p: p.write_text(text + "\n"))


def add_metrics_section(path: Path, name: str, section: dict, stage_s: float | None = None) -> None:
    """Add (or replace) a top-level section of an existing metrics.json, and its stage wall time."""
    data = json.loads(Path(path).read_text())
    data[name] = section
    if stage_s is not None:
        data.setdefault("stage_times_s", {})[name] = float(stage_s)
    write_metrics(Path(path), _jsonable(data))


def write_results(out_dir, pipeline, ground_truth: GroundTruth | None = None, extra: dict | None = None,
                  mesh_resolution: int = 96) -> dict[str, Path]:
    """poses_tum.txt, metrics.json and probe_mesh.ply of a PoseProbePipeline into out_dir; returns the paths."""
    out = Path(out_dir)
    paths = {"poses": out / "poses_tum.txt", "metrics": out / "metrics.json", "mesh": out / "probe_mesh.ply"}
    estimates = pipeline.estimates()
    write_poses_tum(paths["poses"], estimates)
    verts, faces = pipeline.probe_mesh(mesh_resolution)
    write_mesh_ply(paths["mesh"], verts, faces)
    extra = dict(extra or {})
    extra.setdefault("probe_half_extents", pipeline.half_extents)
    write_metrics(paths["metrics"], metrics_dict(estimates, pipeline.stage_times(), pipeline.config, ground_truth, extra,
                                                 pipeline.trust_evidence()))
    return paths
