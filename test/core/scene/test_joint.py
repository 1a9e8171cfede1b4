"""Joint training (L = lambda L_Obj + L_Sce): the object branch steps with the scene, on shared poses."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "optim"))
from object_synth import box_correspondences, make_box_scene, perturb  # noqa: E402

from poseprobe_ros.core.init.geometric_refine import PairMatches  # noqa: E402
from poseprobe_ros.core.optim.object_branch import ObjectBranch, ObjectBranchConfig  # noqa: E402
from poseprobe_ros.core.probe.template import CuboidTemplate  # noqa: E402
from poseprobe_ros.core.scene.branch import SceneBranchConfig  # noqa: E402
from poseprobe_ros.core.scene.joint import JointObject  # noqa: E402
from poseprobe_ros.core.scene.sampling import SamplingConfig  # noqa: E402
from poseprobe_ros.core.scene.stage import SceneStageConfig, fit_scene  # noqa: E402

STEPS = 10


@pytest.fixture
def object_branch():
    torch.manual_seed(0)
    scene = make_box_scene(n_views=3, width=96, height=72)
    cfg = ObjectBranchConfig()
    cfg.object_field.color_hidden_layers = 1
    cfg.object_field.color_hidden_width = 32
    cfg.schedule.feature_resolutions = (16,)
    cfg.schedule.rays_per_render = 128
    cfg.schedule.render_every = 1
    branch = ObjectBranch(cfg, CuboidTemplate(scene.half_extents, 24))
    rng = np.random.default_rng(3)
    for v in (4, 5, 6):  # the object branch's own view indices, not the scene's 0..2
        branch.add_view(v, scene.frames[v - 4], perturb(scene.T_probe_camera[v - 4], 2.0, 0.02, rng))
    pairs = []
    for i in range(3):
        for j in range(i + 1, 3):
            ui, uj = box_correspondences(scene, i, j, 40, 0.3, seed=i + j)
            pairs.append(PairMatches(i + 4, j + 4, ui, uj, np.ones(len(ui))))
    branch.set_matches(pairs)
    branch.fit_joint(2)
    return scene, branch


def _stage_config() -> SceneStageConfig:
    branch = SceneBranchConfig(n_rays=64, sampling=SamplingConfig(n_samples=16))
    branch.grid.resolution = 32
    branch.grid.coarse_levels = 0
    branch.losses.use_fea = False  # no XFeat features in a unit test
    return SceneStageConfig(max_steps=STEPS, scene_matches=False, depth_priors=False, branch=branch)


def test_joint_training_steps_the_object_branch_on_shared_poses(object_branch):
    scene, branch = object_branch
    joint = JointObject(branch, view_ids=[4, 5, 6], weight=1.0)
    start = [branch.T_probe_camera(v) for v in joint.view_ids]
    grid_before = branch.field.feature_grid.detach().clone()
    iteration_before = branch.iteration
    seen: list[list[np.ndarray]] = []

    def record() -> bool:  # polled before every step: the poses each step starts from
        seen.append([branch.T_probe_camera(v) for v in joint.view_ids])
        return False

    _, metrics = fit_scene(scene.frames, start, _stage_config(), should_stop=record, joint=joint)

    assert metrics["train_steps"] == STEPS and branch.iteration == iteration_before + STEPS
    assert "object/total" in metrics["final_losses"] and "scene_rgb" in metrics["final_losses"]
    assert not torch.equal(branch.field.feature_grid.detach(), grid_before)  # L_Obj trained the probe's field
    moved = [max(np.abs(a - b).max() for a, b in zip(seen[k + 1], seen[k])) for k in range(len(seen) - 1)]
    # poses refined in the first 30 % of the steps (0, 1, 2), held afterwards
    assert all(m > 0 for m in moved[:3]) and all(m == 0 for m in moved[3:]), moved
    final = [branch.T_probe_camera(v) for v in joint.view_ids]
    assert all(np.allclose(np.asarray(a), b) for a, b in zip(metrics["T_probe_camera"], final))
    assert metrics["poses_refined"] and metrics["joint_object"]["view_ids"] == [4, 5, 6]


def test_joint_training_refuses_poses_that_are_not_the_branch_s(object_branch):
    scene, branch = object_branch
    with pytest.raises(ValueError, match="not the object branch's current ones"):
        fit_scene(scene.frames, scene.T_probe_camera, _stage_config(), joint=JointObject(branch, [4, 5, 6]))
    with pytest.raises(ValueError, match=r"views \[9\] are not in the object branch"):
        JointObject(branch, [4, 5, 9])


def test_joint_training_wants_the_object_branch_in_its_joint_stage():
    scene = make_box_scene(n_views=3, width=96, height=72)
    branch = ObjectBranch(ObjectBranchConfig(), CuboidTemplate(scene.half_extents, 24))
    for v in (4, 5, 6):
        branch.add_view(v, scene.frames[v - 4], scene.T_probe_camera[v - 4])
    with pytest.raises(ValueError, match="not JOINT; call its begin_joint"):
        JointObject(branch, [4, 5, 6])  # building the wrapper does not switch the branch's stage behind its back
    branch.begin_joint()
    assert JointObject(branch, [4, 5, 6]).view_ids == [4, 5, 6]


def test_warm_up_trains_the_probe_with_the_poses_held(object_branch):
    scene, branch = object_branch
    joint = JointObject(branch, view_ids=[4, 5, 6])
    poses = [branch.T_probe_camera(v) for v in joint.view_ids]
    grid = branch.field.feature_grid.detach().clone()
    joint.warm_up(3)
    assert all(np.array_equal(a, branch.T_probe_camera(v)) for a, v in zip(poses, joint.view_ids))
    assert not torch.equal(branch.field.feature_grid.detach(), grid)
