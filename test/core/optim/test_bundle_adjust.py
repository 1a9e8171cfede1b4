"""Bundle adjustment (optim/bundle_adjust.py) on exact synthetic correspondences of points on a box."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.optimize._numdiff import approx_derivative

from poseprobe_ros.core.geometry.se3 import rotation_angle_deg, se3_exp
from poseprobe_ros.core.init.geometric_refine import PairMatches
from poseprobe_ros.core.init.trust import TrustConfig
from poseprobe_ros.core.init.silhouette import silhouette_outline
from poseprobe_ros.core.optim import bundle_adjust as ba
from poseprobe_ros.core.optim.bundle_adjust import BundleAdjustConfig, bundle_adjust

from object_synth import look_at

K = np.array([[450.0, 0, 240], [0, 450.0, 180], [0, 0, 1]])
HALF = np.array([0.06, 0.04, 0.1])
RING = [(0.45, 0.1, 0.2), (0.3, 0.35, 0.22), (0.02, 0.45, 0.25), (-0.3, 0.35, 0.2), (-0.45, 0.05, 0.24),
        (-0.3, -0.3, 0.22)]
"""Camera centres; the first three are the three-view scene's."""


def _box_surface(n: int, rng) -> np.ndarray:
    """n points uniformly on the faces of the box |p| <= HALF."""
    p = rng.uniform(-1, 1, size=(n, 3)) * HALF
    axis = rng.integers(0, 3, n)
    p[np.arange(n), axis] = np.sign(rng.uniform(-1, 1, n)) * HALF[axis]
    return p


def _project(X, T):
    Xc = (X - T[:3, 3]) @ T[:3, :3]
    uv = Xc[:, :2] / Xc[:, 2:3] @ K[:2, :2].T + K[:2, 2]
    return uv, Xc[:, 2]


def _scene(rng, noise_px=0.2, n=400, outliers=0, views=3):
    """Ground-truth poses and the matches of every pair of views (neighbours first)."""
    poses = {k: look_at(np.array(c)) for k, c in enumerate(RING[:views])}
    X = _box_surface(n, rng)
    pairs = []
    for i, j in sorted(((i, j) for i in range(views) for j in range(i + 1, views)), key=lambda p: (p[1] - p[0], p[0])):
        ui, zi = _project(X, poses[i])
        uj, zj = _project(X, poses[j])
        ci, cj = -poses[i][:3, 3], -poses[j][:3, 3]
        # keep points on faces that both cameras see (outward normal towards both)
        n_out = np.sign(X) * (np.abs(np.abs(X) - HALF) < 1e-9)
        vis = ((n_out * (poses[i][:3, 3] - X)).sum(1) > 0) & ((n_out * (poses[j][:3, 3] - X)).sum(1) > 0)
        ui = ui[vis] + rng.normal(0, noise_px, (vis.sum(), 2))
        uj = uj[vis] + rng.normal(0, noise_px, (vis.sum(), 2))
        if outliers:
            uj[:outliers] += rng.uniform(20, 60, (outliers, 2))
        pairs.append(PairMatches(i, j, ui, uj, np.ones(len(ui))))
    return poses, pairs


def _perturbed(poses, rng, deg=3.0):
    out = {0: poses[0].copy()}
    for k in sorted(poses)[1:]:
        xi = np.r_[rng.normal(size=3) * np.radians(deg) / np.sqrt(3), rng.normal(size=3) * 0.01]
        out[k] = poses[k] @ se3_exp(xi)
    return out


def _rel_errors(est, gt):
    return [rotation_angle_deg(est[a][:3, :3].T @ est[b][:3, :3], gt[a][:3, :3].T @ gt[b][:3, :3])
            for a, b in ((0, 1), (1, 2), (0, 2))]


@pytest.mark.parametrize("noise_px, bound_deg", [(0.0, 1e-3), (0.05, 0.15)])
def test_recovers_relative_poses_from_perturbed_start(noise_px, bound_deg):
    rng = np.random.default_rng(3)
    gt, pairs = _scene(rng, noise_px=noise_px)
    start = _perturbed(gt, rng)
    assert max(_rel_errors(start, gt)) > 2.0
    res = bundle_adjust(start, {k: K for k in gt}, pairs, float(np.linalg.norm(HALF)),
                        BundleAdjustConfig(ray_weight=0.0))
    assert max(_rel_errors(res.poses, gt)) < bound_deg
    assert np.allclose(res.poses[0], start[0])  # the gauge view does not move
    assert all(v < 0.2 + 3 * noise_px for v in res.median_px.values())


