"""Capture bag -> CaptureBag: the few unposed views (image + probe mask + K) of the method.

Convention: an image, its mask and its camera_info belong together when their
`header.stamp` integer pairs are identical (arrival order does not matter). A
camera_info that appears once (latched) applies to every image. Ground truth
(`/ground_truth/camera_pose`, `/eval/*`) goes only into `CaptureBag.ground_truth`.
A bad frame is dropped with a note; BagError (one line: topic, stamp, expectation)
only when the bag as a whole cannot give a single complete frame.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from msg_conventions.camera_info import intrinsics_from_camera_info
from msg_conventions.image import image_to_rgb8, mask_from_image
from msg_conventions.pose import matrix_from_pose_stamped
from msg_conventions.stamp import header_stamp
from msg_conventions.topics import CAMERA_INFO_TYPE, IMAGE_TYPE, POSE_STAMPED_TYPE, CaptureTopics
from poseprobe_ros.core.errors import BagError, MessageConversionError
from poseprobe_ros.core.types import CameraIntrinsics, CaptureBag, EvalView, Frame, GroundTruth, Stamp

from .source import BagMessage, RawBag, message_decoder, read_raw_bag


@dataclass
class _Decoded:
    """Decoded messages of one topic keyed by header.stamp (first one wins)."""

    by_stamp: dict[Stamp, Any] = field(default_factory=dict)
    order: list[Stamp] = field(default_factory=list)


def _expected_type(topics: CaptureTopics) -> dict[str, str]:
    return {
        topics.image: IMAGE_TYPE,
        topics.probe_mask: IMAGE_TYPE,
        topics.camera_info: CAMERA_INFO_TYPE,
        topics.ground_truth_pose: POSE_STAMPED_TYPE,
        topics.eval_image: IMAGE_TYPE,
        topics.eval_pose: POSE_STAMPED_TYPE,
        topics.eval_camera_info: CAMERA_INFO_TYPE,
    }


def _decode_topics(raw: RawBag, topics: CaptureTopics, notes: list[str]) -> dict[str, _Decoded]:
    expected = _expected_type(topics)
    for topic, msgtype in raw.topic_types.items():
        if topic in expected and msgtype != expected[topic]:
            raise BagError(f"topic {topic}: type {msgtype}, expected {expected[topic]}")
    decode: Callable[[BagMessage], Any] = message_decoder(raw)
    out: dict[str, _Decoded] = {topic: _Decoded() for topic in expected}
    for msg in raw.messages:
        if msg.topic not in out:
            continue
        try:
            decoded = decode(msg)
            stamp = header_stamp(decoded)
        except (MessageConversionError, ValueError, IndexError, KeyError, UnicodeDecodeError) as exc:
            notes.append(f"{msg.topic} at log time {msg.log_time_ns} ns: undecodable message dropped ({exc})")
            continue
        slot = out[msg.topic]
        if stamp in slot.by_stamp:
            notes.append(f"{msg.topic} stamp {stamp}: duplicate message dropped (kept the first)")
            continue
        slot.by_stamp[stamp] = decoded
        slot.order.append(stamp)
    return out


class _CameraInfoPicker:
    """camera_info for a stamp: same stamp, else the only one (latched), else the latest earlier one."""

    def __init__(self, decoded: _Decoded, topic: str) -> None:
        self.decoded, self.topic = decoded, topic
        self._converted: dict[Stamp, CameraIntrinsics | str] = {}
        self.stamps = sorted(decoded.by_stamp)

    def _convert(self, stamp: Stamp) -> CameraIntrinsics:
        if stamp not in self._converted:
            try:
                self._converted[stamp] = intrinsics_from_camera_info(self.decoded.by_stamp[stamp])
            except MessageConversionError as exc:
                self._converted[stamp] = f"{self.topic} stamp {stamp}: {exc}"
        result = self._converted[stamp]
        if isinstance(result, str):
            raise BagError(result)
        return result

    def pick(self, stamp: Stamp) -> tuple[CameraIntrinsics, Stamp]:
        if stamp in self.decoded.by_stamp:
            return self._convert(stamp), stamp
        if len(self.stamps) == 1:
            return self._convert(self.stamps[0]), self.stamps[0]
        earlier = [s for s in self.stamps if s <= stamp]
        if not earlier:
            raise BagError(f"{self.topic}: no camera_info with stamp {stamp} or before it (none latched)")
        return self._convert(earlier[-1]), earlier[-1]


def _check_size(camera: CameraIntrinsics, shape: tuple[int, ...], topic: str, stamp: Stamp, info_topic: str) -> None:
    height, width = shape[:2]
    if (camera.width, camera.height) != (width, height):
        raise BagError(
            f"{topic} stamp {stamp}: image is {width}x{height} but {info_topic} says "
            f"{camera.width}x{camera.height} (expected the same size)"
        )


def _frame(
    stamp: Stamp, image: Any, mask_msg: Any, cameras: _CameraInfoPicker, topics: CaptureTopics, notes: list[str]
) -> Frame:
    try:
        rgb = image_to_rgb8(image)
    except MessageConversionError as exc:
        raise BagError(f"{topics.image} stamp {stamp}: {exc}") from None
    try:
        mask = mask_from_image(mask_msg)
    except MessageConversionError as exc:
        raise BagError(f"{topics.probe_mask} stamp {stamp}: {exc}") from None
    if mask.shape != rgb.shape[:2]:
        raise BagError(
            f"{topics.probe_mask} stamp {stamp}: mask is {mask.shape[1]}x{mask.shape[0]}, "
            f"expected the image size {rgb.shape[1]}x{rgb.shape[0]}"
        )
    camera, info_stamp = cameras.pick(stamp)
    _check_size(camera, rgb.shape, topics.image, stamp, topics.camera_info)
    if info_stamp != stamp and len(cameras.stamps) > 1:
        notes.append(f"{topics.image} stamp {stamp}: no {topics.camera_info} with that stamp; used the one of {info_stamp}")
    frame_id = str(image.header.frame_id) or "camera_optical_frame"
    return Frame(stamp=stamp, rgb=rgb, mask=mask, camera=camera, frame_id=frame_id)


def _require_topics(path: str, raw: RawBag, decoded: dict[str, _Decoded], topics: CaptureTopics) -> None:
    present = sorted(raw.topic_types)
    for topic, msgtype in ((topics.image, IMAGE_TYPE), (topics.probe_mask, IMAGE_TYPE), (topics.camera_info, CAMERA_INFO_TYPE)):
        if not decoded[topic].by_stamp:
            lost = f" (the file is damaged: {'; '.join(raw.damage)})" if raw.damage else ""
            raise BagError(
                f"{path}: no {msgtype} messages on {topic}{lost}; topics present: {', '.join(present) or 'none'}"
            )


def _ground_truth(decoded: dict[str, _Decoded], topics: CaptureTopics, frames: list[Frame], notes: list[str]) -> GroundTruth:
    truth = GroundTruth()
    frame_ids: list[str] = []
    for stamp in decoded[topics.ground_truth_pose].order:
        try:
            pose_stamp, frame_id, T_world_camera = matrix_from_pose_stamped(decoded[topics.ground_truth_pose].by_stamp[stamp])
        except MessageConversionError as exc:
            notes.append(f"{topics.ground_truth_pose} stamp {stamp}: dropped ({exc})")
            continue
        truth.T_world_camera[pose_stamp] = T_world_camera
        frame_ids.append(frame_id)
    eval_images, eval_poses = decoded[topics.eval_image], decoded[topics.eval_pose]
    eval_cams = _CameraInfoPicker(decoded[topics.eval_camera_info], topics.eval_camera_info)
    for stamp in sorted(eval_images.by_stamp):
        if stamp not in eval_poses.by_stamp:
            notes.append(f"{topics.eval_image} stamp {stamp}: dropped (no {topics.eval_pose} with that stamp)")
            continue
        try:
            rgb = image_to_rgb8(eval_images.by_stamp[stamp])
            _, frame_id, T_world_camera = matrix_from_pose_stamped(eval_poses.by_stamp[stamp])
            if eval_cams.stamps:
                camera, _ = eval_cams.pick(stamp)
            elif frames:
                camera = frames[0].camera  # the contract: training intrinsics apply where /eval/camera_info is absent
            else:
                raise BagError(f"no {topics.eval_camera_info} and no training camera")
            _check_size(camera, rgb.shape, topics.eval_image, stamp, topics.eval_camera_info)
        except (MessageConversionError, BagError) as exc:
            notes.append(f"{topics.eval_image} stamp {stamp}: held-out view dropped ({exc})")
            continue
        truth.eval_views.append(EvalView(stamp=stamp, rgb=rgb, camera=camera, T_world_camera=T_world_camera))
        frame_ids.append(frame_id)
    for stamp in sorted(set(eval_poses.by_stamp) - set(eval_images.by_stamp)):
        notes.append(f"{topics.eval_pose} stamp {stamp}: ignored (no {topics.eval_image} with that stamp)")
    if frame_ids:
        truth.frame_id = frame_ids[0]
        if len(set(frame_ids)) > 1:
            notes.append(f"ground truth uses several frame_ids {sorted(set(frame_ids))}; kept {frame_ids[0]!r}")
    return truth


def read_capture_bag(path: str | os.PathLike, topics: CaptureTopics | None = None) -> CaptureBag:
    """Training frames and (separately) ground truth of a capture bag.

    Args:
        path: an .mcap file or a rosbag2 directory (metadata.yaml + .mcap files).
        topics: topic names; the contract's defaults where None.

    Returns:
        CaptureBag with frames sorted by stamp (rgb uint8 [H,W,3], mask bool [H,W],
        intrinsics), ground_truth holding /ground_truth and /eval content only, and
        notes saying what was dropped or lost and why (empty for a clean bag).

    Raises:
        BagError: one line naming the topic, stamp and expectation, when the path is
        missing or not MCAP, a required topic is absent, or no complete frame is left.
    """
    topics = topics or CaptureTopics()
    path_str = str(path)
    raw = read_raw_bag(path)
    notes = list(raw.notes)
    decoded = _decode_topics(raw, topics, notes)
    _require_topics(path_str, raw, decoded, topics)
    images, masks = decoded[topics.image], decoded[topics.probe_mask]
    cameras = _CameraInfoPicker(decoded[topics.camera_info], topics.camera_info)
    frames: list[Frame] = []
    dropped: list[str] = []
    for stamp in sorted(images.by_stamp):
        if stamp not in masks.by_stamp:
            dropped.append(f"{topics.image} stamp {stamp}: no {topics.probe_mask} with that stamp (expected one mask per image)")
            continue
        try:
            frames.append(_frame(stamp, images.by_stamp[stamp], masks.by_stamp[stamp], cameras, topics, notes))
        except BagError as exc:
            dropped.append(str(exc))
    for stamp in sorted(set(masks.by_stamp) - set(images.by_stamp)):
        dropped.append(f"{topics.probe_mask} stamp {stamp}: unpaired mask (no {topics.image} with that stamp)")
    notes += [f"dropped: {reason}" for reason in dropped]
    if not frames:
        more = f" (and {len(dropped) - 1} more problems)" if len(dropped) > 1 else ""
        first = dropped[0] if dropped else "no image"
        lost = f" (the file is damaged: {'; '.join(raw.damage)})" if raw.damage else ""
        raise BagError(f"{path_str}: no complete frame{lost}: {first}{more}")
    for frame in frames:
        if not frame.mask.any():
            notes.append(f"{topics.probe_mask} stamp {frame.stamp}: mask is empty (no probe pixels); frame kept")
    if dropped or raw.truncated:
        kept = ", ".join(str(f.stamp) for f in frames)
        unknown = " (the damaged part may have held more)" if raw.truncated else ""
        notes.append(f"kept {len(frames)} of {len(images.by_stamp)} frames read{unknown}: {kept}")
    truth = _ground_truth(decoded, topics, frames, notes)
    return CaptureBag(frames=frames, ground_truth=truth, notes=notes)


def frames_summary(bag: CaptureBag) -> str:
    """One line: number of frames, image size, eval views (for logs)."""
    if not bag.frames:
        return "0 frames"
    h, w = bag.frames[0].rgb.shape[:2]
    probe = np.mean([f.mask.mean() for f in bag.frames])
    return (
        f"{len(bag.frames)} frames {w}x{h}, probe covers {100 * probe:.1f} % of pixels, "
        f"{len(bag.ground_truth.eval_views)} held-out views, {len(bag.ground_truth.T_world_camera)} ground-truth poses"
    )
