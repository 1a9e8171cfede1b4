"""ProbeSession: the anytime pose-probe session (no rclpy), composed of parts with one job each.

Paired inputs (inputs.py) -> keyframe scheduling (scheduler.py) -> one worker thread owning the pipeline
(worker.py, publishing through publisher.py) -> the outputs; requests (commands.py), diagnostics
(status.py), the scene training thread (scene_worker.py) and the results folder (results_writer.py)
beside them. One lock guards the input side and the status; the node and replay_bag both drive it.
"""
from __future__ import annotations

import threading
import time
from concurrent.futures import Future
from pathlib import Path
from typing import Any, Callable

import numpy as np

from poseprobe_ros.core.errors import PoseProbeError
from poseprobe_ros.core.types import Frame, Stamp
from poseprobe_ros.pairing import InputProblem
from msg_conventions.topics import ARM_POSE
from poseprobe_ros.session.arm_cell import ArmCell
from poseprobe_ros.session.commands import DEFERRED, CommandHandler
from poseprobe_ros.session.config import SessionConfig, SessionOutputs, SessionState, SessionStatus, updated_config
from poseprobe_ros.session.inputs import InputGate
from poseprobe_ros.session.publisher import OutputPublisher
from poseprobe_ros.session.results_writer import write_session_results
from poseprobe_ros.session.scene_worker import SceneJob, SceneModel, SceneWorker
from poseprobe_ros.session.scheduler import KeyframeScheduler
from poseprobe_ros.session.status import StatusBoard, build_status
from poseprobe_ros.session.worker import PipelineWorker


def default_pipeline_factory(config: SessionConfig):
    """The real method: `core.pipeline.PoseProbePipeline` with `config.pipeline` (probe_size) on `config.device`."""
    from poseprobe_ros.core.pipeline import PoseProbePipeline

    return PoseProbePipeline(config.pipeline_config())


