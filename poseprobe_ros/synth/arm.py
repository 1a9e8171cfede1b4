"""Arm-cell capture bags: an eye-in-hand camera on a robot arm's flange, with /arm/flange_pose.

Convention (CONTRACT.md section 3): T_a_b maps b coordinates into a; metres; stamps are
integer nanoseconds. The base frame has z up; the probe stands on a table whose top is
0-0.3 m above the base origin, its centre 0.3-0.8 m from the base origin horizontally.
The camera (optical frame) rides on the flange at T_flange_camera, so
T_base_flange_i = T_base_world @ T_world_camera_i @ inv(T_flange_camera).
Forward-kinematics noise, drawn independently for every message, Gaussian per axis:
rotation R' = R @ exp([w]x), w ~ N(0, rot_noise_deg) on each flange axis; translation
t' = t + e, e ~ N(0, trans_noise_mm) on each base axis.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from msg_conventions.pose import pose_stamped_from_matrix
from msg_conventions.stamp import NS_PER_SEC, stamp_to_ns
from poseprobe_ros.core.errors import ConfigError
from poseprobe_ros.core.geometry.se3 import invert
from poseprobe_ros.core.types import Stamp
from poseprobe_ros.core.arm.track import interpolate
from poseprobe_ros.synth.capture import Record, SynthCapture, write_records

ARM_TOPIC = "/arm/flange_pose"
POSE_TYPE = "geometry_msgs/msg/PoseStamped"


@dataclass
class ArmConfig:
    """How the arm cell is drawn and how its flange poses are published."""

    seed: int = 0
    """Seeds the base placement, the hand-eye, the stream phase and the noise."""
    base_frame: str = "base_link"
    """header.frame_id of /arm/flange_pose."""
    rate_hz: float = 0.0
    """0: one flange pose per image at its exact stamp; > 0: a stream at this rate (50-500 Hz typical)."""
    rot_noise_deg: float = 0.05
    """Standard deviation of the rotation noise, per flange axis (degrees)."""
    trans_noise_mm: float = 0.5
    """Standard deviation of the translation noise, per base axis (millimetres)."""
    dwell_s: float = 0.2
    """The arm holds each keyframe pose this long, centred on the image stamp (capped at half the image gap)."""
    margin_s: float = 0.3
    """The stream starts about this long before the first image and ends this long after the last."""

    def __post_init__(self) -> None:
        if self.rate_hz < 0 or self.rot_noise_deg < 0 or self.trans_noise_mm < 0:
            raise ConfigError(f"rate_hz and the noise levels must be >= 0, got rate_hz={self.rate_hz}, "
                              f"rot_noise_deg={self.rot_noise_deg}, trans_noise_mm={self.trans_noise_mm}")
        if self.dwell_s <= 0 or self.margin_s <= 0:
            raise ConfigError(f"dwell_s and margin_s must be > 0, got {self.dwell_s}, {self.margin_s}")


@dataclass
class ArmCell:
    """The truth of one arm cell: where the base and the camera are, and the images' stamps and poses."""

    base_frame: str
    T_base_world: np.ndarray
    T_flange_camera: np.ndarray
    stamps: list[Stamp]
    """Image stamps (keyframes), increasing."""
    T_world_camera: list[np.ndarray]

    @property
    def T_base_camera(self) -> list[np.ndarray]:
        return [self.T_base_world @ T for T in self.T_world_camera]

    @property
    def T_base_flange(self) -> list[np.ndarray]:
        """Noise-free flange pose at each image stamp."""
        T_camera_flange = invert(self.T_flange_camera)
        return [T @ T_camera_flange for T in self.T_base_camera]


@dataclass(frozen=True)
class FlangePose:
    """One /arm/flange_pose message: its stamp and T_base_flange."""

    stamp: Stamp
    T_base_flange: np.ndarray


