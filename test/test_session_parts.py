"""Each part of the session package on its own: no worker thread, no pipeline unless the part needs one."""
from __future__ import annotations

import json
import threading
import time
from concurrent.futures import Future
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from poseprobe_ros.core.errors import PoseProbeError
from poseprobe_ros.core.types import CameraIntrinsics, EvalView, Frame, GroundTruth, Stamp
from poseprobe_ros.keyframes import KeyframeSelectionConfig
from poseprobe_ros.pairing import InputProblem, ProblemKind
from poseprobe_ros.session.commands import DEFERRED, CommandHandler
from poseprobe_ros.session.config import SessionConfig, SessionState, updated_config
from poseprobe_ros.session.inputs import InputGate, Queued
from poseprobe_ros.session.results_writer import write_probe_renders, write_session_results
from poseprobe_ros.session.scene_worker import SceneModel, SceneWorker
from poseprobe_ros.session.scheduler import KeyframeRecord, KeyframeScheduler
from poseprobe_ros.session.status import Arrivals, StatusBoard, StatusFields, build_status, silent_for

W, H = 32, 24
CAMERA = CameraIntrinsics(K=np.array([[30.0, 0, 15.5], [0, 30.0, 11.5], [0, 0, 1]]), width=W, height=H)


def frame(sec: int, probe_px: int = 100) -> Frame:
    mask = np.zeros((H, W), bool)
    mask.flat[:probe_px] = True
    return Frame(Stamp(sec, 0), np.full((H, W, 3), 100, np.uint8), mask, CAMERA, "cam")


def estimate(sec: int, x: float = 0.0, registered: bool = True):
    T = np.eye(4)
    T[:3, 3] = [x, 0.0, 1.0]
    return SimpleNamespace(stamp=Stamp(sec, 0), registered=registered, T_probe_camera=T if registered else None,
                           reason="" if registered else "PnP failed", n_inliers=10, confidence=1.0,
                           removed=False)


class Holder:
    """A config the test can change, read by the part like the session's."""

    def __init__(self, **cfg):
        self.config = SessionConfig(**{"keyframe_mode": "views", "max_refine_steps": 5, **cfg})

    def __call__(self) -> SessionConfig:
        return self.config


# ---- scheduler: decides on fake keyframes, no pipeline ----------------------------------------
def test_scheduler_judges_and_budgets_refinement_without_a_pipeline():
    cfg = Holder(selection=KeyframeSelectionConfig(max_keyframes=2), refine_chunk_steps=3)
    s = KeyframeScheduler(cfg)
    small = s.judge(Queued(frame(0, probe_px=1), 0, False))
    assert not small.accept and small.problem.kind == ProblemKind.PROBE_NOT_VISIBLE and not small.counter
    assert s.judge(Queued(frame(0, probe_px=1), 0, True)).accept  # forced
    for i in range(2):
        item = Queued(frame(i), 0, False)
        s.add(item, estimate(i), s.judge(item))
    assert s.is_full() and s.judge(Queued(frame(3), 0, False)).counter == "dropped_keyframes_full"
    assert s.wants_refinement() and not s.wants_refinement(pipeline_ready=False)
    assert [s.chunk_steps(), s.refined(3, False), s.chunk_steps()] == [3, None, 2]
    s.refined(2, False)
    assert not s.wants_refinement()  # budget of 5 used
    assert s.frames_due(True) and not s.frames_due(False)


def test_scheduler_stream_mode_takes_frames_once_per_period_while_refining():
    cfg = Holder(keyframe_mode="stream", selection_period_s=10.0, min_views_to_refine=1)
    s = KeyframeScheduler(cfg)
    s.keyframes = [KeyframeRecord(0, frame(0), 0, estimate(0))]
    s.last_selection = time.monotonic()
    assert s.wants_refinement() and not s.frames_due(True)
    assert s.frames_due(True, now=s.last_selection + 10.0)


def test_scheduler_sync_publishes_new_and_moved_poses_only():
    s = KeyframeScheduler(Holder())
    s.keyframes = [KeyframeRecord(i, frame(i), 0, None) for i in range(3)]
    first, withdrawn = s.sync([estimate(0), estimate(1), estimate(2, registered=False)], refined=False, iteration=0,
                              now_ns=10**9)
    assert [p.index for p in first] == [0, 1] and not any(p.refined for p in first) and not withdrawn
    moved, withdrawn = s.sync([estimate(0), estimate(1, x=0.1)], refined=True, iteration=4, now_ns=2 * 10**9)
    assert [(p.index, p.refined, p.iteration) for p in moved] == [(1, True, 4)] and not withdrawn
    assert s.keyframes[1].refined_s == 2.0 and s.keyframes[0].refined_s is None
    assert [p.index for p in s.published(4)] == [0, 1] and len(s.registered_keyframes()) == 2


