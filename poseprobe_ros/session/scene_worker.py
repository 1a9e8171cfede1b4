"""The scene stage of a session: ~/train_scene and `replay_bag --scene-budget-s` both train here.

`train_scene_model` is the one training function (core/scene/stage.fit_scene on the registered keyframes);
`SceneWorker` runs it in a thread of its own on a snapshot of the keyframes, so that the pipeline's worker
goes on meanwhile, and hands the model to that worker, which adopts it between its tasks.
"""
from __future__ import annotations

import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from poseprobe_ros.core.errors import PoseProbeError, RegistrationError
from poseprobe_ros.core.types import CameraIntrinsics, Frame
from poseprobe_ros.session.config import SessionConfig
from poseprobe_ros.session.status import scene_text

Posed = list[tuple[Frame, np.ndarray]]


@dataclass
class SceneModel:
    """A trained scene branch's keyframe depths (renders go through them: depth NaN where unsupported), its
    training metrics, the (frame, T_probe_camera) it trained on, its stage config."""

    depths: Any
    """core/scene/depth_support.KeyframeDepths of the trained SceneBranch (`depths.branch`)."""
    metrics: dict
    posed: Posed
    config: Any
    train_s: float = 0.0
    """Wall time of the training call (priors and matching included)."""

    @property
    def branch(self) -> Any:
        """The trained SceneBranch."""
        return self.depths.branch


@dataclass
class SceneJob:
    """One training in its own thread; `cancel` is set by a reset (its result is then dropped)."""

    future: Future
    keyframes: int
    cancel: threading.Event = field(default_factory=threading.Event)
    thread: threading.Thread | None = None


def scene_stage_config(config: SessionConfig):
    """The scene stage's config from the session's scene_* settings."""
    from poseprobe_ros.core.novel_view_eval import NovelViewEvalConfig
    from poseprobe_ros.core.scene.stage import SceneStageConfig

    return SceneStageConfig(budget_s=config.scene_budget_s, downscale=config.scene_downscale,
                            refine_poses=config.scene_refine_poses, device=config.device,
                            evaluation=NovelViewEvalConfig(test_time_steps=config.scene_eval_pose_steps))


def train_scene_model(posed: Posed, stage_config, log: Callable[[str], None] | None = None,
                      should_stop: Callable[[], bool] | None = None, probe_depths: list | None = None,
                      joint=None) -> SceneModel:
    """Train the scene branch on (frame, T_probe_camera) keyframes; its log lines go into the metrics too."""
    from poseprobe_ros.core.scene.depth_support import KeyframeDepths
    from poseprobe_ros.core.scene.stage import fit_scene

    lines: list[str] = []

    def say(text: str) -> None:
        lines.append(text)
        if log is not None:
            log(text)

    t0 = time.perf_counter()
    branch, metrics = fit_scene([f for f, _ in posed], [T for _, T in posed], stage_config, log=say,
                                should_stop=should_stop, probe_depths=probe_depths, joint=joint)
    metrics["keyframes"] = len(posed)
    metrics["log"] = lines
    return SceneModel(KeyframeDepths(branch), metrics, list(posed), stage_config, time.perf_counter() - t0)


