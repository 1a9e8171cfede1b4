"""ObjectBranch: staged refinement of per-view poses with the probe's object NeRF (L_Obj)."""
from __future__ import annotations


import numpy as np
import pytest
import torch

from object_synth import box_correspondences, make_box_scene, perturb
from poseprobe_ros.core.evaluation import evaluate_poses
from poseprobe_ros.core.geometry.se3 import rotation_angle_deg
from poseprobe_ros.core.init.geometric_refine import PairMatches
from poseprobe_ros.core.optim.object_branch import ObjectBranch, ObjectBranchConfig, ObjectLoss, Stage
from poseprobe_ros.core.probe.template import CuboidTemplate
from poseprobe_ros.core.types import Frame, GroundTruth


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    """These problems are small: one intra-op thread avoids OpenMP hand-off costs on a busy 2-core box."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(autouse=True)
def _seeded():
    """Each test starts from the same torch RNG state (the fields' initial weights, the rays drawn), whatever
    ran before it in the process: the pose results vary with it (below)."""
    torch.manual_seed(0)


@pytest.fixture(scope="module")
def scene():
    return make_box_scene(n_views=3)


def _config(**schedule) -> ObjectBranchConfig:
    cfg = ObjectBranchConfig()
    cfg.object_field.color_hidden_layers = 2
    cfg.object_field.color_hidden_width = 64
    cfg.schedule.feature_resolutions = (24, 32)
    cfg.schedule.rays_per_render = 256
    for k, v in schedule.items():
        setattr(cfg.schedule, k, v)
    return cfg


def _matches(scene, n=150, noise=0.3):
    out = []
    for i in range(3):
        for j in range(i + 1, 3):
            ui, uj = box_correspondences(scene, i, j, n, noise, seed=7 * i + j)
            out.append(PairMatches(i, j, ui, uj, np.ones(len(ui))))
    return out


def _rot_errors(br, scene):
    return np.array([rotation_angle_deg(br.T_probe_camera(i)[:3, :3], scene.T_probe_camera[i][:3, :3]) for i in br.views])


def _inits(scene, deg, frac, seed=1):
    rng = np.random.default_rng(seed)
    return [perturb(T, deg, frac, rng) for T in scene.T_probe_camera]


def test_smoke_api_and_loss_keys(scene):
    br = ObjectBranch(_config(render_every=2), CuboidTemplate(scene.half_extents, 32))
    inits = _inits(scene, 2.0, 0.02)
    for v in range(3):
        br.add_view(v, scene.frames[v], inits[v])
        assert np.allclose(br.T_probe_camera(v), inits[v], atol=1e-9)
    br.set_matches(_matches(scene, 40))
    logs = [br.step() for _ in range(2)]
    assert logs[0]["rendered"] == 1.0 and logs[1]["rendered"] == 0.0
    for k in (ObjectLoss.RGB, ObjectLoss.MASK, ObjectLoss.PROJECTION, ObjectLoss.GEO_OBJ, ObjectLoss.TOTAL):
        assert np.isfinite(logs[0][k.value])
    assert ObjectLoss.DEFORM.value not in logs[0]  # DeformNet frozen at zero: nothing to regularise
    s = br.sdf(torch.zeros(1, 3))
    assert s.shape == (1,) and float(s) < 0
    out = br.render(scene.T_probe_camera[0], scene.frames[0].camera)
    h, w = scene.frames[0].mask.shape
    assert out["rgb"].shape == (h, w, 3) and out["opacity"].shape == (h, w) and out["depth"].shape == (h, w)
    # the untrained field already renders the template's silhouette
    iou = ((out["opacity"] > 0.5) & scene.frames[0].mask).sum() / ((out["opacity"] > 0.5) | scene.frames[0].mask).sum()
    assert iou > 0.9
    d = out["depth"][scene.frames[0].mask & (out["opacity"] > 0.5)]
    assert 0.3 < float(np.median(d)) < 0.45


def test_stages_freeze_and_gauge(scene):
    cfg = _config(render_every=1000, incremental_iters=3)
    cfg.optim.freeze_first_view = True
    cfg.optim.pose_lbfgs_iters = 0
    br = ObjectBranch(cfg, CuboidTemplate(scene.half_extents, 32))
    inits = _inits(scene, 3.0, 0.03)
    for v in range(3):
        br.add_view(v, scene.frames[v], inits[v])
    br.set_matches(_matches(scene, 40))
    for _ in range(3):
        br.step()
        assert br.stage is Stage.INCREMENTAL and not br.field.deform.head.weight.requires_grad
    br.step()  # auto_joint: incremental_iters steps after the last added view
    assert br.stage is Stage.JOINT and br.field.deform.head.weight.requires_grad
    assert np.allclose(br.T_probe_camera(0), inits[0], atol=1e-12)  # frozen gauge view
    assert not np.allclose(br.T_probe_camera(1), inits[1], atol=1e-9)
    extra = Frame(scene.frames[0].stamp, scene.frames[0].rgb, scene.frames[0].mask, scene.frames[0].camera)
    br.add_view(7, extra, scene.T_probe_camera[0])  # adding a view freezes DeformNet again
    assert br.stage is Stage.INCREMENTAL and not br.field.deform.head.weight.requires_grad


def test_rejects_empty_mask(scene):
    br = ObjectBranch(_config(), CuboidTemplate(scene.half_extents, 32))
    f = scene.frames[0]
    with pytest.raises(ValueError, match="mask is empty"):
        br.add_view(0, Frame(f.stamp, f.rgb, np.zeros_like(f.mask), f.camera), scene.T_probe_camera[0])


def test_refinement_reduces_pose_error(scene):
    # 6 deg / 8 % perturbations, GT-sized cuboid, 0.3 px match noise; 40 steps + two L-BFGS pose solves.
    br = ObjectBranch(_config(render_every=10, incremental_iters=20), CuboidTemplate(scene.half_extents, 48))
    inits = _inits(scene, 6.0, 0.08)
    br.set_matches(_matches(scene))
    for v in range(3):
        br.add_view(v, scene.frames[v], inits[v])
    before = _rot_errors(br, scene)
    logs = br.fit_incremental() + br.fit_joint(20)
    after = _rot_errors(br, scene)
    gt = GroundTruth(T_world_camera={f.stamp: T for f, T in zip(scene.frames, scene.T_probe_camera)})
    aligned = evaluate_poses([(f.stamp, br.T_probe_camera(i)) for i, f in enumerate(scene.frames)], gt)
    assert all(np.isfinite(list(log.values())).all() for log in logs)
    assert after.mean() < before.mean() / 4, (before, after)  # measured: 6.0 -> 0.55 deg
    # Over torch seeds 0-25 the Umeyama error was 0.43-0.99 deg (mean 0.67); unseeded, the RNG state left by
    # earlier tests once gave 1.55, hence the seed fixture above.
    assert aligned.by_alignment["umeyama"].mean_rot_deg < 1.0


def test_adam_only_reduces_pose_error(scene):
    # the paper's optimiser alone (no L-BFGS pose solve), geometric steps only
    cfg = _config(render_every=10**6, incremental_iters=10**6)
    cfg.optim.pose_lbfgs_iters = 0
    br = ObjectBranch(cfg, CuboidTemplate(scene.half_extents, 48))
    inits = _inits(scene, 4.0, 0.04, seed=2)
    for v in range(3):
        br.add_view(v, scene.frames[v], inits[v])
    br.set_matches(_matches(scene))
    before = _rot_errors(br, scene)
    br.fit_incremental(150)
    after = _rot_errors(br, scene)
    assert after.mean() < before.mean() / 1.5, (before, after)  # Adam at 1e-3 rad/step: slow but steady


def test_poses_stop_after_joint_fraction(scene):
    cfg = _config(render_every=10**6, incremental_iters=0, joint_iters=4)
    cfg.optim.pose_joint_fraction = 0.5
    cfg.optim.pose_lbfgs_iters = 0
    br = ObjectBranch(cfg, CuboidTemplate(scene.half_extents, 32))
    inits = _inits(scene, 3.0, 0.03)
    for v in range(3):
        br.add_view(v, scene.frames[v], inits[v])
    br.set_matches(_matches(scene, 40))
    br.step()
    br.step()
    assert br.stage is Stage.JOINT and not np.allclose(br.T_probe_camera(1), inits[1], atol=1e-9)
    moved = br.T_probe_camera(1)
    br.step()
    br.step()
    assert np.allclose(br.T_probe_camera(1), moved, atol=1e-12)
