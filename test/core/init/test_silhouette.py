"""Epipolar tangency of silhouettes (init/silhouette.py) on rendered box masks."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "optim"))
from object_synth import make_box_scene, render_box  # noqa: E402

from poseprobe_ros.core.geometry.se3 import se3_exp  # noqa: E402
from poseprobe_ros.core.init.silhouette import silhouette_outline, tangency_error_deg, tangency_residuals  # noqa: E402


@pytest.fixture(scope="module")
def scene():
    return make_box_scene(width=320, height=240, az_step_deg=45.0)


def _outline(scene, k):
    return silhouette_outline(scene.frames[k].mask, scene.frames[k].camera.K)


def test_true_poses_agree(scene):
    for a, b in ((0, 1), (1, 2), (0, 2)):
        err = tangency_error_deg(scene.T_probe_camera[a], _outline(scene, a), scene.T_probe_camera[b], _outline(scene, b))
        assert err < 0.3  # pixel quantisation of the outlines


def test_a_rotated_view_disagrees(scene):
    Ta, Tb = scene.T_probe_camera[0], scene.T_probe_camera[1]
    baseline_cam = Tb[:3, :3].T @ (Tb[:3, 3] - Ta[:3, 3])
    # about the baseline: every ray of view b turns to another epipolar plane (the direction tangency sees;
    # rotations within the planes are what the matches constrain)
    xi = np.r_[np.radians(3.0) * baseline_cam / np.linalg.norm(baseline_cam), np.zeros(3)]
    err = tangency_error_deg(Ta, _outline(scene, 0), Tb @ se3_exp(xi), _outline(scene, 1))
    assert err > 1.0


@pytest.mark.parametrize("side", ["left", "right"])
def test_outline_cut_by_the_border_is_not_a_tangency(scene, side):
    """View 1 cropped so that the box leaves the image: the cut extreme is skipped (NaN), the other stays right."""
    T, K = scene.T_probe_camera[1], scene.frames[1].camera.K.copy()
    mask = scene.frames[1].mask
    cols = np.nonzero(mask.any(axis=0))[0]
    mid = (cols.min() + cols.max()) // 2
    if side == "left":
        crop, K[0, 2] = mask[:, mid:], K[0, 2] - mid
    else:
        crop = mask[:, :mid]
    sil = silhouette_outline(crop, K)
    assert sil.cut.any()
    r = tangency_residuals(scene.T_probe_camera[0], _outline(scene, 0), T, sil)
    assert np.isnan(r).sum() == 1
    assert np.degrees(np.abs(r[np.isfinite(r)])).max() < 0.3


def test_empty_mask_has_no_outline(scene):
    assert silhouette_outline(np.zeros((20, 30), bool), scene.frames[0].camera.K) is None


def test_epipole_inside_a_silhouette_gives_nan():
    """Two cameras on one line through the box: every epipolar plane meets it, no tangency exists."""
    from object_synth import look_at

    half = np.array([0.05, 0.04, 0.06])
    K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
    Ta, Tb = look_at(np.array([0.4, 0.05, 0.1])), look_at(np.array([0.6, 0.075, 0.15]))
    ma = render_box(Ta, K, 320, 240, half)[1]
    mb = render_box(Tb, K, 320, 240, half)[1]
    assert np.isnan(tangency_residuals(Ta, silhouette_outline(ma, K), Tb, silhouette_outline(mb, K))).all()
