"""Input pairing: image + probe mask (+ camera_info) matched by exact header.stamp, in bounded buffers.

Convention: stamps are compared as integer (sec, nanosec) pairs, never floats. All
times passed in (`now_ns`) are integer nanoseconds of one monotonic clock chosen by
the caller: the node passes its steady clock, the replay passes bag log time, so
the same waiting rules hold live and offline. Messages are any objects (or dicts)
with the ROS field names; this module imports no rclpy and converts nothing but
camera_info (small); images and masks are held raw until they pair.

Drop policy (bounded memory whatever the input rate): at most `buffer_size`
incomplete stamps and `buffer_bytes` raw bytes are held; when either bound is hit
the oldest incomplete stamp is dropped (counted as `dropped_unpaired`), and
an incomplete stamp older than `pair_timeout_s` is dropped the same way.
"""
from __future__ import annotations

import enum
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

from msg_conventions.camera_info import intrinsics_from_camera_info
from msg_conventions.fields import get_field
from msg_conventions.image import COLOUR_ENCODINGS, MASK_ENCODINGS
from msg_conventions.stamp import header_stamp
from poseprobe_ros.core.errors import MessageConversionError
from poseprobe_ros.core.types import CameraIntrinsics, Stamp

NS_PER_S = 1_000_000_000


class ProblemKind(str, enum.Enum):
    """Kinds of bad input; each has its own counter on /diagnostics."""

    WRONG_ENCODING = "wrong_encoding"
    SIZE_MISMATCH = "size_mismatch"
    BAD_MESSAGE = "bad_message"
    BAD_CAMERA_INFO = "bad_camera_info"
    MISSING_CAMERA_INFO = "missing_camera_info"
    MASK_WITHOUT_IMAGE = "mask_without_image"
    IMAGE_WITHOUT_MASK = "image_without_mask"
    DUPLICATE_STAMP = "duplicate_stamp"
    EMPTY_MASK = "empty_mask"
    PROBE_NOT_VISIBLE = "probe_not_visible"
    BAD_ARM_POSE = "bad_arm_pose"


@dataclass(frozen=True)
class InputProblem:
    """One bad-input event: which topic, which stamp, what was expected."""

    kind: ProblemKind
    topic: str
    stamp: Stamp | None
    message: str

    def line(self) -> str:
        """One line for a log or a terminal: `topic @ stamp: message`."""
        at = f" @ {self.stamp.to_tum()}" if self.stamp is not None else ""
        return f"{self.topic}{at}: {self.message}"


@dataclass
class PairingConfig:
    """Bounds and waiting rules of the stamp pairing buffers."""

    buffer_size: int = field(default=8, metadata={"param": "pair_buffer_size", "range": (1, None)})
    """Most stamps held waiting for their other half (image or mask)."""
    buffer_mb: float = field(default=160.0, metadata={"param": "pair_buffer_mb", "above": 0.0})
    """Most raw image+mask bytes held waiting (MiB); the oldest stamp goes first."""
    pair_timeout_s: float = field(default=2.0, metadata={"param": True, "above": 0.0})
    """An image without its mask (or the reverse) is dropped after this long."""
    camera_info_wait_s: float = field(default=0.5, metadata={"param": True, "range": (0.0, None)})
    """How long a paired image waits for a camera_info with its own stamp once per-frame infos were seen."""
    camera_info_timeout_s: float = field(default=10.0, metadata={"param": True, "above": 0.0})
    """A complete image + mask pair with no camera_info at all yet is held this long (not `pair_timeout_s`)
    before it is dropped. Why: a latched camera_info reaches a transient-local subscription only after DDS
    discovery, which can take seconds on a loaded machine; a shorter wait loses the first keyframes."""
    camera_info_cache: int = 64
    """camera_infos remembered by stamp."""


@dataclass
class PairedInput:
    """An image, its mask and its intrinsics with the same header.stamp, still raw (not converted)."""

    stamp: Stamp
    image: Any
    mask: Any
    camera: CameraIntrinsics
    camera_info_exact: bool
    """True when the camera_info had the image's own stamp; False for a latched/latest one."""
    arrival_ns: int
    """`now_ns` when the pair became complete (the keyframe's arrival, for latency)."""


@dataclass
class PairingResult:
    """What one call produced: complete pairs and bad-input problems, in order."""

    ready: list[PairedInput] = field(default_factory=list)
    problems: list[InputProblem] = field(default_factory=list)

    def extend(self, other: "PairingResult") -> None:
        self.ready += other.ready
        self.problems += other.problems


@dataclass
class _Partial:
    first_ns: int
    image: Any = None
    mask: Any = None
    nbytes: int = 0
    complete_ns: int | None = None
    info_missing_reported: bool = False


def _nbytes(msg: Any) -> int:
    try:
        return len(get_field(msg, "data", "Image"))
    except (MessageConversionError, TypeError):
        return 0


