"""Per-view trust benchmark: scenes wider than the generator's defaults, each view scored right, wrong or refused.

Usage:
    .venv/bin/python benchmarks/trust_scenes.py [--seeds 1000-1019] [--views 3] [--work-dir DIR]
        [--set SECTION.FIELD=VALUE ...] [--out benchmarks/results_trust_dev.json]

Every seed draws its own scene variant (`wide_capture_config`): probe shape and texture (plain low-texture
probes included), table and wall patterns (repetitive ones included), camera elevation 10-70 deg, baselines
20-70 deg, roll up to 10 deg, probe size in the frame, lens distortion (|k1| <= 0.1). A view is "right" when its
rotation is within 2 deg of the truth under the rotation alignment most views agree with (a wrong view cannot
drag the right ones with it), "wrong" when registered and further off, "refused" when not registered, "alone"
when it is the only registered view of its scene (nothing to score it against).
Ground truth is read only to score the views after estimation. The development seeds (1000-...) are the ones
looked at; the held-back seeds (5000-...) are only scored.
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

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from poseprobe_ros.bagio.reader import read_capture_bag  # noqa: E402
from poseprobe_ros.core.config import PipelineConfig  # noqa: E402
from poseprobe_ros.core.geometry.se3 import rotation_angle_deg  # noqa: E402
from poseprobe_ros.core.pipeline import estimate_capture  # noqa: E402
from poseprobe_ros.synth.capture import CaptureConfig, make_capture, write_capture_bag  # noqa: E402
from poseprobe_ros.synth.scene import SceneConfig  # noqa: E402
from poseprobe_ros.synth.views import ViewConfig  # noqa: E402
from config_overrides import apply_override  # noqa: E402
from run_header import git_commit, run_header  # noqa: E402
from trust_report import SHORT  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RIGHT_DEG = 2.0
PROBES = [("box", "rich"), ("box", "plain"), ("can", "rich"), ("can", "plain"), ("toy", "rich"), ("toy", "plain")]


def wide_capture_config(seed: int, n_views: int) -> CaptureConfig:
    """The scene variant of one seed, drawn from ranges wider than the generator's defaults."""
    rng = np.random.default_rng([seed, 7919])
    kind, texture = PROBES[int(rng.integers(len(PROBES)))]
    scene = SceneConfig(probe_kind=kind, probe_texture=texture,
                        table_texture=str(rng.choice(["wood", "tablecloth", "tiles"])),
                        wall_style=str(rng.choice(["mixed", "shelves"])))
    fill = float(rng.uniform(0.27, 0.65))  # bounding-sphere diameter / image height: the probe 80-250 px across
    views = ViewConfig(elevation_deg=(10.0, 70.0), baseline_deg=(20.0, 70.0), roll_deg=10.0,
                       fill=(fill - 0.05, fill + 0.05), distortion=bool(rng.random() < 0.5), k1_range=(-0.1, 0.1))
    return CaptureConfig(seed=seed, probe_kind=kind, n_views=n_views, n_eval=0, scene=scene, views=views)


def describe(config: CaptureConfig) -> dict:
    """What makes the variant hard, in a few fields."""
    return {"probe": f"{config.scene.probe_texture} {config.probe_kind}", "table": config.scene.table_texture,
            "walls": config.scene.wall_style, "fill": [round(f, 2) for f in config.views.fill],
            "distortion": config.views.distortion}


def consensus_rotation_errors(R_est: list[np.ndarray | None], R_gt: list[np.ndarray]) -> list[float | None]:
    """Per-view rotation error (deg) under the rotation alignment (anchored at one view, then averaged over the
    views it explains) that puts the most views within RIGHT_DEG; None for views without a pose. A view only
    counts as explained by an anchor other than itself, so a lone view is never scored right."""
    idx = [k for k, R in enumerate(R_est) if R is not None]
    best, best_key = None, (-1, 0.0)
    for a in idx:
        A = R_gt[a] @ R_est[a].T
        err = {k: rotation_angle_deg(R_gt[k], A @ R_est[k]) for k in idx}
        agree = [k for k in idx if err[k] < RIGHT_DEG]
        if len(agree) >= 2:  # refine the alignment on the views it explains (chordal mean)
            M = sum(R_gt[k] @ R_est[k].T for k in agree)
            U, _, Vt = np.linalg.svd(M)
            A = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt
            err = {k: rotation_angle_deg(R_gt[k], A @ R_est[k]) for k in idx}
        n_right = sum(err[k] < RIGHT_DEG for k in idx) if len(agree) >= 2 else 0
        key = (n_right, -float(np.mean(list(err.values()))))
        if key > best_key:
            best, best_key = err, key
    out: list[float | None] = [None] * len(R_est)
    for k in idx:
        if best_key[0] > 0:
            out[k] = best[k]
        else:  # no two views agree: each view's error is its disagreement with the closest other view
            rel = [rotation_angle_deg(R_gt[j].T @ R_gt[k], R_est[j].T @ R_est[k]) for j in idx if j != k]
            out[k] = min(rel) if rel else float("inf")
    return out