def test_scheduler_sync_withdraws_a_pose_no_longer_trusted():
    s = KeyframeScheduler(Holder())
    s.keyframes = [KeyframeRecord(i, frame(i), 0, None) for i in range(2)]
    s.sync([estimate(0), estimate(1)], refined=False, iteration=0, now_ns=10**9)
    changed, withdrawn = s.sync([estimate(0), estimate(1, registered=False)], refined=True, iteration=1, now_ns=2 * 10**9)
    assert changed == [] and withdrawn
    assert [p.index for p in s.published(1)] == [0]


# ---- commands: a fake executor ----------------------------------------------------------------
def test_command_handler_resolves_futures_from_a_fake_executor():
    ran, logs = [], []
    later: list[Future] = []

    def boom(payload, future):
        raise ValueError("not a PoseProbeError")

    handler = CommandHandler({"echo": lambda p, f: ran.append(p) or f"did {p}",
                              "refuse": lambda p, f: (_ for _ in ()).throw(PoseProbeError("no")),
                              "defer": lambda p, f: later.append(f) or DEFERRED, "boom": boom},
                             log=lambda level, text: logs.append(text))
    futures = {name: handler.submit(name, name) for name in ("echo", "refuse", "defer", "boom", "nope")}
    while (command := handler.take()) is not None:
        try:
            handler.run(*command)
        except ValueError:
            assert command[0] == "boom"  # the worker reports it as a worker error
    assert futures["echo"].result(0) == "did echo" and ran == ["echo"]
    with pytest.raises(PoseProbeError, match="no"):
        futures["refuse"].result(0)
    assert not futures["defer"].done() and later == [futures["defer"]]
    with pytest.raises(ValueError):
        futures["boom"].result(0)
    with pytest.raises(PoseProbeError, match="unknown command"):
        futures["nope"].result(0)
    assert logs == ["refuse failed: no", "nope failed: unknown command 'nope'"]


def test_command_handler_latest_render_wins_and_stop_fails_what_waits():
    stop = threading.Event()
    handler = CommandHandler({}, stop=stop)
    handler.request_render(np.eye(4), Stamp(1, 0))
    handler.request_render(2 * np.eye(4), Stamp(2, 0))
    assert handler.pending() and handler.take_render()[1] == Stamp(2, 0) and not handler.pending()
    waiting = handler.submit("save", None)
    dropped = []
    handler.fail_pending(lambda name, payload: dropped.append(name))
    with pytest.raises(PoseProbeError, match="save: the session stopped before it ran"):
        waiting.result(0)
    stop.set()
    with pytest.raises(PoseProbeError, match="stopping"):
        handler.submit("reset").result(0)
    assert dropped == ["save"]


def test_updated_config_routes_selection_and_pairing_fields_and_validates():
    from poseprobe_ros.core.errors import ConfigError

    new = updated_config(SessionConfig(), max_keyframes=3, pair_timeout_s=2.0, render_scale=0.25)
    assert (new.selection.max_keyframes, new.pairing.pair_timeout_s, new.render_scale) == (3, 2.0, 0.25)
    with pytest.raises(ConfigError, match="render_scale"):
        updated_config(SessionConfig(), render_scale=2.0)


# ---- status: built from plain state -----------------------------------------------------------
def test_status_built_from_plain_state():
    kfs = [SimpleNamespace(estimate=estimate(0), first_pose_s=0.5, refined_s=None),
           SimpleNamespace(estimate=None, first_pose_s=None, refined_s=None)]
    fields = StatusFields(state=SessionState.REFINING, iteration=7, last_problem="mask @ 1: empty",
                          last_problem_mono=100.0)
    warn = build_status(fields, kfs, "training", 2, now=105.0)
    assert (warn.level, warn.keyframes, warn.registered, warn.iteration) == (1, 2, 1, 7)
    assert warn.message == "refining; scene model training on 2 keyframes; bad input: mask @ 1: empty"
    assert build_status(fields, kfs, "none", None, now=111.0).level == 0  # the warning has aged out
    error = build_status(replace(fields, state=SessionState.ERROR, last_error="refine: NaN"), [], "none", None, 105.0)
    assert error.level == 2 and error.message == "error: refine: NaN" and error.latency_first_pose_s == []


