"""ROS 2 node `probe_node`: the rclpy shell over the anytime pose-probe session (ProbeSession).

Subscriptions (image, camera_info, probe_mask; QoS adapted to the publishers', qos_overrides win)
feed the stamp pairing; one worker thread owns the pipeline; results go out through
`publishing.MessageOutputs` (the arm calibration on /tf_static too where tf2_msgs imports).
Callbacks never wait on estimation: the input group only pairs and queues, the worker-facing
group (services, ~/render_pose) only hands requests over; ~/train_scene, whose reply waits
for the training, has a group of its own. Parameters come from the configuration tree (node_params.py):
declared with defaults, descriptions and ranges, validated on set.
"""
from __future__ import annotations

import sys
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseStamped
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy._rclpy_pybind11 import RCLError
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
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
from poseprobe_ros.node_params import NODE_NAME, NodeParameter, config_from_values, node_parameters
from poseprobe_ros.pairing import InputProblem, ProblemKind
from poseprobe_ros.publishing import OUTPUT_TOPICS, TF_MESSAGE, MessageOutputs
from poseprobe_ros.session import ProbeSession, SessionConfig

_MSG_CLASSES = {
    "geometry_msgs/msg/PoseStamped": PoseStamped,
    "geometry_msgs/msg/PoseArray": PoseArray,
    "sensor_msgs/msg/Image": Image,
    "sensor_msgs/msg/CameraInfo": CameraInfo,
    "visualization_msgs/msg/Marker": Marker,
    "diagnostic_msgs/msg/DiagnosticArray": DiagnosticArray,
}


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


class ProbeNode(Node):
    """probe_node: camera poses, renders and the probe mesh from image + probe mask streams."""

    def __init__(self, pipeline_factory=None, context=None) -> None:
        super().__init__(NODE_NAME, context=context)
        self._declare_parameters()
        self._values = {name: self.get_parameter(name).value for name in node_parameters()}
        settings = config_from_values(self._values)  # ConfigError at start-up ends main() with one line
        config, self._node_config = settings.session, settings.node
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
            arm_topic=self.resolve_topic_name(self._node_config.arm_pose_topic),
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
        self._subs.subscribe(PoseStamped, self._node_config.arm_pose_topic, self.session.offer_flange_pose,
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
            self._node_config.diagnostics_period_s, self._on_diagnostics, callback_group=self._timer_group
        )
        self.session.start()
        self.get_logger().info(
            f"probe_node up: keyframe_mode={config.keyframe_mode} max_keyframes={config.selection.max_keyframes} "
            f"device={config.device}"
        )

    # ---- plumbing ----------------------------------------------------------------------------
    def _declare_parameters(self) -> None:
        """Every parameter of the tree with its default and descriptor; a bad start-up value is a ConfigError."""
        for name, param in node_parameters().items():
            try:
                self.declare_parameter(name, param.default, _descriptor(param))
            except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
                raise ConfigError(f"{name}: {' '.join(str(exc).split())}") from None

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
        if not self._node_config.publish_tf_static:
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
        """Validate the new values as a whole tree; hand the changed session sections to the session."""
        declared = node_parameters()
        values = dict(self._values)
        for p in params:
            if p.name not in declared:
                continue  # qos_overrides.* and use_sim_time are rclpy's own
            if declared[p.name].read_only:
                return SetParametersResult(successful=False, reason=f"{p.name} is fixed at start-up")
            if type(p.value) is not type(values[p.name]):
                return SetParametersResult(
                    successful=False, reason=f"{p.name}: expected {type(values[p.name]).__name__}, got {p.value!r}"
                )
            values[p.name] = p.value
        try:
            config = config_from_values(values).session
        except (ConfigError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        # the session's changed top-level fields (its sections travel whole); node settings are read when used
        paths = [declared[n].leaf.path.split(".") for n, v in values.items() if v != self._values[n]]
        changes = {parts[1]: getattr(config, parts[1]) for parts in paths if parts[0] == "session"}
        self._values = values
        if changes:
            self.session.update_config(**changes)
            self._outputs.probe_frame = config.probe_frame
        return SetParametersResult(successful=True)

    def shutdown(self, timeout: float = 30.0) -> bool:
        """Stop the worker and join it; True when joined."""
        return self.session.stop(timeout)


def _descriptor(param: NodeParameter) -> ParameterDescriptor:
    """The parameter's description, read-only flag, range (numbers) and choices (as additional_constraints)."""
    leaf = param.leaf
    descriptor = ParameterDescriptor(description=param.description, read_only=param.read_only,
                                     additional_constraints=leaf.constraint())
    lo, hi = leaf.range or (leaf.above, None)
    if lo is None and hi is None:
        return descriptor
    if leaf.type is float:
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=float("-inf") if lo is None else float(lo), to_value=float("inf") if hi is None else float(hi))]
    elif leaf.type is int:
        descriptor.integer_range = [IntegerRange(from_value=-(2**63) if lo is None else int(lo),
                                                 to_value=2**63 - 1 if hi is None else int(hi))]
    return descriptor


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
