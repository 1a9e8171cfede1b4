"""Anytime pose-probe session: paired inputs -> keyframe buffer -> one worker thread owning the pipeline -> outputs.

The paper's pipeline (pose initialisation of each new view by mask alignment / PnP,
then joint refinement of poses, probe SDF and scene) is run "anytime": a new
keyframe gets its initial pose published within seconds, refinement then runs in
chunks between new keyframes and re-publishes the poses and renders it improves.
This module imports no rclpy; the node and the bag replay both drive it.

Threading: `offer_*`, `poll`, `flush` and the `request_*` calls may come from any
thread (one lock guards the input side). Exactly one worker thread owns the
pipeline (it is not thread-safe) and calls the `SessionOutputs` sink. `~/train_scene`
trains the scene model in a thread of its own on a snapshot of the registered
keyframes, so that frames, refinement, renders and the other services go on
meanwhile; the worker adopts the finished model.

Drop policy: pairing buffers are bounded (see `pairing.py`). Paired frames wait
in a queue of `queue_size` (stream mode; the oldest unforced frame is dropped when
full) or of the remaining keyframe budget (views mode; frames past `max_keyframes`
are dropped). With `block_when_full` (replay as fast as possible) the producer
waits instead of dropping. Every drop is counted on the status.
"""
from __future__ import annotations

import enum
import threading
import time
import traceback
from collections import deque
from concurrent.futures import Future
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Protocol

import numpy as np

from msg_conventions.image import image_to_rgb8, mask_from_image
from poseprobe_ros.core.errors import ConfigError, MessageConversionError, PoseProbeError, RegistrationError
from poseprobe_ros.core.types import CameraIntrinsics, Frame, Stamp
from poseprobe_ros.keyframes import Decision, KeyframeSelectionConfig, KeyframeSelector, mask_fraction
from poseprobe_ros.pairing import InputProblem, PairedInput, PairingConfig, PairingResult, ProblemKind, StampPairer

KEYFRAME_MODES = ("stream", "views")
DEVICES = ("cpu", "cuda")


class SessionState(str, enum.Enum):
    """What the worker is doing (the `state` value on /diagnostics)."""

    STARTING = "starting"
    WAITING = "waiting_for_keyframes"
    REGISTERING = "registering_keyframe"
    REFINING = "refining"
    IDLE = "idle"
    SAVING = "saving"
    ERROR = "error"
    STOPPED = "stopped"


@dataclass
class SessionConfig:
    """Behaviour of the anytime session (the node's parameters and replay's flags map onto these)."""

    keyframe_mode: str = "stream"
    """'stream': select keyframes from a live stream; 'views': every paired frame is a keyframe."""
    device: str = "cpu"
    """Torch device of the pipeline: 'cpu' or 'cuda'."""
    probe_frame: str = "probe"
    """frame_id of published poses, renders' poses and the probe mesh (the probe's centre)."""
    max_refine_steps: int = 30
    """Refinement steps run after the latest keyframe arrived; 0 = none, -1 = keep refining (anytime)."""
    refine_chunk_steps: int = 20
    """Steps per refine() call; poses and renders are re-published between chunks."""
    min_views_to_refine: int = 2
    """Registered keyframes needed before joint refinement starts."""
    queue_size: int = 2
    """Paired frames waiting for the worker in stream mode (bounded; oldest dropped)."""
    block_when_full: bool = False
    """Producers wait for room instead of dropping (replay as fast as possible)."""
    selection_period_s: float = 0.25
    """Stream mode: at most one candidate frame judged per period while refining."""
    render_period_s: float = 5.0
    """Least time between renders at the latest keyframe during refinement."""
    render_scale: float = 0.5
    """Live renders are made at this fraction of the keyframe's resolution (CPU cost grows with pixels)."""
    save_render_scale: float = 1.0
    """Renders written by save (results renders/) at this fraction of each view's resolution."""
    scene_budget_s: float = 120.0
    """~/train_scene: wall-clock budget (seconds) of the scene model's training on the registered keyframes."""
    scene_downscale: int = 2
    """~/train_scene: the scene model trains at 1/N of the keyframes' resolution (CPU cost grows with pixels)."""
    scene_probe_depth: bool = False
    """~/train_scene: the probe's estimated shape fills the scene's depth prior on its mask where the plane
    sweep found none (opt-in: it helps as far as that shape is right; core/scene/README.md)."""
    pose_period_s: float = 0.5
    """Least time between pose re-publications from inside a refinement chunk."""
    mesh_period_s: float = 10.0
    """Least time between probe mesh (marker) publications during refinement."""
    pose_change_deg: float = 0.01
    """A pose is re-published when its rotation moved more than this ..."""
    pose_change_rel: float = 1e-4
    """... or its translation more than this fraction of its distance to the probe."""
    pairing: PairingConfig = field(default_factory=PairingConfig)
    """Stamp pairing buffers."""
    selection: KeyframeSelectionConfig = field(default_factory=KeyframeSelectionConfig)
    """Stream keyframe selection thresholds (and max_keyframes for both modes)."""

    def validate(self) -> None:
        """Raise ConfigError naming the field for an out-of-range value."""
        if self.keyframe_mode not in KEYFRAME_MODES:
            raise ConfigError(f"keyframe_mode: {self.keyframe_mode!r}, expected one of {KEYFRAME_MODES}")
        if self.device not in DEVICES:
            raise ConfigError(f"device: {self.device!r}, expected one of {DEVICES}")
        if not self.probe_frame:
            raise ConfigError("probe_frame: must not be empty")
        if self.selection.max_keyframes < 1:
            raise ConfigError(f"max_keyframes: {self.selection.max_keyframes}, expected >= 1")
        if self.max_refine_steps < -1:
            raise ConfigError(f"max_refine_steps: {self.max_refine_steps}, expected -1, 0 or more")
        if self.refine_chunk_steps < 1:
            raise ConfigError(f"refine_chunk_steps: {self.refine_chunk_steps}, expected >= 1")
        if self.queue_size < 1:
            raise ConfigError(f"queue_size: {self.queue_size}, expected >= 1")
        if self.scene_budget_s <= 0:
            raise ConfigError(f"scene_budget_s: {self.scene_budget_s}, expected > 0")
        if self.scene_downscale < 1:
            raise ConfigError(f"scene_downscale: {self.scene_downscale}, expected >= 1")
        for name in ("render_scale", "save_render_scale"):
            if not 0.05 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"{name}: {getattr(self, name)}, expected 0.05..1")
        for name in ("selection_period_s", "render_period_s", "pose_period_s", "mesh_period_s"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name}: {getattr(self, name)}, expected >= 0")
        if self.pairing.buffer_size < 1 or self.pairing.buffer_mb <= 0:
            raise ConfigError("pair_buffer_size / pair_buffer_mb: expected > 0")
        if self.pairing.pair_timeout_s <= 0 or self.pairing.camera_info_wait_s < 0:
            raise ConfigError("pair_timeout_s > 0 and camera_info_wait_s >= 0 expected")