def test_missing_image_reported_while_camera_info_arrives_not_after_a_stream_ends():
    assert silent_for(None, None, None, now=100.0) is None  # no camera_info: nothing to compare with
    assert silent_for(10.0, 10.0, None, now=14.0) is None  # not yet 5 s
    assert silent_for(10.0, 10.0, None, now=16.0) == 6.0  # latched info, never an image
    assert silent_for(10.0, 30.0, 20.0, now=30.0) == 10.0  # per-frame infos go on, images stopped
    assert silent_for(10.0, 10.0, 20.0, now=90.0) is None  # the stream ended: no stall
    arrivals = Arrivals()
    arrivals.note("camera_info", 10.0)
    arrivals.note("mask", 11.0)
    line = arrivals.stall(("/cam/image", "/cam/mask", "/cam/info"), lambda topic: f"hint for {topic}", now=16.0)
    assert line == ("camera_info received on /cam/info but no image on /cam/image for 6 s: hint for /cam/image; "
                    "check the topic name, or set qos_overrides./cam/image.subscription.reliability to match the "
                    "publisher")
    fields = StatusFields(state=SessionState.WAITING, input_stall=line)
    status = build_status(fields, [], "none", None, now=16.0)
    assert status.level == 1 and status.message == f"{SessionState.WAITING.value}; inputs missing: {line}" and status.input_stall == line


def test_status_board_counts_and_limits_its_rate():
    published = []
    board = StatusBoard(lambda: build_status(board.fields, [], "none", None, time.monotonic()), published.append,
                        lambda level, text: None)
    board.note_problem(InputProblem(ProblemKind.EMPTY_MASK, "mask", Stamp(1, 0), "empty"))
    board.publish(force=True)
    board.publish()  # within 0.5 s of the last one: skipped
    board.set_state(SessionState.WAITING)  # forced, but within 50 ms: skipped too
    assert len(published) == 1 and published[0].counters["bad_input_empty_mask"] == 1
    assert board.state == SessionState.WAITING


# ---- inputs: pairing and the drop policy, no worker -------------------------------------------
def test_input_gate_pairs_messages_and_drops_the_oldest_when_full():
    from msg_conventions.camera_info import camera_info_from_intrinsics
    from msg_conventions.image import image_from_array

    cfg = Holder(keyframe_mode="stream", queue_size=2)
    board = StatusBoard(lambda: None, lambda s: None, lambda level, text: None)
    gate = InputGate(cfg, board, lambda: (0, 0), threading.Condition(board.lock), threading.Event())
    for k in range(4):  # a 10 Hz stream
        f = replace(frame(0), stamp=Stamp(0, k * 10**8))
        gate.offer_camera_info(camera_info_from_intrinsics(CAMERA, f.stamp, "cam"), k * 10**8)
        gate.offer_image(image_from_array(f.rgb, "rgb8", f.stamp, "cam"), k * 10**8)
        gate.offer_mask(image_from_array(f.mask, "mono8", f.stamp, "cam"), k * 10**8)
    assert [q.frame.stamp.nanosec // 10**8 for q in gate.queue] == [2, 3]
    assert board.fields.counters["frames_paired"] == 4 and board.fields.counters["dropped_queue_full"] == 2


def test_input_gate_keeps_still_shots_and_drops_the_stream_frame_instead():
    """Stream mode, a queue of 2: a first frame, two still shots (1 s apart each), then a frame 0.1 s later. The
    shots wait; the plain frames make room (the first one) or are dropped (the last: only shots are queued)."""
    from msg_conventions.camera_info import camera_info_from_intrinsics
    from msg_conventions.image import image_from_array

    cfg = Holder(keyframe_mode="stream", queue_size=2)
    board = StatusBoard(lambda: None, lambda s: None, lambda level, text: None)
    gate = InputGate(cfg, board, lambda: (0, 0), threading.Condition(board.lock), threading.Event())
    for stamp in (Stamp(1, 0), Stamp(2, 0), Stamp(3, 0), Stamp(3, 10**8)):
        f = replace(frame(0), stamp=stamp)
        for offer, msg in ((gate.offer_camera_info, camera_info_from_intrinsics(CAMERA, stamp, "cam")),
                           (gate.offer_image, image_from_array(f.rgb, "rgb8", stamp, "cam")),
                           (gate.offer_mask, image_from_array(f.mask, "mono8", stamp, "cam"))):
            offer(msg, stamp.sec * 10**9 + stamp.nanosec)
    assert [(q.frame.stamp.sec, q.still) for q in gate.queue] == [(2, True), (3, True)]
    assert board.fields.counters["dropped_queue_full"] == 2


# ---- results writer: a results folder from plain data -----------------------------------------
class FakePipeline:
    half_extents = [0.1, 0.1, 0.1]
    config = None

    def __init__(self, estimates):
        self._estimates = estimates

    def estimates(self):
        return self._estimates

    def stage_times(self):
        return {"init": 1.0}

    def trust_evidence(self):
        return [None] * len(self._estimates)

    def probe_mesh(self, resolution=None):
        return np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]]), np.array([[0, 1, 2]])

    def render(self, T, camera):
        return np.zeros((camera.height, camera.width, 3), np.uint8), np.ones((camera.height, camera.width), np.float32)


