"""The session's results folder: results.py's files, renders/ (swapped in whole), metrics.json's scene section.

Plain inputs only (the pipeline, keyframe records, a render function, a SceneModel), so that it can be
called and tested without a running session.
"""
from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Sequence

import numpy as np

from poseprobe_ros.session.config import SessionConfig, SessionStatus
from poseprobe_ros.session.geometry import scaled_camera

from poseprobe_ros.session.arm_results import write_arm_results

if TYPE_CHECKING:
    from poseprobe_ros.session.arm_cell import ArmCell
    from poseprobe_ros.session.scene_worker import SceneModel

SCENE_SECTION = "scene"
"""metrics.json's section of the scene stage (~/train_scene and replay_bag --scene-budget-s alike)."""

Render = Callable[[np.ndarray, Any], tuple]


def swap_in(built: Path, final: Path) -> None:
    """Replace the folder `final` by `built` in one rename (the old one removed afterwards)."""
    old = final.parent / f".{final.name}.old.{time.monotonic_ns()}"
    if final.exists():
        final.rename(old)
    built.chmod(0o755)  # mkdtemp makes it private
    built.rename(final)
    shutil.rmtree(old, ignore_errors=True)


def session_extra(keyframes: Sequence, config: SessionConfig, status: SessionStatus) -> dict:
    """metrics.json's latency and session sections."""
    return {
        "latency_s": {
            "first_pose": {k.frame.stamp.to_tum(): k.first_pose_s for k in keyframes},
            "refined_pose": {k.frame.stamp.to_tum(): k.refined_s for k in keyframes},
        },
        "session": {"keyframe_mode": config.keyframe_mode, "refine_steps": status.iteration,
                    "counters": status.counters},
    }


def write_session_results(directory: Path, pipeline, keyframes: Sequence, config: SessionConfig,
                          status: SessionStatus, ground_truth: Any = None, renders: bool = True,
                          scene: SceneModel | None = None, arm: ArmCell | None = None) -> Path:
    """poses_tum.txt / metrics.json / probe_mesh.ply, the arm cell's files (recalibrated on the final poses),
    then renders/: the scene model's when there is one (with its metrics section), else the probe's."""
    from poseprobe_ros import results as results_io

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    results_io.write_results(directory, pipeline, ground_truth=ground_truth,
                             extra=session_extra(keyframes, config, status))
    calibration = arm.update(pipeline) if arm is not None else None
    if calibration is not None:
        frames = [k.frame for k in keyframes]
        camera_frame = frames[0].frame_id if frames else "camera"
        write_arm_results(directory, calibration, [e.stamp for e in pipeline.candidate_estimates()],
                          config.flange_frame, camera_frame, config.probe_frame, pipeline.probe_mesh(), arm.total_s)
    if scene is not None:
        write_scene_results(directory, scene, ground_truth, renders=renders)
    elif renders:
        write_probe_renders(directory, keyframes, pipeline.render, config.save_render_scale, ground_truth)
    return directory


def write_scene_results(directory: Path, model: SceneModel, ground_truth: Any = None, renders: bool = True) -> dict:
    """The scene stage's outputs: its scores into metrics.json's "scene" section, renders/ of its keyframes
    and (with ground truth) held-out views; returns the section."""
    from poseprobe_ros.core.scene.renders import write_renders
    from poseprobe_ros.core.scene.stage import score_scene
    from poseprobe_ros.core.scene.train import downscale_frame
    from poseprobe_ros.results import add_metrics_section

    t0 = time.perf_counter()
    directory = Path(directory)
    section = dict(model.metrics)
    frames = [downscale_frame(f, model.config.downscale) for f, _ in model.posed]
    requests, held_out = score_scene(model.branch, section, frames, [T for _, T in model.posed], model.config,
                                     ground_truth, depths=model.depths)
    if renders:
        tmp = Path(tempfile.mkdtemp(prefix=".renders.", dir=directory))
        try:
            write_renders(tmp, model.depths, requests, held_out)
            swap_in(tmp / "renders", directory / "renders")
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    section["wall_s"] = model.train_s + time.perf_counter() - t0
    add_metrics_section(directory / "metrics.json", SCENE_SECTION, section, stage_s=section["wall_s"])
    return section


def held_out_poses(posed: Sequence[tuple[Any, np.ndarray]], ground_truth: Any) -> list[tuple[Any, np.ndarray]]:
    """(held-out view, T_probe_camera) by the Sim(3) of the training poses; [] without 2 ground-truth keyframes."""
    eval_views = list(getattr(ground_truth, "eval_views", None) or [])
    gt_train = getattr(ground_truth, "T_world_camera", {}) or {}
    pairs = [(T, gt_train[frame.stamp]) for frame, T in posed if frame.stamp in gt_train]
    if not eval_views or len(pairs) < 2:
        return []
    from poseprobe_ros.core.geometry.alignment import umeyama

    # Evaluation only: x_world = s R x_probe + t, i.e. T_probe_camera = [R^T R_wc | R^T (t_wc - t) / s].
    fit = umeyama(np.stack([a[:3, 3] for a, _ in pairs]), np.stack([b[:3, 3] for _, b in pairs]))
    R, t, sc = np.asarray(fit.R, dtype=np.float64), np.asarray(fit.t, dtype=np.float64), float(fit.s)
    out = []
    for view in eval_views:
        T_wc = np.asarray(view.T_world_camera, dtype=np.float64)
        T_probe_camera = np.eye(4)
        T_probe_camera[:3, :3] = R.T @ T_wc[:3, :3]
        T_probe_camera[:3, 3] = R.T @ (T_wc[:3, 3] - t) / sc
        out.append((view, T_probe_camera))
    return out


def write_probe_renders(directory: Path, keyframes: Sequence, render: Render, scale: float,
                        ground_truth: Any = None) -> None:
    """renders/: colour + depth of every registered keyframe and (with ground truth) every held-out view."""
    from poseprobe_ros.core.scene.renders import write_view

    directory = Path(directory)
    tmp = Path(tempfile.mkdtemp(prefix=".renders.", dir=directory))
    try:
        posed = [(k, k.estimate) for k in keyframes if k.estimate is not None and k.estimate.registered]
        for kf, est in posed:
            cam = scaled_camera(kf.frame.camera, scale)
            rgb, depth = render(np.asarray(est.T_probe_camera, dtype=np.float64), cam)
            write_view(tmp, f"keyframe_{kf.index:02d}_{kf.frame.stamp.to_tum()}", rgb, depth,
                       kf.frame.rgb if scale == 1.0 else None)
        views = held_out_poses([(kf.frame, est.T_probe_camera) for kf, est in posed], ground_truth)
        for i, (view, T_probe_camera) in enumerate(views):
            rgb, depth = render(T_probe_camera, scaled_camera(view.camera, scale))
            write_view(tmp, f"eval_{i:02d}_{view.stamp.to_tum()}", rgb, depth, view.rgb if scale == 1.0 else None)
        swap_in(tmp, directory / "renders")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
