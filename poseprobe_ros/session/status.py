"""Diagnostics of the session: the status fields, the SessionStatus built from them, rate-limited publication."""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from poseprobe_ros.pairing import InputProblem, ProblemKind
from poseprobe_ros.session.config import SessionState, SessionStatus

WARN_FOR_S = 10.0
"""A bad input keeps the status at WARN this long."""
STALL_S = 5.0
"""camera_info arriving with no image (or mask) this long is reported: the usual cause is a topic name or QoS."""


def new_counters() -> dict[str, int]:
    """Every counter on /diagnostics, at zero."""
    names = ["camera_infos_received", "frames_paired", "dropped_unpaired", "dropped_queue_full",
             "dropped_keyframes_full", "rejected_frames", "registration_failed", "worker_errors", "resets",
             "arm_poses_received", "replaced_keyframes"]
    return {**{n: 0 for n in names}, **{f"bad_input_{kind.value}": 0 for kind in ProblemKind}}


@dataclass
class StatusFields:
    """The plain state behind SessionStatus."""

    state: SessionState = SessionState.STARTING
    iteration: int = 0
    losses: dict = field(default_factory=dict)
    last_error: str = ""
    last_problem: str = ""
    last_problem_mono: float = 0.0
    last_rejection: str = ""
    input_stall: str = ""
    counters: dict = field(default_factory=new_counters)


def silent_for(info_first: float | None, info_last: float | None, last: float | None, now: float,
               stall_s: float = STALL_S) -> float | None:
    """Seconds a topic (last message at `last`) is silent while camera_info arrives, None if no stall: a stream
    that ended is none (a topic once seen stalls only while camera_info keeps coming)."""
    if info_first is None or info_last is None:
        return None
    if last is None:
        silent = now - info_first
    elif info_last - last >= stall_s:
        silent = now - last
    else:
        return None
    return silent if silent >= stall_s else None


@dataclass
class Arrivals:
    """When the inputs last arrived (steady clock, s): the evidence for an 'image or mask missing' warning."""

    image: float | None = None
    mask: float | None = None
    info_first: float | None = None
    info_last: float | None = None

    def note(self, kind: str, now: float | None = None) -> None:
        """`kind` ('image', 'mask' or 'camera_info') arrived now."""
        now = time.monotonic() if now is None else now
        if kind == "camera_info":
            self.info_first = now if self.info_first is None else self.info_first
            self.info_last = now
        else:
            setattr(self, kind, now)

    def stall(self, topics: Sequence[str], hint: Callable[[str], str], now: float | None = None) -> str:
        """'' or one line per silent input naming it, what its publishers offer (`hint(topic)`) and the fix."""
        now = time.monotonic() if now is None else now
        image_topic, mask_topic, info_topic = topics
        lines = []
        for what, topic, last in (("image", image_topic, self.image), ("mask", mask_topic, self.mask)):
            silent = silent_for(self.info_first, self.info_last, last, now)
            if silent is not None:
                lines.append(
                    f"camera_info received on {info_topic} but no {what} on {topic} for {silent:.0f} s: {hint(topic)}; "
                    f"check the topic name, or set qos_overrides.{topic}.subscription.reliability to match the publisher"
                )
        return "; ".join(lines)


def scene_text(training: bool, trained: bool, failure: str) -> str:
    """SessionStatus.scene: 'training', 'trained' or 'none', and the latest failure if any."""
    state = "training" if training else "trained" if trained else "none"
    return state + (f"; last training failed: {failure}" if failure else "")


def build_status(fields: StatusFields, keyframes: Sequence, scene: str, training_keyframes: int | None,
                 now: float, arm: str = "off") -> SessionStatus:
    """SessionStatus from plain state; `keyframes` carry `.estimate`, `.first_pose_s`, `.refined_s`."""
    warn_recent = bool(fields.last_problem) and now - fields.last_problem_mono < WARN_FOR_S
    error = fields.state == SessionState.ERROR
    message = fields.state.value
    if training_keyframes is not None:
        message += f"; scene model training on {training_keyframes} keyframes"
    if error and fields.last_error:
        message += f": {fields.last_error}"
    elif warn_recent:
        message += f"; bad input: {fields.last_problem}"
    if fields.input_stall and not error:
        message += f"; inputs missing: {fields.input_stall}"
    return SessionStatus(
        state=fields.state.value,
        level=2 if error else (1 if warn_recent or fields.input_stall else 0),
        message=message,
        keyframes=len(keyframes),
        registered=sum(1 for k in keyframes if k.estimate is not None and k.estimate.registered),
        iteration=fields.iteration,
        losses=dict(fields.losses),
        last_error=fields.last_error,
        last_problem=fields.last_problem,
        last_rejection=fields.last_rejection,
        counters=dict(fields.counters),
        latency_first_pose_s=[k.first_pose_s for k in keyframes],
        latency_refined_s=[k.refined_s for k in keyframes],
        scene=scene,
        arm=arm,
        input_stall=fields.input_stall,
    )