def test_same_optimum_from_the_truth_and_from_a_perturbed_start():
    """The pose-only problem has no spurious minimum near the truth: both starts end at one solution."""
    rng = np.random.default_rng(3)
    gt, pairs = _scene(rng, noise_px=0.2)
    cfg = BundleAdjustConfig(ray_weight=0.0)
    a = bundle_adjust(gt, {k: K for k in gt}, pairs, 1.0, cfg)
    b = bundle_adjust(_perturbed(gt, rng), {k: K for k in gt}, pairs, 1.0, cfg)
    assert max(rotation_angle_deg(a.poses[k][:3, :3], b.poses[k][:3, :3]) for k in gt) < 0.02


def test_points_are_triangulated_on_the_box():
    rng = np.random.default_rng(4)
    gt, pairs = _scene(rng)
    res = bundle_adjust(gt, {k: K for k in gt}, pairs, float(np.linalg.norm(HALF)), BundleAdjustConfig(ray_weight=0.0))
    X = np.concatenate([pts for _, pts in res.points.values()])
    outside = np.max(np.abs(X) - HALF, axis=1)  # 0 on a face, < 0 inside
    assert np.median(np.abs(outside)) < 0.02 * HALF.max()


def test_outliers_are_dropped():
    """Gross outliers are rejected, and the result is the one without them."""
    rng = np.random.default_rng(5)
    gt, pairs = _scene(rng, outliers=15)
    start = _perturbed(gt, rng, 1.0)
    cfg = BundleAdjustConfig(ray_weight=0.0)
    res = bundle_adjust(start, {k: K for k in gt}, pairs, 1.0, cfg)
    assert not res.inliers[0][:15].any()
    assert res.inliers[0][15:].mean() > 0.95
    clean = [PairMatches(p.i, p.j, p.uv_i[15:], p.uv_j[15:], p.confidence[15:]) if n == 0 else p
             for n, p in enumerate(pairs)]
    ref = bundle_adjust(start, {k: K for k in gt}, clean, 1.0, cfg)
    assert max(rotation_angle_deg(res.poses[k][:3, :3], ref.poses[k][:3, :3]) for k in gt) < 0.02


def test_no_pairs_returns_the_start():
    poses = {0: np.eye(4), 1: look_at(np.array([0.4, 0.0, 0.1]))}
    res = bundle_adjust(poses, {0: K, 1: K}, [], 1.0)
    assert np.allclose(res.poses[1], poses[1]) and res.points == {}


def test_scene_weight_scales_the_pull_of_the_full_image_matches():
    """Full-image matches with a bias pull the poses in proportion to `scene_weight`; at 0 they do nothing."""
    rng = np.random.default_rng(6)
    gt, pairs = _scene(rng, noise_px=0.1)
    _, scene = _scene(rng, noise_px=0.1)  # the same cameras, other points
    scene = [PairMatches(p.i, p.j, p.uv_i, p.uv_j + np.array([1.5, 0.0]), p.confidence) for p in scene]
    start = _perturbed(gt, rng, 1.0)
    Ks = {k: K for k in gt}
    probe_only = bundle_adjust(start, Ks, pairs, 1.0, BundleAdjustConfig(ray_weight=0.0))

    def pull_deg(weight: float) -> float:
        res = bundle_adjust(start, Ks, pairs, 1.0, BundleAdjustConfig(ray_weight=0.0, scene_weight=weight),
                            scene_pairs=scene)
        return max(rotation_angle_deg(res.poses[k][:3, :3], probe_only.poses[k][:3, :3]) for k in gt)

    assert pull_deg(0.0) < 1e-3
    assert 0.01 < pull_deg(0.3) < pull_deg(1.0)


def _outline(T):
    """The box's silhouette under pose T: the outline of its projected corners' convex hull."""
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * HALF
    mask = np.zeros((360, 480), np.uint8)
    cv2.fillConvexPoly(mask, cv2.convexHull(_project(corners, T)[0].astype(np.int32)), 1)
    return silhouette_outline(mask, K)


