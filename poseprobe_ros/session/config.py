"""The session's settings, states and the plain records it hands to its outputs."""
from __future__ import annotations

import enum
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from poseprobe_ros.core.arm import ArmCalibrationConfig, FlangeTrackConfig
from poseprobe_ros.core.errors import ConfigError
from poseprobe_ros.core.init.trust import TrustConfig
from poseprobe_ros.core.types import CameraIntrinsics, Stamp
from poseprobe_ros.keyframes import KeyframeSelectionConfig
from poseprobe_ros.pairing import PairingConfig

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
    accept_confidence: float = TrustConfig.accept_confidence
    """A keyframe's pose is published only at this confidence or above (core/init/trust.py)."""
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
    scene_refine_poses: bool = False
    """~/train_scene: refine the keyframe poses with the scene's losses (opt-in; the published poses stay the
    pipeline's, so live renders at them then disagree slightly with the model)."""
    scene_joint: bool = False
    """~/train_scene: train the learned object branch jointly with the scene (opt-in; core/scene/joint.py)."""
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
    flange_frame: str = "tool0"
    """The arm's flange frame: header.frame_id of ~/hand_eye (T_flange_camera)."""
    arm_track: FlangeTrackConfig = field(default_factory=FlangeTrackConfig)
    """How far flange poses are interpolated to an image stamp (core/arm/track.py)."""
    arm: ArmCalibrationConfig = field(default_factory=ArmCalibrationConfig)
    """The arm cell's noise levels and refusal thresholds (core/arm/calibrate.py)."""

    def validate(self) -> None:
        """Raise ConfigError naming the field for an out-of-range value."""
        if self.keyframe_mode not in KEYFRAME_MODES:
            raise ConfigError(f"keyframe_mode: {self.keyframe_mode!r}, expected one of {KEYFRAME_MODES}")
        if self.device not in DEVICES:
            raise ConfigError(f"device: {self.device!r}, expected one of {DEVICES}")
        if not 0.0 <= self.accept_confidence <= 1.0:
            raise ConfigError(f"accept_confidence: {self.accept_confidence}, expected 0-1")
        if not self.probe_frame:
            raise ConfigError("probe_frame: must not be empty")
        if not self.flange_frame:
            raise ConfigError("flange_frame: must not be empty")
        if self.arm_track.gap_periods <= 0 or (self.arm_track.max_gap_s is not None and self.arm_track.max_gap_s <= 0):
            raise ConfigError("arm_gap_periods / arm_max_gap_s: expected > 0")
        if self.arm.arm_rot_sigma_deg <= 0 or self.arm.arm_trans_sigma_mm <= 0:
            raise ConfigError("arm_rot_sigma_deg / arm_trans_sigma_mm: expected > 0")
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
    arm: str = "off"
    """The arm cell: 'off: ...' without flange poses, 'calibrated from N views: ...' or 'refused: <why>'."""
    input_stall: str = ""
    """Why images or masks are missing while camera_info arrives ('' when they are not)."""


class SessionOutputs(Protocol):
    """Where the session's results go (the node's publishers, the replay's bag writer)."""

    def publish_pose(self, pose: KeyframePose) -> None: ...
    def publish_keyframe_poses(self, poses: list[KeyframePose]) -> None: ...
    def publish_render(self, render: RenderOutput) -> None: ...
    def publish_mesh(self, verts: np.ndarray, faces: np.ndarray) -> None: ...
    def publish_status(self, status: SessionStatus) -> None: ...
    def publish_arm(self, calibration: Any, stamps: list[Stamp], flange_frame: str, camera_frame: str) -> None: ...


def updated_config(config: SessionConfig, **changes) -> SessionConfig:
    """`config` with `changes` applied (selection and pairing fields by their own names), validated."""
    selection = {k: changes.pop(k) for k in list(changes) if hasattr(config.selection, k)}
    pairing = {k: changes.pop(k) for k in list(changes) if hasattr(config.pairing, k)}
    new = replace(config, selection=replace(config.selection, **selection),
                  pairing=replace(config.pairing, **pairing), **changes)
    new.validate()
    return new
