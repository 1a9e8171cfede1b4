"""The README's main job: `replay_bag` on the bundled can bag (what `scripts/demo.sh` runs) poses every view.

The other replay tests use the shared box bag; this one keeps the bag a new user runs first honest. Bounds
per view: the can measured 1.40-1.46 deg (umeyama) with 2 refinement steps.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BAG = REPO / "bags" / "synth_can_3view.mcap"
ROT_BOUND_DEG = 2.5  # per view
TRANS_BOUND_X100 = 1.0  # per view, translation error x100 of the scene's scale


def test_demo_bag_poses_every_view(tmp_path):
    out = tmp_path / "out"
    done = subprocess.run(
        [sys.executable, "-m", "poseprobe_ros.replay", str(BAG), "--out", str(out), "--max-refine-steps", "2",
         "--render-scale", "0.25", "--no-progress"],
        cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO), HF_HUB_OFFLINE="1"), capture_output=True, text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["n_views"] == 3 and metrics["n_registered"] == 3, [v.get("reason") for v in metrics["views"]]
    errors = metrics["pose_errors"]["umeyama"]
    assert len(errors["rot_deg"]) == 3
    assert max(errors["rot_deg"].values()) < ROT_BOUND_DEG, errors["rot_deg"]
    assert max(errors["trans_x100"].values()) < TRANS_BOUND_X100, errors["trans_x100"]
