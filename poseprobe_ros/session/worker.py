"""The one thread that owns the pipeline (it is not thread-safe): commands, frames, renders, refinement.

Order of work: a command, then a due frame, then the arm cell's recalibration, then a render request, then a
refinement chunk; refinement yields (`should_stop`) to any of the others.
"""
from __future__ import annotations

import threading
import traceback
from typing import Any, Callable

from poseprobe_ros.core.errors import RegistrationError
from poseprobe_ros.session.commands import CommandHandler
from poseprobe_ros.session.config import SessionConfig, SessionState
from poseprobe_ros.session.inputs import InputGate, Queued
from poseprobe_ros.session.publisher import OutputPublisher
from poseprobe_ros.session.scheduler import KeyframeScheduler
from poseprobe_ros.session.status import StatusBoard


class PipelineWorker:
    """Runs the session's tasks on its pipeline in one thread; errors are reported and the thread keeps serving."""

    def __init__(self, config: Callable[[], SessionConfig], factory: Callable[[SessionConfig], Any],
                 board: StatusBoard, inputs: InputGate, scheduler: KeyframeScheduler, commands: CommandHandler,
                 wake: threading.Condition, stop: threading.Event, log: Callable[[str, str], None],
                 on_drop: Callable[[str, Any], None] | None = None) -> None:
        self._config = config
        self._factory = factory
        self._board = board
        self._inputs = inputs
        self._scheduler = scheduler
        self._commands = commands
        self._wake = wake
        self._stop = stop
        self._log = log
        self._on_drop = on_drop
        self.publisher: OutputPublisher | None = None  # set by the session before start()
        self.pipeline = None
        self.busy = False
        self.thread: threading.Thread | None = None

    # ---- thread --------------------------------------------------------------------------------
    def start(self) -> None:
        if self.thread is None:
            self.thread = threading.Thread(target=self._run, name="poseprobe-worker", daemon=True)
            self.thread.start()

    @property
    def alive(self) -> bool:
        return self.thread is not None and self.thread.is_alive()

    def _run(self) -> None:
        try:
            import torch

            torch.set_flush_denormal(True)  # per thread: denormals slow Softplus backward ~80x
        except ImportError:
            pass
        self.build_pipeline()
        while not self._stop.is_set():
            task = self._next_task()
            if task is None:
                continue
            kind, payload = task
            try:
                with self._wake:
                    self.busy = True
                if kind == "command":
                    self._commands.run(*payload)
                elif kind == "frame":
                    self.add_keyframe(payload)
                elif kind == "arm":
                    self.publisher.arm_cell()
                elif kind == "render":
                    self.publisher.render_at(*payload, reason="request")
                elif kind == "refine":
                    self.refine_chunk()
            except Exception as exc:  # keep serving: report, pause what failed, wait for reset/new input
                self.fail(kind, exc)
            finally:
                with self._wake:
                    self.busy = False
                    self._wake.notify_all()
        self._commands.fail_pending(self._on_drop)
        self._board.set_state(SessionState.STOPPED)

    def _next_task(self) -> tuple[str, Any] | None:
        with self._wake:
            while not self._stop.is_set():
                ready = self.pipeline is not None
                command = self._commands.take()
                if command is not None:
                    return "command", command
                if ready and self._scheduler.frames_due(bool(self._inputs.queue)):
                    return "frame", self._inputs.queue.popleft()
                if ready and self.publisher.arm_due:
                    return "arm", None
                if ready and self._commands.render_request is not None and self._scheduler.keyframes:
                    return "render", self._commands.take_render()
                if self._scheduler.wants_refinement(ready):
                    return "refine", None
                if ready and self._board.state not in (SessionState.ERROR, SessionState.WAITING):
                    self._board.set_state(SessionState.IDLE if self._scheduler.keyframes else SessionState.WAITING,
                                          publish=False)
                self._wake.wait(0.1)
        return None

    def interrupt(self) -> bool:
        """should_stop for refine(): stop, a command, a render request or a due frame wins over refining."""
        return (self._stop.is_set() or self._commands.pending()
                or self._scheduler.frames_due(bool(self._inputs.queue), self.pipeline is not None))

    def settled(self) -> bool:
        """Nothing waits and refinement has used its budget (under the lock)."""
        return (not self._inputs.queue and not self._commands.pending() and not self.busy and not self.publisher.arm_due
                and not self._scheduler.wants_refinement(self.pipeline is not None)
                and self._board.state != SessionState.STARTING)

    # ---- pipeline ------------------------------------------------------------------------------
    def fail(self, where: str, exc: BaseException) -> None:
        text = f"{where}: {type(exc).__name__}: {exc}"
        with self._wake:
            self._board.fail(text)
            self._scheduler.pause()
        self._log("error", text + "\n" + "".join(traceback.format_exception(exc)).rstrip())
        self._board.publish(force=True)

    def build_pipeline(self) -> None:
        try:
            self.pipeline = self._factory(self._config())
        except Exception as exc:
            self.pipeline = None
            self.fail("building the pipeline", exc)
            return
        self._board.set_state(SessionState.WAITING)

    def reset_pipeline(self) -> bool:
        """~/reset: a fresh model (or a new try at building the pipeline); False while there is none."""
        if self.pipeline is None:
            self.build_pipeline()
        else:
            self.pipeline.reset()
        return self.pipeline is not None

    def add_keyframe(self, item: Queued) -> None:
        """Judge a queued frame, register it and publish its initial pose."""
        verdict = self._scheduler.judge(item)
        if not verdict.accept:
            if verdict.rejection:
                self._board.reject(verdict.rejection, verdict.counter)
            elif verdict.counter:
                self._board.count(verdict.counter)
            if verdict.problem is not None:
                self._inputs.report(verdict.problem)
            return
        frame = item.frame
        self._board.set_state(SessionState.REGISTERING)
        try:
            estimate = self.pipeline.add_view(frame)
        except RegistrationError as exc:
            self._board.reject(f"{frame.stamp}: registration failed: {exc}", "registration_failed")
            self._log("warn", f"keyframe {frame.stamp} not registered: {exc}")
            self._board.publish(force=True)
            return
        replaced = self._scheduler.replacing(verdict)
        if replaced is not None:  # taken out once its successor is in: a failed add loses no keyframe
            why = f"replaced by keyframe {frame.stamp}: {verdict.decision.reason}"
            self.pipeline.remove_view(replaced.frame.stamp, why)
            self._log("info", f"keyframe {replaced.index} @ {replaced.frame.stamp} {why}")
        record = self._scheduler.add(item, estimate, verdict)
        if replaced is not None:
            self._board.count("replaced_keyframes")
            self.publisher.keyframe_poses()
        self._board.clear_error()
        if (hasattr(self.pipeline, "retry_unregistered") and self._posed(frame.stamp, estimate)
                and self._scheduler.any_unregistered()):
            self.pipeline.retry_unregistered()  # an earlier view may register against the new one
        if not estimate.registered:
            self._board.reject(f"{frame.stamp}: not registered: {estimate.reason}", "registration_failed")
            self._log("warn", f"keyframe {frame.stamp} kept but not registered yet: {estimate.reason}")
        self._log("info", f"keyframe {record.index} @ {frame.stamp}: {estimate.reason or 'registered'}")
        self.publisher.poses(self.pipeline.estimates(), refined=False)
        self.publisher.mesh_dirty = True
        self._board.set_state(SessionState.REFINING if self._scheduler.wants_refinement() else SessionState.IDLE)
        self._board.publish(force=True)

    def _posed(self, stamp, estimate) -> bool:
        """The pipeline posed this view, whether or not its trust check holds the pose back yet (a held-back pose
        is still one an earlier view can register against)."""
        if estimate.registered:
            return True
        candidates = getattr(self.pipeline, "candidate_estimates", lambda: [])()
        return any(c.stamp == stamp and c.registered for c in candidates)

    def refine_chunk(self) -> None:
        """One refine() call of up to refine_chunk_steps; poses re-published during it, renders and mesh after."""
        steps = self._scheduler.chunk_steps()
        self._board.set_state(SessionState.REFINING)
        base = self._board.fields.iteration
        done = 0

        def on_progress(estimates, info):  # the pipeline calls this once per step
            nonlocal done
            done += 1
            self.publisher.progress(estimates, info or {}, base + done)

        self.pipeline.refine(max_steps=steps, should_stop=self.interrupt, on_progress=on_progress)
        self._scheduler.refined(done, self.interrupt())
        self.publisher.poses(self.pipeline.estimates(), refined=True)
        last_step = not self._scheduler.wants_refinement()
        self.publisher.after_chunk(last_step)
        self._board.publish(force=last_step)