def _ns_stamp(ns: int) -> Stamp:
    return Stamp(int(ns) // NS_PER_SEC, int(ns) % NS_PER_SEC)


def sample_base_placement(rng: np.random.Generator, T_world_table: np.ndarray | None = None,
                          probe_centre_world: np.ndarray | None = None) -> np.ndarray:
    """A random T_base_world: any yaw, the probe 0.3-0.8 m out horizontally, the table top 0-0.3 m up.

    `T_world_table` has z up and z = 0 on the table top (default: the world frame itself);
    `probe_centre_world` defaults to the world origin.
    """
    T_world_table = np.eye(4) if T_world_table is None else np.asarray(T_world_table, float)
    c_world = np.zeros(3) if probe_centre_world is None else np.asarray(probe_centre_world, float)
    c_table = invert(T_world_table)[:3, :3] @ c_world + invert(T_world_table)[:3, 3]
    R = Rotation.from_euler("z", rng.uniform(0, 2 * np.pi)).as_matrix()
    r, phi, h = rng.uniform(0.3, 0.8), rng.uniform(0, 2 * np.pi), rng.uniform(0.0, 0.3)
    T_base_table = np.eye(4)
    T_base_table[:3, :3] = R
    T_base_table[:2, 3] = r * np.array([np.cos(phi), np.sin(phi)]) - (R @ c_table)[:2]
    T_base_table[2, 3] = h
    return T_base_table @ invert(T_world_table)


def sample_hand_eye(rng: np.random.Generator, dist_m: tuple[float, float] = (0.02, 0.10),
                    max_tilt_deg: float = 20.0) -> np.ndarray:
    """A random T_flange_camera: any turn about the flange z, tilted up to max_tilt_deg, 2-10 cm out."""
    a = rng.uniform(0, 2 * np.pi)
    tilt = Rotation.from_rotvec(np.radians(rng.uniform(0, max_tilt_deg)) * np.array([np.cos(a), np.sin(a), 0]))
    R = tilt * Rotation.from_euler("z", rng.uniform(0, 2 * np.pi))
    d = rng.normal(size=3)
    d[2] = abs(d[2])  # in front of the flange (its z points out of the tool mount)
    T = np.eye(4)
    T[:3, :3] = R.as_matrix()
    T[:3, 3] = d / np.linalg.norm(d) * rng.uniform(*dist_m)
    return T


def make_arm_cell(stamps: Sequence[Stamp], T_world_camera: Sequence[np.ndarray], config: ArmConfig,
                  T_world_table: np.ndarray | None = None,
                  probe_centre_world: np.ndarray | None = None) -> ArmCell:
    """Draw the base placement and hand-eye (seeded by config.seed) for images with these stamps and poses."""
    order = np.argsort([stamp_to_ns(s) for s in stamps], kind="stable")
    rng = np.random.default_rng([config.seed, 7])
    T_base_world = sample_base_placement(rng, T_world_table, probe_centre_world)
    T_flange_camera = sample_hand_eye(rng)
    return ArmCell(config.base_frame, T_base_world, T_flange_camera, [stamps[i] for i in order],
                   [np.asarray(T_world_camera[i], float) for i in order])


def arm_cell_for_capture(capture: SynthCapture, config: ArmConfig) -> ArmCell:
    """The arm cell of a rendered capture's training views (the table is the scene frame)."""
    train = capture.train
    return make_arm_cell([v.stamp for v in train], [v.T_world_camera for v in train], config,
                         capture.scene.T_world_scene, capture.scene.T_world_probe[:3, 3])


def perturb_pose(rng: np.random.Generator, T: np.ndarray, rot_noise_deg: float, trans_noise_mm: float) -> np.ndarray:
    """T with forward-kinematics noise: per-axis Gaussian rotation (flange frame) and translation (base frame)."""
    out = np.array(T, dtype=float)
    w = np.radians(rng.normal(0.0, 1.0, 3) * rot_noise_deg)
    out[:3, :3] = out[:3, :3] @ Rotation.from_rotvec(w).as_matrix()
    out[:3, 3] += rng.normal(0.0, 1.0, 3) * trans_noise_mm * 1e-3
    return out


def _half_dwell_ns(key_ns: np.ndarray, dwell_s: float) -> int:
    """Half the hold around each image: dwell_s / 2, at most a quarter of the shortest image gap."""
    half = int(dwell_s * NS_PER_SEC / 2)
    if len(key_ns) > 1:
        half = min(half, int(np.min(np.diff(key_ns))) // 4)
    return half


def flange_trajectory(key_ns: np.ndarray, key_T: Sequence[np.ndarray], t_ns: int, half_dwell_ns: int) -> np.ndarray:
    """Noise-free T_base_flange at t_ns: held within half_dwell_ns of each keyframe, smooth moves between."""
    i = int(np.searchsorted(key_ns, t_ns, side="right")) - 1
    if i < 0:
        return np.array(key_T[0], dtype=float)
    if i >= len(key_ns) - 1:
        return np.array(key_T[-1], dtype=float)
    start, end = key_ns[i] + half_dwell_ns, key_ns[i + 1] - half_dwell_ns
    u = float(np.clip((t_ns - start) / max(end - start, 1), 0.0, 1.0))
    return interpolate(key_T[i], key_T[i + 1], u * u * (3 - 2 * u))  # smoothstep: starts and stops at rest


def stream_stamps_ns(rng: np.random.Generator, image_ns: Sequence[int], rate_hz: float, margin_s: float) -> np.ndarray:
    """Stamps on the arm's clock at rate_hz, a random phase, from about margin_s before the first image
    to margin_s after the last, none equal to an image stamp."""
    period = int(round(NS_PER_SEC / rate_hz))
    first, last = min(image_ns), max(image_ns)
    margin = int(margin_s * NS_PER_SEC)
    images = set(int(n) for n in image_ns)
    while True:
        start = first - margin - int(rng.integers(0, period))
        n = (last + margin - start) // period + 1
        stamps = start + period * np.arange(n, dtype=np.int64)
        if not images.intersection(stamps.tolist()):
            return stamps


def flange_messages(cell: ArmCell, config: ArmConfig) -> list[FlangePose]:
    """The /arm/flange_pose messages: one per image (rate_hz 0) or a stream, each with its own noise."""
    rng = np.random.default_rng([config.seed, 8])
    key_ns = np.array([stamp_to_ns(s) for s in cell.stamps], dtype=np.int64)
    key_T = cell.T_base_flange
    if config.rate_hz == 0:
        times, truth = key_ns, key_T
    else:
        half = _half_dwell_ns(key_ns, config.dwell_s)
        if half < NS_PER_SEC / config.rate_hz:
            raise ConfigError(f"rate_hz {config.rate_hz}: a period is longer than the half hold of {half / 1e6:.1f} ms "
                              "around an image (images too close together or dwell_s too short)")
        times = stream_stamps_ns(rng, key_ns.tolist(), config.rate_hz, config.margin_s)
        truth = [flange_trajectory(key_ns, key_T, int(t), half) for t in times]
    return [FlangePose(_ns_stamp(t), perturb_pose(rng, T, config.rot_noise_deg, config.trans_noise_mm))
            for t, T in zip(times, truth)]


def flange_records(messages: Sequence[FlangePose], base_frame: str, topic: str = ARM_TOPIC) -> list[Record]:
    """Bag records (topic, msgtype, PoseStamped, log_time_ns) of the messages; log time = stamp."""
    return [(topic, POSE_TYPE, pose_stamped_from_matrix(m.T_base_flange, m.stamp, base_frame), stamp_to_ns(m.stamp))
            for m in messages]


def arm_truth(cell: ArmCell, config: ArmConfig, source: str) -> dict:
    """The `<bag stem>_arm.json` sidecar (keys of CONTRACT.md section 3's examples), noise-free."""
    return {
        "source": source,
        "seed": config.seed,
        "base_frame": cell.base_frame,
        "T_base_world": cell.T_base_world.tolist(),
        "T_flange_camera": cell.T_flange_camera.tolist(),
        "rot_noise_deg": float(config.rot_noise_deg),
        "trans_noise_mm": float(config.trans_noise_mm),
        "rate_hz": float(config.rate_hz),
        "T_base_camera": {s.to_tum(): T.tolist() for s, T in zip(cell.stamps, cell.T_base_camera)},
    }


def write_arm_json(cell: ArmCell, config: ArmConfig, bag_path: str | Path, source: str) -> Path:
    """Write `<bag stem>_arm.json` next to the bag; returns its path."""
    bag_path = Path(bag_path)
    path = bag_path.with_name(f"{bag_path.stem}_arm.json")
    path.write_text(json.dumps(arm_truth(cell, config, source), indent=1))
    return path


def _table_from_scene_json(bag_path: Path) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(T_world_table, probe centre in world) from the generator's `<stem>.json`, or (None, None)."""
    path = bag_path.with_suffix(".json")
    desc = json.loads(path.read_text()) if path.is_file() else {}
    if "T_world_scene" not in desc or "T_world_probe" not in desc:
        return None, None
    return np.array(desc["T_world_scene"]["T"]), np.array(desc["T_world_probe"]["T"])[:3, 3]


def arm_cell_from_bag(bag_path: str | Path, config: ArmConfig) -> ArmCell:
    """The arm cell of an existing capture bag's /ground_truth/camera_pose (the table from its scene json
    where the generator wrote one, else the world frame: z up, probe at the origin)."""
    from poseprobe_ros.bagio.reader import read_capture_bag

    bag_path = Path(bag_path)
    gt = read_capture_bag(bag_path).ground_truth.T_world_camera
    if not gt:
        raise ConfigError(f"{bag_path}: no /ground_truth/camera_pose, cannot place an arm")
    stamps = sorted(gt, key=stamp_to_ns)
    T_world_table, centre = _table_from_scene_json(bag_path)
    return make_arm_cell(stamps, [gt[s] for s in stamps], config, T_world_table, centre)


def write_arm_bag(source_bag: str | Path, out_bag: str | Path, records: Sequence[Record],
                  compression: str = "zstd") -> Path:
    """Copy `source_bag` into `out_bag`, merging in `records` (e.g. flange_records) by log time; their
    topics replace any the source already has."""
    from poseprobe_ros.bagio.source import iter_bag_messages

    if Path(source_bag).resolve() == Path(out_bag).resolve():
        raise ConfigError(f"{out_bag}: the arm bag must not overwrite its source bag")
    replaced = {r[0] for r in records}
    copied = ((m.topic, m.msgtype, m.data, m.log_time_ns) for m in iter_bag_messages(source_bag)
              if m.topic not in replaced)
    return write_records(out_bag, copied, sorted(records, key=lambda r: r[3]), compression)
