"""Keyframe scheduling: which queued frames become keyframes, when frames are taken, when to refine.

Holds the keyframe records (frame, current estimate, published pose, latencies); no pipeline in here:
the worker registers what this accepts and reports back what the pipeline estimated.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from poseprobe_ros.core.types import Frame
from poseprobe_ros.keyframes import Decision, KeyframeSelector, mask_fraction
from poseprobe_ros.pairing import InputProblem, ProblemKind
from poseprobe_ros.session.config import KeyframePose, SessionConfig
from poseprobe_ros.session.geometry import pose_moved
from poseprobe_ros.session.inputs import Queued


@dataclass
class KeyframeRecord:
    """One keyframe: its frame, the pipeline's estimate, the pose last published and its latencies."""

    index: int
    frame: Frame
    arrival_mono_ns: int
    estimate: Any = None
    published_T: np.ndarray | None = None
    first_pose_s: float | None = None
    refined_s: float | None = None


@dataclass
class Verdict:
    """Whether a queued frame goes to registration; else what to count and report."""

    accept: bool
    decision: Decision | None = None
    """The stream selection's decision, committed once the frame is registered."""
    counter: str = ""
    rejection: str = ""
    problem: InputProblem | None = None


def _registered(k: KeyframeRecord) -> bool:
    return k.estimate is not None and k.estimate.registered


