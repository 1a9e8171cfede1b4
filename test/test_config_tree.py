"""The configuration tree: leaves found with docstrings and metadata, set by path with conversion, errors that
name the path; replay_bag's generated flags (today's names, --set, --help) and the node's parameter list."""
from __future__ import annotations

import pytest

from poseprobe_ros import config_tree as tree
from poseprobe_ros.core.errors import ConfigError
from poseprobe_ros.session.config import SessionConfig


def _leaf(path: str) -> tree.Leaf:
    return tree.find(SessionConfig, path)


def test_leaves_carry_paths_types_defaults_docstrings_and_metadata():
    paths = [leaf.path for leaf in tree.leaves(SessionConfig)]
    for path in ("selection.max_keyframes", "arm.arm_rot_sigma_deg", "pairing.buffer_size", "arm_track.gap_periods",
                 "pipeline.probe_size", "pipeline.matcher.backend", "pipeline.refine.geometric.fit_poses"):
        assert path in paths, path
    assert len(paths) == len(set(paths))
    max_kf = _leaf("selection.max_keyframes")
    assert (max_kf.type, max_kf.default, max_kf.param, max_kf.range) == (int, 6, "max_keyframes", (1, None))
    assert max_kf.description.startswith("Keyframes kept at most")
    assert _leaf("pairing.buffer_size").param == "pair_buffer_size"
    assert _leaf("keyframe_mode").choices == ("stream", "views") and _leaf("device").read_only
    # defaults come from the built tree (the pipeline's matcher is not MatcherConfig's own default)
    assert _leaf("pipeline.refine.geometric.fit_poses").default is False
    size = _leaf("pipeline.probe_size")
    assert size.default is None and size.read_only and "metres" in size.description
    # the pipeline's device and acceptance threshold are the session's: not listed twice, set through them
    assert "pipeline.device" not in paths and "pipeline.trust.accept_confidence" not in paths
    assert tree.find(SessionConfig, "pipeline.device").path == "device"


def test_set_by_path_converts_text():
    config = SessionConfig()
    config = tree.set_leaf(config, "selection.max_keyframes", "3")
    config = tree.set_leaf(config, "scene_joint", "true")
    config = tree.set_leaf(config, "arm.arm_rot_sigma_deg", "0.2")
    config = tree.set_leaf(config, "pipeline.probe_size", "0.1,0.05,0.2")
    config = tree.set_leaf(config, "pipeline.matcher.quarter_turns", "0,2")
    config = tree.set_leaf(config, "arm_track.max_gap_s", "0.5")
    assert (config.selection.max_keyframes, config.scene_joint, config.arm.arm_rot_sigma_deg) == (3, True, 0.2)
    assert config.pipeline.probe_size == (0.1, 0.05, 0.2) and config.pipeline.matcher.quarter_turns == (0, 2)
    assert tree.set_leaf(config, "pipeline.probe_size", "0.08").pipeline.probe_size == 0.08
    assert tree.set_leaf(config, "pipeline.probe_size", "none").pipeline.probe_size is None
    assert tree.set_leaf(config, "arm_track.max_gap_s", "null").arm_track.max_gap_s is None
    cuda = tree.set_leaf(config, "pipeline.device", "cuda")
    assert cuda.device == "cuda" and cuda.pipeline_config().device == "cuda"
    assert SessionConfig().selection.max_keyframes == 6  # copies: the original is untouched
    assert tree.get_leaf(config, "pipeline.probe_size") == (0.1, 0.05, 0.2)


@pytest.mark.parametrize("path, value, words", [
    ("selection.nope", "1", "selection.nope: unknown setting"),
    ("selection.max_keyframes", "0", "selection.max_keyframes: 0, expected >= 1"),
    ("selection.max_keyframes", "2.5", "selection.max_keyframes: '2.5' is not a int"),
    ("scene_joint", "maybe", "scene_joint: 'maybe' is not a bool"),
    ("keyframe_mode", "all", "keyframe_mode: 'all', expected one of stream, views"),
    ("pipeline.probe_size", "1,2", "pipeline.probe_size:"),
    ("pipeline.probe_size", "-0.1", "pipeline.probe_size: probe_size must be a positive"),
    ("render_scale", "2", "render_scale: 2.0, expected 0.05..1.0"),
    ("pairing.pair_timeout_s", "0", "pairing.pair_timeout_s: 0.0, expected > 0.0"),
])
def test_bad_paths_and_values_name_the_path(path, value, words):
    with pytest.raises(ConfigError) as err:
        tree.set_leaf(SessionConfig(), path, value)
    assert str(err.value).startswith(words), str(err.value)
    assert len(str(err.value).splitlines()) == 1


def test_validate_checks_the_metadata_ranges_by_parameter_name():
    from dataclasses import replace

    with pytest.raises(ConfigError, match="^pair_buffer_size: 0, expected >= 1"):
        replace(SessionConfig(), pairing=replace(SessionConfig().pairing, buffer_size=0)).validate()
    with pytest.raises(ConfigError, match="^arm_rot_sigma_deg"):
        replace(SessionConfig(), arm=replace(SessionConfig().arm, arm_rot_sigma_deg=0.0)).validate()


