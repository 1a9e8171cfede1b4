"""Umeyama Sim(3) and pair-anchored alignment, cross-checked against evo."""
from __future__ import annotations

import numpy as np

from poseprobe_ros.core.geometry import se3
from poseprobe_ros.core.geometry.alignment import pair_anchored, umeyama


def _random_sim(rng):
    R = se3.so3_exp(rng.normal(size=3))
    return 2.5, R, rng.normal(size=3)


def test_umeyama_recovers_similarity_and_matches_evo():
    from evo.core.geometry import umeyama_alignment

    rng = np.random.default_rng(0)
    s, R, t = _random_sim(rng)
    X = rng.normal(size=(6, 3))
    Y = s * X @ R.T + t
    sim = umeyama(X, Y)
    assert np.isclose(sim.s, s) and np.allclose(sim.R, R) and np.allclose(sim.t, t)
    Yn = Y + rng.normal(scale=0.05, size=Y.shape)
    sim = umeyama(X, Yn)
    r_evo, t_evo, s_evo = umeyama_alignment(X.T, Yn.T, True)
    assert np.allclose(sim.R, r_evo) and np.allclose(sim.t, t_evo) and np.isclose(sim.s, s_evo)


def test_pair_anchored_puts_view0_on_ground_truth():
    rng = np.random.default_rng(1)
    s, R, t = _random_sim(rng)
    T_est = [se3.se3_exp(rng.normal(size=6)) for _ in range(3)]
    S = np.eye(4)
    S[:3, :3] = R
    T_gt = []
    for T in T_est:
        G = np.eye(4)
        G[:3, :3] = R @ T[:3, :3]
        G[:3, 3] = s * R @ T[:3, 3] + t
        T_gt.append(G)
    sim = pair_anchored(T_est[0], T_est[1], T_gt[0], T_gt[1])
    assert np.isclose(sim.s, s) and np.allclose(sim.R, R)
    assert np.allclose(sim.apply_pose(T_est[2]), T_gt[2])
