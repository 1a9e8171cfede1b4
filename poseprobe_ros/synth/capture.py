"""Synthetic capture bags: render a scene's views and write them in the capture-bag contract.

Convention: ground-truth poses are `T_world_camera` of the OpenCV optical frame in
the random `world` frame of the scene (see `scene.py`), published on
/ground_truth/camera_pose and /eval/camera_pose with frame_id "world". Stamps are
full epoch times with arbitrary nanoseconds; every topic of one view carries the
identical `header.stamp`.
"""
from __future__ import annotations

import heapq
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from msg_conventions.camera_info import camera_info_from_intrinsics
from msg_conventions.image import image_from_array
from msg_conventions.pose import pose_stamped_from_matrix
from msg_conventions.stamp import stamp_to_ns
from poseprobe_ros.core.errors import ConfigError
from poseprobe_ros.core.geometry.quaternion import matrix_to_quat_xyzw
from poseprobe_ros.core.types import CameraIntrinsics, Stamp
from poseprobe_ros.synth.render import Render, RenderConfig, render
from poseprobe_ros.synth.scene import Scene, SceneConfig, build_scene
from poseprobe_ros.synth.views import (ViewConfig, ViewSpec, baseline_deg, sample_eval_views, sample_intrinsics,
                                       sample_sweep, sample_training_views)

OPTICAL_FRAME = "camera_optical_frame"
WORLD_FRAME = "world"


@dataclass
class CaptureConfig:
    """One synthetic capture: what scene, how many views, which image size."""

    seed: int = 0
    """Seeds everything: scene, textures, cameras, stamps."""
    probe_kind: str = "box"
    """"box", "can" or "toy"."""
    mode: str = "views"
    """"views" (n_views keyframes) or "sweep" (a stream of sweep_frames along an arc)."""
    n_views: int = 3
    """Training views of a "views" capture."""
    sweep_frames: int = 40
    """Frames of a "sweep" capture."""
    n_eval: int = 3
    """Held-out views on /eval/* (2-5 in the shipped bags; 0 = none)."""
    scene: SceneConfig = field(default_factory=SceneConfig)
    """Scene content."""
    views: ViewConfig = field(default_factory=ViewConfig)
    """Camera placement and intrinsics."""
    render: RenderConfig = field(default_factory=RenderConfig)
    """Rendering options."""

    def __post_init__(self) -> None:
        if self.mode not in ("views", "sweep"):
            raise ConfigError(f"mode must be 'views' or 'sweep', got {self.mode!r}")
        if self.mode == "views" and not 1 <= self.n_views <= 12:
            raise ConfigError(f"n_views must be in [1, 12], got {self.n_views}")
        if self.mode == "sweep" and self.sweep_frames < 2:
            raise ConfigError(f"sweep_frames must be >= 2, got {self.sweep_frames}")
        if self.n_eval < 0:
            raise ConfigError(f"n_eval must be >= 0, got {self.n_eval}")
        self.scene.probe_kind = self.probe_kind
        self.scene.__post_init__()


@dataclass
class SynthView:
    """A rendered view with its exact pose."""

    role: str  # "train" or "eval"
    stamp: Stamp
    spec: ViewSpec
    T_world_camera: np.ndarray
    image: Render
    render_s: float


@dataclass
class SynthCapture:
    """A rendered capture, ready to be written."""

    config: CaptureConfig
    scene: Scene
    camera: CameraIntrinsics
    views: list[SynthView]

    @property
    def train(self) -> list[SynthView]:
        return [v for v in self.views if v.role == "train"]

    @property
    def eval(self) -> list[SynthView]:
        return [v for v in self.views if v.role == "eval"]

    def baselines_deg(self) -> list[float]:
        """Angles between consecutive training views, seen from the probe centre."""
        c = self.scene.probe_centre_scene
        tr = self.train
        return [baseline_deg(a.spec.T_scene_camera, b.spec.T_scene_camera, c) for a, b in zip(tr, tr[1:])]


