"""The session's arm cell: flange poses in (any thread), the calibration out (worker thread).

Each keyframe gets the flange pose at its image stamp (exact or interpolated, core/arm/track.py); the
calibration (core/arm/calibrate.py) runs on the pipeline's poses and probe matches whenever the set of
posed keyframes changes and when refinement ends, so it always describes the published poses.
"""
from __future__ import annotations

import hashlib
import pickle
import threading
import time
from typing import Any, Callable

from msg_conventions.pose import matrix_from_pose_stamped
from msg_conventions.stamp import stamp_to_ns
from poseprobe_ros.core.arm import ArmCalibration, FlangeTrack, calibrate_arm_cell
from poseprobe_ros.core.arm.calibrate import ArmView
from poseprobe_ros.core.errors import MessageConversionError
from poseprobe_ros.pairing import InputProblem, ProblemKind
from poseprobe_ros.session.config import SessionConfig
from poseprobe_ros.session.status import StatusBoard


REPLACED = "a replaced stream keyframe"
"""The arm note of a view the stream replaced (keyframes.py, coverage): no keyframe, so no arm pose either."""


class ArmCell:
    """The flange-pose track and the latest calibration; `text` is the diagnostics line."""

    def __init__(self, config: Callable[[], SessionConfig], board: StatusBoard, lock: threading.RLock,
                 topic: str) -> None:
        self._config = config
        self._board = board
        self._lock = lock
        self.topic = topic
        self.track = FlangeTrack(config().arm_track)
        self.latest: ArmCalibration | None = None
        self.text = "off: no flange pose received"
        self.total_s = 0.0
        """Seconds spent calibrating in this session (every recalibration): what the arm cell adds to a run."""
        self._inputs_key = b""
        """Digest of the latest calibration's inputs: the same inputs give the same answer, so it is not redone."""

    def offer(self, msg: Any) -> None:
        """One geometry_msgs/PoseStamped T_base_flange; a bad one is counted and said, nothing else is lost."""
        try:
            stamp, frame, T = matrix_from_pose_stamped(msg)
            why = None
        except (MessageConversionError, ValueError) as exc:
            stamp, why = None, str(exc)
        with self._lock:
            self._board.count("arm_poses_received")
            self.track.config = self._config().arm_track
            if why is None:
                why = self.track.add(stamp_to_ns(stamp), frame, T)
        if why is not None:
            self._board.note_problem(InputProblem(ProblemKind.BAD_ARM_POSE, self.topic, stamp, why))
            self._board.publish(force=True)

    def reset(self) -> None:
        with self._lock:
            self.track.clear()
            self.latest, self.text, self.total_s = None, "off: no flange pose received", 0.0
            self._inputs_key = b""

    def views(self, pipeline) -> tuple[list[ArmView], str]:
        """The pipeline's views (indexed as its pair matches) with their flange poses, and the base frame; a replaced
        keyframe gets none."""
        estimates = pipeline.candidate_estimates()
        out = []
        with self._lock:
            frames = self.track.base_frames()
            for est, (K, silhouette, mask) in zip(estimates, pipeline.view_geometry()):
                vision = est.T_probe_camera if est.registered else None
                if est.removed:  # listed so that the pairs' indices hold, but no keyframe now
                    out.append(ArmView(est.stamp.to_tum(), None, REPLACED, None, est.reason, K, silhouette, mask))
                    continue
                arm = self.track.at(stamp_to_ns(est.stamp))
                out.append(ArmView(est.stamp.to_tum(), arm.T_base_flange, arm.how, vision, est.reason, K, silhouette,
                                   mask))
        return out, frames[0] if frames else ""

    def update(self, pipeline) -> ArmCalibration | None:
        """Calibrate on the pipeline's current views (None without flange poses); the status line follows.

        Inputs identical to the latest calibration's (refinement ended without moving a pose, say) return it."""
        with self._lock:
            if not len(self.track):
                return None
        t0 = time.perf_counter()
        views, base_frame = self.views(pipeline)
        args = (views, pipeline.pair_matches(), base_frame, self._config().arm)
        kwargs = {"metric_probe": pipeline.config.metric, "scene_pairs": pipeline.scene_pair_matches()}
        key = hashlib.sha256(pickle.dumps((args, kwargs), protocol=pickle.HIGHEST_PROTOCOL)).digest()
        if self.latest is not None and key == self._inputs_key:
            return self.latest
        calibration = calibrate_arm_cell(*args, **kwargs, previous=self.latest)
        calibration.wall_s = time.perf_counter() - t0
        self.total_s += calibration.wall_s
        with self._lock:
            self.latest, self._inputs_key = calibration, key
            self.text = describe(calibration)
        return calibration


def describe(calibration: ArmCalibration) -> str:
    """One diagnostics line: the calibration's figures or its refusal, and keyframes without an arm pose."""
    missing = [f"view {k}: {s}" for k, s in sorted(calibration.source.items())
               if s.startswith("no pose") and not s.endswith(REPLACED)]
    tail = ("; " + "; ".join(missing)) if missing else ""
    if not calibration.ok:
        return f"refused: {calibration.reason}{tail}"
    return (f"calibrated from {calibration.n_views} views: vision vs arm {calibration.residual_rot_deg:.2f} deg, "
            f"{calibration.residual_trans_mm:.1f} mm rms, reprojection {calibration.reprojection_px:.2f} px, "
            f"scale {calibration.scale:.5g} m/unit{tail}")