class StatusBoard:
    """The status fields under the session's lock, and their publication (at most 2 Hz, 20 Hz when forced).

    Args:
        snapshot: the whole SessionStatus (the session adds keyframes and the scene to these fields).
        publish: the outputs' `publish_status`.
    """

    def __init__(self, snapshot: Callable[[], SessionStatus], publish: Callable[[SessionStatus], None],
                 log: Callable[[str, str], None], lock: threading.RLock | None = None,
                 on_problem: Callable[[InputProblem], None] | None = None) -> None:
        self.fields = StatusFields()
        self.lock = lock or threading.RLock()
        self._snapshot = snapshot
        self._publish = publish
        self._log = log
        self._on_problem = on_problem
        self._last_pub = 0.0

    @property
    def state(self) -> SessionState:
        return self.fields.state

    def count(self, name: str, n: int = 1) -> None:
        with self.lock:
            self.fields.counters[name] += n

    def set_counter(self, name: str, value: int) -> None:
        with self.lock:
            self.fields.counters[name] = value

    def note_problem(self, problem: InputProblem) -> None:
        """Count a bad input and keep it as the latest (WARN for a while); the caller publishes."""
        with self.lock:
            self.fields.counters[f"bad_input_{problem.kind.value}"] += 1
            self.fields.last_problem = problem.line()
            self.fields.last_problem_mono = time.monotonic()
        self._log("warn", problem.line())
        if self._on_problem is not None:
            self._on_problem(problem)

    def set_stall(self, text: str) -> None:
        """Show (or, with '', clear) the 'camera_info but no image/mask' warning; logged when it starts."""
        with self.lock:
            started = bool(text) and not self.fields.input_stall
            self.fields.input_stall = text
        if started:
            self._log("warn", text)

    def reject(self, text: str, counter: str) -> None:
        """A frame was not made a keyframe (or not registered): count it, keep why."""
        with self.lock:
            self.fields.counters[counter] += 1
            self.fields.last_rejection = text

    def progress(self, iteration: int, info: dict) -> None:
        """Refinement step `iteration` done; keep its numeric losses."""
        losses = {str(k): float(v) for k, v in info.items() if isinstance(v, (int, float, np.floating, np.integer))}
        with self.lock:
            self.fields.iteration = iteration
            if losses:
                self.fields.losses = losses

    def fail(self, text: str) -> None:
        """A worker error: ERROR state with `text` as the last error."""
        with self.lock:
            self.fields.last_error = text
            self.fields.counters["worker_errors"] += 1
            self.fields.state = SessionState.ERROR

    def clear_error(self) -> None:
        with self.lock:
            if self.fields.state == SessionState.ERROR:
                self.fields.last_error = ""

    def reset(self) -> None:
        """~/reset: forget iteration, losses, errors and problems; counters stay (resets + 1)."""
        with self.lock:
            f = self.fields
            f.iteration, f.losses, f.last_error, f.last_problem, f.last_rejection = 0, {}, "", "", ""
            f.counters["resets"] += 1

    def set_state(self, state: SessionState, publish: bool = True) -> None:
        with self.lock:
            changed = state != self.fields.state
            self.fields.state = state
        if changed and publish:
            self.publish(force=True)

    def publish(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_pub < 0.5:
            return
        if force and now - self._last_pub < 0.05:
            return  # at most 20 Hz even under a flood of bad input
        self._last_pub = now
        try:
            self._publish(self._snapshot())
        except Exception as exc:  # a sink failure must not kill the caller's thread
            self._log("error", f"publishing status failed: {type(exc).__name__}: {exc}")