def _size(msg: Any) -> tuple[int, int]:
    return int(get_field(msg, "width", "Image")), int(get_field(msg, "height", "Image"))


class StampPairer:
    """Pairs image, mask and camera_info by exact stamp with bounded buffers (not thread-safe; lock outside).

    Camera info: an info with the image's own stamp is used when present. Without one,
    the latest info is used at once unless infos have been arriving per frame (then the
    pair waits up to `camera_info_wait_s` for its own). With no info at all the pair
    waits (reported as missing after `camera_info_wait_s`) until one arrives or `camera_info_timeout_s` passes.
    """

    def __init__(
        self,
        config: PairingConfig | None = None,
        image_topic: str = "image",
        mask_topic: str = "probe_mask",
        camera_info_topic: str = "camera_info",
    ) -> None:
        self.config = config or PairingConfig()
        self.image_topic, self.mask_topic, self.camera_info_topic = image_topic, mask_topic, camera_info_topic
        self._partials: "OrderedDict[Stamp, _Partial]" = OrderedDict()
        self._infos: "OrderedDict[Stamp, CameraIntrinsics]" = OrderedDict()
        self._latest_info: CameraIntrinsics | None = None
        self._per_frame_infos = False
        # Stamps whose image or mask was refused: the other half is dropped quietly (one problem per frame).
        self._refused: "OrderedDict[Stamp, None]" = OrderedDict()
        self.dropped_unpaired = 0

    # ---- inputs -------------------------------------------------------------------------------
    def add_image(self, msg: Any, now_ns: int) -> PairingResult:
        """Offer a colour image (rgb8/bgr8/rgba8/bgra8/mono8)."""
        return self._add(msg, now_ns, is_mask=False)

    def add_mask(self, msg: Any, now_ns: int) -> PairingResult:
        """Offer a mono8 probe mask."""
        return self._add(msg, now_ns, is_mask=True)

    def add_camera_info(self, msg: Any, now_ns: int) -> PairingResult:
        """Offer a camera_info (per frame or latched); a bad one is reported and ignored."""
        out = PairingResult()
        try:
            stamp = header_stamp(msg)
        except MessageConversionError as exc:
            out.problems.append(InputProblem(ProblemKind.BAD_MESSAGE, self.camera_info_topic, None, str(exc)))
            return out
        try:
            camera = intrinsics_from_camera_info(msg)
        except MessageConversionError as exc:
            out.problems.append(
                InputProblem(ProblemKind.BAD_CAMERA_INFO, self.camera_info_topic, stamp, f"{exc}; info ignored")
            )
            return out
        self._infos[stamp] = camera
        self._infos.move_to_end(stamp)
        while len(self._infos) > self.config.camera_info_cache:
            self._infos.popitem(last=False)
        self._latest_info = camera
        out.extend(self._release(now_ns))
        return out

    def poll(self, now_ns: int) -> PairingResult:
        """Release pairs whose waiting for a camera_info is over; drop timed-out halves."""
        out = self._release(now_ns)
        out.extend(self._expire(now_ns))
        return out

    def flush(self, now_ns: int) -> PairingResult:
        """End of input: release every complete pair that has any intrinsics; report the rest."""
        out = self._release(now_ns, final=True)
        for stamp, part in list(self._partials.items()):
            out.problems.append(self._drop(stamp, part, "end of input"))
        return out

    def clear(self) -> None:
        """Forget every held message (reset); camera_infos are kept (a latched one is sent only once)."""
        self._partials.clear()

    @property
    def held_bytes(self) -> int:
        return sum(p.nbytes for p in self._partials.values())

    @property
    def held_count(self) -> int:
        return len(self._partials)

    # ---- internals ----------------------------------------------------------------------------
    def _add(self, msg: Any, now_ns: int, is_mask: bool) -> PairingResult:
        out = PairingResult()
        topic = self.mask_topic if is_mask else self.image_topic
        try:
            stamp = header_stamp(msg)
            encoding = str(get_field(msg, "encoding", "Image"))
            _size(msg)
        except (MessageConversionError, TypeError, ValueError) as exc:
            out.problems.append(InputProblem(ProblemKind.BAD_MESSAGE, topic, None, str(exc)))
            return out
        if stamp in self._refused:
            return out  # the other half of a frame already refused and reported
        allowed = MASK_ENCODINGS if is_mask else COLOUR_ENCODINGS
        if encoding not in allowed:
            self._refuse(stamp)
            out.problems.append(
                InputProblem(
                    ProblemKind.WRONG_ENCODING,
                    topic,
                    stamp,
                    f"encoding {encoding!r} refused (expected one of {', '.join(allowed)}); frame dropped",
                )
            )
            return out
        part = self._partials.get(stamp)
        if part is None:
            part = self._partials[stamp] = _Partial(first_ns=now_ns)
        slot = "mask" if is_mask else "image"
        if getattr(part, slot) is not None:
            out.problems.append(
                InputProblem(ProblemKind.DUPLICATE_STAMP, topic, stamp, "second message with this stamp replaces the first")
            )
            part.nbytes -= _nbytes(getattr(part, slot))
        setattr(part, slot, msg)
        part.nbytes += _nbytes(msg)
        if part.image is not None and part.mask is not None:
            part.complete_ns = now_ns
            if _size(part.image) != _size(part.mask):
                (iw, ih), (mw, mh) = _size(part.image), _size(part.mask)
                self._refuse(stamp)
                out.problems.append(
                    InputProblem(
                        ProblemKind.SIZE_MISMATCH,
                        self.mask_topic,
                        stamp,
                        f"mask is {mw}x{mh} but its image is {iw}x{ih} (expected the same size); frame dropped",
                    )
                )
                return out
        out.extend(self._release(now_ns))
        out.extend(self._enforce_bounds(keep=stamp))
        out.extend(self._expire(now_ns))
        return out

    def _refuse(self, stamp: Stamp) -> None:
        self._partials.pop(stamp, None)
        self._refused[stamp] = None
        while len(self._refused) > 64:
            self._refused.popitem(last=False)

    def _camera_for(self, stamp: Stamp, part: _Partial, now_ns: int, final: bool) -> tuple[CameraIntrinsics | None, bool]:
        if stamp in self._infos:
            return self._infos[stamp], True
        if self._latest_info is None:
            return None, False
        waited = now_ns - (part.complete_ns or now_ns)
        if not self._per_frame_infos or final or waited >= self.config.camera_info_wait_s * NS_PER_S:
            return self._latest_info, False
        return None, False

    def _release(self, now_ns: int, final: bool = False) -> PairingResult:
        out = PairingResult()
        for stamp, part in list(self._partials.items()):
            if part.complete_ns is None:
                continue
            camera, exact = self._camera_for(stamp, part, now_ns, final)
            if camera is None:
                waited = now_ns - part.complete_ns
                if self._latest_info is None and not part.info_missing_reported and (
                    final or waited >= self.config.camera_info_wait_s * NS_PER_S
                ):
                    part.info_missing_reported = True
                    out.problems.append(
                        InputProblem(
                            ProblemKind.MISSING_CAMERA_INFO,
                            self.camera_info_topic,
                            stamp,
                            "no camera_info received (expected one per frame with the same stamp, or one latched); "
                            "image and mask held until one arrives",
                        )
                    )
                continue
            iw, ih = _size(part.image)
            if (camera.width, camera.height) != (iw, ih):
                self._refuse(stamp)
                out.problems.append(
                    InputProblem(
                        ProblemKind.SIZE_MISMATCH,
                        self.camera_info_topic,
                        stamp,
                        f"camera_info is {camera.width}x{camera.height} but the image is {iw}x{ih}; frame dropped",
                    )
                )
                continue
            # An exact match means infos come per frame: from now on wait a little for each one.
            self._per_frame_infos = exact
            del self._partials[stamp]
            out.ready.append(PairedInput(stamp, part.image, part.mask, camera, exact, part.complete_ns))
        return out

    def _drop(self, stamp: Stamp, part: _Partial, why: str) -> InputProblem:
        self._partials.pop(stamp, None)
        self.dropped_unpaired += 1
        if part.image is not None and part.mask is not None:
            return InputProblem(
                ProblemKind.MISSING_CAMERA_INFO,
                self.camera_info_topic,
                stamp,
                f"image and mask dropped ({why}): no camera_info ever arrived",
            )
        if part.image is None:
            return InputProblem(
                ProblemKind.MASK_WITHOUT_IMAGE,
                self.mask_topic,
                stamp,
                f"mask dropped ({why}): no image with the identical header.stamp on {self.image_topic}",
            )
        return InputProblem(
            ProblemKind.IMAGE_WITHOUT_MASK,
            self.image_topic,
            stamp,
            f"image dropped ({why}): no probe mask with the identical header.stamp on {self.mask_topic}",
        )

    def _enforce_bounds(self, keep: Stamp) -> PairingResult:
        out = PairingResult()
        cap_bytes = int(self.config.buffer_mb * 1024 * 1024)
        while len(self._partials) > 1 and (
            len(self._partials) > self.config.buffer_size or self.held_bytes > cap_bytes
        ):
            oldest = next(s for s in self._partials if s != keep)
            out.problems.append(self._drop(oldest, self._partials[oldest], "buffer full"))
        return out

    def _expire(self, now_ns: int) -> PairingResult:
        out = PairingResult()
        for stamp, part in list(self._partials.items()):
            # A pair that only lacks a camera_info waits longer than one that lacks its image or mask.
            waits_for_info = part.image is not None and part.mask is not None
            timeout_s = self.config.camera_info_timeout_s if waits_for_info else self.config.pair_timeout_s
            if now_ns - part.first_ns > timeout_s * NS_PER_S:
                out.problems.append(self._drop(stamp, part, f"waited {timeout_s:g} s"))
        return out
