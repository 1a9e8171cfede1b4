"""Synthetic capture bags round-trip through the project's bag reader, and the CLI writes them."""
from __future__ import annotations

import json

import numpy as np
import pytest

from poseprobe_ros.synth import cli
from poseprobe_ros.synth.capture import make_capture, write_capture_bag, write_scene_json

from synth.helpers import small_config

reader = pytest.importorskip("poseprobe_ros.bagio.reader")


def test_bag_read_back_gives_the_same_images_masks_and_poses(tmp_path):
    cap = make_capture(small_config(seed=2, kind="toy", n_views=3, n_eval=2, distortion=True))
    path = write_capture_bag(cap, tmp_path / "t.mcap")
    bag = reader.read_capture_bag(path)
    assert [f.stamp for f in bag.frames] == [v.stamp for v in cap.train]
    for f, v in zip(bag.frames, cap.train):
        assert np.array_equal(f.rgb, v.image.rgb)
        assert np.array_equal(f.mask, v.image.mask)
        assert np.allclose(f.camera.K, cap.camera.K) and np.allclose(f.camera.D, cap.camera.D)
        assert np.allclose(bag.ground_truth.T_world_camera[f.stamp], v.T_world_camera, atol=1e-9)
    assert bag.ground_truth.frame_id == "world"
    evals = sorted(bag.ground_truth.eval_views, key=lambda e: e.stamp)
    assert [e.stamp for e in evals] == [v.stamp for v in cap.eval]
    for e, v in zip(evals, cap.eval):
        assert np.array_equal(e.rgb, v.image.rgb)
        assert np.allclose(e.T_world_camera, v.T_world_camera, atol=1e-9)


def test_scene_json_describes_probe_and_views(tmp_path):
    cap = make_capture(small_config(seed=1, kind="can", n_views=2, n_eval=1))
    desc = json.loads(write_scene_json(cap, tmp_path / "s.json", "s.mcap").read_text())
    assert desc["probe_kind"] == "can" and desc["seed"] == 1
    size = np.array(desc["probe_size_m"])
    assert size[0] == pytest.approx(size[1]) and np.all((size > 0.02) & (size < 0.3))
    assert np.allclose(desc["T_world_probe"]["T"], cap.scene.T_world_probe, atol=1e-9)
    assert np.allclose(desc["K"], cap.camera.K)
    assert [v["role"] for v in desc["views"]].count("train") == 2
    assert desc["views"][0]["stamp_tum"] == cap.views[0].stamp.to_tum()


def test_cli_writes_bag_and_json(tmp_path, capsys):
    rc = cli.main(["--out", str(tmp_path), "--kind", "box", "--views", "2", "--eval", "1",
                   "--width", "64", "--height", "48", "--seed", "3"])
    assert rc == 0
    assert (tmp_path / "synth_box_2view.mcap").stat().st_size > 1000
    assert json.loads((tmp_path / "synth_box_2view.json").read_text())["probe_kind"] == "box"
    bag = reader.read_capture_bag(tmp_path / "synth_box_2view.mcap")
    assert len(bag.frames) == 2 and len(bag.ground_truth.eval_views) == 1
    assert "baselines" in capsys.readouterr().out


def test_cli_sweep_bag(tmp_path):
    rc = cli.main(["--out", str(tmp_path), "--kind", "can", "--sweep", "8", "--eval", "2",
                   "--width", "48", "--height", "36", "--name", "sw"])
    assert rc == 0
    bag = reader.read_capture_bag(tmp_path / "sw.mcap")
    assert len(bag.frames) == 8 and len(bag.ground_truth.eval_views) == 2
    centres = np.array([bag.ground_truth.T_world_camera[f.stamp][:3, 3] for f in bag.frames])
    steps = np.linalg.norm(np.diff(centres, axis=0), axis=1)
    assert steps.max() < 3 * np.median(steps)  # a smooth arc, no jumps


def test_cli_reports_bad_input_in_one_line(capsys):
    assert cli.main(["--views", "0", "--out", "/tmp"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "n_views" in err
