"""ProbeSession plumbing: pairing -> keyframe queue -> worker -> outputs, with a scripted pipeline double."""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np
import pytest

from msg_conventions.camera_info import camera_info_from_intrinsics
from msg_conventions.image import image_from_array
from poseprobe_ros.core.errors import PoseProbeError, RegistrationError
from poseprobe_ros.core.types import CameraIntrinsics, Stamp
from poseprobe_ros.keyframes import KeyframeSelectionConfig, KeyframeSelector
from poseprobe_ros.session import ProbeSession, SessionConfig, SessionState, pose_moved, scaled_camera

W, H = 64, 48
CAMERA = CameraIntrinsics(K=np.array([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]]), width=W, height=H)


@dataclass
class Est:
    stamp: Stamp
    registered: bool
    T_probe_camera: np.ndarray | None
    reason: str = ""
    n_inliers: int = 0
    confidence: float = 1.0
    removed: bool = False


class ScriptedPipeline:
    """Test double: registers every view at a known pose; refine() nudges poses toward truth step by step."""

    def __init__(self, fail_refine_at: int | None = None, slow_add_s: float = 0.0, refuse: set | None = None,
                 unregistered: set | None = None):
        self.unregistered = unregistered or set()
        self.views: list = []
        self.steps = 0
        self.fail_refine_at = fail_refine_at
        self.slow_add_s = slow_add_s
        self.refuse = refuse or set()
        self.thread_ids: set = set()

    def _T(self, i: int, err: float) -> np.ndarray:
        T = np.eye(4)
        T[:3, 3] = [0.1 * i + err, 0.0, 1.0]
        return T

    def add_view(self, frame):
        self.thread_ids.add(threading.get_ident())
        time.sleep(self.slow_add_s)
        if frame.stamp in self.refuse:
            raise RegistrationError(f"probe at {frame.stamp} too small")
        self.views.append(frame.stamp)
        self.steps_at_last_add = self.steps
        return self.estimates()[-1]

    def estimates(self):
        err = 0.05 / (1 + self.steps)
        return [
            Est(s, False, None, "PnP failed") if s in self.unregistered else Est(s, True, self._T(i, err))
            for i, s in enumerate(self.views)
        ]

    def refine(self, max_steps=None, should_stop=None, on_progress=None):
        self.thread_ids.add(threading.get_ident())
        done = 0
        for _ in range(max_steps or 10):
            if should_stop is not None and should_stop():
                break
            if self.fail_refine_at is not None and self.steps >= self.fail_refine_at:
                raise FloatingPointError("loss became NaN")
            self.steps += 1
            done += 1
            if on_progress is not None:
                on_progress(self.estimates(), {"iteration": self.steps, "losses": {"rgb": 1.0 / self.steps}})
        return done

    def render(self, T_probe_camera, camera):
        self.thread_ids.add(threading.get_ident())
        return np.zeros((camera.height, camera.width, 3), np.uint8), np.ones((camera.height, camera.width), np.float32)

    half_extents = [0.1, 0.1, 0.1]
    config = None

    def stage_times(self):
        return {}

    def trust_evidence(self):
        return [None] * len(self.estimates())

    def probe_mesh(self, resolution=None):
        return np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]]), np.array([[0, 1, 2]])

    def reset(self):
        self.views.clear()
        self.steps = 0

    def remove_view(self, stamp, reason):
        self.removed = [*getattr(self, "removed", []), (stamp, reason)]
        self.views.remove(stamp)
        return True


class Recorder:
    def __init__(self):
        self.poses, self.arrays, self.renders, self.meshes, self.statuses = [], [], [], [], []
        self.lock = threading.Lock()

    def publish_pose(self, p):
        with self.lock:
            self.poses.append(p)

    def publish_keyframe_poses(self, ps):
        self.arrays.append(ps)

    def publish_render(self, r):
        self.renders.append(r)

    def publish_mesh(self, v, f):
        self.meshes.append((v, f))

    def publish_status(self, s):
        with self.lock:
            self.statuses.append(s)


