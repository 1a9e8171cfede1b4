"""What the worker publishes: keyframe poses when new or moved, renders and the probe mesh at their rates."""
from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np

from poseprobe_ros.core.types import CameraIntrinsics, Stamp
from poseprobe_ros.session.arm_cell import ArmCell
from poseprobe_ros.session.config import RenderOutput, SessionConfig, SessionOutputs
from poseprobe_ros.session.geometry import scaled_camera
from poseprobe_ros.session.scene_worker import SceneWorker
from poseprobe_ros.session.scheduler import KeyframeScheduler
from poseprobe_ros.session.status import StatusBoard


class OutputPublisher:
    """Poses, renders (the scene model's once adopted, else the pipeline's probe) and mesh, from the worker thread.

    Args:
        pipeline: the worker's current pipeline.
    """

    def __init__(self, config: Callable[[], SessionConfig], outputs: SessionOutputs, scheduler: KeyframeScheduler,
                 board: StatusBoard, scene: SceneWorker, pipeline: Callable[[], Any], arm: ArmCell) -> None:
        self._config = config
        self._outputs = outputs
        self._scheduler = scheduler
        self._board = board
        self._scene = scene
        self._pipeline = pipeline
        self._arm = arm
        self.last_render = 0.0
        self.last_mesh = 0.0
        self.last_pose_pub = 0.0
        self.mesh_dirty = False
        self.arm_due = False
        """The poses changed since the arm cell last calibrated: the worker recalibrates once no frame waits (a
        calibration that the next queued keyframe would supersede at once is not worth its seconds)."""

    def poses(self, estimates: list, refined: bool) -> None:
        """Publish every keyframe pose that is new or moved, then the whole array if any did or one was withdrawn."""
        changed, withdrawn = self._scheduler.sync(estimates, refined, self._board.fields.iteration)
        for pose in changed:
            self._outputs.publish_pose(pose)
        if changed or withdrawn:
            self.keyframe_poses()
            if not refined:  # a keyframe came or went: the arm cell recalibrates (refinement: after its last chunk)
                self.arm_due = True

    def arm_cell(self) -> None:
        """Recalibrate the arm cell on the current poses and publish its answer (nothing without flange poses)."""
        self.arm_due = False
        calibration = self._arm.update(self._pipeline())
        keyframes = self._scheduler.keyframes
        if calibration is not None:  # the camera frame: the images' frame_id, as in the easy_handeye2 YAML
            camera_frame = keyframes[0].frame.frame_id if keyframes else "camera_optical_frame"
            self._outputs.publish_arm(calibration, [k.frame.stamp for k in keyframes],
                                      self._config().flange_frame, camera_frame)

    def keyframe_poses(self) -> None:
        self._outputs.publish_keyframe_poses(self._scheduler.published(self._board.fields.iteration))

    def progress(self, estimates: list, info: dict, iteration: int) -> None:
        """One refinement step done: status, and the poses at most every pose_period_s."""
        self._board.progress(iteration, info)
        if time.monotonic() - self.last_pose_pub >= self._config().pose_period_s:
            self.last_pose_pub = time.monotonic()
            self.poses(estimates, refined=True)
        self._board.publish()

    def render_model(self, T_probe_camera: np.ndarray, camera: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
        """(rgb, depth) from the scene model once ~/train_scene made one, else the pipeline's probe render."""
        T = np.asarray(T_probe_camera, dtype=np.float64)
        scene = self._scene.render(T, camera)
        return scene if scene is not None else self._pipeline().render(T, camera)

    def render_latest(self) -> None:
        kf = self._scheduler.latest_registered()
        if kf is None:
            return
        self.last_render = time.monotonic()
        self.render(kf.published_T, kf.frame.stamp, kf.frame.camera, kf.frame.frame_id, "keyframe")

    def render_at(self, T_probe_camera: np.ndarray, stamp: Stamp, reason: str = "request") -> None:
        """Render at a requested pose with the latest keyframe's intrinsics."""
        kf = self._scheduler.keyframes[-1]
        self.render(T_probe_camera, stamp, kf.frame.camera, kf.frame.frame_id, reason)

    def render(self, T: np.ndarray, stamp: Stamp, camera: CameraIntrinsics, frame_id: str, reason: str) -> None:
        cam = scaled_camera(camera, self._config().render_scale)
        rgb, depth = self.render_model(T, cam)
        self._outputs.publish_render(
            RenderOutput(stamp, np.asarray(T), np.asarray(rgb), np.asarray(depth, np.float32), cam, frame_id, reason)
        )

    def mesh(self) -> None:
        if not self.mesh_dirty:
            return
        self.last_mesh = time.monotonic()
        self.mesh_dirty = False
        verts, faces = self._pipeline().probe_mesh()
        self._outputs.publish_mesh(np.asarray(verts), np.asarray(faces))

    def after_chunk(self, last_step: bool) -> None:
        """After a refinement chunk: render and mesh when due (always after the last step)."""
        cfg, now = self._config(), time.monotonic()
        self.mesh_dirty = True
        if now - self.last_render >= cfg.render_period_s or last_step:
            self.render_latest()
        if now - self.last_mesh >= cfg.mesh_period_s or last_step:
            self.mesh()
        if last_step:
            self.arm_due = True
