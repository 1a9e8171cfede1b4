"""Input side of the session: stamp pairing (pairing.py), conversion and checks, the bounded frame queue.

Drop policy: paired frames wait in a queue of `queue_size` (stream mode; the oldest frame that is neither
forced nor a still shot is dropped when full) or of the remaining keyframe budget (views mode, and still shots
in stream mode: frames past `max_keyframes` are dropped, save in stream mode with `coverage_margin`, where a frame
may replace a keyframe). With `block_when_full` the producer waits instead.
Every drop is counted on the status.
"""
from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable

from msg_conventions.image import image_to_rgb8, mask_from_image
from msg_conventions.stamp import stamp_to_ns
from poseprobe_ros.core.errors import MessageConversionError
from poseprobe_ros.core.types import Frame
from poseprobe_ros.keyframes import is_still_shot
from poseprobe_ros.pairing import InputProblem, PairedInput, PairingResult, ProblemKind, StampPairer
from poseprobe_ros.session.config import SessionConfig
from poseprobe_ros.session.status import Arrivals, StatusBoard


def frame_from_pair(pair: PairedInput, image_topic: str = "image", mask_topic: str = "probe_mask") -> Frame:
    """Convert a raw pair to a Frame; MessageConversionError names topic and stamp."""
    try:
        rgb = image_to_rgb8(pair.image)
    except MessageConversionError as exc:
        raise MessageConversionError(f"{image_topic} @ {pair.stamp}: {exc}") from None
    try:
        mask = mask_from_image(pair.mask)
    except MessageConversionError as exc:
        raise MessageConversionError(f"{mask_topic} @ {pair.stamp}: {exc}") from None
    frame_id = str(getattr(getattr(pair.image, "header", None), "frame_id", "") or "")
    if not frame_id and isinstance(pair.image, dict):
        frame_id = str(pair.image.get("header", {}).get("frame_id", ""))
    return Frame(stamp=pair.stamp, rgb=rgb, mask=mask, camera=pair.camera, frame_id=frame_id or "camera_optical_frame")


@dataclass
class Queued:
    """A paired frame waiting for the worker."""

    frame: Frame
    arrival_mono_ns: int
    forced: bool
    gap_s: float | None = None
    """Seconds from the previous paired frame's stamp to this one's (None for the first)."""
    still: bool = False
    """A still shot in stream mode (keyframes.is_still_shot): queued like a view, never dropped for a stream frame."""