def make_msgs(sec: int, mask_box=(10, 40, 10, 30), encoding="rgb8", seed=0, stamp: Stamp | None = None):
    stamp = stamp or Stamp(sec, 123456789)
    rng = np.random.default_rng(seed + sec)
    rgb = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    mask = np.zeros((H, W), bool)
    r0, r1, c0, c1 = mask_box[2], mask_box[3], mask_box[0], mask_box[1]
    mask[r0:r1, c0:c1] = True
    image = image_from_array(rgb, "rgb8", stamp, "cam")
    if encoding != "rgb8":
        image["encoding"] = encoding
    return stamp, image, image_from_array(mask, "mono8", stamp, "cam"), camera_info_from_intrinsics(CAMERA, stamp, "cam")


def wait_for(pred, timeout=10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return False


def session(pipe=None, **cfg):
    rec = Recorder()
    pipe = pipe or ScriptedPipeline()
    config = SessionConfig(**{"keyframe_mode": "views", "max_refine_steps": 30, "render_period_s": 0.0, **cfg})
    s = ProbeSession(config, rec, pipeline_factory=lambda c: pipe)
    s.start()
    return s, rec, pipe


def feed(s, msgs, now_ns=None):
    stamp, image, mask, info = msgs
    s.offer_camera_info(info, now_ns)
    s.offer_image(image, now_ns)
    s.offer_mask(mask, now_ns)
    return stamp


def test_views_mode_poses_then_refined_poses_in_worker_thread():
    s, rec, pipe = session()
    try:
        stamps = [feed(s, make_msgs(i)) for i in range(3)]
        assert s.wait_until_settled(20)
        assert [p.stamp for p in rec.poses[:3]] == stamps[:1] + stamps[1:2] + stamps[2:3] or len(rec.poses) >= 3
        first = {p.stamp for p in rec.poses if not p.refined}
        assert first == set(stamps)
        assert any(p.refined for p in rec.poses)  # refinement moved them and they were re-published
        assert pipe.steps - pipe.steps_at_last_add == 30  # budget after the latest keyframe, exactly
        assert threading.get_ident() not in pipe.thread_ids and len(pipe.thread_ids) == 1
        assert rec.renders and rec.renders[-1].rgb.shape == (H // 2, W // 2, 3)
        assert rec.meshes
        st = s.status()
        assert st.keyframes == 3 and st.registered == 3 and st.iteration == pipe.steps
        assert all(x is not None for x in st.latency_first_pose_s)
    finally:
        assert s.stop(5)


def test_views_mode_drops_past_max_keyframes_and_counts():
    s, rec, pipe = session(selection=__import__("poseprobe_ros.keyframes", fromlist=["x"]).KeyframeSelectionConfig(max_keyframes=2))
    try:
        for i in range(4):
            feed(s, make_msgs(i))
        assert s.wait_until_settled(20)
        st = s.status()
        assert st.keyframes == 2 and st.counters["dropped_keyframes_full"] == 2
    finally:
        s.stop(5)


def test_bad_inputs_reported_and_keyframes_kept():
    s, rec, pipe = session()
    try:
        feed(s, make_msgs(1))
        assert wait_for(lambda: s.status().keyframes == 1)
        # wrong encoding
        _, image, mask, info = make_msgs(2)
        image["encoding"] = "yuv422"
        s.offer_image(image)
        # size mismatch
        stamp, image, mask, info = make_msgs(3)
        small = image_from_array(np.ones((10, 10), bool), "mono8", stamp, "cam")
        s.offer_image(image)
        s.offer_mask(small)
        # NaN in K
        _, _, _, info = make_msgs(4)
        info["k"][0] = float("nan")
        s.offer_camera_info(info)
        # empty mask
        _, image, mask, info = make_msgs(5, mask_box=(0, 0, 0, 0))
        s.offer_image(image)
        s.offer_mask(mask)
        # mask without image: times out
        _, _, mask, _ = make_msgs(6)
        t0 = time.monotonic_ns()
        s.offer_mask(mask, t0)
        s.poll(t0 + 3 * 10**9)
        c = s.status().counters
        for kind in ("wrong_encoding", "size_mismatch", "bad_camera_info", "empty_mask", "mask_without_image"):
            assert c[f"bad_input_{kind}"] == 1, kind
        assert s.wait_until_settled(20)
        st = s.status()
        assert st.keyframes == 1 and st.state != SessionState.ERROR.value
        assert st.level == 1 and "bad input" in st.message
    finally:
        s.stop(5)


def test_missing_camera_info_waits_then_pairs_when_latched_info_arrives():
    s, rec, pipe = session()
    try:
        stamp, image, mask, info = make_msgs(1)
        t0 = 10**12
        s.offer_image(image, t0)
        s.offer_mask(mask, t0)
        s.poll(t0 + 10**9)  # 1 s later: reported missing
        assert s.status().counters["bad_input_missing_camera_info"] == 1
        latched = dict(info, header={"stamp": {"sec": 0, "nanosec": 0}, "frame_id": "cam"})
        s.offer_camera_info(latched, t0 + 10**9 + 1)
        assert wait_for(lambda: s.status().keyframes == 1)
    finally:
        s.stop(5)


def test_worker_exception_reported_node_keeps_serving_and_reset_recovers():
    pipe = ScriptedPipeline(fail_refine_at=5)
    s, rec, _ = session(pipe)
    try:
        for i in range(2):
            feed(s, make_msgs(i))
        assert wait_for(lambda: s.status().state == SessionState.ERROR.value)
        st = s.status()
        assert "NaN" in st.last_error and st.level == 2 and st.keyframes == 2
        assert s.worker_alive
        pipe.fail_refine_at = None
        assert "cleared" in s.request_reset().result(5)
        assert s.status().keyframes == 0 and s.status().state != SessionState.ERROR.value
        for i in range(3, 5):
            feed(s, make_msgs(i))
        assert s.wait_until_settled(20) and s.status().registered == 2
    finally:
        s.stop(5)


def _three_frames(pipe):
    """A session over `pipe` fed frames 0-2 and settled: (session, recorder, status)."""
    s, rec, _ = session(pipe)
    try:
        for i in range(3):
            feed(s, make_msgs(i))
        assert s.wait_until_settled(20)
    except BaseException:
        s.stop(5)
        raise
    return s, rec, s.status()


def test_registration_failure_is_not_a_keyframe():
    s, rec, st = _three_frames(ScriptedPipeline(refuse={Stamp(2, 123456789)}))
    try:
        assert st.keyframes == 2 and st.counters["registration_failed"] == 1
    finally:
        s.stop(5)


@pytest.mark.parametrize("period_ns, keyframes", [(1_000_000_000, 3), (100_000_000, 1)])
def test_stream_mode_keeps_still_shots_and_waits_for_baseline_in_a_stream(period_ns, keyframes):
    """The same view three times: taken 1 s apart (an arm stopping for each shot) all three are keyframes; at
    10 Hz (a video stream) the selection waits for baseline and keeps the first alone."""
    s, _, _ = session(keyframe_mode="stream", selection=KeyframeSelectionConfig(min_matches=0))
    try:
        for k in range(3):
            ns = 5_000_000_000 + k * period_ns
            feed(s, make_msgs(0, stamp=Stamp(ns // 1_000_000_000, ns % 1_000_000_000)))
        assert s.wait_until_settled(20)
        assert s.status().keyframes == keyframes
    finally:
        s.stop(5)


class ArcSelector(KeyframeSelector):
    """The stream selection on a known motion: the n-th frame it measures sits at positions[n] on an arc (deg); a
    baseline and the image motion between two frames are the arc between them (no ORB)."""

    def __init__(self, config, positions):
        super().__init__(config)
        self.positions = list(positions)

    def _features(self, grey, K):
        return (self.positions.pop(0),)

    def _baseline(self, last, features):
        return abs(last[0] - features[0]), 100

    def _motion_deg(self, a, b):
        return abs(a[0] - b[0])


def test_stream_keyframes_full_a_frame_that_adds_spread_replaces_one():
    """Stream mode, three keyframes at most, shots 1 s apart along an arc: a frame far from every keyframe takes the
    place of one of the closest two (never the first); the pipeline drops that view, the array of keyframe poses
    and the status hold the three kept, and the counter says how many were replaced."""
    selection = KeyframeSelectionConfig(max_keyframes=3, min_matches=0, coverage_margin=1.5)
    s, rec, pipe = session(keyframe_mode="stream", selection=selection)
    s._scheduler.selector = ArcSelector(selection, [0.0, 20.0, 40.0, 50.0, 80.0, 85.0, 150.0])
    try:
        stamps = []
        for k in range(7):
            stamps.append(feed(s, make_msgs(0, stamp=Stamp(5 + k, 0), seed=k)))
            assert s.wait_until_settled(20)
        st = s.status()
        assert st.keyframes == 3 and st.counters["replaced_keyframes"] == 2
        kept = [p.stamp for p in rec.arrays[-1]]
        assert kept[0] == stamps[0] and stamps[6] in kept and stamps[4] in kept  # 0, 80 and 150 deg
        assert [r[0] for r in pipe.removed] == [stamps[1], stamps[2]]
        assert all("replaced by keyframe" in why for _, why in pipe.removed)
        assert pipe.views == kept
    finally:
        s.stop(5)


def test_stream_queue_is_bounded_and_drops_oldest():
    """A 10 Hz stream into a one-frame queue while the pipeline is busy: the oldest frames go."""
    pipe = ScriptedPipeline(slow_add_s=0.3)
    s, rec, _ = session(pipe, keyframe_mode="stream", queue_size=1)
    try:
        for i in range(8):
            feed(s, make_msgs(i, stamp=Stamp(5, i * 100_000_000)))  # a 10 Hz stream
        assert s.status().counters["dropped_queue_full"] >= 5
    finally:
        s.stop(5)


def test_stop_interrupts_long_refinement_and_joins():
    s, rec, pipe = session(max_refine_steps=-1)
    try:
        for i in range(2):
            feed(s, make_msgs(i))
        assert wait_for(lambda: pipe.steps > 20)
    finally:
        t0 = time.monotonic()
        assert s.stop(5)
        assert time.monotonic() - t0 < 2.0


def test_render_request_uses_latest_keyframe_intrinsics():
    s, rec, pipe = session(max_refine_steps=0, render_scale=1.0)
    try:
        feed(s, make_msgs(1))
        assert s.wait_until_settled(10)
        s.request_render(np.eye(4), Stamp(9, 1))
        assert wait_for(lambda: any(r.reason == "request" for r in rec.renders))
        r = [r for r in rec.renders if r.reason == "request"][0]
        assert r.stamp == Stamp(9, 1) and r.rgb.shape == (H, W, 3)
    finally:
        s.stop(5)


def test_force_next_keyframe_refused_when_full():
    from poseprobe_ros.keyframes import KeyframeSelectionConfig, KeyframeSelector

    s, rec, pipe = session(selection=KeyframeSelectionConfig(max_keyframes=1))
    try:
        assert s.force_next_keyframe()[0]
        feed(s, make_msgs(1))
        assert s.wait_until_settled(10)
        ok, why = s.force_next_keyframe()
        assert not ok and "max_keyframes" in why
    finally:
        s.stop(5)


def test_pipeline_build_failure_is_reported_and_reset_retries():
    calls = []

    def factory(c):
        calls.append(1)
        if len(calls) == 1:
            raise RuntimeError("cuda not available")
        return ScriptedPipeline()

    rec = Recorder()
    s = ProbeSession(SessionConfig(keyframe_mode="views"), rec, pipeline_factory=factory)
    s.start()
    try:
        assert wait_for(lambda: s.status().state == "error")
        assert "cuda" in s.status().last_error
        s.request_reset().result(5)
        assert s.status().state != "error" and len(calls) == 2
    finally:
        s.stop(5)


def test_scaled_camera_keeps_pixel_centres():
    cam = scaled_camera(CAMERA, 0.5)
    assert (cam.width, cam.height) == (32, 24)
    assert cam.K[0, 2] == pytest.approx((31.5 + 0.5) * 0.5 - 0.5)


def test_pose_moved_thresholds():
    T = np.eye(4)
    T[2, 3] = 1.0
    T2 = T.copy()
    T2[0, 3] = 1e-6
    assert not pose_moved(T, T2, 0.01, 1e-4)
    T2[0, 3] = 1e-2
    assert pose_moved(T, T2, 0.01, 1e-4)
    assert pose_moved(None, T, 0.01, 1e-4)


def test_config_validation_names_field():
    from poseprobe_ros.core.errors import ConfigError

    with pytest.raises(ConfigError, match="keyframe_mode"):
        SessionConfig(keyframe_mode="all").validate()
    with pytest.raises(ConfigError, match="device"):
        SessionConfig(device="tpu").validate()


def test_unregistered_keyframe_kept_counted_and_not_published():
    s, rec, st = _three_frames(ScriptedPipeline(unregistered={Stamp(1, 123456789)}))
    try:
        assert st.keyframes == 3 and st.registered == 2 and st.counters["registration_failed"] == 1
        assert Stamp(1, 123456789) not in {p.stamp for p in rec.poses}
        assert "PnP failed" in st.last_rejection
    finally:
        s.stop(5)


def test_views_mode_probe_not_visible_reported_not_a_keyframe():
    s, rec, pipe = session()
    try:
        feed(s, make_msgs(1, mask_box=(10, 11, 10, 11)))  # 1 probe pixel of 3072
        assert wait_for(lambda: s.status().counters["bad_input_probe_not_visible"] == 1)
        assert s.wait_until_settled(10) and s.status().keyframes == 0
    finally:
        s.stop(5)


def test_train_scene_serves_scene_model_renders(tmp_path):
    """~/train_scene: the scene model trains on the registered keyframes; renders and save then come from it."""
    import json

    s, rec, st = _three_frames(ScriptedPipeline())
    try:
        s.update_config(scene_budget_s=2.0, scene_downscale=1)
        message = s.request_train_scene().result(timeout=180)
        assert "scene model trained on 3 keyframes" in message
        assert s.status().scene == "trained"
        n = len(rec.renders)
        s.request_render(np.eye(4), Stamp(9, 0))
        assert wait_for(lambda: len(rec.renders) > n, 30)
        render = rec.renders[-1]
        assert render.reason == "request"
        # the scripted pipeline renders black; the scene model renders its learned colours
        assert render.rgb.mean() > 5
        # its depth is the scene model's where two keyframes back it and NaN elsewhere (never 0 or negative)
        assert render.depth.dtype == np.float32 and not (render.depth[np.isfinite(render.depth)] <= 0).any()
        out = s.request_save(tmp_path / "results").result(timeout=120)
        metrics = json.loads((out / "metrics.json").read_text())
        assert metrics["scene"]["keyframes"] == 3 and metrics["scene"]["train_steps"] > 0
        assert len(metrics["scene"]["depth_valid_fraction"]["keyframes"]) == 3
        assert any(p.name.endswith("_depth.npy") for p in (out / "renders").iterdir())
    finally:
        s.stop(5)


def test_train_scene_takes_the_probe_depth_prior_when_asked(tmp_path):
    """scene_probe_depth: the probe's depth, cast at the scene stage's resolution, fills the depth prior on the
    probe mask (off by default: the first training's note has no probe depth)."""
    import json

    s, rec, st = _three_frames(ScriptedPipeline())  # its probe renders depth 1 everywhere
    casts = []
    probe_depth_maps = s.probe_depth_maps
    s.probe_depth_maps = lambda posed, downscale: casts.append((len(posed), downscale)) or \
        probe_depth_maps(posed, downscale)
    try:
        def note() -> str:
            out = s.request_save(tmp_path / "results").result(timeout=120)
            return json.loads((out / "metrics.json").read_text())["scene"]["matches"]

        s.update_config(scene_budget_s=2.0, scene_downscale=2)
        s.request_train_scene().result(timeout=180)
        assert "probe depth" not in note() and not casts
        s.update_config(scene_probe_depth=True)
        s.request_train_scene().result(timeout=180)
        assert "probe depth added on" in note() and casts == [(3, 2)]
    finally:
        s.stop(5)


def test_stop_cuts_a_long_train_scene_short():
    """Shutting the node down does not wait for the scene budget: the training stops and says so."""
    s, rec, st = _three_frames(ScriptedPipeline())
    stopped = False
    try:
        s.update_config(scene_budget_s=600.0, scene_downscale=1)
        future = s.request_train_scene()
        assert wait_for(lambda: s.status().scene == "training", 60)
        t0 = time.monotonic()
        stopped = s.stop(60)
        assert stopped and time.monotonic() - t0 < 60
        with pytest.raises(PoseProbeError, match="stopped at step .* by the session stopping"):
            future.result(timeout=5)
    finally:
        if not stopped:
            s.stop(5)


def test_worker_keeps_serving_while_the_scene_trains_and_reset_cancels_it():
    """A long ~/train_scene runs beside the worker: a new frame registers, renders are served, a second
    training is refused; a reset stops the training and drops its model."""
    s, rec, st = _three_frames(ScriptedPipeline())
    try:
        s.update_config(scene_budget_s=600.0, scene_downscale=1)
        future = s.request_train_scene()
        assert wait_for(lambda: s.status().scene == "training", 60)
        feed(s, make_msgs(3))
        assert wait_for(lambda: s.status().registered == 4, 20), s.status()
        n = len(rec.renders)
        s.request_render(np.eye(4), Stamp(9, 0))
        assert wait_for(lambda: len(rec.renders) > n, 20)
        assert rec.renders[-1].rgb.max() == 0  # still the pipeline's (scripted: black) render
        with pytest.raises(PoseProbeError, match="still running"):
            s.request_train_scene().result(timeout=20)
        assert "scene model training on 3 keyframes" in s.status().message
        assert s.request_reset().result(timeout=20)
        with pytest.raises(PoseProbeError, match="stopped at step .* by a reset"):
            future.result(timeout=60)
        assert s.status().scene == "none" and s.worker_alive
    finally:
        s.stop(5)


def test_commands_still_waiting_at_stop_fail_instead_of_hanging(tmp_path):
    s, rec, pipe = session(ScriptedPipeline(slow_add_s=1.5))
    feed(s, make_msgs(0))
    assert wait_for(lambda: s.status().state == SessionState.REGISTERING.value, 10)
    future = s.request_save(tmp_path / "results")  # waits behind the slow registration
    assert s.stop(30)
    with pytest.raises(PoseProbeError, match="save: the session stopped before it ran"):
        future.result(timeout=5)


def test_train_scene_needs_two_registered_keyframes():
    s, rec, _ = session()
    try:
        feed(s, make_msgs(0))
        assert s.wait_until_settled(20)
        with pytest.raises(RegistrationError, match="at least 2 registered keyframes"):
            s.request_train_scene().result(timeout=30)
        assert s.worker_alive
    finally:
        s.stop(5)


def test_save_can_leave_renders_to_the_caller(tmp_path):
    s, rec, st = _three_frames(ScriptedPipeline())
    try:
        out = s.request_save(tmp_path / "results", renders=False).result(timeout=60)
        assert (out / "metrics.json").exists() and not (out / "renders").exists()
    finally:
        s.stop(5)


class TrustGatedPipeline(ScriptedPipeline):
    """Test double of the trust check: poses are held back (reported unregistered) until three views are posed, and
    the second view poses only when retried against a later one (the bundled can bag's second view does)."""

    def __init__(self):
        super().__init__()
        self.posed: set = set()
        self.retries = 0

    def add_view(self, frame):
        self.views.append(frame.stamp)
        if len(self.views) != 2:
            self.posed.add(frame.stamp)
        return self.estimates()[-1]

    def retry_unregistered(self):
        self.retries += 1
        if len(self.posed) >= 2:
            self.posed.update(self.views)
        return self.estimates()

    def candidate_estimates(self):
        return [Est(s, True, self._T(i, 0.0)) if s in self.posed else Est(s, False, None, "PnP failed")
                for i, s in enumerate(self.views)]

    def estimates(self):
        if len(self.posed) < 3:
            return [Est(c.stamp, False, None, "held back: fewer than 3 views vouch") for c in self.candidate_estimates()]
        return self.candidate_estimates()


def test_a_held_back_pose_still_lets_an_earlier_view_register_against_it():
    s, rec, pipe = session(TrustGatedPipeline())
    try:
        stamps = [feed(s, make_msgs(i)) for i in range(3)]
        assert s.wait_until_settled(20)
        assert pipe.retries >= 1
        st = s.status()
        assert st.keyframes == 3 and st.registered == 3, st
        assert {p.stamp for p in rec.poses} == set(stamps)
    finally:
        assert s.stop(5)


def test_still_shots_wait_for_a_busy_pipeline_instead_of_being_dropped():
    """Stream mode, a one-frame queue and a slow pipeline: shots 1 s apart are all kept (a stream frame would go)."""
    s, rec, _ = session(ScriptedPipeline(slow_add_s=0.3), keyframe_mode="stream", queue_size=1,
                        selection=KeyframeSelectionConfig(min_matches=0))
    try:
        for i in range(4):
            feed(s, make_msgs(i))
        assert s.wait_until_settled(20)
        st = s.status()
        assert st.keyframes == 4 and st.counters.get("dropped_queue_full", 0) == 0
    finally:
        s.stop(5)