class SceneWorker:
    """The scene training thread and the adopted model (renders come from it once there is one).

    Args:
        hand_over: queue the finished model for the pipeline's worker; False when the session is stopping.
        publish_status: force a status publication (training started or ended).
        lock: the session's lock (guards `job` and `failure`).
    """

    def __init__(self, config: Callable[[], SessionConfig], stop: threading.Event,
                 hand_over: Callable[[SceneJob, SceneModel], bool], publish_status: Callable[[], None],
                 log: Callable[[str, str], None], lock: threading.RLock | None = None,
                 train: Callable[..., SceneModel] | None = None) -> None:
        self._config = config
        self._stop = stop
        self._hand_over = hand_over
        self._publish_status = publish_status
        self._log = log
        self._lock = lock or threading.RLock()
        self._train = train  # None: the module's train_scene_model, looked up at each training
        self.model: SceneModel | None = None  # the worker's (it renders with it)
        self.job: SceneJob | None = None
        self.failure = ""

    def start(self, future: Future, posed: Posed, extras: Callable[[], dict] | None = None) -> None:
        """Train on `posed` in a new thread; the Future resolves once the worker adopted the model.

        `extras()` (called here, after the checks) gives `probe_depths` / `joint` for the training.
        """
        if len(posed) < 2:
            raise RegistrationError(f"train_scene: needs at least 2 registered keyframes, have {len(posed)}")
        with self._lock:
            running = self.job
            if running is not None:
                raise PoseProbeError(f"train_scene: a training on {running.keyframes} keyframes is still running; "
                                     "wait for its reply")
        kwargs = extras() if extras is not None else {}
        job = SceneJob(future, len(posed))
        job.thread = threading.Thread(target=self._run, args=(job, posed), kwargs=kwargs,
                                      name="poseprobe-scene", daemon=True)
        with self._lock:  # `join` reads the job under the lock: it never sees one whose thread has not started
            self.job = job
            job.thread.start()
        self._publish_status()

    def _run(self, job: SceneJob, posed: Posed, probe_depths: list | None = None, joint=None) -> None:
        try:
            import torch

            torch.set_flush_denormal(True)  # per thread, as in the worker
        except ImportError:
            pass
        try:
            train = self._train or train_scene_model
            model = train(posed, scene_stage_config(self._config()), log=lambda text: self._log("info", text),
                          should_stop=lambda: self._stop.is_set() or job.cancel.is_set(),
                          probe_depths=probe_depths, joint=joint)
            if model.metrics["stopped"]:
                why = "a reset" if job.cancel.is_set() else "the session stopping"
                raise PoseProbeError(f"train_scene: stopped at step {model.metrics['train_steps']} by {why}; "
                                     "the previous scene model, if any, stays")
        except Exception as exc:
            # a cancelled training is not a failure: the reset already said what there is
            self.finish(job, None if job.cancel.is_set() else str(exc))
            job.future.set_exception(exc)
            self._log("error", f"train_scene failed: {type(exc).__name__}: {exc}")
            return
        if not self._hand_over(job, model):
            self.finish(job)
            job.future.set_exception(PoseProbeError("train_scene: the session stopped before the model was adopted"))

    def finish(self, job: SceneJob, failure: str | None = None) -> None:
        """The job is over; `failure` (or "" after a success) replaces the last failure when given."""
        with self._lock:
            if self.job is job:
                self.job = None
                if failure is not None:
                    self.failure = failure
        self._publish_status()

    def adopt(self, job: SceneJob, model: SceneModel) -> str:
        """In the worker: renders come from `model` from now on; the training's one-line summary."""
        if job.cancel.is_set():  # a reset came between the end of the training and now
            self.finish(job)
            raise PoseProbeError("train_scene: cancelled by a reset; the model was dropped")
        self.model = model
        self.finish(job, "")
        m = model.metrics
        return (f"scene model trained on {m['keyframes']} keyframes: {m['train_steps']} steps in "
                f"{m['train_wall_s']:.0f} s at {m['resolution'][0]}x{m['resolution'][1]}; renders now come from it")

    def reset(self) -> None:
        """~/reset: drop the model and the last failure; a running training stops at its next step."""
        with self._lock:
            self.model = None
            self.failure = ""
            if self.job is not None:
                self.job.cancel.set()

    def render(self, T_probe_camera: np.ndarray, camera: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray] | None:
        """(rgb, depth) from the adopted model (depth NaN where no second keyframe backs it), None without one."""
        return None if self.model is None else self.model.depths.render(T_probe_camera, camera)

    def training_keyframes(self) -> int | None:
        """Keyframes of the training in progress, None when none runs."""
        job = self.job
        return None if job is None else job.keyframes

    def text(self) -> str:
        """SessionStatus.scene."""
        return scene_text(self.job is not None, self.model is not None, self.failure)

    def join(self, timeout: float) -> bool:
        """Wait for a running training (it checks the stop flag every step); True when none is left."""
        with self._lock:
            job = self.job
        if job is None or job.thread is None:
            return True
        job.thread.join(timeout)
        return not job.thread.is_alive()
