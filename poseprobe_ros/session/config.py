"""The session's settings, states and the plain records it hands to its outputs."""
from __future__ import annotations

import enum
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from poseprobe_ros.config_tree import check_leaves
from poseprobe_ros.core.arm import ArmCalibrationConfig, FlangeTrackConfig
from poseprobe_ros.core.config import PipelineConfig
from poseprobe_ros.core.errors import ConfigError
from poseprobe_ros.core.init.trust import TrustConfig
from poseprobe_ros.core.types import CameraIntrinsics, Stamp
from poseprobe_ros.keyframes import KeyframeSelectionConfig
from poseprobe_ros.pairing import PairingConfig

KEYFRAME_MODES = ("stream", "views")
DEVICES = ("cpu", "cuda")
# Field metadata read by config_tree (node parameters, replay_bag --set, validate's ranges).
_PARAM = {"param": True}
_NOT_NEGATIVE = {"param": True, "range": (0.0, None)}
_SCALE = {"param": True, "range": (0.05, 1.0)}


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

    # The pipeline's device and acceptance threshold are the session's (config_tree sets them through these).
    CONFIG_ALIASES = {"pipeline.device": "device", "pipeline.trust.accept_confidence": "accept_confidence"}

    keyframe_mode: str = field(default="stream", metadata={"param": True, "choices": KEYFRAME_MODES})
    """'stream': select keyframes from a live stream; 'views': every paired frame is a keyframe."""
    device: str = field(default="cpu", metadata={"param": True, "choices": DEVICES, "read_only": True})
    """Torch device of the pipeline: 'cpu' or 'cuda'."""
    accept_confidence: float = field(default=TrustConfig.accept_confidence, metadata={"param": True, "range": (0.0, 1.0), "read_only": True})
    """A keyframe's pose is published only at this confidence or above (core/init/trust.py)."""
    probe_frame: str = field(default="probe", metadata=_PARAM)
    """frame_id of published poses, renders' poses and the probe mesh (the probe's centre)."""
    max_refine_steps: int = field(default=30, metadata={"param": True, "range": (-1, None)})
    """Refinement steps run after the latest keyframe arrived, at most (the cuboid fit stops earlier once it has
    converged); 0 = none, -1 = keep refining until stopped or converged (anytime)."""
    refine_chunk_steps: int = field(default=20, metadata={"param": True, "range": (1, None)})
    """Steps per refine() call; poses and renders are re-published between chunks."""
    min_views_to_refine: int = field(default=2, metadata=_PARAM)
    """Registered keyframes needed before joint refinement starts."""
    queue_size: int = field(default=2, metadata={"param": True, "range": (1, None)})
    """Paired frames waiting for the worker in stream mode (bounded; oldest dropped)."""
    block_when_full: bool = False
    """Producers wait for room instead of dropping (replay as fast as possible)."""
    selection_period_s: float = field(default=0.25, metadata=_NOT_NEGATIVE)
    """Stream mode: at most one candidate frame judged per period while refining."""
    render_period_s: float = field(default=5.0, metadata=_NOT_NEGATIVE)
    """Least time between renders at the latest keyframe during refinement."""
    render_scale: float = field(default=0.5, metadata=_SCALE)
    """Live renders are made at this fraction of the keyframe's resolution (CPU cost grows with pixels)."""
    save_render_scale: float = field(default=1.0, metadata=_SCALE)
    """Renders written by save (results renders/) at this fraction of each view's resolution."""
    scene_budget_s: float = field(default=120.0, metadata={"param": True, "above": 0.0})
    """~/train_scene: wall-clock budget (seconds) of the scene model's training on the registered keyframes."""
    scene_downscale: int = field(default=2, metadata={"param": True, "range": (1, None)})
    """~/train_scene: the scene model trains at 1/N of the keyframes' resolution (CPU cost grows with pixels)."""
    scene_probe_depth: bool = field(default=False, metadata=_PARAM)
    """~/train_scene: the probe's estimated shape fills the scene's depth prior on its mask where the plane
    sweep found none (opt-in: it helps as far as that shape is right; core/scene/README.md)."""
    scene_eval_pose_steps: int = field(default=100, metadata={"range": (0, None)})
    """Held-out views (replays with ground truth): photometric test-time pose steps per view before scoring
    (`NovelViewEvalConfig.test_time_steps`; 0 scores the aligned poses as they are). The scoring's main cost."""
    scene_refine_poses: bool = False
    """~/train_scene: refine the keyframe poses with the scene's losses (opt-in; the published poses stay the
    pipeline's, so live renders at them then disagree slightly with the model)."""
    scene_joint: bool = False
    """~/train_scene: train the learned object branch jointly with the scene (opt-in; core/scene/joint.py)."""
    pose_period_s: float = field(default=0.5, metadata=_NOT_NEGATIVE)
    """Least time between pose re-publications from inside a refinement chunk."""
    mesh_period_s: float = field(default=10.0, metadata=_NOT_NEGATIVE)
    """Least time between probe mesh (marker) publications during refinement."""
    pose_change_deg: float = 0.01
    """A pose is re-published when its rotation moved more than this ..."""
    pose_change_rel: float = 1e-4
    """... or its translation more than this fraction of its distance to the probe."""
    pairing: PairingConfig = field(default_factory=PairingConfig)
    """Stamp pairing buffers."""
    selection: KeyframeSelectionConfig = field(default_factory=KeyframeSelectionConfig)
    """Stream keyframe selection thresholds (and max_keyframes for both modes)."""
    flange_frame: str = field(default="tool0", metadata=_PARAM)
    """The arm's flange frame: header.frame_id of ~/hand_eye (T_flange_camera)."""
    arm_track: FlangeTrackConfig = field(default_factory=FlangeTrackConfig)
    """How far flange poses are interpolated to an image stamp (core/arm/track.py)."""
    arm: ArmCalibrationConfig = field(default_factory=ArmCalibrationConfig)
    """The arm cell's noise levels and refusal thresholds (core/arm/calibrate.py)."""
    pipeline: PipelineConfig = field(default_factory=PipelineConfig)
    """The pose pipeline's settings (core/config.py), applied when the pipeline is built; its device and
    accept_confidence are the session's."""

    def validate(self) -> None:
        """Raise ConfigError naming the field for an out-of-range value (ranges and choices: the fields' metadata)."""
        check_leaves(self)
        if not self.probe_frame:
            raise ConfigError("probe_frame: must not be empty")
        if not self.flange_frame:
            raise ConfigError("flange_frame: must not be empty")

    def replaces_keyframes(self, forced: bool) -> bool:
        """Whether a frame that comes once max_keyframes are kept may still replace one (stream mode with
        selection.coverage_margin set; a forced frame is never judged by coverage)."""
        return self.keyframe_mode == "stream" and self.selection.coverage_margin > 0 and not forced

    def pipeline_config(self) -> PipelineConfig:
        """The pipeline's settings with the session's device and acceptance threshold."""
        trust = replace(self.pipeline.trust, accept_confidence=self.accept_confidence)
        return replace(self.pipeline, device=self.device, trust=trust)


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
    """`config` with `changes` applied (whole sections, or selection and pairing fields by their own names), validated."""
    selection = {k: changes.pop(k) for k in list(changes) if hasattr(config.selection, k)}
    pairing = {k: changes.pop(k) for k in list(changes) if hasattr(config.pairing, k)}
    new = replace(config, selection=replace(changes.pop("selection", config.selection), **selection),
                  pairing=replace(changes.pop("pairing", config.pairing), **pairing), **changes)
    new.validate()
    return new