def _verdicts(estimates, ground_truth) -> list[tuple[str, float | None]]:
    R_gt = [ground_truth.T_world_camera[e.stamp][:3, :3] for e in estimates]
    R_est = [None if e.T_probe_camera is None else e.T_probe_camera[:3, :3] for e in estimates]
    out = []
    alone = sum(R is not None for R in R_est) == 1
    for err in consensus_rotation_errors(R_est, R_gt):
        verdict = "refused" if err is None else "alone" if alone else "right" if err < RIGHT_DEG else "wrong"
        out.append((verdict, None if err is None or not np.isfinite(err) else round(err, 3)))
    return out


def score_views(pipeline, ground_truth) -> list[dict]:
    """One row per view: the reported verdict (right / wrong / refused), rotation error, confidence and reason,
    and the same for the pose the pipeline held before its trust check (candidate_*), with the check's evidence."""
    reported, candidates = pipeline.estimates(), pipeline.candidate_estimates()
    rows = []
    for e, c, (verdict, err), (c_verdict, c_err), evidence in zip(
            reported, candidates, _verdicts(reported, ground_truth), _verdicts(candidates, ground_truth),
            pipeline.trust_evidence()):
        rows.append({"verdict": verdict, "rot_deg": err, "confidence": round(float(e.confidence), 4),
                     "reason": e.reason, "candidate_verdict": c_verdict, "candidate_rot_deg": c_err,
                     "evidence": evidence,
                     "T_probe_camera": None if c.T_probe_camera is None else np.round(c.T_probe_camera, 6).tolist()})
    return rows


def summarise(scenes: list[dict]) -> dict:
    views = [v for s in scenes for v in s["views"]]
    right = [v for v in views if v["verdict"] == "right"]
    n = len(views)
    confident = [v for v in views if v["verdict"] != "refused" and v["confidence"] >= 0.9]
    return {"scenes": len(scenes), "views": n, "right": len(right),
            "wrong": sum(v["verdict"] == "wrong" for v in views),
            "refused": sum(v["verdict"] == "refused" for v in views),
            "alone": sum(v["verdict"] == "alone" for v in views),
            "right_share": round(len(right) / max(n, 1), 3),
            "mean_rot_deg_right": round(float(np.mean([v["rot_deg"] for v in right])), 3) if right else None,
            "confidence_ge_0.9": len(confident),
            "right_share_confidence_ge_0.9": (round(sum(v["verdict"] == "right" for v in confident) / len(confident), 3)
                                              if confident else None),
            "before_trust_check": {k: sum(v.get("candidate_verdict") == k for v in views)
                                   for k in ("right", "wrong", "refused", "alone")}}


def parse_seeds(text: str) -> list[int]:
    out = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1000-1019", help="e.g. 1000-1019 or 5000-5009,5020")
    ap.add_argument("--views", type=int, default=3)
    ap.add_argument("--work-dir", type=Path, default=None, help="where the bags are written (default: a temp dir)")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results_trust_dev.json")
    args = ap.parse_args(argv)
    torch.set_flush_denormal(True)
    config = PipelineConfig()
    for item in args.set:
        apply_override(config, item)
    work = args.work_dir or Path(tempfile.mkdtemp(prefix="trust_scenes_"))
    work.mkdir(parents=True, exist_ok=True)
    scenes, commit = [], git_commit()
    for seed in parse_seeds(args.seeds):
        capture_config = wide_capture_config(seed, args.views)
        bag_path = work / f"trust_{seed}_{args.views}view.mcap"
        if not bag_path.exists():
            write_capture_bag(make_capture(capture_config), bag_path)
        bag = read_capture_bag(bag_path)
        t0 = time.perf_counter()
        run = estimate_capture(bag.frames, replace(config))
        rows = score_views(run.pipeline, bag.ground_truth)
        scenes.append({"seed": seed, **describe(capture_config), "seconds": round(time.perf_counter() - t0, 1),
                       "views": rows})
        verdicts = " ".join(f"{SHORT[r['verdict']]}{'' if r['rot_deg'] is None else format(r['rot_deg'], '.1f')}"
                            f"@{r['confidence']:.2f}" for r in rows)
        print(f"{seed} {describe(capture_config)['probe']:11s} {capture_config.scene.table_texture:10s} "
              f"{capture_config.scene.wall_style:7s} dist={int(capture_config.views.distortion)} "
              f"fill={capture_config.views.fill[0]:.2f}  {verdicts}  ({scenes[-1]['seconds']:.0f} s)", flush=True)
        args.out.write_text(json.dumps({**run_header(), "commit": commit, "command": " ".join(sys.argv), "seeds": args.seeds,
                                        "views_per_scene": args.views, "overrides": args.set,
                                        "summary": summarise(scenes), "scenes": scenes}, indent=1) + "\n")
    print(json.dumps(summarise(scenes)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