def _stamps(rng: np.random.Generator, n: int, period_s: tuple[float, float]) -> list[Stamp]:
    """n increasing epoch stamps (late 2025 - 2026) with arbitrary nanoseconds."""
    ns = int(rng.integers(1_760_000_000, 1_790_000_000)) * 1_000_000_000 + int(rng.integers(0, 1_000_000_000))
    out = []
    for _ in range(n):
        out.append(Stamp(ns // 1_000_000_000, ns % 1_000_000_000))
        ns += int(rng.uniform(*period_s) * 1e9)
    return out


def make_capture(config: CaptureConfig) -> SynthCapture:
    """Build the scene, place the cameras and render every view."""
    scene = build_scene(config.seed, config.scene)
    rng = np.random.default_rng([config.seed, 1])  # cameras: a stream of their own
    camera = sample_intrinsics(rng, config.views)
    if config.mode == "views":
        train = sample_training_views(rng, scene, camera, config.n_views, config.views)
        period = (0.8, 2.5)  # a hand-held camera moved between shots
    else:
        train = sample_sweep(rng, scene, camera, config.sweep_frames, config.views)
        period = (0.09, 0.11)  # a 10 Hz stream
    evals = sample_eval_views(rng, scene, camera, train, config.n_eval, config.views) if config.n_eval else []
    # time order: each eval view right after the training view it was placed behind
    order: list[tuple[str, ViewSpec]] = []
    for i, t in enumerate(train):
        order.append(("train", t))
        order += [("eval", e) for e in evals if e.extra["after"] == i]
    stamps = _stamps(rng, len(order), period)
    views = []
    for (role, spec), stamp in zip(order, stamps):
        t0 = time.perf_counter()
        image = render(scene.geometry, camera, spec.T_scene_camera, config.render)
        views.append(SynthView(role, stamp, spec, scene.T_world_scene @ spec.T_scene_camera, image,
                               time.perf_counter() - t0))
    return SynthCapture(config=config, scene=scene, camera=camera, views=views)


Record = tuple  # (topic, msgtype, message or CDR bytes, log_time_ns)


def capture_records(capture: SynthCapture) -> Iterator[Record]:
    """The capture's messages as (topic, msgtype, message, log_time_ns), in writing order."""
    for v in capture.views:
        ns = stamp_to_ns(v.stamp)
        info = camera_info_from_intrinsics(capture.camera, v.stamp, OPTICAL_FRAME)
        pose = pose_stamped_from_matrix(v.T_world_camera, v.stamp, WORLD_FRAME)
        image = image_from_array(v.image.rgb, "rgb8", v.stamp, OPTICAL_FRAME)
        if v.role == "train":
            yield "/camera/image_raw", "sensor_msgs/msg/Image", image, ns
            yield "/camera/camera_info", "sensor_msgs/msg/CameraInfo", info, ns
            # the mask arrives a little later, as a segmentation node's output would
            mask = image_from_array(v.image.mask, "mono8", v.stamp, OPTICAL_FRAME)
            yield "/probe/mask", "sensor_msgs/msg/Image", mask, ns + 3_000_000
            yield "/ground_truth/camera_pose", "geometry_msgs/msg/PoseStamped", pose, ns
        else:
            yield "/eval/image_raw", "sensor_msgs/msg/Image", image, ns
            yield "/eval/camera_info", "sensor_msgs/msg/CameraInfo", info, ns
            yield "/eval/camera_pose", "geometry_msgs/msg/PoseStamped", pose, ns


def write_records(path: str | Path, records: Iterable[Record], extra: Iterable[Record] = (),
                  compression: str = "zstd") -> Path:
    """Write `records` to an MCAP capture bag, `extra` (sorted by time) merged in by log time."""
    from poseprobe_ros.bagio.writer import BagWriter

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with BagWriter(path, compression=compression) as bag:
        for topic, msgtype, message, ns in heapq.merge(records, extra, key=lambda r: r[3]):
            bag.write(topic, msgtype, message, ns)
    return path


def write_capture_bag(capture: SynthCapture, path: str | Path, compression: str = "zstd",
                      extra: Iterable[Record] = ()) -> Path:
    """Write the capture as a capture-bag MCAP (docs/bag_format.md), plus `extra` records; returns the path."""
    return write_records(path, capture_records(capture), extra, compression)


def _pose_dict(T: np.ndarray) -> dict:
    return {"T": np.round(T, 12).tolist(), "position": T[:3, 3].tolist(),
            "quat_xyzw": matrix_to_quat_xyzw(T[:3, :3]).tolist()}


def scene_description(capture: SynthCapture, bag_name: str | None = None) -> dict:
    """JSON-able description: scene kind, seed, probe (kind, size, pose), K, D, views."""
    sc, cfg = capture.scene, capture.config
    rs = [v.render_s for v in capture.views]
    return {
        "name": bag_name,
        "generator": "poseprobe_ros.synth",
        "scene_kind": "tabletop_room",
        "mode": cfg.mode,
        "seed": cfg.seed,
        "probe_kind": sc.probe_kind,
        "probe_size_m": sc.probe_size_m.tolist(),
        "T_world_probe": _pose_dict(sc.T_world_probe),
        "probe_frame": "origin at the probe's bounding-box centre, axes along its body axes, z up",
        "probe_parts": sc.probe_parts,
        "T_world_scene": _pose_dict(sc.T_world_scene),
        "table_height_m": sc.table_height_m,
        "distractors": sc.distractors,
        "light_dir_scene": sc.geometry.light_dir.tolist(),
        "image_size": [capture.camera.width, capture.camera.height],
        "K": capture.camera.K.tolist(),
        "D": capture.camera.D.tolist(),
        "distortion_model": capture.camera.distortion_model,
        "baselines_deg": capture.baselines_deg(),
        "views": [
            {"role": v.role, "stamp": [v.stamp.sec, v.stamp.nanosec], "stamp_tum": v.stamp.to_tum(),
             "T_world_camera": np.round(v.T_world_camera, 12).tolist(),
             "az_deg": v.spec.az_deg, "el_deg": v.spec.el_deg, "dist_m": v.spec.dist_m,
             "roll_deg": v.spec.roll_deg, "visible": v.spec.visible, "probe_px": int(v.image.mask.sum())}
            for v in capture.views
        ],
        "render_s_per_view": {"mean": float(np.mean(rs)), "max": float(np.max(rs))},
        "config": {"views": asdict(cfg.views), "render": asdict(cfg.render),
                   "scene": asdict(cfg.scene), "n_eval": cfg.n_eval,
                   "n_views": cfg.n_views, "sweep_frames": cfg.sweep_frames},
    }


def write_scene_json(capture: SynthCapture, path: str | Path, bag_name: str | None = None) -> Path:
    path = Path(path)
    path.write_text(json.dumps(scene_description(capture, bag_name), indent=1))
    return path