@dataclass
class KeyframePose:
    """One keyframe's current pose estimate, as published on ~/camera_pose."""

    index: int
    stamp: Stamp
    T_probe_camera: np.ndarray  # [4,4]
    camera_frame_id: str
    refined: bool
    """False for the initial (mask alignment / PnP) pose, True once refinement moved it."""
    iteration: int


@dataclass
class RenderOutput:
    """A render of the scene model at a pose: colour, depth and the intrinsics used."""

    stamp: Stamp
    T_probe_camera: np.ndarray  # [4,4]
    rgb: np.ndarray  # [h,w,3] uint8
    depth: np.ndarray  # [h,w] float32, z along the optical axis
    camera: CameraIntrinsics
    camera_frame_id: str
    reason: str
    """'keyframe' (latest keyframe) or 'request' (~/render_pose)."""


@dataclass
class SessionStatus:
    """Snapshot for /diagnostics."""

    state: str
    level: int
    """0 OK, 1 WARN (bad input seen recently), 2 ERROR (worker error)."""
    message: str
    keyframes: int
    registered: int
    iteration: int
    losses: dict
    last_error: str
    last_problem: str
    last_rejection: str
    counters: dict
    latency_first_pose_s: list
    latency_refined_s: list
    scene: str = "none"
    """The scene model: 'none', 'training' or 'trained' (renders come from it), with '; last training
    failed: <why>' appended when the latest ~/train_scene failed."""


class SessionOutputs(Protocol):
    """Where the session's results go (the node's publishers, the replay's bag writer)."""

    def publish_pose(self, pose: KeyframePose) -> None: ...
    def publish_keyframe_poses(self, poses: list[KeyframePose]) -> None: ...
    def publish_render(self, render: RenderOutput) -> None: ...
    def publish_mesh(self, verts: np.ndarray, faces: np.ndarray) -> None: ...
    def publish_status(self, status: SessionStatus) -> None: ...


@dataclass
class _Keyframe:
    index: int
    frame: Frame
    arrival_mono_ns: int
    estimate: Any = None
    published_T: np.ndarray | None = None
    first_pose_s: float | None = None
    refined_s: float | None = None


@dataclass
class _Queued:
    frame: Frame
    arrival_mono_ns: int
    forced: bool


@dataclass
class _SceneJob:
    """One ~/train_scene run in its own thread; `cancel` is set by a reset (its result is then dropped)."""

    future: Future
    keyframes: int
    cancel: threading.Event = field(default_factory=threading.Event)
    thread: threading.Thread | None = None


def default_pipeline_factory(config: SessionConfig):
    """The real method: `core.pipeline.PoseProbePipeline` on `config.device`."""
    from poseprobe_ros.core.pipeline import PipelineConfig, PoseProbePipeline

    return PoseProbePipeline(PipelineConfig(device=config.device))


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


def scaled_camera(camera: CameraIntrinsics, scale: float) -> CameraIntrinsics:
    """Intrinsics of the same camera at `scale` x the resolution (pixel centres kept: OpenCV convention)."""
    if scale == 1.0:
        return camera
    w, h = max(1, round(camera.width * scale)), max(1, round(camera.height * scale))
    sx, sy = w / camera.width, h / camera.height
    K = np.asarray(camera.K, dtype=np.float64).copy()
    K[0, :] *= sx
    K[1, :] *= sy
    K[0, 2] = (camera.K[0, 2] + 0.5) * sx - 0.5
    K[1, 2] = (camera.K[1, 2] + 0.5) * sy - 0.5
    return CameraIntrinsics(K=K, width=w, height=h, D=camera.D, distortion_model=camera.distortion_model)


