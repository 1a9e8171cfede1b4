"""ROS 2 node `probe_node`: the rclpy shell over the anytime pose-probe session (ProbeSession).

Subscriptions (image, camera_info, probe_mask; QoS adapted to the publishers', qos_overrides win)
feed the stamp pairing; one worker thread owns the pipeline; results go out through
`publishing.MessageOutputs` (the arm calibration on /tf_static too where tf2_msgs imports).
Callbacks never wait on estimation: the input group only pairs and queues, the worker-facing
group (services, ~/render_pose) only hands requests over; ~/train_scene, whose reply waits
for the training, has a group of its own. Parameters are declared with defaults and validated on set.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass, replace
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseStamped
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy._rclpy_pybind11 import RCLError
from sensor_msgs.msg import CameraInfo, Image
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker

from msg_conventions import topics
from msg_conventions.fields import fill_message
from msg_conventions.pose import matrix_from_pose_stamped
from msg_conventions.qos import ARM_STREAM, RELIABLE, SENSOR_DATA, adapted_stream, adopted_latched, to_rclpy
from poseprobe_ros.core.errors import ConfigError, MessageConversionError, PoseProbeError
from poseprobe_ros.core.types import Stamp
from poseprobe_ros.discovery import DiscoveredSubscriptions, explicit_override
from poseprobe_ros.keyframes import KeyframeSelectionConfig
from poseprobe_ros.pairing import InputProblem, PairingConfig, ProblemKind
from poseprobe_ros.publishing import OUTPUT_TOPICS, TF_MESSAGE, MessageOutputs
from poseprobe_ros.session import ProbeSession, SessionConfig

NODE_NAME = "probe_node"

_MSG_CLASSES = {
    "geometry_msgs/msg/PoseStamped": PoseStamped,
    "geometry_msgs/msg/PoseArray": PoseArray,
    "sensor_msgs/msg/Image": Image,
    "sensor_msgs/msg/CameraInfo": CameraInfo,
    "visualization_msgs/msg/Marker": Marker,
    "diagnostic_msgs/msg/DiagnosticArray": DiagnosticArray,
}


@dataclass(frozen=True)
class _Param:
    section: str  # "session", "selection", "pairing", "arm", "arm_track" or "node"
    field: str
    description: str
    read_only: bool = False


_SESSION_DEFAULTS = SessionConfig()
_SELECTION_DEFAULTS = KeyframeSelectionConfig()
_PAIRING_DEFAULTS = PairingConfig()

# Parameter name -> where its value lives; defaults come from the config dataclasses.
PARAMETERS: dict[str, _Param] = {
    "keyframe_mode": _Param("session", "keyframe_mode", "'stream' (select keyframes) or 'views' (every paired frame)"),
    "max_keyframes": _Param("selection", "max_keyframes", "keyframes kept at most"),
    "device": _Param("session", "device", "'cpu' or 'cuda' (fixed at start-up)", read_only=True),
    "accept_confidence": _Param("session", "accept_confidence",
                                "a pose is published only at this confidence or above (fixed at start-up)", read_only=True),
    "probe_frame": _Param("session", "probe_frame", "frame_id of poses and the probe mesh"),
    "output_dir": _Param("node", "output_dir", "folder ~/save writes the results into"),
    "max_refine_steps": _Param("session", "max_refine_steps", "refinement steps after the latest keyframe; -1 = anytime, no end"),
    "refine_chunk_steps": _Param("session", "refine_chunk_steps", "steps per refinement chunk (poses re-published between)"),
    "min_views_to_refine": _Param("session", "min_views_to_refine", "registered keyframes before refinement starts"),
    "queue_size": _Param("session", "queue_size", "paired frames waiting for the worker (stream mode)"),
    "selection_period_s": _Param("session", "selection_period_s", "least time between judged stream frames while refining"),
    "render_period_s": _Param("session", "render_period_s", "least time between renders at the latest keyframe"),
    "render_scale": _Param("session", "render_scale", "live render resolution / keyframe resolution"),
    "save_render_scale": _Param("session", "save_render_scale", "~/save renders/ resolution / view resolution"),
    "scene_budget_s": _Param("session", "scene_budget_s", "~/train_scene: training budget of the scene model (s)"),
    "scene_downscale": _Param("session", "scene_downscale", "~/train_scene: scene model resolution = keyframes' / N"),
    "scene_probe_depth": _Param("session", "scene_probe_depth", "~/train_scene: the probe's shape fills the depth prior on its mask"),
    "pose_period_s": _Param("session", "pose_period_s", "least time between pose re-publications inside a chunk"),
    "mesh_period_s": _Param("session", "mesh_period_s", "least time between probe marker publications"),
    "min_mask_fraction": _Param("selection", "min_mask_fraction", "probe area / image area for 'probe visible'"),
    "min_sharpness": _Param("selection", "min_sharpness", "floor on the variance of the Laplacian (blur)"),
    "relative_sharpness": _Param("selection", "relative_sharpness", "blurred below this fraction of recent frames' median"),
    "min_baseline_deg": _Param("selection", "min_baseline_deg", "median triangulation angle to the last keyframe"),
    "min_matches": _Param("selection", "min_matches", "fewer matches to the last keyframe = overlap lost"),
    "pair_buffer_size": _Param("pairing", "buffer_size", "stamps held waiting for their image or mask"),
    "pair_buffer_mb": _Param("pairing", "buffer_mb", "MiB of raw images held waiting"),
    "pair_timeout_s": _Param("pairing", "pair_timeout_s", "an unpaired image or mask is dropped after this"),
    "camera_info_wait_s": _Param("pairing", "camera_info_wait_s", "wait for a same-stamp camera_info (per-frame infos)"),
    "camera_info_timeout_s": _Param("pairing", "camera_info_timeout_s",
                                    "an image + mask pair with no camera_info at all is dropped after this"),
    "diagnostics_period_s": _Param("node", "diagnostics_period_s", "period of /diagnostics", read_only=True),
    "arm_pose_topic": _Param("node", "arm_pose_topic", "T_base_flange (PoseStamped) of the arm cell (fixed at start-up)",
                             read_only=True),
    "flange_frame": _Param("session", "flange_frame", "frame_id of ~/hand_eye (T_flange_camera)"),
    "publish_tf_static": _Param("node", "publish_tf_static", "the arm calibration on /tf_static too: flange -> "
                                "camera, base -> probe (needs tf2_msgs; fixed at start-up)", read_only=True),
    "arm_gap_periods": _Param("arm_track", "gap_periods", "an image in a flange-pose gap longer than this many "
                                                          "periods gets no arm pose"),
    "arm_rot_sigma_deg": _Param("arm", "arm_rot_sigma_deg", "the arm's rotation accuracy (prior of the refinement)"),
    "arm_trans_sigma_mm": _Param("arm", "arm_trans_sigma_mm", "the arm's translation accuracy (prior of the refinement)"),
}
_NODE_DEFAULTS = {"output_dir": "poseprobe_results", "diagnostics_period_s": 1.0, "arm_pose_topic": topics.ARM_POSE,
                  "publish_tf_static": True}


def tf_message_class() -> tuple[type | None, str]:
    """(tf2_msgs TFMessage, '') when it imports with its type support, else (None, why /tf_static is off)."""
    try:
        from rclpy.type_support import check_for_type_support
        from tf2_msgs.msg import TFMessage

        check_for_type_support(TFMessage)
    except Exception as exc:  # not installed, or built without a loadable C type support
        return None, (f"tf2_msgs does not import ({type(exc).__name__}: {exc}); source a ROS install or run "
                      "scripts/build_tf2_msgs.sh")
    return TFMessage, ""


def _default(param: _Param) -> Any:
    source = {
        "session": _SESSION_DEFAULTS,
        "selection": _SELECTION_DEFAULTS,
        "pairing": _PAIRING_DEFAULTS,
        "arm": _SESSION_DEFAULTS.arm,
        "arm_track": _SESSION_DEFAULTS.arm_track,
    }.get(param.section)
    return _NODE_DEFAULTS[param.field] if source is None else getattr(source, param.field)


def config_from_values(values: dict[str, Any]) -> SessionConfig:
    """SessionConfig from parameter values (validated; ConfigError names the parameter)."""
    sections: dict[str, dict] = {"session": {}, "selection": {}, "pairing": {}, "arm": {}, "arm_track": {}}
    for name, value in values.items():
        param = PARAMETERS[name]
        if param.section in sections:
            sections[param.section][param.field] = value
    config = SessionConfig(
        **sections["session"],
        selection=KeyframeSelectionConfig(**sections["selection"]),
        pairing=PairingConfig(**sections["pairing"]),
        arm=replace(_SESSION_DEFAULTS.arm, **sections["arm"]),
        arm_track=replace(_SESSION_DEFAULTS.arm_track, **sections["arm_track"]),
    )
    config.validate()
    return config


class ProbeNode(Node):
    """probe_node: camera poses, renders and the probe mesh from image + probe mask streams."""

    def __init__(self, pipeline_factory=None, context=None) -> None:
        super().__init__(NODE_NAME, context=context)
        for name, param in PARAMETERS.items():
            self.declare_parameter(
                name, _default(param), ParameterDescriptor(description=param.description, read_only=param.read_only)
            )
        self._values = {name: self.get_parameter(name).value for name in PARAMETERS}
        config = config_from_values(self._values)  # ConfigError at start-up ends main() with one line
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._input_group = MutuallyExclusiveCallbackGroup()
        self._worker_group = MutuallyExclusiveCallbackGroup()
        self._timer_group = MutuallyExclusiveCallbackGroup()
        self._outputs = self._make_outputs(config)
        if pipeline_factory is None:
            # Import torch and the method here, before any subscription exists: a multi-second import in
            # the worker would hold the GIL while the first messages wait in their callbacks.
            import poseprobe_ros.core.pipeline  # noqa: F401
        kwargs = {} if pipeline_factory is None else {"pipeline_factory": pipeline_factory}
        self.session = ProbeSession(
            config,
            self._outputs,
            log=self._log,
            topics=(
                self.resolve_topic_name(topics.NODE_IMAGE),
                self.resolve_topic_name(topics.NODE_PROBE_MASK),
                self.resolve_topic_name(topics.NODE_CAMERA_INFO),
            ),
            arm_topic=self.resolve_topic_name(str(self._values["arm_pose_topic"])),
            **kwargs,
        )
        self._subs = DiscoveredSubscriptions(self, self._input_group, self._log)
        # image, probe_mask: subscribed once a publisher is discovered, reliable when every publisher is
        # (as rosbag2 does: a large image sent reliable but taken best effort loses whole frames), best
        # effort otherwise; an explicit qos_overrides.<topic>.subscription.reliability wins at once.
        for name, callback in ((topics.NODE_IMAGE, self._on_image), (topics.NODE_PROBE_MASK, self._on_mask)):
            if explicit_override(self, self.resolve_topic_name(name)):
                self._subs.subscribe(Image, name, callback, SENSOR_DATA)
            else:
                self._subs.when_discovered(Image, name, callback, adapted_stream)
        # camera_info: a per-frame stream (reliable: a lost info would cost its frame; override to
        # best_effort for best-effort publishers); for a latched publisher a transient-local subscription
        # is added when one is discovered (adopting its QoS, as camera_calibration does), so that the value
        # published once before we started arrives. Duplicates are harmless: infos are keyed by stamp.
        self._subs.subscribe(CameraInfo, topics.NODE_CAMERA_INFO, self._on_camera_info, RELIABLE)
        self._subs.when_discovered(CameraInfo, topics.NODE_CAMERA_INFO, self._on_camera_info, adopted_latched,
                                   overridable=False)
        self.create_subscription(
            PoseStamped, topics.RENDER_POSE, self._on_render_pose, 10, callback_group=self._worker_group
        )
        # The arm's flange poses: reliable, deep enough for a 500 Hz stream between two spins.
        self._subs.subscribe(PoseStamped, str(self._values["arm_pose_topic"]), self.session.offer_flange_pose,
                             ARM_STREAM)
        self.create_service(Trigger, topics.SRV_RESET, self._on_reset, callback_group=self._worker_group)
        self.create_service(Trigger, topics.SRV_SAVE, self._on_save, callback_group=self._worker_group)
        self.create_service(
            Trigger, topics.SRV_ADD_KEYFRAME, self._on_add_keyframe, callback_group=self._worker_group
        )
        # Its own group: the reply waits for the training (minutes), the worker-facing services must not.
        self._scene_group = MutuallyExclusiveCallbackGroup()
        self.create_service(
            Trigger, topics.SRV_TRAIN_SCENE, self._on_train_scene, callback_group=self._scene_group
        )
        self.create_timer(0.1, self._on_poll, callback_group=self._timer_group)
        self.create_timer(
            float(self._values["diagnostics_period_s"]), self._on_diagnostics, callback_group=self._timer_group
        )
        self.session.start()
        self.get_logger().info(
            f"probe_node up: keyframe_mode={config.keyframe_mode} max_keyframes={config.selection.max_keyframes} "
            f"device={config.device}"
        )

    # ---- plumbing ----------------------------------------------------------------------------
    def _make_outputs(self, config: SessionConfig) -> MessageOutputs:
        """A publisher per output topic whose message class is here (/tf_static needs tf2_msgs), and their sink."""
        self._msg_classes = dict(_MSG_CLASSES)
        tf_static = self._tf_static_class()
        if tf_static is not None:
            self._msg_classes[TF_MESSAGE] = tf_static
        self._output_pubs = {
            key: self.create_publisher(self._msg_classes[t.msgtype], t.name, to_rclpy(t.qos))
            for key, t in OUTPUT_TOPICS.items() if t.msgtype in self._msg_classes
        }
        return MessageOutputs(self._emit, probe_frame=config.probe_frame, node_name=self.get_name(),
                              clock=self._now_stamp, tf_static=tf_static is not None)

    def _tf_static_class(self) -> type | None:
        """TFMessage when /tf_static is wanted and tf2_msgs imports; else None, said once in the log."""
        if not self._values["publish_tf_static"]:
            self.get_logger().info("/tf_static off: publish_tf_static is false (~/hand_eye, ~/probe_pose stay)")
            return None
        cls, why = tf_message_class()
        if cls is None:
            self.get_logger().info(f"/tf_static off: {why} (~/hand_eye, ~/probe_pose stay)")
        return cls

    def _now_stamp(self) -> Stamp:
        sec, nanosec = self.get_clock().now().seconds_nanoseconds()
        return Stamp(int(sec), int(nanosec))

    def _log(self, level: str, text: str) -> None:
        if not self.context.ok():  # after shutdown /rosout is gone: plain stderr
            print(f"[{level.upper()}] [{NODE_NAME}]: {text}", file=sys.stderr, flush=True)
            return
        # rclpy refuses one call site logging at several severities: one call per level.
        logger = self.get_logger()
        if level == "error":
            logger.error(text)
        elif level == "warn":
            logger.warning(text)
        else:
            logger.info(text)

    def _emit(self, key: str, plain: dict) -> None:
        msgtype = OUTPUT_TOPICS[key].msgtype
        if key == "diagnostics":  # DiagnosticStatus.level is an octet: rclpy wants bytes
            plain = {**plain, "status": [{**s, "level": bytes([s["level"]])} for s in plain["status"]]}
        if not self.context.ok():
            return  # shutting down: the worker's last outputs have nowhere to go
        try:
            self._output_pubs[key].publish(fill_message(self._msg_classes[msgtype], plain))
        except RCLError:
            if self.context.ok():
                raise

    # ---- callbacks: input group --------------------------------------------------------------
    def _on_image(self, msg: Image) -> None:
        self.session.offer_image(msg)

    def _on_mask(self, msg: Image) -> None:
        self.session.offer_mask(msg)

    def _on_camera_info(self, msg: CameraInfo) -> None:
        self.session.offer_camera_info(msg)

    # ---- callbacks: timers -------------------------------------------------------------------
    def _on_poll(self) -> None:
        self.session.poll()
        self._subs.poll()

    def _on_diagnostics(self) -> None:
        self.session.watch_inputs(self._subs.hint)
        self._outputs.publish_status(self.session.status())

    # ---- callbacks: worker-facing group ------------------------------------------------------
    def _on_render_pose(self, msg: PoseStamped) -> None:
        probe_frame = self.session.config.probe_frame
        try:
            stamp, frame_id, T_probe_camera = matrix_from_pose_stamped(msg)
        except MessageConversionError as exc:
            self.session.report_problem(InputProblem(ProblemKind.BAD_MESSAGE, topics.RENDER_POSE, None, str(exc)))
            return
        if frame_id not in ("", probe_frame):
            self.session.report_problem(
                InputProblem(
                    ProblemKind.BAD_MESSAGE, topics.RENDER_POSE, stamp,
                    f"frame_id {frame_id!r}, expected {probe_frame!r} (a T_probe_camera); not rendered",
                )
            )
            return
        self.session.request_render(T_probe_camera, stamp)

    def _on_reset(self, request, response):
        try:
            response.message = self.session.request_reset().result(timeout=60.0)
            response.success = True
        except Exception as exc:
            response.success, response.message = False, f"reset failed: {exc}"
        return response

    def _on_save(self, request, response):
        directory = str(self.get_parameter("output_dir").value)
        try:
            path = self.session.request_save(directory).result(timeout=300.0)
            response.success, response.message = True, f"results written to {path}"
        except Exception as exc:
            response.success, response.message = False, f"save to {directory} failed: {exc}"
        return response

    def _on_train_scene(self, request, response):
        budget = float(self.session.config.scene_budget_s)
        try:
            # matching, depth priors and renders come on top of the training budget
            response.message = self.session.request_train_scene().result(timeout=2.0 * budget + 300.0)
            response.success = True
        except Exception as exc:
            response.success, response.message = False, f"train_scene failed: {exc}"
        return response

    def _on_add_keyframe(self, request, response):
        response.success, response.message = self.session.force_next_keyframe()
        return response

    # ---- parameters --------------------------------------------------------------------------
    def _on_set_parameters(self, params) -> SetParametersResult:
        values = dict(self._values)
        for p in params:
            if p.name not in PARAMETERS:
                continue  # qos_overrides.* and use_sim_time are rclpy's own
            if PARAMETERS[p.name].read_only:
                return SetParametersResult(successful=False, reason=f"{p.name} is fixed at start-up")
            if type(p.value) is not type(values[p.name]):
                return SetParametersResult(
                    successful=False, reason=f"{p.name}: expected {type(values[p.name]).__name__}, got {p.value!r}"
                )
            values[p.name] = p.value
        try:
            config = config_from_values(values)
        except (ConfigError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        changes = {}
        for n, v in values.items():
            section = PARAMETERS[n].section
            if v != self._values[n] and section != "node":  # arm settings travel as their whole dataclass
                changes.update({section: getattr(config, section)} if section in ("arm", "arm_track")
                               else {PARAMETERS[n].field: v})
        self._values = values
        if changes:
            self.session.update_config(**changes)
            self._outputs.probe_frame = config.probe_frame
        return SetParametersResult(successful=True)

    def shutdown(self, timeout: float = 30.0) -> bool:
        """Stop the worker and join it; True when joined."""
        return self.session.stop(timeout)


def main(args: list[str] | None = None) -> int:
    """Entry point `probe_node`: spin with a MultiThreadedExecutor until SIGINT/SIGTERM; 0 on a clean stop."""
    rclpy.init(args=args)
    node: ProbeNode | None = None
    code = 0
    try:
        node = ProbeNode()
        executor = MultiThreadedExecutor(num_threads=4)
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError:
        # SIGINT/SIGTERM shut the context down while the executor was building its wait set:
        # the same clean stop, reported by rcl instead of as ExternalShutdownException
        if rclpy.ok():
            raise
    except PoseProbeError as exc:
        print(f"probe_node: {exc}", file=sys.stderr, flush=True)
        code = 2
    finally:
        if node is not None:
            joined = node.shutdown()
            print(f"probe_node: worker {'stopped and joined' if joined else 'did NOT stop'}", file=sys.stderr, flush=True)
            code = code or (0 if joined else 1)
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