class InputGate:
    """Pairs and checks the inputs and queues the frames for the worker (any thread; under the session lock).

    Args:
        config: the session's current config.
        held: (keyframes kept, frame in the worker's hands) -- the room left for views mode.
        wake: the session's condition (its lock guards the queue).
    """

    def __init__(self, config: Callable[[], SessionConfig], board: StatusBoard, held: Callable[[], tuple[int, int]],
                 wake: threading.Condition, stop: threading.Event,
                 topics: tuple[str, str, str] = ("image", "probe_mask", "camera_info")) -> None:
        self._config = config
        self._board = board
        self._held = held
        self._wake = wake
        self._stop = stop
        self.topics = topics
        self.pairer = StampPairer(config().pairing, *topics)
        self.queue: deque[Queued] = deque()
        self.force_next = False
        self.arrivals = Arrivals()
        self._last_stamp_ns: int | None = None  # of the previous paired frame

    def offer(self, step: Callable[[StampPairer, int], PairingResult], now_ns: int | None = None) -> None:
        """Run one pairing step (add a message, poll, flush) and queue the frames it releases."""
        now = time.monotonic_ns() if now_ns is None else int(now_ns)
        with self._wake:
            result = step(self.pairer, now)
            self._board.set_counter("dropped_unpaired", self.pairer.dropped_unpaired)
            for problem in result.problems:
                self._board.note_problem(problem)
        for pair in result.ready:
            self.accept(pair)
        if result.problems:
            self._board.publish(force=True)

    def report(self, problem: InputProblem) -> None:
        """Count and show a bad input (the status is published at once)."""
        self._board.note_problem(problem)
        self._board.publish(force=True)

    def accept(self, pair: PairedInput) -> None:
        """Convert and check a pair; a good frame goes to the queue."""
        image_topic, mask_topic = self.topics[0], self.topics[1]
        try:
            frame = frame_from_pair(pair, image_topic, mask_topic)
        except MessageConversionError as exc:
            kind = ProblemKind.WRONG_ENCODING if "encoding" in str(exc) else ProblemKind.BAD_MESSAGE
            topic = mask_topic if str(exc).startswith(mask_topic) else image_topic
            self.report(InputProblem(kind, topic, pair.stamp, str(exc).split(": ", 1)[-1] + "; frame dropped"))
            return
        if not frame.mask.any():
            self.report(InputProblem(ProblemKind.EMPTY_MASK, mask_topic, pair.stamp,
                                     "mask has no probe pixels; frame dropped"))
            return
        self.admit(frame, time.monotonic_ns())

    def admit(self, frame: Frame, arrival_ns: int) -> bool:
        """Queue a frame by the drop policy; False when it was dropped."""
        cfg = self._config()
        with self._wake:
            self._board.count("frames_paired")
            forced, self.force_next = self.force_next, False
            stamp_ns = stamp_to_ns(frame.stamp)
            gap_s = None if self._last_stamp_ns is None else (stamp_ns - self._last_stamp_ns) * 1e-9
            self._last_stamp_ns = stamp_ns
            still = cfg.keyframe_mode == "stream" and is_still_shot(gap_s, cfg.selection)
            kept, busy = self._held()
            # stream keyframes full: a frame may still replace one for coverage (keyframes.py), so it is judged
            replaceable = cfg.replaces_keyframes(forced)
            if cfg.keyframe_mode == "views" or still:
                room = cfg.selection.max_keyframes - kept - len(self.queue) - busy
                if room <= 0 and replaceable:
                    capacity = cfg.queue_size
                elif room <= 0 and not cfg.block_when_full:
                    self._board.count("dropped_keyframes_full")
                    return False
                else:
                    capacity = max(1, cfg.selection.max_keyframes)
            else:
                if kept >= cfg.selection.max_keyframes and not replaceable:
                    self._board.count("dropped_keyframes_full")
                    return False
                capacity = cfg.queue_size
            item = Queued(frame, arrival_ns, forced, gap_s, still)
            if cfg.block_when_full:
                while len(self.queue) >= capacity and not self._stop.is_set():
                    self._wake.wait(0.05)
            elif not self._make_room(item, capacity):
                return False
            self.queue.append(item)
            self._wake.notify_all()
        return True

    def _make_room(self, item: Queued, capacity: int) -> bool:
        """Latest wins: drop the oldest frame that is neither forced nor a still shot until `item` fits; False
        (`item` dropped) when only such frames wait and `item` is a plain stream frame."""
        while len(self.queue) >= capacity:
            victim = next((q for q in self.queue if not (q.forced or q.still)), None)
            if victim is None and not (item.forced or item.still):
                self._board.count("dropped_queue_full")
                return False
            self.queue.remove(victim if victim is not None else self.queue[0])
            self._board.count("dropped_queue_full")
        return True

    def clear(self) -> None:
        """~/reset: drop what waits, pairing buffers included."""
        with self._wake:
            self.queue.clear()
            self.pairer.clear()
            self.force_next = False
            self._last_stamp_ns = None

    def configure(self, config: SessionConfig) -> None:
        self.pairer.config = config.pairing

    def offer_image(self, msg: Any, now_ns: int | None = None) -> None:
        self.arrivals.note("image")
        self.offer(lambda pairer, now: pairer.add_image(msg, now), now_ns)

    def offer_mask(self, msg: Any, now_ns: int | None = None) -> None:
        self.arrivals.note("mask")
        self.offer(lambda pairer, now: pairer.add_mask(msg, now), now_ns)

    def offer_camera_info(self, msg: Any, now_ns: int | None = None) -> None:
        self._board.count("camera_infos_received")
        self.arrivals.note("camera_info")
        self.offer(lambda pairer, now: pairer.add_camera_info(msg, now), now_ns)
