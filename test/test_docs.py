"""The docs cannot drift silently: docs/ names every capture topic and metrics.json key the code uses,
and README.md links nowhere outside the repository but the shared benchmark bags."""
from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from msg_conventions.topics import CaptureTopics
from poseprobe_ros import results
from poseprobe_ros.bagio.source import BagDamage
from poseprobe_ros.core.types import GroundTruth, Stamp

ROOT = Path(__file__).resolve().parents[1]
BAG_FORMAT = ROOT / "docs" / "bag_format.md"
RESULTS_FOLDER = ROOT / "docs" / "results_folder.md"


def _code_names(text: str) -> set[str]:
    """Every `backticked` name of a Markdown text."""
    return set(re.findall(r"`([^`\n]+)`", text))


def _camera(x: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = [x, 0.1 * x * x, 2.0]
    return T


@dataclasses.dataclass
class _Config:
    probe_size: float | None = None


class _Pipeline:
    """What write_results reads of a PoseProbePipeline: three registered views, a tetrahedron."""

    config = _Config()
    half_extents = np.array([1.0, 0.5, 0.25])

    def __init__(self) -> None:
        self.stamps = [Stamp(1_700_000_000 + k, 123_456_789) for k in range(3)]

    def estimates(self):
        return [SimpleNamespace(stamp=s, registered=True, T_probe_camera=_camera(k), reason="registered",
                                n_inliers=50, confidence=0.9, removed=False) for k, s in enumerate(self.stamps)]

    def probe_mesh(self, resolution: int):
        verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64)
        return verts, np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])

    def stage_times(self):
        return {"mask_align": 0.1}

    def trust_evidence(self):
        return [None] * len(self.estimates())


def test_bag_format_names_every_capture_topic():
    names = _code_names(BAG_FORMAT.read_text())
    topics = [f.default for f in dataclasses.fields(CaptureTopics)]
    assert len(topics) == 8
    missing = [t for t in topics if t not in names]
    assert not missing, f"docs/bag_format.md does not name the capture topics {missing}"


def test_results_folder_names_every_metrics_key(tmp_path):
    pipeline = _Pipeline()
    truth = GroundTruth(T_world_camera={s: _camera(k) for k, s in enumerate(pipeline.stamps)})
    paths = results.write_results(tmp_path, pipeline, ground_truth=truth)
    written = json.loads(paths["metrics"].read_text())
    assert "pose_errors" in written and "config" in written  # the optional keys are exercised too
    doc = RESULTS_FOLDER.read_text()
    names = _code_names(doc)
    missing = [k for k in written if k not in names]
    assert not missing, f"docs/results_folder.md does not name the metrics.json keys {missing}"
    # The sections session.py and replay.py add, and what a damaged bag's section holds.
    damage_keys = [*BagDamage().to_dict(), "views_expected"]
    missing = [k for k in ["latency_s", "session", "scene", "bag_damage", *damage_keys] if k not in names]
    assert not missing, f"docs/results_folder.md does not name {missing}"
    for entry in ("poses_tum.txt", "metrics.json", "probe_mesh.ply", "renders/", "output.mcap"):
        assert entry in names, entry


def test_readme_links_stay_inside_the_repository():
    text = (ROOT / "README.md").read_text()
    targets = re.findall(r"\]\(([^)\s]+)", text) + re.findall(r"(?<![\w.])((?:\.\./)+[\w./-]+)", text)
    outside = []
    for target in targets:
        if re.match(r"[a-z]+://", target) or target.startswith("#"):
            continue  # web addresses and anchors
        if target.startswith("../shared/bags"):
            continue  # where the benchmark bags live
        resolved = (ROOT / target.split("#")[0]).resolve()
        if not resolved.is_relative_to(ROOT):
            outside.append(target)
        elif not resolved.exists():
            outside.append(f"{target} (missing)")
    assert not outside, f"README.md points outside the repository (or at nothing): {outside}"
    assert "CONTRACT.md" not in text
    for doc in ("docs/bag_format.md", "docs/results_folder.md"):
        assert f"({doc})" in text, f"README.md does not link {doc}"


def test_params_file_holds_every_parameter_at_its_default():
    """config/probe_node.yaml is the tree's: every declared parameter at its default, nothing else, as generated."""
    import yaml

    from poseprobe_ros.node_params import node_parameters, params_yaml

    path = ROOT / "config" / "probe_node.yaml"
    values = yaml.safe_load(path.read_text())["probe_node"]["ros__parameters"]
    defaults = {name: p.default for name, p in node_parameters().items()}
    assert "probe_size" in defaults and "pair_buffer_size" in defaults
    differ = {k: (values.get(k), defaults.get(k)) for k in {*values, *defaults} if values.get(k) != defaults.get(k)}
    assert not differ, f"{path.name} differs from the defaults (file, default): {differ}"
    assert path.read_text() == params_yaml(), "regenerate: python -m poseprobe_ros.node_params > config/probe_node.yaml"


def test_readme_parameter_table_names_every_parameter():
    from poseprobe_ros.node_params import node_parameters

    text = (ROOT / "README.md").read_text()
    section = text.split("### Parameters", 1)[1].split("\n### ", 1)[0]
    missing = [name for name in node_parameters() if f"`{name}`" not in section]
    assert not missing, f"README.md's parameter table does not name {missing}"