def _problem(views: int, seed: int = 7):
    """A bundle adjustment problem with every kind of residual block: probe matches (with the hinge), full-image
    matches, silhouettes and the scale prior."""
    rng = np.random.default_rng(seed)
    gt, pairs = _scene(rng, noise_px=0.2, views=views)
    _, scene = _scene(rng, noise_px=0.2, n=200, views=views)  # the same cameras, other points
    start = _perturbed(gt, rng, 1.0)
    return gt, start, {k: K for k in gt}, pairs, scene, {k: _outline(gt[k]) for k in gt}


def _internal(start, Ks, pairs, scene, outlines, cfg):
    """The solver's _Problem for these inputs, every match kept."""
    every = pairs + scene
    keep = [np.ones(len(p.uv_i), bool) for p in every]
    return ba._Problem(start, Ks, every, keep, [True] * len(pairs) + [False] * len(scene), float(np.linalg.norm(HALF)),
                       0, cfg, outlines)


def test_per_view_jacobian_is_the_residuals_derivative():
    """The block-wise Jacobian (pairs' columns from one view and the adjoint) matches central differences over all
    residuals as closely as scipy's own forward differences do."""
    _, start, Ks, pairs, scene, outlines = _problem(4)
    prob = _internal(start, Ks, pairs, scene, outlines, BundleAdjustConfig())
    x = np.random.default_rng(0).normal(size=prob.n_params) * 1e-3
    ref = approx_derivative(prob.residuals, x, method="3-point")
    scipy_gap = np.abs(approx_derivative(prob.residuals, x, method="2-point") - ref).max()
    assert np.abs(prob.jacobian(x) - ref).max() <= max(2.0 * scipy_gap, 1e-9 * np.abs(ref).max())


def test_per_view_jacobian_reaches_the_reference_solvers_poses():
    _, start, Ks, pairs, scene, outlines = _problem(4)
    res = {flag: bundle_adjust(start, Ks, pairs, float(np.linalg.norm(HALF)), BundleAdjustConfig(per_view_jacobian=flag),
                               scene_pairs=scene, silhouettes=outlines) for flag in (True, False)}
    assert max(rotation_angle_deg(res[True].poses[k][:3, :3], res[False].poses[k][:3, :3]) for k in start) < 1e-4
    assert max(np.linalg.norm(res[True].poses[k][:3, 3] - res[False].poses[k][:3, 3]) for k in start) < 1e-6


@pytest.mark.parametrize("views", [3, 6])
def test_a_jacobian_costs_a_fixed_number_of_evaluations_per_pair(views, monkeypatch):
    """At most 12 evaluations of a pair's residuals per Jacobian (6 per free view in it), whatever the number of
    views; scipy's differences evaluate every pair 6 x (views - 1) times."""
    _, start, Ks, pairs, scene, outlines = _problem(views)
    prob = _internal(start, Ks, pairs, scene, outlines, BundleAdjustConfig())
    calls = []
    real = ba.two_view_residuals
    monkeypatch.setattr(ba, "two_view_residuals", lambda *a: calls.append(1) or real(*a))
    x = np.zeros(prob.n_params)
    prob.residuals(x)
    calls.clear()
    prob.jacobian(x)
    per_view = len(calls)
    f0 = prob.residuals(x)
    calls.clear()
    approx_derivative(prob.residuals, x, method="2-point", f0=f0)
    assert per_view <= 12 * len(prob.pairs)
    assert len(calls) == 6 * (views - 1) * len(prob.pairs)


def _scene_of_wrong_pose(rng, gt, deg):
    """Full-image matches that agree exactly with each other and with poses whose views 1 and 2 are turned by
    `deg` about the vertical: a repeated texture matched one period off."""
    wrong = {k: (T if k == 0 else T @ se3_exp(np.r_[0.0, np.radians(deg), 0.0, 0.0, 0.0, 0.0]))
             for k, T in gt.items()}
    _, scene = _scene(rng, noise_px=0.1, n=600)
    out = []
    for p in scene:  # re-project view i's points through the wrong poses into view j
        X, _ = ba.triangulate_midpoints(gt[p.i], K, p.uv_i, gt[p.j], K, p.uv_j)
        out.append(PairMatches(p.i, p.j, _project(X, wrong[p.i])[0], _project(X, wrong[p.j])[0], p.confidence))
    return out


