"""Results files: exact TUM stamps, metrics.json with both alignments, a PLY mesh, atomic writes."""
from __future__ import annotations

import json

import numpy as np
import trimesh

from msg_conventions.tum import parse_tum
from poseprobe_ros.core.geometry import se3
from poseprobe_ros.core.pipeline import ViewEstimate
from poseprobe_ros.core.types import GroundTruth, Stamp
from poseprobe_ros.results import metrics_dict, write_mesh_ply, write_metrics, write_poses_tum


def _estimates():
    rng = np.random.default_rng(0)
    out = []
    for k in range(4):
        T = se3.se3_exp(np.r_[rng.normal(size=3) * 0.3, rng.normal(size=3)])
        out.append(ViewEstimate(Stamp(1700000000 + k, 5 + k), k != 2, None if k == 2 else T,
                                "probe not visible" if k == 2 else "registered by PnP", 40 + k, 0.5))
    return out


def test_poses_tum_exact_stamps_and_round_trip(tmp_path):
    est = _estimates()
    n = write_poses_tum(tmp_path / "poses_tum.txt", est)
    assert n == 3
    text = (tmp_path / "poses_tum.txt").read_text()
    assert text.splitlines()[0].startswith("1700000000.000000005 ")
    back = parse_tum(text)
    reg = [e for e in est if e.registered]
    for (s, T), e in zip(back, reg):
        assert s == e.stamp and np.allclose(T, e.T_probe_camera, atol=1e-12)
    assert not list(tmp_path.glob(".*"))  # temp dirs cleaned


def test_metrics_json_with_ground_truth(tmp_path):
    est = _estimates()
    gt = GroundTruth(T_world_camera={e.stamp: e.T_probe_camera for e in est if e.registered})
    evidence = [{"views": 3, "hull_coverage": np.float64(0.99), "support": np.int64(120), "conflicts": []}] * 2 + [None]
    evidence += evidence[:1]
    m = metrics_dict(est, {"first_poses": 1.5}, config={"seed": 0}, ground_truth=gt, evidence=evidence)
    write_metrics(tmp_path / "metrics.json", m)
    data = json.loads((tmp_path / "metrics.json").read_text())
    assert data["n_registered"] == 3 and data["views"][2]["reason"] == "probe not visible"
    assert data["views"][0]["trust"] == {"views": 3, "hull_coverage": 0.99, "support": 120, "conflicts": []}
    assert data["views"][2]["trust"] is None
    pe = data["pose_errors"]
    assert pe["umeyama"]["mean_rot_deg"] < 1e-6 and pe["pair_anchored"]["mean_trans_x100"] < 1e-6
    assert pe["missing"] == [est[2].stamp.to_tum()]
    assert data["stage_times_s"]["first_poses"] == 1.5


def test_mesh_ply(tmp_path):
    box = trimesh.creation.box(extents=[1, 2, 3])
    write_mesh_ply(tmp_path / "probe_mesh.ply", box.vertices, box.faces)
    back = trimesh.load(tmp_path / "probe_mesh.ply")
    assert len(back.faces) == len(box.faces) and np.isclose(back.volume, 6.0)
