"""The node's parameters come from the configuration tree: descriptors (description, range, read-only), the
shipped params file, probe_size threaded to the pipeline's config, and set-time validation (in-process, no pipeline)."""
from __future__ import annotations

from types import SimpleNamespace

import pytest

rclpy = pytest.importorskip("rclpy")

import rosutil  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from poseprobe_ros.node_params import node_parameters  # noqa: E402


@pytest.fixture
def probe_node(ros_env):
    """An in-process ProbeNode on the shipped params file and a box probe_size (fake pipeline, own context)."""
    import poseprobe_ros.node as node_module

    context = rclpy.Context()
    rclpy.init(context=context, args=["--ros-args", "--params-file", str(rosutil.REPO / "config" / "probe_node.yaml"),
                                      "-p", "probe_size:=[0.1, 0.05, 0.2]", "-p", "max_keyframes:=4"])
    node = node_module.ProbeNode(pipeline_factory=lambda config: SimpleNamespace(), context=context)
    yield node
    node.shutdown(10.0)
    node.destroy_node()
    rclpy.try_shutdown(context=context)


def test_declared_from_the_tree_with_descriptors(probe_node):
    declared = node_parameters()
    names = set(declared)
    assert names <= {p for p in probe_node._parameters}
    described = probe_node.describe_parameters(sorted(names))
    by_name = {d.name: d for d in described}
    assert all(d.description for d in described)
    assert by_name["max_keyframes"].integer_range[0].from_value == 1
    assert by_name["render_scale"].floating_point_range[0].to_value == 1.0
    assert by_name["device"].read_only and "cuda" in by_name["device"].additional_constraints
    assert by_name["probe_size"].read_only and "[0.0] = unknown" in by_name["probe_size"].description
    config = probe_node.session.config
    assert config.pipeline.probe_size == (0.1, 0.05, 0.2) and config.pipeline_config().probe_size == (0.1, 0.05, 0.2)
    assert config.selection.max_keyframes == 4  # -p wins over the file


def test_set_routes_to_the_session_and_validates(probe_node):
    results = probe_node.set_parameters([Parameter("max_keyframes", value=3), Parameter("pair_buffer_size", value=5),
                                         Parameter("arm_rot_sigma_deg", value=0.2), Parameter("min_baseline_deg", value=9.0)])
    assert all(r.successful for r in results), [r.reason for r in results]
    config = probe_node.session.config
    assert (config.selection.max_keyframes, config.pairing.buffer_size, config.arm.arm_rot_sigma_deg,
            config.selection.min_baseline_deg) == (3, 5, 0.2, 9.0)
    refused = probe_node.set_parameters([Parameter("max_keyframes", value=0)])[0]
    assert not refused.successful and "max_keyframes" in refused.reason
    refused = probe_node.set_parameters([Parameter("keyframe_mode", value="all")])[0]
    assert not refused.successful and "keyframe_mode" in refused.reason
    refused = probe_node.set_parameters([Parameter("pair_timeout_s", value=0.0)])[0]
    assert not refused.successful and "pair_timeout_s" in refused.reason
    refused = probe_node.set_parameters([Parameter("probe_size", value=[0.2])])[0]
    assert not refused.successful and "read-only" in refused.reason
    assert probe_node.session.config.selection.max_keyframes == 3
