"""Small synthetic capture bags written with BagWriter, plus what a reader must get back."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from msg_conventions.camera_info import camera_info_from_intrinsics
from msg_conventions.image import ENCODINGS, image_from_array
from msg_conventions.pose import pose_stamped_from_matrix
from msg_conventions.stamp import stamp_to_ns
from msg_conventions.topics import CaptureTopics
from poseprobe_ros.bagio.writer import BagWriter
from poseprobe_ros.core.geometry.quaternion import pose_to_matrix
from poseprobe_ros.core.types import CameraIntrinsics, Stamp

BASE_SEC = 1_718_007_000


@dataclass
class ExpectedFrame:
    stamp: Stamp
    rgb: np.ndarray
    mask: np.ndarray
    T_world_camera: np.ndarray


@dataclass
class CaptureSpec:
    """What to write; every knob a reader test needs."""

    n_frames: int = 3
    width: int = 8
    height: int = 6
    encoding: str = "rgb8"
    pad: int = 0  # extra bytes per image row
    latched_info: bool = False  # one camera_info for all images
    shuffle: bool = False  # write messages in a scrambled order
    n_eval: int = 2
    eval_info: bool = True
    compression: str = "zstd"
    chunk_size: int = 1024 * 1024
    directory: bool = False
    topics: CaptureTopics = field(default_factory=CaptureTopics)
    seed: int = 0


def intrinsics(width: int, height: int) -> CameraIntrinsics:
    K = np.array([[1.1 * width, 0.0, (width - 1) / 2], [0.0, 1.2 * width, (height - 1) / 2], [0.0, 0.0, 1.0]])
    return CameraIntrinsics(K=K, width=width, height=height, D=np.array([0.01, -0.02, 0.001, 0.002, 0.003]))


def random_pose(rng: np.random.Generator) -> np.ndarray:
    return pose_to_matrix(rng.normal(size=3), rng.normal(size=4))


def encode_rgb(rgb: np.ndarray, encoding: str) -> np.ndarray:
    """Pixels in `encoding`'s channel order from RGB."""
    if encoding == "rgb8":
        return rgb
    if encoding == "bgr8":
        return rgb[:, :, ::-1]
    if encoding == "rgba8":
        return np.concatenate([rgb, np.full(rgb.shape[:2] + (1,), 7, np.uint8)], axis=2)
    if encoding == "bgra8":
        return np.concatenate([rgb[:, :, ::-1], np.full(rgb.shape[:2] + (1,), 7, np.uint8)], axis=2)
    if encoding == "mono8":
        return rgb[:, :, 0]
    raise ValueError(encoding)


def stamp_of(i: int, eval_view: bool = False) -> Stamp:
    # arbitrary nanoseconds, as the contract says
    return Stamp(BASE_SEC + i + (100 if eval_view else 0), 123_456_789 + 1000 * i)


def write_capture_bag(path: Path, spec: CaptureSpec, skip: tuple[str, ...] = ()) -> list[ExpectedFrame]:
    """Write a capture bag; `skip` names topics to leave out. Returns the training frames written."""
    rng = np.random.default_rng(spec.seed)
    t = spec.topics
    camera = intrinsics(spec.width, spec.height)
    items: list[tuple[str, str, object, int]] = []
    expected = []
    for i in range(spec.n_frames):
        stamp = stamp_of(i)
        rgb = rng.integers(0, 256, size=(spec.height, spec.width, 3), dtype=np.uint8)
        if spec.encoding == "mono8":
            rgb = np.repeat(rgb[:, :, :1], 3, axis=2)
        mask = rng.random((spec.height, spec.width)) < 0.4
        mask[0, 0] = True
        T = random_pose(rng)
        expected.append(ExpectedFrame(stamp, rgb, mask, T))
        row = spec.width * ENCODINGS[spec.encoding][1]
        image = image_from_array(encode_rgb(rgb, spec.encoding), spec.encoding, stamp, "camera_optical_frame", step=row + spec.pad)
        items.append((t.image, "sensor_msgs/msg/Image", image, stamp))
        items.append((t.probe_mask, "sensor_msgs/msg/Image", image_from_array(mask, "mono8", stamp, "camera_optical_frame"), stamp))
        if not spec.latched_info or i == 0:
            items.append((t.camera_info, "sensor_msgs/msg/CameraInfo", camera_info_from_intrinsics(camera, stamp, "camera_optical_frame"), stamp))
        items.append((t.ground_truth_pose, "geometry_msgs/msg/PoseStamped", pose_stamped_from_matrix(T, stamp, "world"), stamp))
    for j in range(spec.n_eval):
        stamp = stamp_of(j, eval_view=True)
        rgb = rng.integers(0, 256, size=(spec.height, spec.width, 3), dtype=np.uint8)
        items.append((t.eval_image, "sensor_msgs/msg/Image", image_from_array(rgb, "rgb8", stamp, "camera_optical_frame"), stamp))
        items.append((t.eval_pose, "geometry_msgs/msg/PoseStamped", pose_stamped_from_matrix(random_pose(rng), stamp, "world"), stamp))
        if spec.eval_info:
            items.append((t.eval_camera_info, "sensor_msgs/msg/CameraInfo", camera_info_from_intrinsics(camera, stamp, "camera_optical_frame"), stamp))
    order = rng.permutation(len(items)) if spec.shuffle else np.arange(len(items))
    with BagWriter(path, compression=spec.compression, chunk_size=spec.chunk_size, directory=spec.directory) as bag:
        for k, idx in enumerate(order):
            topic, msgtype, msg, stamp = items[idx]
            if topic in skip:
                continue
            # log time = arrival order (shuffled arrival still keeps stamps intact)
            bag.write(topic, msgtype, msg, log_time_ns=stamp_to_ns(stamp_of(0)) + 1000 * k)
    return expected
