"""Test helper: a capture bag as core types (H1's bagio reader when present, else a direct MCAP read)."""
from __future__ import annotations

from shared_paths import SHARED_BAGS as SHARED_BAGS_DIR

from pathlib import Path

import numpy as np

from poseprobe_ros.core.geometry.quaternion import pose_to_matrix
from poseprobe_ros.core.types import CameraIntrinsics, CaptureBag, Frame, GroundTruth, Stamp

SHARED_BAGS = SHARED_BAGS_DIR


def _image(msg) -> np.ndarray:
    h, w, step = msg.height, msg.width, msg.step
    buf = np.frombuffer(bytes(msg.data), dtype=np.uint8).reshape(h, step)
    ch = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}[msg.encoding]
    img = buf[:, : w * ch].reshape(h, w, ch)
    if msg.encoding.startswith("bgr"):
        img = img[..., [2, 1, 0]]
    if ch == 1:
        return img[..., 0].copy()
    return np.ascontiguousarray(img[..., :3])


def _read_direct(path: Path) -> CaptureBag:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    images, masks, infos, gt = {}, {}, {}, {}
    latched = None
    with open(path, "rb") as f:
        for _, ch, _, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            if ch.topic in ("/camera/image_raw", "/probe/mask", "/camera/camera_info", "/ground_truth/camera_pose"):
                st = Stamp.from_msg(msg.header.stamp)
            if ch.topic == "/camera/image_raw":
                images[st] = _image(msg)
            elif ch.topic == "/probe/mask":
                masks[st] = _image(msg) > 0
            elif ch.topic == "/camera/camera_info":
                cam = CameraIntrinsics(K=np.array(msg.k, dtype=np.float64).reshape(3, 3), width=msg.width,
                                       height=msg.height, D=np.array(msg.d, dtype=np.float64),
                                       distortion_model=msg.distortion_model)
                infos[st] = cam
                latched = cam
            elif ch.topic == "/ground_truth/camera_pose":
                p, q = msg.pose.position, msg.pose.orientation
                gt[st] = pose_to_matrix([p.x, p.y, p.z], [q.x, q.y, q.z, q.w])
    frames = [Frame(stamp=s, rgb=images[s], mask=masks[s], camera=infos.get(s, latched))
              for s in sorted(images) if s in masks]
    return CaptureBag(frames=frames, ground_truth=GroundTruth(T_world_camera=gt))


def load_capture(path) -> CaptureBag:
    """Frames and ground truth of a bag."""
    try:
        from poseprobe_ros.bagio.reader import read_capture_bag
    except ImportError:
        return _read_direct(Path(path))
    return read_capture_bag(path)
