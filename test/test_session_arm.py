"""The session's arm cell with a pipeline double on a synthetic arm cell: flange poses in, calibration out.

No vision here (core/arm's tests and test_replay_arm.py do that): the double returns the synthetic
scene's vision poses and matches, so this checks the wiring: track, recalibration, status, outputs.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent / "core" / "arm"))
from arm_scene import K, arm_scene, arm_views, matches  # noqa: E402
from test_session import Est, Recorder, ScriptedPipeline, make_msgs, wait_for  # noqa: E402

from msg_conventions.pose import pose_stamped_from_matrix  # noqa: E402
from poseprobe_ros.session import ProbeSession, SessionConfig  # noqa: E402


@dataclass
class _Config:
    metric: bool = False  # probe units: the scale comes from the arm


class ArmPipeline(ScriptedPipeline):
    """Registers view k at the synthetic scene's (noisy) vision pose k; its matches are the scene's."""

    def __init__(self, n_views: int):
        super().__init__()
        self.scene = arm_scene(n_views=n_views)
        self.vision = arm_views(self.scene, vision_rot_deg=0.5, vision_trans_frac=0.01)
        self.config = _Config()

    def estimates(self):
        return [Est(s, True, self.vision[i].T_probe_camera) for i, s in enumerate(self.views)]

    candidate_estimates = estimates

    def view_geometry(self):
        return [(K, None, None) for _ in self.views]

    def pair_matches(self):
        return [m for m in matches(self.scene) if m.j < len(self.views)]

    def scene_pair_matches(self):
        return []


class ArmRecorder(Recorder):
    def __init__(self):
        super().__init__()
        self.arm = []

    def publish_arm(self, calibration, stamps, flange_frame, camera_frame):
        self.arm.append((calibration, flange_frame, camera_frame))


def _run(n_views: int, arm_for: int, tmp_path):
    pipe, rec = ArmPipeline(n_views), ArmRecorder()
    s = ProbeSession(SessionConfig(keyframe_mode="views", max_refine_steps=2, render_period_s=0.0), rec,
                     pipeline_factory=lambda c: pipe)
    s.start()
    try:
        for k in range(n_views):
            stamp, img, mask, info = make_msgs(100 + k)
            if k < arm_for:  # the arm's pose of this image, exact stamp
                s.offer_flange_pose(pose_stamped_from_matrix(pipe.scene.flanges[k], stamp, "base_link"))
            s.offer_camera_info(info)
            s.offer_image(img)
            s.offer_mask(mask)
            assert wait_for(lambda: s.status().keyframes == k + 1), s.status()
        assert s.wait_until_settled(timeout=30)
        s.request_save(tmp_path, renders=False).result(timeout=60)
        return pipe, rec, s.status()
    finally:
        s.stop()


def test_flange_poses_beside_the_frames_give_the_hand_eye(tmp_path):
    pipe, rec, status = _run(4, 4, tmp_path)
    calibration, flange_frame, camera_frame = rec.arm[-1]
    assert calibration.ok and flange_frame == "tool0" and camera_frame == "cam"
    assert np.linalg.norm(calibration.X[:3, 3] - pipe.scene.X[:3, 3]) < 3e-3
    assert status.arm.startswith("calibrated from 4 views") and status.counters["arm_poses_received"] == 4
    assert (tmp_path / "hand_eye.json").is_file() and len((tmp_path / "poses_base_tum.txt").read_text().splitlines()) == 4


def test_a_stream_that_stops_leaves_later_frames_without_arm_pose_and_says_so(tmp_path):
    _, rec, status = _run(4, 2, tmp_path)
    assert not rec.arm[-1][0].ok
    assert status.arm.startswith("refused: 2 arm pose(s)") and "outside the flange poses' range" in status.arm
    assert not (tmp_path / "hand_eye.json").exists()


def test_a_replaced_keyframe_keeps_the_views_indexed_as_the_matches_and_gets_no_arm_pose():
    """A stream keyframe replaced for coverage stays in the pipeline's lists (removed): the arm cell keeps it in
    place, so every pair's matches still meet their own views, gives it no flange pose and does not report it
    missing; the calibration of the other views holds."""
    import threading

    from poseprobe_ros.core.arm import calibrate_arm_cell
    from poseprobe_ros.core.types import Stamp
    from poseprobe_ros.session.arm_cell import REPLACED, ArmCell, describe
    from poseprobe_ros.session.status import StatusBoard

    pipe = ArmPipeline(6)
    pipe.views = [Stamp(100 + k, 0) for k in range(6)]
    real = pipe.estimates()
    replaced = Est(real[2].stamp, False, None, "replaced by keyframe 5: more coverage", removed=True)
    pipe.estimates = lambda: [replaced if k == 2 else e for k, e in enumerate(real)]
    pipe.candidate_estimates = pipe.estimates
    cell = ArmCell(lambda: SessionConfig(), StatusBoard(lambda: None, lambda s: None, lambda level, text: None),
                   threading.RLock(), "/arm/flange_pose")
    for k, stamp in enumerate(pipe.views):
        cell.offer(pose_stamped_from_matrix(pipe.scene.flanges[k], stamp, "base_link"))
    views, base = cell.views(pipe)
    assert len(views) == 6 and base == "base_link"
    assert views[2].T_base_flange is None and views[2].arm_note == REPLACED
    assert all(v.T_base_flange is not None and v.T_probe_camera is not None for k, v in enumerate(views) if k != 2)
    pairs = [m for m in matches(pipe.scene) if 2 not in (m.i, m.j)]
    calibration = calibrate_arm_cell(views, pairs, base)
    assert calibration.ok and calibration.n_views == 5, calibration.reason
    assert 2 not in calibration.T_base_camera and "view 2" not in describe(calibration)
