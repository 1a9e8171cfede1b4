"""L_Fea (eq:fea-con): ~0 for identical views at identity relative pose, growing with a pose error."""
from __future__ import annotations

import numpy as np
import torch

from poseprobe_ros.core.geometry.camera import camera_rays, project
from poseprobe_ros.core.geometry.se3 import se3_exp
from poseprobe_ros.core.losses.feature import feature_metric_loss
from poseprobe_ros.core.scene.branch import SceneBranch, SceneBranchConfig, SceneLoss
from poseprobe_ros.core.scene.features import extract_feature_maps, sample_feature_maps


def _loss_for_rotation(frame, T, angle_deg: float) -> float:
    """L_Fea of pixels on a fronto-parallel plane, view j = view i rotated about its centre by angle_deg."""
    K = torch.as_tensor(frame.camera.K, dtype=torch.float32)
    T_i = torch.as_tensor(T, dtype=torch.float32)
    xi = torch.tensor([0.0, np.deg2rad(angle_deg), 0.0, 0.0, 0.0, 0.0], dtype=torch.float32)
    T_j = T_i @ se3_exp(xi)
    maps = extract_feature_maps(frame.rgb)
    g = torch.Generator().manual_seed(0)
    w, h = frame.camera.width, frame.camera.height
    uv = torch.stack([torch.randint(8, w - 8, (400,), generator=g), torch.randint(8, h - 8, (400,), generator=g)],
                     -1).float()
    o, d = camera_rays(T_i, K, uv)
    surface = o + 0.5 * d  # any depth: a pure rotation moves pixels independently of depth
    uv_j, z = project(surface, T_j, K)
    inside = (z > 0) & (uv_j[:, 0] >= 0) & (uv_j[:, 0] <= w - 1) & (uv_j[:, 1] >= 0) & (uv_j[:, 1] <= h - 1)
    return float(feature_metric_loss(sample_feature_maps(maps, uv), sample_feature_maps(maps, uv_j), inside.float()))


def test_zero_at_identity_and_grows_with_pose_error(synth_views):
    _, _, bag = synth_views
    frame = bag.frames[0]
    T = bag.ground_truth.T_world_camera[frame.stamp]
    l0, l2, l6 = (_loss_for_rotation(frame, T, a) for a in (0.0, 2.0, 6.0))
    assert l0 < 1e-5
    assert l2 > 0.05 and l6 > l2


def test_branch_feature_loss_vanishes_for_identical_views(synth_views):
    frames, poses, _ = synth_views
    T = torch.as_tensor(poses[0], dtype=torch.float32)
    cfg = SceneBranchConfig(n_rays=128, n_feature_rays=128, total_steps=100, min_opacity=0.0)  # untrained: accept any depth
    branch = SceneBranch(lambda i: T, cfg)
    branch.add_view(0, frames[0])
    branch.add_view(1, frames[0])
    losses = branch.loss(50)
    assert SceneLoss.FEA in losses and float(losses[SceneLoss.FEA]) < 1e-6
    # With a rotated second view the same wiring reports a clearly positive error.
    T_j = T @ se3_exp(torch.tensor([0.0, np.deg2rad(6.0), 0.0, 0.0, 0.0, 0.0], dtype=torch.float32))
    branch.pose_fn = lambda i: T if i == 0 else T_j
    assert float(branch.loss(50)[SceneLoss.FEA]) > 1e-6