def pose_moved(T_old: np.ndarray | None, T_new: np.ndarray, max_deg: float, max_rel: float) -> bool:
    """Whether T_new differs from T_old by more than `max_deg` rotation or `max_rel` relative translation."""
    if T_old is None:
        return True
    dR = T_old[:3, :3].T @ T_new[:3, :3]
    angle = np.degrees(np.arccos(np.clip((np.trace(dR) - 1.0) / 2.0, -1.0, 1.0)))
    scale = max(np.linalg.norm(T_old[:3, 3]), 1e-9)
    return bool(angle > max_deg or np.linalg.norm(T_new[:3, 3] - T_old[:3, 3]) > max_rel * scale)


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

    def __init__(
        self,
        config: SessionConfig,
        outputs: SessionOutputs,
        pipeline_factory: Callable[[SessionConfig], Any] = default_pipeline_factory,
        log: Callable[[str, str], None] | None = None,
        topics: tuple[str, str, str] = ("image", "probe_mask", "camera_info"),
        on_problem: Callable[[InputProblem], None] | None = None,
    ) -> None:
        config.validate()
        self.config = config
        self._outputs = outputs
        self._factory = pipeline_factory
        self._log = log or (lambda level, text: None)
        self._topics = topics
        self._on_problem = on_problem
        self._pairer = StampPairer(config.pairing, *topics)
        self._selector = KeyframeSelector(config.selection)
        self._lock = threading.RLock()  # input side: pairer, queue, counters, status fields
        self._wake = threading.Condition(self._lock)
        self._queue: deque[_Queued] = deque()
        self._commands: deque[tuple[str, Any, Future]] = deque()
        self._render_request: tuple[np.ndarray, Stamp] | None = None
        self._force_next = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        # Worker-owned state.
        self._pipeline = None
        self._keyframes: list[_Keyframe] = []
        self._steps_since_keyframe = 0
        self._refine_paused = False
        self._busy = False
        self._last_selection = 0.0
        self._last_render = 0.0
        self._last_mesh = 0.0
        self._last_pose_pub = 0.0
        self._mesh_dirty = False
        self._scene = None  # (trained SceneBranch, its training metrics) after ~/train_scene
        self._scene_job: _SceneJob | None = None  # the training in progress (under the lock)
        self._scene_failure = ""  # why the latest ~/train_scene failed, "" if it did not (under the lock)
        # Status fields (under the lock).
        self._state = SessionState.STARTING
        self._iteration = 0
        self._losses: dict = {}
        self._last_error = ""
        self._last_problem = ""
        self._last_problem_mono = 0.0
        self._last_rejection = ""
        self._counters: dict[str, int] = {
            "camera_infos_received": 0,
            "frames_paired": 0,
            "dropped_unpaired": 0,
            "dropped_queue_full": 0,
            "dropped_keyframes_full": 0,
            "rejected_frames": 0,
            "registration_failed": 0,
            "worker_errors": 0,
            "resets": 0,
        }
        for kind in ProblemKind:
            self._counters[f"bad_input_{kind.value}"] = 0
        self._last_status_pub = 0.0

    # ---- lifecycle ---------------------------------------------------------------------------
    def start(self) -> None:
        """Start the worker thread (it builds the pipeline first)."""
        if self._thread is not None:
            return
        self._thread = threading.Thread(target=self._run, name="poseprobe-worker", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 30.0) -> bool:
        """Ask the worker to stop (interrupting refinement) and join it; True when it has exited."""
        self._stop.set()
        with self._wake:
            self._wake.notify_all()
            job = self._scene_job
        deadline = time.monotonic() + timeout
        if job is not None and job.thread is not None:
            job.thread.join(timeout)  # the training checks the stop flag every step
        if self._thread is None:
            return True
        self._thread.join(max(0.0, deadline - time.monotonic()))
        return not self._thread.is_alive() and (job is None or job.thread is None or not job.thread.is_alive())

    @property
    def worker_alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # ---- input side (any thread) -------------------------------------------------------------
    def offer_image(self, msg: Any, now_ns: int | None = None) -> None:
        self._handle(lambda now: self._pairer.add_image(msg, now), now_ns)

    def offer_mask(self, msg: Any, now_ns: int | None = None) -> None:
        self._handle(lambda now: self._pairer.add_mask(msg, now), now_ns)

    def offer_camera_info(self, msg: Any, now_ns: int | None = None) -> None:
        with self._lock:
            self._counters["camera_infos_received"] += 1
        self._handle(lambda now: self._pairer.add_camera_info(msg, now), now_ns)

    def poll(self, now_ns: int | None = None) -> None:
        """Let pairing timeouts act (the node calls this from a timer)."""
        self._handle(lambda now: self._pairer.poll(now), now_ns)

    def flush(self, now_ns: int | None = None) -> None:
        """End of input (replay): release what can still pair, report what cannot."""
        self._handle(lambda now: self._pairer.flush(now), now_ns)

    def report_problem(self, problem: InputProblem) -> None:
        """Count and show a bad-input problem found outside the pairing (e.g. a bad ~/render_pose)."""
        with self._lock:
            self._note_problem(problem)
        self._publish_status(force=True)

    def _handle(self, step: Callable[[int], PairingResult], now_ns: int | None) -> None:
        now = time.monotonic_ns() if now_ns is None else int(now_ns)
        with self._lock:
            result = step(now)
            self._counters["dropped_unpaired"] = self._pairer.dropped_unpaired
            for problem in result.problems:
                self._note_problem(problem)
        for pair in result.ready:
            self._accept_pair(pair)
        if result.problems:
            self._publish_status(force=True)

    def _note_problem(self, problem: InputProblem) -> None:
        self._counters[f"bad_input_{problem.kind.value}"] += 1
        self._last_problem = problem.line()
        self._last_problem_mono = time.monotonic()
        self._log("warn", problem.line())
        if self._on_problem is not None:
            self._on_problem(problem)

    def _accept_pair(self, pair: PairedInput) -> None:
        try:
            frame = frame_from_pair(pair, self._topics[0], self._topics[1])
        except MessageConversionError as exc:
            kind = ProblemKind.WRONG_ENCODING if "encoding" in str(exc) else ProblemKind.BAD_MESSAGE
            topic = self._topics[1] if str(exc).startswith(self._topics[1]) else self._topics[0]
            self.report_problem(InputProblem(kind, topic, pair.stamp, str(exc).split(": ", 1)[-1] + "; frame dropped"))
            return
        if not frame.mask.any():
            self.report_problem(
                InputProblem(ProblemKind.EMPTY_MASK, self._topics[1], pair.stamp, "mask has no probe pixels; frame dropped")
            )
            return
        arrival = time.monotonic_ns()
        with self._wake:
            self._counters["frames_paired"] += 1
            forced = self._force_next
            self._force_next = False
            item = _Queued(frame, arrival, forced)
            if self.config.keyframe_mode == "views":
                room = self.config.selection.max_keyframes - len(self._keyframes) - len(self._queue) - self._busy
                if room <= 0 and not self.config.block_when_full:
                    self._counters["dropped_keyframes_full"] += 1
                    return
                capacity = max(1, self.config.selection.max_keyframes)
            else:
                if len(self._keyframes) >= self.config.selection.max_keyframes:
                    self._counters["dropped_keyframes_full"] += 1
                    return
                capacity = self.config.queue_size
            if self.config.block_when_full:
                while len(self._queue) >= capacity and not self._stop.is_set():
                    self._wake.wait(0.05)
            else:
                while len(self._queue) >= capacity:
                    # Latest wins: drop the oldest unforced frame (a forced one survives).
                    victim = next((q for q in self._queue if not q.forced), self._queue[0])
                    self._queue.remove(victim)
                    self._counters["dropped_queue_full"] += 1
            self._queue.append(item)
            self._wake.notify_all()

    # ---- requests (any thread) ---------------------------------------------------------------
    def request_reset(self) -> Future:
        """Forget keyframes and the model, clear errors; the Future resolves to a message."""
        return self._command("reset", None)

    def request_save(self, directory: str | Path, ground_truth: Any = None, renders: bool = True) -> Future:
        """Write the results folder into `directory` (atomically), evaluated against `ground_truth` when given.

        `renders=False` skips renders/ (a caller that writes its own, e.g. replay's scene stage).
        The Future resolves to the written path.
        """
        return self._command("save", (Path(directory), ground_truth, renders))

    def request_train_scene(self) -> Future:
        """Train the scene model on the registered keyframes (`scene_budget_s`); renders then come from it.

        The training runs in a thread of its own on a snapshot of the keyframes and their poses: the
        worker keeps registering frames, refining and serving renders (from the previous model, if any)
        meanwhile, and adopts the new model when it is done. The Future resolves to a one-line summary
        then; it fails with fewer than 2 registered keyframes, while another training runs, or when a
        reset or stop cuts the training short.
        """
        return self._command("train_scene", None)

    def request_render(self, T_probe_camera: np.ndarray, stamp: Stamp) -> None:
        """Render at a pose (latest request wins) with the latest keyframe's intrinsics."""
        with self._wake:
            self._render_request = (np.asarray(T_probe_camera, dtype=np.float64), stamp)
            self._wake.notify_all()

    def force_next_keyframe(self) -> tuple[bool, str]:
        """The next paired frame becomes a keyframe, whatever the selection says."""
        with self._wake:
            if len(self._keyframes) >= self.config.selection.max_keyframes:
                return False, f"max_keyframes ({self.config.selection.max_keyframes}) reached; call ~/reset first"
            self._force_next = True
        return True, "the next paired frame will be added as a keyframe"

    def update_config(self, **changes) -> None:
        """Change settings at run time (validated); device changes apply at the next reset."""
        selection = {k: changes.pop(k) for k in list(changes) if hasattr(self.config.selection, k)}
        pairing = {k: changes.pop(k) for k in list(changes) if hasattr(self.config.pairing, k)}
        new = replace(
            self.config,
            selection=replace(self.config.selection, **selection),
            pairing=replace(self.config.pairing, **pairing),
            **changes,
        )
        new.validate()
        with self._wake:
            self.config = new
            self._selector.config = new.selection
            self._pairer.config = new.pairing
            self._wake.notify_all()

    def _command(self, name: str, payload: Any) -> Future:
        future: Future = Future()
        with self._wake:
            if self._stop.is_set():
                future.set_exception(PoseProbeError("session is stopping"))
                return future
            self._commands.append((name, payload, future))
            self._wake.notify_all()
        return future

    # ---- status ------------------------------------------------------------------------------
    def status(self) -> SessionStatus:
        with self._lock:
            warn_recent = bool(self._last_problem) and time.monotonic() - self._last_problem_mono < 10.0
            level = 2 if self._state == SessionState.ERROR else (1 if warn_recent else 0)
            registered = sum(1 for k in self._keyframes if k.estimate is not None and k.estimate.registered)
            message = self._state.value
            if self._scene_job is not None:
                message += f"; scene model training on {self._scene_job.keyframes} keyframes"
            if self._state == SessionState.ERROR and self._last_error:
                message += f": {self._last_error}"
            elif warn_recent:
                message += f"; bad input: {self._last_problem}"
            return SessionStatus(
                state=self._state.value,
                level=level,
                message=message,
                keyframes=len(self._keyframes),
                registered=registered,
                iteration=self._iteration,
                losses=dict(self._losses),
                last_error=self._last_error,
                last_problem=self._last_problem,
                last_rejection=self._last_rejection,
                counters=dict(self._counters),
                latency_first_pose_s=[k.first_pose_s for k in self._keyframes],
                latency_refined_s=[k.refined_s for k in self._keyframes],
                scene=self._scene_state(),
            )

    def _publish_status(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_status_pub < 0.5:
            return
        if force and now - self._last_status_pub < 0.05:
            return  # at most 20 Hz even under a flood of bad input
        self._last_status_pub = now
        try:
            self._outputs.publish_status(self.status())
        except Exception as exc:  # a sink failure must not kill the caller's thread
            self._log("error", f"publishing status failed: {type(exc).__name__}: {exc}")

    def _set_state(self, state: SessionState) -> None:
        with self._lock:
            changed = state != self._state
            self._state = state
        if changed:
            self._publish_status(force=True)

    def wait_until_settled(self, timeout: float | None = None, poll_s: float = 0.05) -> bool:
        """Block until no frame or command is waiting and refinement has used its budget (replay end)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while deadline is None or time.monotonic() < deadline:
            with self._lock:
                settled = (
                    not self._queue
                    and not self._commands
                    and self._render_request is None
                    and not self._busy
                    and not self._wants_refinement()
                    and self._state not in (SessionState.STARTING,)
                )
            if settled or not self.worker_alive:
                return settled
            time.sleep(poll_s)
        return False

    # ---- worker ------------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            import torch

            torch.set_flush_denormal(True)  # per thread: denormals slow Softplus backward ~80x
        except ImportError:
            pass
        self._build_pipeline()
        while not self._stop.is_set():
            task = self._next_task()
            if task is None:
                continue
            kind, payload = task
            try:
                with self._lock:
                    self._busy = True
                if kind == "command":
                    self._run_command(*payload)
                elif kind == "frame":
                    self._add_keyframe(payload)
                elif kind == "render":
                    self._render_at(*payload, reason="request")
                elif kind == "refine":
                    self._refine_chunk()
            except Exception as exc:  # keep serving: report, pause what failed, wait for reset/new input
                self._fail(kind, exc)
            finally:
                with self._wake:
                    self._busy = False
                    self._wake.notify_all()
        self._fail_pending_commands()
        self._set_state(SessionState.STOPPED)

    def _fail_pending_commands(self) -> None:
        """The worker is stopping: nobody will run what still waits, so its callers hear so now."""
        with self._wake:
            pending, self._commands = list(self._commands), deque()
        for name, payload, future in pending:
            if name == "adopt_scene":
                self._finish_scene_job(payload[0])
            if not future.done():
                future.set_exception(PoseProbeError(f"{name}: the session stopped before it ran"))

    def _build_pipeline(self) -> None:
        try:
            self._pipeline = self._factory(self.config)
        except Exception as exc:
            self._pipeline = None
            self._fail("building the pipeline", exc)
            return
        self._set_state(SessionState.WAITING)

    def _fail(self, where: str, exc: BaseException) -> None:
        text = f"{where}: {type(exc).__name__}: {exc}"
        with self._lock:
            self._last_error = text
            self._counters["worker_errors"] += 1
            self._refine_paused = True
            self._state = SessionState.ERROR
        self._log("error", text + "\n" + "".join(traceback.format_exception(exc)).rstrip())
        self._publish_status(force=True)

    def _frames_due(self) -> bool:
        if not self._queue:
            return False
        if self.config.keyframe_mode == "views" or not self._wants_refinement():
            return True
        return time.monotonic() - self._last_selection >= self.config.selection_period_s

    def _wants_refinement(self) -> bool:
        if self._pipeline is None or self._refine_paused:
            return False
        registered = sum(1 for k in self._keyframes if k.estimate is not None and k.estimate.registered)
        if registered < self.config.min_views_to_refine:
            return False
        budget = self.config.max_refine_steps
        return budget < 0 or self._steps_since_keyframe < budget

    def _next_task(self):
        with self._wake:
            while not self._stop.is_set():
                if self._commands:
                    return "command", self._commands.popleft()
                if self._pipeline is not None and self._frames_due():
                    return "frame", self._queue.popleft()
                if self._pipeline is not None and self._render_request is not None and self._keyframes:
                    request, self._render_request = self._render_request, None
                    return "render", request
                if self._wants_refinement():
                    return "refine", None
                if self._pipeline is not None and self._state not in (SessionState.ERROR, SessionState.WAITING):
                    self._state = SessionState.IDLE if self._keyframes else SessionState.WAITING
                self._wake.wait(0.1)
        return None

    def _interrupt(self) -> bool:
        """should_stop for refine(): stop, a command, a render request or a due frame wins over refining."""
        return (
            self._stop.is_set()
            or bool(self._commands)
            or (self._render_request is not None)
            or self._frames_due()
        )

    def _run_command(self, name: str, payload: Any, future: Future) -> None:
        try:
            if name == "reset":
                result = self._reset()
            elif name == "save":
                result = self._save(*payload)
            elif name == "train_scene":
                self._start_scene_training(future)
                return  # the training thread resolves the future
            elif name == "adopt_scene":
                result = self._adopt_scene(*payload)
            else:
                raise PoseProbeError(f"unknown command {name!r}")
        except Exception as exc:
            future.set_exception(exc)
            if not isinstance(exc, PoseProbeError):
                raise
            self._log("error", f"{name} failed: {exc}")
        else:
            future.set_result(result)

    def _reset(self) -> str:
        with self._wake:
            self._queue.clear()
            self._pairer.clear()
            self._render_request = None
            self._force_next = False
            self._keyframes = []
            self._steps_since_keyframe = 0
            self._refine_paused = False
            self._iteration = 0
            self._losses = {}
            self._last_error = ""
            self._last_problem = ""
            self._last_rejection = ""
            self._scene = None
            self._scene_failure = ""
            if self._scene_job is not None:
                self._scene_job.cancel.set()  # its keyframes are gone; it stops at its next step
            self._counters["resets"] += 1
        self._selector.reset()
        if self._pipeline is None:
            self._build_pipeline()
        else:
            self._pipeline.reset()
        if self._pipeline is None:
            return f"reset: pipeline still unavailable ({self._last_error})"
        self._set_state(SessionState.WAITING)
        self._publish_keyframe_poses()
        return "reset: keyframes and model cleared"

    def _add_keyframe(self, item: _Queued) -> None:
        cfg = self.config
        frame = item.frame
        self._last_selection = time.monotonic()
        if len(self._keyframes) >= cfg.selection.max_keyframes:
            with self._lock:
                self._counters["dropped_keyframes_full"] += 1
            return
        decision: Decision | None = None
        if cfg.keyframe_mode == "stream":
            decision = self._selector.consider(frame.rgb, frame.mask, frame.camera, force=item.forced)
            if not decision.accept:
                with self._lock:
                    self._counters["rejected_frames"] += 1
                    self._last_rejection = f"{frame.stamp}: {decision.reason}"
                if decision.reason.startswith("probe not visible"):
                    self.report_problem(
                        InputProblem(ProblemKind.PROBE_NOT_VISIBLE, self._topics[1], frame.stamp, decision.reason)
                    )
                return
        elif mask_fraction(frame.mask) < cfg.selection.min_mask_fraction and not item.forced:
            self.report_problem(
                InputProblem(
                    ProblemKind.PROBE_NOT_VISIBLE,
                    self._topics[1],
                    frame.stamp,
                    f"probe covers {mask_fraction(frame.mask):.4f} of the image "
                    f"(< min_mask_fraction {cfg.selection.min_mask_fraction:g}); frame not used as a keyframe",
                )
            )
            return
        self._set_state(SessionState.REGISTERING)
        try:
            estimate = self._pipeline.add_view(frame)
        except RegistrationError as exc:
            with self._lock:
                self._counters["registration_failed"] += 1
                self._last_rejection = f"{frame.stamp}: registration failed: {exc}"
            self._log("warn", f"keyframe {frame.stamp} not registered: {exc}")
            self._publish_status(force=True)
            return
        if decision is not None:
            self._selector.commit(decision)
        record = _Keyframe(len(self._keyframes), frame, item.arrival_mono_ns, estimate)
        with self._lock:
            self._keyframes.append(record)
            self._steps_since_keyframe = 0
            self._refine_paused = False
            if self._state == SessionState.ERROR:
                self._last_error = ""
        if estimate.registered and hasattr(self._pipeline, "retry_unregistered") and any(
            k.estimate is not None and not k.estimate.registered for k in self._keyframes
        ):
            self._pipeline.retry_unregistered()  # an earlier view may register against the new one
        if not estimate.registered:
            with self._lock:
                self._counters["registration_failed"] += 1
                self._last_rejection = f"{frame.stamp}: not registered: {estimate.reason}"
            self._log("warn", f"keyframe {frame.stamp} kept but not registered yet: {estimate.reason}")
        self._log("info", f"keyframe {record.index} @ {frame.stamp}: {estimate.reason or 'registered'}")
        self._sync_estimates(self._pipeline.estimates(), refined=False)
        self._mesh_dirty = True
        self._set_state(SessionState.REFINING if self._wants_refinement() else SessionState.IDLE)
        self._publish_status(force=True)

    def _sync_estimates(self, estimates: list, refined: bool) -> None:
        """Publish every keyframe pose that is new or moved; keep latency records."""
        now = time.monotonic_ns()
        by_stamp = {e.stamp: e for e in estimates}
        changed: list[KeyframePose] = []
        for kf in self._keyframes:
            est = by_stamp.get(kf.frame.stamp)
            if est is None:
                continue
            kf.estimate = est
            if not est.registered or est.T_probe_camera is None:
                continue
            T = np.asarray(est.T_probe_camera, dtype=np.float64)
            if not pose_moved(kf.published_T, T, self.config.pose_change_deg, self.config.pose_change_rel):
                continue
            was_published = kf.published_T is not None
            kf.published_T = T.copy()
            elapsed = (now - kf.arrival_mono_ns) / 1e9
            if kf.first_pose_s is None:
                kf.first_pose_s = elapsed
            elif refined:
                kf.refined_s = elapsed
            changed.append(
                KeyframePose(kf.index, kf.frame.stamp, T, kf.frame.frame_id, refined and was_published, self._iteration)
            )
        for pose in changed:
            self._outputs.publish_pose(pose)
        if changed:
            self._publish_keyframe_poses()

    def _publish_keyframe_poses(self) -> None:
        poses = [
            KeyframePose(k.index, k.frame.stamp, k.published_T, k.frame.frame_id, False, self._iteration)
            for k in self._keyframes
            if k.published_T is not None
        ]
        self._outputs.publish_keyframe_poses(poses)

    def _on_progress(self, estimates: list, info: dict, iteration: int) -> None:
        with self._lock:
            self._iteration = iteration
            losses = {str(k): float(v) for k, v in info.items() if isinstance(v, (int, float, np.floating, np.integer))}
            if losses:
                self._losses = losses
        if time.monotonic() - self._last_pose_pub >= self.config.pose_period_s:
            self._last_pose_pub = time.monotonic()
            self._sync_estimates(estimates, refined=True)
        self._publish_status()

    def _refine_chunk(self) -> None:
        cfg = self.config
        steps = cfg.refine_chunk_steps
        if cfg.max_refine_steps >= 0:
            steps = min(steps, cfg.max_refine_steps - self._steps_since_keyframe)
        self._set_state(SessionState.REFINING)
        base = self._iteration
        done = 0

        def on_progress(estimates, info):  # the pipeline calls this once per step
            nonlocal done
            done += 1
            self._on_progress(estimates, info or {}, base + done)

        self._pipeline.refine(max_steps=steps, should_stop=self._interrupt, on_progress=on_progress)
        with self._lock:
            self._steps_since_keyframe += done
            if done == 0 and not self._interrupt():
                self._refine_paused = True  # nothing left to refine until a new keyframe
        self._sync_estimates(self._pipeline.estimates(), refined=True)
        self._mesh_dirty = True
        now = time.monotonic()
        last_step = not self._wants_refinement()
        if now - self._last_render >= cfg.render_period_s or last_step:
            self._render_latest()
        if now - self._last_mesh >= cfg.mesh_period_s or last_step:
            self._publish_mesh()
        self._publish_status(force=last_step)

    def _latest_registered(self) -> _Keyframe | None:
        for kf in reversed(self._keyframes):
            if kf.published_T is not None:
                return kf
        return None

    def _render_latest(self) -> None:
        kf = self._latest_registered()
        if kf is None:
            return
        self._last_render = time.monotonic()
        self._render(kf.published_T, kf.frame.stamp, kf.frame.camera, kf.frame.frame_id, "keyframe")

    def _render_at(self, T_probe_camera: np.ndarray, stamp: Stamp, reason: str) -> None:
        kf = self._keyframes[-1]
        self._render(T_probe_camera, stamp, kf.frame.camera, kf.frame.frame_id, reason)

    def _render_model(self, T_probe_camera: np.ndarray, camera: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
        """(rgb, depth) from the scene model once ~/train_scene made one, else the pipeline's probe render."""
        T = np.asarray(T_probe_camera, dtype=np.float64)
        if self._scene is not None:
            return self._scene[0].render(T, camera)
        return self._pipeline.render(T, camera)

    def _start_scene_training(self, future: Future) -> None:
        """~/train_scene: snapshot the registered keyframes and train on them in a thread of its own."""
        posed = self.registered_keyframes()
        if len(posed) < 2:
            raise RegistrationError(f"train_scene: needs at least 2 registered keyframes, have {len(posed)}")
        with self._lock:  # only the worker starts trainings: nothing can start one between here and below
            running = self._scene_job
        if running is not None:
            raise PoseProbeError(f"train_scene: a training on {running.keyframes} keyframes is still running; "
                                 "wait for its reply")
        # Cast here, in the worker: the pipeline's probe is the worker's (a few seconds at the stage's size).
        probe_depths = self.probe_depth_maps(posed, self.config.scene_downscale) if self.config.scene_probe_depth \
            else None
        job = _SceneJob(future, len(posed))
        job.thread = threading.Thread(target=self._train_scene, args=(job, posed, probe_depths),
                                      name="poseprobe-scene", daemon=True)
        with self._lock:
            self._scene_job = job
        self._publish_status(force=True)
        job.thread.start()

    def _train_scene(self, job: _SceneJob, posed: list[tuple[Frame, np.ndarray]],
                     probe_depths: list[np.ndarray] | None = None) -> None:
        """The training thread: fit the scene, then hand the model to the worker (it owns `_scene`)."""
        import torch

        from poseprobe_ros.core.scene.stage import SceneStageConfig, fit_scene

        torch.set_flush_denormal(True)  # per thread, as in the worker
        # Poses fixed: the model must agree with the poses this node publishes (the pipeline's).
        cfg = SceneStageConfig(budget_s=self.config.scene_budget_s, downscale=self.config.scene_downscale,
                               refine_poses=False, device=self.config.device)
        try:
            branch, metrics = fit_scene([f for f, _ in posed], [T for _, T in posed], cfg,
                                        log=lambda text: self._log("info", text),
                                        should_stop=lambda: self._stop.is_set() or job.cancel.is_set(),
                                        probe_depths=probe_depths)
            if metrics["stopped"]:
                why = "a reset" if job.cancel.is_set() else "the session stopping"
                raise PoseProbeError(f"train_scene: stopped at step {metrics['train_steps']} by {why}; "
                                     "the previous scene model, if any, stays")
            metrics["keyframes"] = len(posed)
        except Exception as exc:
            # a cancelled training is not a failure: the reset already said what there is
            self._finish_scene_job(job, None if job.cancel.is_set() else str(exc))
            job.future.set_exception(exc)
            self._log("error", f"train_scene failed: {type(exc).__name__}: {exc}")
            return
        with self._wake:
            if not self._stop.is_set():
                # The worker adopts it between its tasks (it renders with `_scene`); the job ends there.
                self._commands.append(("adopt_scene", (job, branch, metrics), job.future))
                self._wake.notify_all()
                return
        self._finish_scene_job(job)
        job.future.set_exception(PoseProbeError("train_scene: the session stopped before the model was adopted"))

    def _finish_scene_job(self, job: _SceneJob, failure: str | None = None) -> None:
        """The job is over; `failure` (or "" after a success) replaces the last failure when given."""
        with self._lock:
            if self._scene_job is job:
                self._scene_job = None
                if failure is not None:
                    self._scene_failure = failure
        self._publish_status(force=True)

    def _scene_state(self) -> str:
        """SessionStatus.scene (under the lock)."""
        state = "training" if self._scene_job is not None else "trained" if self._scene is not None else "none"
        return state + (f"; last training failed: {self._scene_failure}" if self._scene_failure else "")

    def _adopt_scene(self, job: _SceneJob, branch, metrics: dict) -> str:
        if job.cancel.is_set():  # a reset came between the end of the training and now
            self._finish_scene_job(job)
            raise PoseProbeError("train_scene: cancelled by a reset; the model was dropped")
        self._scene = (branch, metrics)
        self._finish_scene_job(job, "")
        self._render_latest()
        return (f"scene model trained on {metrics['keyframes']} keyframes: {metrics['train_steps']} steps in "
                f"{metrics['train_wall_s']:.0f} s at {metrics['resolution'][0]}x{metrics['resolution'][1]}; "
                "renders now come from it")

    def _render(self, T: np.ndarray, stamp: Stamp, camera: CameraIntrinsics, frame_id: str, reason: str) -> None:
        cam = scaled_camera(camera, self.config.render_scale)
        rgb, depth = self._render_model(T, cam)
        self._outputs.publish_render(
            RenderOutput(stamp, np.asarray(T), np.asarray(rgb), np.asarray(depth, np.float32), cam, frame_id, reason)
        )

    def _publish_mesh(self) -> None:
        if not self._mesh_dirty:
            return
        self._last_mesh = time.monotonic()
        self._mesh_dirty = False
        verts, faces = self._pipeline.probe_mesh()
        self._outputs.publish_mesh(np.asarray(verts), np.asarray(faces))

    # ---- results -----------------------------------------------------------------------------
    def keyframe_frames(self) -> list[Frame]:
        """The keyframes' input frames, in order (worker-owned; read after the worker settled)."""
        return [k.frame for k in self._keyframes]

    def registered_keyframes(self) -> list[tuple[Frame, np.ndarray]]:
        """(frame, T_probe_camera) of every registered keyframe, in order (read after the worker settled)."""
        return [(k.frame, np.asarray(k.estimate.T_probe_camera, dtype=np.float64)) for k in self._keyframes
                if k.estimate is not None and k.estimate.registered]

    def probe_depth_maps(self, posed: list[tuple[Frame, np.ndarray]], downscale: int = 1) -> list[np.ndarray]:
        """The probe's camera-z map (0 = not probe) of each (frame, T_probe_camera), undistorted, at 1/downscale:
        what the object branch's shape says the scene's depth is there (worker-owned; read after the worker
        settled)."""
        from poseprobe_ros.core.scene.stage import render_probe_depths

        return render_probe_depths(self._pipeline.render, [f for f, _ in posed], [T for _, T in posed], downscale)

    def joint_object(self, posed: list[tuple[Frame, np.ndarray]], weight: float = 1.0):
        """A fresh learned object branch on this session's pose result for the scene stage's joint training
        (`core.scene.joint.joint_object_from_pipeline`; worker-owned; read after the worker settled)."""
        from poseprobe_ros.core.scene.joint import joint_object_from_pipeline

        return joint_object_from_pipeline(self._pipeline, [f for f, _ in posed], [T for _, T in posed], weight)

    def _save(self, directory: Path, ground_truth: Any, renders: bool = True) -> Path:
        """results.py's poses_tum.txt / metrics.json / probe_mesh.ply, then renders/ (swapped in whole)."""
        from poseprobe_ros import results as results_io

        if self._pipeline is None:
            raise PoseProbeError(f"save to {directory}: no pipeline (last error: {self._last_error})")
        self._set_state(SessionState.SAVING)
        try:
            directory.mkdir(parents=True, exist_ok=True)
            status = self.status()
            extra = {
                "latency_s": {
                    "first_pose": {k.frame.stamp.to_tum(): k.first_pose_s for k in self._keyframes},
                    "refined_pose": {k.frame.stamp.to_tum(): k.refined_s for k in self._keyframes},
                },
                "session": {
                    "keyframe_mode": self.config.keyframe_mode,
                    "refine_steps": status.iteration,
                    "counters": status.counters,
                },
            }
            if self._scene is not None:
                extra["scene"] = {k: v for k, v in self._scene[1].items() if k != "final_losses"}
            results_io.write_results(directory, self._pipeline, ground_truth=ground_truth, extra=extra)
            if renders:
                self._write_renders(directory, ground_truth)
        finally:
            self._set_state(SessionState.IDLE if self._keyframes else SessionState.WAITING)
        self._log("info", f"results written to {directory}")
        return directory

    def _write_renders(self, directory: Path, ground_truth: Any) -> None:
        """renders/: colour + depth PNGs of every registered keyframe and (with ground truth) every held-out view."""
        import shutil
        import tempfile

        from poseprobe_ros.core.scene.renders import write_view

        scale = self.config.save_render_scale
        tmp = Path(tempfile.mkdtemp(prefix=".renders.", dir=directory))
        try:
            posed = [(k, k.estimate) for k in self._keyframes if k.estimate is not None and k.estimate.registered]
            for kf, est in posed:
                cam = scaled_camera(kf.frame.camera, scale)
                rgb, depth = self._render_model(est.T_probe_camera, cam)
                reference = kf.frame.rgb if scale == 1.0 else None
                write_view(tmp, f"keyframe_{kf.index:02d}_{kf.frame.stamp.to_tum()}", rgb, depth, reference)
            eval_views = list(getattr(ground_truth, "eval_views", None) or [])
            gt_train = getattr(ground_truth, "T_world_camera", {}) or {}
            pairs = [(est.T_probe_camera, gt_train[kf.frame.stamp]) for kf, est in posed if kf.frame.stamp in gt_train]
            if eval_views and len(pairs) >= 2:
                from poseprobe_ros.core.geometry.alignment import umeyama

                # Evaluation only: held-out ground-truth poses mapped into the probe frame by the training
                # Sim(3) x_world = s R x_probe + t, i.e. T_probe_camera = [R^T R_wc | R^T (t_wc - t) / s].
                fit = umeyama(np.stack([a[:3, 3] for a, _ in pairs]), np.stack([b[:3, 3] for _, b in pairs]))
                R, t, sc = np.asarray(fit.R, dtype=np.float64), np.asarray(fit.t, dtype=np.float64), float(fit.s)
                for i, view in enumerate(eval_views):
                    T_wc = np.asarray(view.T_world_camera, dtype=np.float64)
                    T_probe_camera = np.eye(4)
                    T_probe_camera[:3, :3] = R.T @ T_wc[:3, :3]
                    T_probe_camera[:3, 3] = R.T @ (T_wc[:3, 3] - t) / sc
                    cam = scaled_camera(view.camera, scale)
                    rgb, depth = self._render_model(T_probe_camera, cam)
                    write_view(tmp, f"eval_{i:02d}_{view.stamp.to_tum()}", rgb, depth, view.rgb if scale == 1.0 else None)
            final = directory / "renders"
            old = directory / f".renders.old.{time.monotonic_ns()}"
            if final.exists():
                final.rename(old)
            tmp.chmod(0o755)  # mkdtemp makes it private
            tmp.rename(final)
            shutil.rmtree(old, ignore_errors=True)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