def test_results_writer_writes_a_results_folder_from_plain_data(tmp_path):
    ests = [estimate(i, x=0.1 * i) for i in range(3)]
    kfs = [KeyframeRecord(i, frame(i), 0, e, first_pose_s=0.1 * i) for i, e in enumerate(ests)]
    status = build_status(StatusFields(iteration=12), kfs, "none", None, 0.0)
    out = write_session_results(tmp_path / "r", FakePipeline(ests), kfs, SessionConfig(save_render_scale=0.5), status)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["n_registered"] == 3 and metrics["session"]["refine_steps"] == 12 and "scene" not in metrics
    assert metrics["latency_s"]["first_pose"][Stamp(2, 0).to_tum()] == pytest.approx(0.2)
    assert len((out / "poses_tum.txt").read_text().splitlines()) == 3 and (out / "probe_mesh.ply").is_file()
    depth = np.load(next((out / "renders").glob("keyframe_00_*_depth.npy")))
    assert depth.shape == (H // 2, W // 2)


def test_probe_renders_place_held_out_views_by_the_training_poses(tmp_path):
    kfs = [KeyframeRecord(i, frame(i), 0, estimate(i, x=0.1 * i)) for i in range(3)]
    kfs[2].estimate.T_probe_camera[1, 3] = 0.1  # not collinear: a well-posed Sim(3)
    truth = GroundTruth(T_world_camera={k.frame.stamp: k.estimate.T_probe_camera for k in kfs},
                        eval_views=[EvalView(Stamp(9, 0), frame(9).rgb, CAMERA, np.eye(4))])
    write_probe_renders(tmp_path, kfs, FakePipeline([]).render, 1.0, truth)
    names = sorted(p.name for p in (tmp_path / "renders").iterdir())
    assert sum(n.startswith("keyframe_") and n.endswith("_sheet.png") for n in names) == 3
    assert any(n.startswith("eval_00_") for n in names) and not any(n.startswith(".renders") for n in names)


# ---- scene worker: a fake training --------------------------------------------------------------
def test_scene_worker_trains_in_its_thread_hands_over_and_adopts():
    handed, logs = [], []
    trained_in = []

    def train(posed, stage_config, log, should_stop, probe_depths, joint):
        trained_in.append((threading.current_thread().name, len(posed), stage_config.budget_s, probe_depths))
        metrics = {"stopped": False, "train_steps": 4, "train_wall_s": 1.0, "resolution": [W, H], "keyframes": 2}
        return SceneModel(SimpleNamespace(render=lambda T, cam: ("rgb", "depth"), branch=SimpleNamespace()), metrics,
                          posed, stage_config)

    scene = SceneWorker(lambda: SessionConfig(scene_budget_s=3.0), threading.Event(),
                        lambda job, model: handed.append((job, model)) or True, lambda: None,
                        lambda level, text: logs.append(text), train=train)
    future: Future = Future()
    posed = [(frame(i), np.eye(4)) for i in range(2)]
    scene.start(future, posed, lambda: {"probe_depths": ["z0", "z1"]})
    assert scene.join(10) and trained_in == [("poseprobe-scene", 2, 3.0, ["z0", "z1"])]
    assert scene.text() == "training" and scene.training_keyframes() == 2  # until the worker adopts it
    assert scene.render(np.eye(4), CAMERA) is None
    assert "trained on 2 keyframes: 4 steps" in scene.adopt(*handed[0])
    assert scene.text() == "trained" and scene.render(np.eye(4), CAMERA) == ("rgb", "depth")
    with pytest.raises(PoseProbeError, match="at least 2"):
        scene.start(Future(), posed[:1])
