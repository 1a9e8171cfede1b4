"""The per-view bound of the trust benchmark as a test assertion: each view right (< 2 deg) or refused with a reason."""
from __future__ import annotations

import numpy as np

from poseprobe_ros.core.evaluation import evaluate_poses

RIGHT_DEG = 2.0


def assert_right_or_refused(estimates, ground_truth, min_reported: int) -> dict:
    """No view registered wrong, every refused one with its reason, at least `min_reported` reported; returns the
    reported views' rotation errors (pair-anchored, degrees)."""
    refused = [e for e in estimates if not e.registered]
    assert all(e.reason and e.T_probe_camera is None for e in refused), [e.reason for e in refused]
    registered = [(e.stamp, e.T_probe_camera) for e in estimates if e.registered]
    assert len(registered) >= min_reported, [e.reason for e in estimates]
    assert all(np.isfinite(T).all() for _, T in registered)
    errors = evaluate_poses(registered, ground_truth).by_alignment["pair_anchored"].rot_deg
    assert max(errors.values()) < RIGHT_DEG, (errors, [e.reason for e in estimates])
    return errors