class KeyframeScheduler:
    """Keyframe selection, the refinement budget and the keyframe records (worker-owned; `lock` guards changes)."""

    def __init__(self, config: Callable[[], SessionConfig], selector: KeyframeSelector | None = None,
                 mask_topic: str = "probe_mask", lock: threading.RLock | None = None) -> None:
        self._config = config
        self.selector = selector or KeyframeSelector(config().selection)
        self._mask_topic = mask_topic
        self._lock = lock or threading.RLock()
        self.keyframes: list[KeyframeRecord] = []
        self._next_index = 0
        self.steps_since_keyframe = 0
        self.refine_paused = False
        self.last_selection = 0.0

    def registered(self) -> int:
        return sum(1 for k in self.keyframes if _registered(k))

    def is_full(self) -> bool:
        return len(self.keyframes) >= self._config().selection.max_keyframes

    def wants_refinement(self, pipeline_ready: bool = True) -> bool:
        """Refine now: enough registered views and budget left since the latest keyframe."""
        cfg = self._config()
        if not pipeline_ready or self.refine_paused or self.registered() < cfg.min_views_to_refine:
            return False
        return cfg.max_refine_steps < 0 or self.steps_since_keyframe < cfg.max_refine_steps

    def frames_due(self, queued: bool, pipeline_ready: bool = True, now: float | None = None) -> bool:
        """Take a queued frame now: always in views mode or when idle, else once per selection period."""
        if not queued:
            return False
        cfg = self._config()
        if cfg.keyframe_mode == "views" or not self.wants_refinement(pipeline_ready):
            return True
        return (time.monotonic() if now is None else now) - self.last_selection >= cfg.selection_period_s

    def chunk_steps(self) -> int:
        """Steps of the next refine() call."""
        cfg = self._config()
        steps = cfg.refine_chunk_steps
        if cfg.max_refine_steps >= 0:
            steps = min(steps, cfg.max_refine_steps - self.steps_since_keyframe)
        return steps

    def judge(self, item: Queued) -> Verdict:
        """Whether `item` goes to registration (stream: the selector's decision; views: the probe is visible)."""
        cfg = self._config()
        frame = item.frame
        self.last_selection = time.monotonic()
        full = self.is_full()
        if full and not cfg.replaces_keyframes(item.forced):
            return Verdict(False, counter="dropped_keyframes_full")
        if cfg.keyframe_mode == "stream":
            decision = self.selector.consider(frame.rgb, frame.mask, frame.camera, force=item.forced, gap_s=item.gap_s,
                                              full=full)
            if decision.accept:
                return Verdict(True, decision)
            if full:
                return Verdict(False, decision, counter="dropped_keyframes_full")
            problem = None
            if decision.reason.startswith("probe not visible"):
                problem = InputProblem(ProblemKind.PROBE_NOT_VISIBLE, self._mask_topic, frame.stamp, decision.reason)
            return Verdict(False, decision, "rejected_frames", f"{frame.stamp}: {decision.reason}", problem)
        fraction = mask_fraction(frame.mask)
        if fraction < cfg.selection.min_mask_fraction and not item.forced:
            why = (f"probe covers {fraction:.4f} of the image (< min_mask_fraction "
                   f"{cfg.selection.min_mask_fraction:g}); frame not used as a keyframe")
            return Verdict(False, problem=InputProblem(ProblemKind.PROBE_NOT_VISIBLE, self._mask_topic, frame.stamp, why))
        return Verdict(True)

    def replacing(self, verdict: Verdict) -> KeyframeRecord | None:
        """The keyframe an accepted stream frame replaces (coverage), or None when it is added."""
        if verdict.decision is None or verdict.decision.replaces is None:
            return None
        return next((k for k in self.keyframes if k.index == verdict.decision.replaces), None)

    def add(self, item: Queued, estimate: Any, verdict: Verdict) -> KeyframeRecord:
        """The pipeline took the frame: it is a keyframe now (in place of the one it replaces, if any) and the
        refinement budget starts again."""
        old = self.replacing(verdict)
        with self._lock:
            record = KeyframeRecord(self._next_index, item.frame, item.arrival_mono_ns, estimate)
            self._next_index += 1
            if old is not None:
                self.keyframes.remove(old)
            self.keyframes.append(record)
            self.steps_since_keyframe = 0
            self.refine_paused = False
        if verdict.decision is not None:
            self.selector.commit(verdict.decision, record.index)
        return record

    def any_unregistered(self) -> bool:
        return any(k.estimate is not None and not k.estimate.registered for k in self.keyframes)

    def refined(self, done: int, interrupted: bool) -> None:
        """A refine() call made `done` steps; none without an interruption = nothing left until a new keyframe."""
        with self._lock:
            self.steps_since_keyframe += done
            if done == 0 and not interrupted:
                self.refine_paused = True

    def pause(self) -> None:
        with self._lock:
            self.refine_paused = True

    def reset(self) -> None:
        with self._lock:
            self.keyframes = []
            self._next_index = 0
            self.steps_since_keyframe = 0
            self.refine_paused = False
        self.selector.reset()

    def latest_registered(self) -> KeyframeRecord | None:
        return next((k for k in reversed(self.keyframes) if k.published_T is not None), None)

    def registered_keyframes(self) -> list[tuple[Frame, np.ndarray]]:
        """(frame, T_probe_camera) of every registered keyframe, in order."""
        return [(k.frame, np.asarray(k.estimate.T_probe_camera, dtype=np.float64)) for k in self.keyframes
                if _registered(k)]

    def sync(self, estimates: list, refined: bool, iteration: int,
             now_ns: int | None = None) -> tuple[list[KeyframePose], bool]:
        """Take the pipeline's estimates: the poses that are new or moved (to publish), and whether a published
        pose was withdrawn (its view is no longer trusted); latencies recorded."""
        cfg = self._config()
        now_ns = time.monotonic_ns() if now_ns is None else now_ns
        by_stamp = {e.stamp: e for e in estimates}
        changed: list[KeyframePose] = []
        withdrawn = False
        for kf in self.keyframes:
            est = by_stamp.get(kf.frame.stamp)
            if est is None:
                continue
            kf.estimate = est
            if not est.registered or est.T_probe_camera is None:
                withdrawn |= kf.published_T is not None
                kf.published_T = None
                continue
            T = np.asarray(est.T_probe_camera, dtype=np.float64)
            if not pose_moved(kf.published_T, T, cfg.pose_change_deg, cfg.pose_change_rel):
                continue
            was_published = kf.published_T is not None
            kf.published_T = T.copy()
            elapsed = (now_ns - kf.arrival_mono_ns) / 1e9
            if kf.first_pose_s is None:
                kf.first_pose_s = elapsed
            elif refined:
                kf.refined_s = elapsed
            changed.append(KeyframePose(kf.index, kf.frame.stamp, T, kf.frame.frame_id, refined and was_published,
                                        iteration))
        return changed, withdrawn

    def published(self, iteration: int) -> list[KeyframePose]:
        """Every keyframe pose published so far (~/keyframe_poses)."""
        return [KeyframePose(k.index, k.frame.stamp, k.published_T, k.frame.frame_id, False, iteration)
                for k in self.keyframes if k.published_T is not None]
