"""Default topic and service names of the capture contract and of the node (all remappable)."""
from __future__ import annotations

from dataclasses import dataclass

# Capture bag (docs/bag_format.md): inputs to estimation.
IMAGE = "/camera/image_raw"
CAMERA_INFO = "/camera/camera_info"
PROBE_MASK = "/probe/mask"
# Evaluation only: never an input to estimation.
GROUND_TRUTH_POSE = "/ground_truth/camera_pose"
EVAL_IMAGE = "/eval/image_raw"
EVAL_POSE = "/eval/camera_pose"
EVAL_CAMERA_INFO = "/eval/camera_info"
# Arm cell (CONTRACT.md section 3): T_base_flange, exact per image or a stream.
ARM_POSE = "/arm/flange_pose"

# Node (relative names: the node subscribes to `image`, `camera_info`, `probe_mask` so a
# namespace or remap places them; `~/` names are private to the node).
NODE_IMAGE = "image"
NODE_CAMERA_INFO = "camera_info"
NODE_PROBE_MASK = "probe_mask"
CAMERA_POSE = "~/camera_pose"
KEYFRAME_POSES = "~/keyframe_poses"
RENDERED_IMAGE = "~/rendered/image"
RENDERED_DEPTH = "~/rendered/depth"
RENDERED_CAMERA_INFO = "~/rendered/camera_info"
PROBE_MARKER = "~/probe_marker"
DIAGNOSTICS = "/diagnostics"
RENDER_POSE = "~/render_pose"
SRV_RESET = "~/reset"
SRV_SAVE = "~/save"
SRV_ADD_KEYFRAME = "~/add_keyframe"
SRV_TRAIN_SCENE = "~/train_scene"
# Arm cell outputs (latched): T_flange_camera, T_base_probe, every keyframe's T_base_camera.
HAND_EYE = "~/hand_eye"
PROBE_POSE = "~/probe_pose"
KEYFRAME_POSES_BASE = "~/keyframe_poses_base"
# The same calibration as static transforms (tf2_msgs/msg/TFMessage), where tf2_msgs imports.
TF_STATIC = "/tf_static"

# Message types of the capture topics (full rosbag2 names).
IMAGE_TYPE = "sensor_msgs/msg/Image"
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
POSE_STAMPED_TYPE = "geometry_msgs/msg/PoseStamped"


@dataclass(frozen=True)
class CaptureTopics:
    """Topic names of a capture bag; each default is the contract's name."""

    image: str = IMAGE
    """Training images (sensor_msgs/msg/Image)."""
    camera_info: str = CAMERA_INFO
    """Intrinsics, per image (same stamp) or once (latched)."""
    probe_mask: str = PROBE_MASK
    """mono8 probe mask, same stamp and size as its image."""
    ground_truth_pose: str = GROUND_TRUTH_POSE
    """T_world_camera of each training image (evaluation only)."""
    eval_image: str = EVAL_IMAGE
    """Held-out images (evaluation only)."""
    eval_pose: str = EVAL_POSE
    """T_world_camera of each held-out image (evaluation only)."""
    eval_camera_info: str = EVAL_CAMERA_INFO
    """Intrinsics of each held-out image; the training intrinsics apply where absent."""
    arm_pose: str = ARM_POSE
    """T_base_flange (geometry_msgs/msg/PoseStamped), when the capture comes from an arm cell."""

    def evaluation_topics(self) -> tuple[str, ...]:
        """Topics whose content must only ever reach CaptureBag.ground_truth."""
        return (self.ground_truth_pose, self.eval_image, self.eval_pose, self.eval_camera_info)
