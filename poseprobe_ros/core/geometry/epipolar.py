"""Epipolar geometry of two posed cameras (T_probe_camera, pinhole K, undistorted pixels)."""
from __future__ import annotations

import numpy as np

from . import se3


def sampson_px(T_probe_a, K_a, T_probe_b, K_b, uv_a, uv_b) -> np.ndarray:
    """Sampson distance (pixels, approximately) of matches under the two poses."""
    T_b_a = se3.invert(T_probe_b) @ T_probe_a
    R, t = T_b_a[:3, :3], T_b_a[:3, 3]
    E = se3.hat_np(t) @ R
    F = np.linalg.inv(K_b).T @ E @ np.linalg.inv(K_a)
    xa = np.c_[uv_a, np.ones(len(uv_a))]
    xb = np.c_[uv_b, np.ones(len(uv_b))]
    Fx = xa @ F.T
    Ftx = xb @ F
    num = np.sum(xb * Fx, axis=1) ** 2
    den = Fx[:, 0] ** 2 + Fx[:, 1] ** 2 + Ftx[:, 0] ** 2 + Ftx[:, 1] ** 2
    return np.sqrt(num / np.maximum(den, 1e-18))