def test_node_parameters_are_todays_names_plus_probe_size():
    from poseprobe_ros.node_params import config_from_values, node_parameters

    params = node_parameters()
    today = {"keyframe_mode", "max_keyframes", "device", "accept_confidence", "probe_frame", "output_dir",
             "max_refine_steps", "refine_chunk_steps", "min_views_to_refine", "queue_size", "selection_period_s",
             "render_period_s", "render_scale", "save_render_scale", "scene_budget_s", "scene_downscale",
             "scene_probe_depth", "pose_period_s", "mesh_period_s", "min_mask_fraction", "min_sharpness",
             "relative_sharpness", "min_baseline_deg", "still_gap_s", "min_matches", "coverage_margin",
             "pair_buffer_size",
             "pair_buffer_mb", "pair_timeout_s", "camera_info_wait_s", "camera_info_timeout_s", "diagnostics_period_s",
             "arm_pose_topic", "flange_frame", "publish_tf_static", "arm_gap_periods", "arm_rot_sigma_deg",
             "arm_trans_sigma_mm"}
    assert set(params) == today | {"probe_size"}
    assert params["probe_size"].default == [0.0] and params["device"].read_only
    assert params["arm_gap_periods"].leaf.path == "session.arm_track.gap_periods"
    settings = config_from_values({"probe_size": [0.1, 0.05, 0.2], "pair_buffer_size": 4, "output_dir": "x"})
    assert settings.session.pipeline.probe_size == (0.1, 0.05, 0.2) and settings.session.pairing.buffer_size == 4
    assert settings.node.output_dir == "x"
    assert config_from_values({"probe_size": [0.08]}).session.pipeline.probe_size == 0.08
    assert config_from_values({"probe_size": [0.0]}).session.pipeline.probe_size is None
    with pytest.raises(ConfigError, match="max_keyframes"):
        config_from_values({"max_keyframes": 0})


# ---- replay_bag's generated parser --------------------------------------------------------------
TODAYS_FLAGS = ["--rate", "2", "--keyframe-mode", "views", "--max-refine-steps", "5", "--max-keyframes", "4",
                "--device", "cpu", "--accept-confidence", "0.8", "--render-scale", "0.25", "--scene-budget-s", "10",
                "--scene-downscale", "4", "--scene-refine-poses", "--scene-probe-depth", "--scene-joint", "--no-progress"]


def test_todays_flags_parse_to_the_same_options_and_config():
    from poseprobe_ros.replay import ReplayOptions, build_parser, options_from_args, session_config

    options = options_from_args(build_parser().parse_args(["bag.mcap", "--out", "o", *TODAYS_FLAGS]))
    assert options == ReplayOptions(rate=2.0, keyframe_mode="views", max_refine_steps=5, max_keyframes=4, device="cpu",
                                    accept_confidence=0.8, render_scale=0.25, progress=False, scene_budget_s=10.0,
                                    scene_downscale=4, scene_refine_poses=True, scene_probe_depth=True, scene_joint=True)
    config = session_config(options, "views")
    assert (config.keyframe_mode, config.max_refine_steps, config.selection.max_keyframes, config.accept_confidence,
            config.save_render_scale, config.scene_budget_s, config.scene_downscale, config.scene_joint,
            config.block_when_full, config.render_period_s) == ("views", 5, 4, 0.8, 0.25, 10.0, 4, True, False, 30.0)
    defaults = options_from_args(build_parser().parse_args(["bag.mcap", "--out", "o"]))
    assert defaults == ReplayOptions()
    plain = session_config(defaults, "stream")  # no scene budget: the session's scene defaults stay
    assert plain.block_when_full and plain.scene_budget_s == SessionConfig().scene_budget_s


def test_set_and_probe_size_reach_the_tree_and_win():
    from poseprobe_ros.replay import build_parser, options_from_args, session_config

    args = build_parser().parse_args(["b", "--out", "o", "--max-keyframes", "4", "--probe-size", "0.1,0.05,0.2",
                                      "--set", "selection.max_keyframes=3", "--set", "pipeline.pnp.ransac_px=2.5",
                                      "--set", "arm.arm_rot_sigma_deg=0.1"])
    config = session_config(options_from_args(args), "stream")
    assert config.selection.max_keyframes == 3 and config.pipeline.pnp.ransac_px == 2.5
    assert config.arm.arm_rot_sigma_deg == 0.1 and config.pipeline_config().probe_size == (0.1, 0.05, 0.2)


def test_help_lists_every_leaf(capsys):
    from poseprobe_ros.replay import build_parser

    with pytest.raises(SystemExit):
        build_parser().parse_args(["--help"])
    text = capsys.readouterr().out
    for leaf in tree.leaves(SessionConfig):
        assert f"  {leaf.path} ({leaf.type_name()}, default {leaf.default!r}" in text, leaf.path
    assert "Keyframes kept at most (the paper's sparse setting" in text and "--set PATH=VALUE" in text


@pytest.mark.parametrize("argv, words", [
    (["--set", "selection.nope=1"], "replay_bag: selection.nope: unknown setting"),
    (["--set", "selection.max_keyframes=zero"], "replay_bag: selection.max_keyframes: 'zero' is not a int"),
    (["--set", "max_keyframes"], "replay_bag: --set 'max_keyframes': expected key.path=value"),
    (["--max-keyframes", "0"], "replay_bag: error: argument --max-keyframes: max_keyframes: 0, expected >= 1"),
])
def test_bad_settings_one_line_exit_2(tmp_path, capsys, argv, words):
    from poseprobe_ros.replay import main

    try:
        code = main([str(tmp_path / "absent.mcap"), "--out", str(tmp_path / "o"), "--no-progress", *argv])
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith(words) and len(err.splitlines()) == 1, err
