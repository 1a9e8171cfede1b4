"""Which of a view's two registration candidates (PnP, relative pose) is preferred, and when the other stays as its
rival (issue 22, item 4): both fit the silhouettes, both have the support of a registration, and they differ by more
than pnp.hypothesis_deg. The candidates and their support are stubbed; the rule is what is tested."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from poseprobe_ros.core.init import registration
from poseprobe_ros.core.init.matching import Matches
from poseprobe_ros.core.init.pnp import PnPConfig, PnPResult
from poseprobe_ros.core.init.registration import PosedView

K = np.array([[400.0, 0, 240], [0, 400.0, 180], [0, 0, 1]])


def _pose(degrees: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.0, np.radians(degrees), 0.0]).as_matrix()
    T[:3, 3] = [0.0, 0.0, -4.0]
    return T


def _prefer(monkeypatch, rel_deg: float, n_rel: int, n_pnp: int, pnp_tangency: float = 0.1):
    """(PnP result after the rule, rival) with the relative-pose candidate at rel_deg from the PnP pose (0 deg)."""
    pnp_pose, rel_pose = _pose(0.0), _pose(rel_deg)
    monkeypatch.setattr(registration, "relative_pose_candidate", lambda *a, **k: rel_pose.copy())
    monkeypatch.setattr(registration, "epipolar_support",
                        lambda T, *a, **k: n_rel if np.allclose(T, rel_pose) else n_pnp)
    res = PnPResult(True, pnp_pose.copy(), np.ones(40, bool), 0.8, "registered by PnP")
    matches = {0: Matches(np.zeros((50, 2)), np.zeros((50, 2)), np.ones(50))}

    def tangency_deg(T):
        return pnp_tangency if np.allclose(T, pnp_pose) else 0.1

    rival = registration._prefer_relative_pose(res, K, [PosedView(0, np.eye(4), K)], matches, None, tangency_deg,
                                               PnPConfig())
    return res, rival, pnp_pose, rel_pose


def test_the_candidate_with_less_support_stays_as_a_rival_when_far_apart(monkeypatch):
    res, rival, pnp_pose, rel_pose = _prefer(monkeypatch, rel_deg=5.0, n_rel=120, n_pnp=118)
    assert np.allclose(res.T_probe_camera, rel_pose) and res.reason.startswith("registered by relative pose")
    assert rival is not None and np.allclose(rival[0], pnp_pose) and rival[1].startswith("PnP: 40 inliers")
    res, rival, pnp_pose, rel_pose = _prefer(monkeypatch, rel_deg=5.0, n_rel=100, n_pnp=118)
    assert np.allclose(res.T_probe_camera, pnp_pose)
    assert rival is not None and np.allclose(rival[0], rel_pose) and "relative pose with view 0" in rival[1]


@pytest.mark.parametrize("rel_deg, n_rel, n_pnp, pnp_tangency", [
    (1.5, 120, 118, 0.1),   # within hypothesis_deg: one answer, not two
    (5.0, 120, 20, 0.1),    # the PnP pose agrees with too few matches to register on its own
    (5.0, 120, 118, 9.0),   # the PnP pose is off the silhouettes: no hypothesis
])
def test_no_rival_when_close_weak_or_off_the_silhouettes(monkeypatch, rel_deg, n_rel, n_pnp, pnp_tangency):
    res, rival, _, rel_pose = _prefer(monkeypatch, rel_deg, n_rel, n_pnp, pnp_tangency)
    assert rival is None and np.allclose(res.T_probe_camera, rel_pose)
