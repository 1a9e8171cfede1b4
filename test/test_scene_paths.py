"""Issue 21 item 2: ~/train_scene (node -> session) and replay_bag --scene-budget-s reach the scene field by one
path: the session's scene worker, `train_scene_model`, and `write_scene_results` into metrics.json's "scene"."""
from __future__ import annotations

import functools
import json
from pathlib import Path

import pytest

from poseprobe_ros import replay as replay_mod
from poseprobe_ros.session import ProbeSession, scene_worker
from poseprobe_ros.session import results_writer
from test_session import ScriptedPipeline, _three_frames

REPO = Path(__file__).resolve().parents[1]
BAG = REPO / "bags" / "synth_can_3view.mcap"


@pytest.fixture
def calls(monkeypatch):
    """Spies on the one training function and the one scene writer (the real ones still run)."""
    seen = {"train": [], "write": []}
    train, write = scene_worker.train_scene_model, results_writer.write_scene_results

    def spy_train(posed, stage_config, **kw):
        seen["train"].append((len(posed), stage_config.budget_s, stage_config.downscale))
        return train(posed, stage_config, **kw)

    def spy_write(directory, model, ground_truth=None, renders=True):
        seen["write"].append(Path(directory).name)
        return write(directory, model, ground_truth, renders)

    def no_second_path(*args, **kwargs):
        raise AssertionError("the scene must not be trained outside the session's scene worker")

    monkeypatch.setattr(scene_worker, "train_scene_model", spy_train)
    monkeypatch.setattr(results_writer, "write_scene_results", spy_write)
    monkeypatch.setattr("poseprobe_ros.core.scene.stage.run_scene_stage", no_second_path)
    return seen


def test_node_and_replay_train_the_scene_by_one_function_into_one_metrics_section(tmp_path, calls, monkeypatch):
    # The node's path: ~/train_scene then ~/save on a session (what node.py's services call).
    s, rec, st = _three_frames(ScriptedPipeline())
    try:
        s.update_config(scene_budget_s=2.0, scene_downscale=2)
        s.request_train_scene().result(timeout=180)
        node_out = s.request_save(tmp_path / "node").result(timeout=120)
    finally:
        s.stop(5)
    # The replay's path: the same session class on a bag (scripted pipeline: the scene is what is compared).
    monkeypatch.setattr(replay_mod, "ProbeSession",
                        functools.partial(ProbeSession, pipeline_factory=lambda c: ScriptedPipeline()))
    options = replay_mod.ReplayOptions(max_refine_steps=1, scene_budget_s=2.0, scene_downscale=8, progress=False,
                                         overrides=("scene_eval_pose_steps=5",))
    replay_out = replay_mod.replay(BAG, tmp_path / "replay", options)

    assert calls["train"] == [(3, 2.0, 2), (3, 2.0, 8)]
    assert calls["write"] == ["node", "replay"]
    node, replayed = (json.loads((d / "metrics.json").read_text()) for d in (node_out, replay_out))
    # Same section and keys; only the held-out scores differ (the bag has ground truth, the node had none).
    held_out = {"novel_view_reason"}
    assert set(node["scene"]) - held_out == set(replayed["scene"]) - held_out
    assert node["scene"]["novel_view"] is None and replayed["scene"]["novel_view"]["per_view"]
    assert replayed["scene"]["novel_view"]["test_time_steps"] == 5  # --set reached the scoring
    for metrics in (node, replayed):
        assert metrics["scene"]["keyframes"] == 3 and metrics["stage_times_s"]["scene"] > 0
        assert metrics["scene"]["log"] and "train_view_psnr" in metrics["scene"]
    assert any((replay_out / "renders").glob("eval_*_sheet.png"))