class ProbeSession:
    """Keyframe buffer + worker thread + outputs around one pose-probe pipeline.

    Args:
        config: behaviour (validated here).
        outputs: the sink for poses, renders, mesh and status (called from the worker thread,
            and for status also from the thread offering input).
        pipeline_factory: builds the pipeline inside the worker thread; the default is the real method.
        log: `log(level, text)` with level 'info', 'warn' or 'error'.
        topics: names used in problem messages (image, probe_mask, camera_info).
    """

    def __init__(self, config: SessionConfig, outputs: SessionOutputs,
                 pipeline_factory: Callable[[SessionConfig], Any] = default_pipeline_factory,
                 log: Callable[[str, str], None] | None = None,
                 topics: tuple[str, str, str] = ("image", "probe_mask", "camera_info"),
                 on_problem: Callable[[InputProblem], None] | None = None, arm_topic: str = ARM_POSE) -> None:
        config.validate()
        self._config = config
        self._log = log or (lambda level, text: None)
        cfg = lambda: self._config  # noqa: E731 -- every part reads the current config
        self._lock = threading.RLock()
        self._wake = threading.Condition(self._lock)
        self._stop = threading.Event()
        self._board = StatusBoard(self.status, outputs.publish_status, self._log, self._lock, on_problem)
        self._scheduler = KeyframeScheduler(cfg, mask_topic=topics[1], lock=self._lock)
        self._inputs = InputGate(cfg, self._board, self._held, self._wake, self._stop, topics)
        self._commands = CommandHandler({"reset": self._reset, "save": self._save, "train_scene": self._train_scene,
                                         "adopt_scene": self._adopt_scene}, self._wake, self._stop, self._log)
        self._scene = SceneWorker(cfg, self._stop, self._hand_over, lambda: self._board.publish(force=True),
                                  self._log, self._lock)
        self._worker = PipelineWorker(cfg, pipeline_factory, self._board, self._inputs, self._scheduler,
                                      self._commands, self._wake, self._stop, self._log, self._drop)
        self._arm = ArmCell(cfg, self._board, self._lock, arm_topic)
        self._publisher = self._worker.publisher = OutputPublisher(cfg, outputs, self._scheduler, self._board,
                                                                   self._scene, lambda: self._worker.pipeline, self._arm)

    @property
    def config(self) -> SessionConfig:
        return self._config

    # ---- lifecycle ---------------------------------------------------------------------------
    def start(self) -> None:
        """Start the worker thread (it builds the pipeline first)."""
        self._worker.start()

    def stop(self, timeout: float = 30.0) -> bool:
        """Ask the worker (and a scene training) to stop and join them; True when both have exited."""
        self._stop.set()
        with self._wake:
            self._wake.notify_all()
        deadline = time.monotonic() + timeout
        scene_done = self._scene.join(timeout)
        if self._worker.thread is not None:
            self._worker.thread.join(max(0.0, deadline - time.monotonic()))
        return not self._worker.alive and scene_done

    @property
    def worker_alive(self) -> bool:
        return self._worker.alive

    # ---- input side (any thread) -------------------------------------------------------------
    def offer_image(self, msg: Any, now_ns: int | None = None) -> None:
        self._inputs.offer_image(msg, now_ns)

    def offer_mask(self, msg: Any, now_ns: int | None = None) -> None:
        self._inputs.offer_mask(msg, now_ns)

    def offer_camera_info(self, msg: Any, now_ns: int | None = None) -> None:
        self._inputs.offer_camera_info(msg, now_ns)

    def offer_flange_pose(self, msg: Any, now_ns: int | None = None) -> None:
        """T_base_flange (PoseStamped) from the arm: exact per image or a stream (core/arm/track.py)."""
        self._arm.offer(msg)

    def poll(self, now_ns: int | None = None) -> None:
        """Let pairing timeouts act (the node calls this from a timer)."""
        self._inputs.offer(lambda pairer, now: pairer.poll(now), now_ns)

    def flush(self, now_ns: int | None = None) -> None:
        """End of input (replay): release what can still pair, report what cannot."""
        self._inputs.offer(lambda pairer, now: pairer.flush(now), now_ns)

    def watch_inputs(self, hint: Callable[[str], str], now: float | None = None) -> None:
        """Warn on the status while camera_info arrives but images or masks do not; `hint(topic)` names the cause."""
        self._board.set_stall(self._inputs.arrivals.stall(self._inputs.topics, hint, now))

    def report_problem(self, problem: InputProblem) -> None:
        """Count and show a bad-input problem found outside the pairing (e.g. a bad ~/render_pose)."""
        self._inputs.report(problem)

    def _held(self) -> tuple[int, int]:
        return len(self._scheduler.keyframes), int(self._worker.busy)

    # ---- requests (any thread) ---------------------------------------------------------------
    def request_reset(self) -> Future:
        """Forget keyframes and the model, clear errors; the Future resolves to a message."""
        return self._commands.submit("reset")

    def request_save(self, directory: str | Path, ground_truth: Any = None, renders: bool = True) -> Future:
        """Write the results folder into `directory`, evaluated against `ground_truth` when given; the Future
        resolves to the path. `renders=False` skips renders/."""
        return self._commands.submit("save", (Path(directory), ground_truth, renders))

    def request_train_scene(self) -> Future:
        """Train the scene model on the registered keyframes (scene_* settings) beside the worker; renders
        then come from it. The Future resolves to a one-line summary once the worker adopted it."""
        return self._commands.submit("train_scene")

    def request_render(self, T_probe_camera: np.ndarray, stamp: Stamp) -> None:
        """Render at a pose (latest request wins) with the latest keyframe's intrinsics."""
        self._commands.request_render(T_probe_camera, stamp)

    def force_next_keyframe(self) -> tuple[bool, str]:
        """The next paired frame becomes a keyframe, whatever the selection says."""
        with self._wake:
            if self._scheduler.is_full():
                return False, f"max_keyframes ({self._config.selection.max_keyframes}) reached; call ~/reset first"
            self._inputs.force_next = True
        return True, "the next paired frame will be added as a keyframe"

    def update_config(self, **changes) -> None:
        """Change settings at run time (validated); device changes apply at the next reset."""
        new = updated_config(self._config, **changes)
        with self._wake:
            self._config = new
            self._scheduler.selector.config = new.selection
            self._inputs.configure(new)
            self._wake.notify_all()

    # ---- status ------------------------------------------------------------------------------
    def status(self) -> SessionStatus:
        with self._lock:
            return build_status(self._board.fields, self._scheduler.keyframes, self._scene.text(),
                                self._scene.training_keyframes(), time.monotonic(), self._arm.text)

    def wait_until_settled(self, timeout: float | None = None, poll_s: float = 0.05) -> bool:
        """Block until no frame or command is waiting and refinement has used its budget (replay end)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while deadline is None or time.monotonic() < deadline:
            with self._lock:
                settled = self._worker.settled()
            if settled or not self.worker_alive:
                return settled
            time.sleep(poll_s)
        return False

    # ---- results (worker-owned; read after the worker settled) -------------------------------
    def registered_keyframes(self) -> list[tuple[Frame, np.ndarray]]:
        """(frame, T_probe_camera) of every registered keyframe, in order."""
        return self._scheduler.registered_keyframes()

    def probe_depth_maps(self, posed: list[tuple[Frame, np.ndarray]], downscale: int = 1) -> list[np.ndarray]:
        """The probe's camera-z map (0 = not probe) of each (frame, T_probe_camera) at 1/downscale."""
        from poseprobe_ros.core.scene.stage import render_probe_depths

        return render_probe_depths(self._worker.pipeline.render, [f for f, _ in posed], [T for _, T in posed],
                                   downscale)

    # ---- command handlers (worker thread) ----------------------------------------------------
    def _reset(self, payload: None, future: Future) -> str:
        with self._wake:
            self._inputs.clear()
            self._commands.take_render()
            self._scheduler.reset()
            self._board.reset()
            self._scene.reset()  # a running training stops at its next step
            self._arm.reset()
        if not self._worker.reset_pipeline():
            return f"reset: pipeline still unavailable ({self._board.fields.last_error})"
        self._board.set_state(SessionState.WAITING)
        self._publisher.keyframe_poses()
        return "reset: keyframes and model cleared"

    def _save(self, payload: tuple[Path, Any, bool], future: Future) -> Path:
        directory, ground_truth, renders = payload
        if self._worker.pipeline is None:
            raise PoseProbeError(f"save to {directory}: no pipeline (last error: {self._board.fields.last_error})")
        self._board.set_state(SessionState.SAVING)
        try:
            write_session_results(directory, self._worker.pipeline, self._scheduler.keyframes, self._config,
                                  self.status(), ground_truth, renders, self._scene.model, self._arm)
        finally:
            self._board.set_state(SessionState.IDLE if self._scheduler.keyframes else SessionState.WAITING)
        self._log("info", f"results written to {directory}")
        return directory

    def _train_scene(self, payload: None, future: Future) -> object:
        cfg = self._config
        posed = self.registered_keyframes()

        def extras() -> dict:  # cast in the worker, which owns the pipeline (a few seconds at the stage's size)
            from poseprobe_ros.core.scene.joint import joint_object_from_pipeline

            joint = joint_object_from_pipeline(self._worker.pipeline, *map(list, zip(*posed))) if cfg.scene_joint else None
            return {"probe_depths": self.probe_depth_maps(posed, cfg.scene_downscale) if cfg.scene_probe_depth
                    else None, "joint": joint}

        self._scene.start(future, posed, extras)
        return DEFERRED  # the training thread, then the adoption, resolve the future

    def _hand_over(self, job: SceneJob, model: SceneModel) -> bool:
        return self._commands.push("adopt_scene", (job, model), job.future)

    def _adopt_scene(self, payload: tuple[SceneJob, SceneModel], future: Future) -> str:
        message = self._scene.adopt(*payload)
        self._publisher.render_latest()
        return message

    def _drop(self, name: str, payload: Any) -> None:
        if name == "adopt_scene":
            self._scene.finish(payload[0])