def test_full_image_matches_that_contradict_the_probe_pull_its_evidence():
    """Matches consistent with poses 4 deg off win the joint adjustment and raise the probe's own evidence past the
    trust limit (the views are then not trusted); unbiased ones stay below it."""
    rng = np.random.default_rng(11)
    gt, pairs = _scene(rng, noise_px=0.2)
    Ks, outlines = {k: K for k in gt}, {k: _outline(gt[k]) for k in gt}
    start = _perturbed(gt, rng, 1.0)
    limit = TrustConfig().max_scene_pull
    _, fair = _scene(rng, noise_px=0.2)
    res, pull = ba.adjust_with_scene_pull(start, Ks, pairs, fair, outlines, float(np.linalg.norm(HALF)))
    assert pull <= limit and max(_rel_errors(res.poses, gt)) < 0.6
    wrong = _scene_of_wrong_pose(rng, gt, 4.0)
    res, pull = ba.adjust_with_scene_pull(start, Ks, pairs, wrong, outlines, float(np.linalg.norm(HALF)))
    assert max(_rel_errors(res.poses, gt)) > 2.0  # the wrong matches win the joint adjustment...
    assert pull > limit  # ...and it shows in the probe's own residuals


def test_probe_evidence_cost_is_lowest_near_the_truth():
    rng = np.random.default_rng(12)
    gt, pairs = _scene(rng, noise_px=0.2)
    Ks, outlines = {k: K for k in gt}, {k: _outline(gt[k]) for k in gt}
    at_truth = ba.probe_evidence_cost(gt, Ks, pairs, outlines)
    assert at_truth < 0.5 * ba.probe_evidence_cost(_perturbed(gt, rng, 1.0), Ks, pairs, outlines)
    # a wrong match counts at most outlier_px^2 per residual
    bad = [PairMatches(p.i, p.j, p.uv_i, p.uv_j + 500.0, p.confidence) for p in pairs]
    n = 4 * sum(len(p.uv_i) for p in pairs)
    assert ba.probe_evidence_cost(gt, Ks, bad, None) <= n * BundleAdjustConfig().outlier_px ** 2 + 1e-6


def test_a_local_adjustment_moves_only_the_free_view_and_finds_it():
    """With the other views held at the truth, a new view 3.7 deg off comes back to within the matches' noise, the
    held views do not move, and only the residuals that involve the free view are evaluated."""
    gt, _, Ks, pairs, scene, outlines = _problem(5)
    rng = np.random.default_rng(11)
    start = {k: T.copy() for k, T in gt.items()}
    start[4] = gt[4] @ se3_exp(np.r_[rng.normal(size=3) * np.radians(2.0), rng.normal(size=3) * 0.01])
    res = bundle_adjust(start, Ks, pairs, float(np.linalg.norm(HALF)), BundleAdjustConfig(), free=[4])
    assert all(np.array_equal(res.poses[k], gt[k]) for k in range(4))
    assert rotation_angle_deg(res.poses[4][:3, :3], gt[4][:3, :3]) < 0.1  # 0.03 measured (the full one: 0.02)
    assert set(res.points) == set(range(5))  # the free view's pairs reach every held view
    assert all(len(res.points[k][0]) < sum(len(p.uv_i) for p in pairs if k in (p.i, p.j)) for k in range(4))
    mine = [p for p in pairs if 4 in (p.i, p.j)]  # bundle_adjust passes only these; the problem drops the rest
    prob = ba._Problem(start, Ks, mine, [np.ones(len(p.uv_i), bool) for p in mine], [True] * len(mine),
                       float(np.linalg.norm(HALF)), 0, BundleAdjustConfig(), outlines, free=[4])
    assert prob.n_params == 6 and all(4 in views for views, _, _ in prob.blocks)


def test_a_local_adjustment_needs_two_held_views():
    gt, _, Ks, pairs, _, _ = _problem(3)
    with pytest.raises(ValueError, match="at least two views"):
        bundle_adjust(gt, Ks, pairs, 1.0, BundleAdjustConfig(), free=[1, 2])
