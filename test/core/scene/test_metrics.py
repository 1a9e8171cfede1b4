"""PSNR and SSIM on cases with known values."""
from __future__ import annotations

import math

import numpy as np

from poseprobe_ros.core.scene.metrics import lpips_or_reason, psnr, ssim


def test_psnr_known_offset():
    a = np.full((20, 30, 3), 0.5)
    assert math.isclose(psnr(a + 0.1, a), 20.0, rel_tol=1e-9)
    assert psnr(a, a) == float("inf")


def test_psnr_uint8_scaled_to_unit_range():
    a = np.zeros((8, 8, 3), np.uint8)
    b = np.full((8, 8, 3), 255, np.uint8)
    assert math.isclose(psnr(a, b), 0.0, abs_tol=1e-12)


def test_ssim_constant_images_is_luminance_term():
    # Zero variance: SSIM reduces to (2 mx my + C1) / (mx^2 + my^2 + C1), C1 = (0.01 * 1)^2.
    x, y = np.full((32, 32, 3), 0.5), np.full((32, 32, 3), 0.6)
    c1 = 1e-4
    expected = (2 * 0.5 * 0.6 + c1) / (0.25 + 0.36 + c1)
    assert math.isclose(ssim(x, y), expected, rel_tol=1e-6)
    assert math.isclose(ssim(x, x), 1.0, rel_tol=1e-9)


def test_ssim_drops_with_noise():
    rng = np.random.default_rng(0)
    img = rng.random((48, 64, 3))
    mild = np.clip(img + rng.normal(0, 0.05, img.shape), 0, 1)
    strong = np.clip(img + rng.normal(0, 0.3, img.shape), 0, 1)
    assert ssim(strong, img) < ssim(mild, img) < 0.999
    assert ssim(strong, img) < 0.8


def test_lpips_reports_value_or_reason():
    value, reason = lpips_or_reason(np.zeros((16, 16, 3)), np.zeros((16, 16, 3)))
    assert (value is None) != (reason is None)


def _view(sec: int, value: int, axis: np.ndarray):
    """A frame and an eval view of a constant image, looking along `axis` (world frame)."""
    from poseprobe_ros.core.types import CameraIntrinsics, EvalView, Frame, Stamp

    cam = CameraIntrinsics(K=np.array([[20.0, 0, 7.5], [0, 20.0, 5.5], [0, 0, 1]]), width=16, height=12)
    z = axis / np.linalg.norm(axis)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    rgb = np.full((12, 16, 3), value, np.uint8)
    return Frame(Stamp(sec, 0), rgb, np.zeros((12, 16), bool), cam), EvalView(Stamp(sec, 0), rgb, cam, T), T


def test_model_free_baselines_score_the_mean_colour_and_the_nearest_training_image():
    from poseprobe_ros.core.novel_view_eval import model_free_baselines

    f0, _, T0 = _view(1, 100, np.array([0.0, 0.0, 1.0]))
    f1, _, T1 = _view(2, 200, np.array([1.0, 0.0, 1.0]))
    _, held, _ = _view(3, 190, np.array([0.9, 0.0, 1.0]))  # nearly f1's axis
    out = model_free_baselines([f0, f1], [T0, T1], [held])
    view = out["per_view"][0]
    assert view["nearest_view"]["stamp"] == f1.stamp.to_tum()
    assert math.isclose(view["nearest_view"]["psnr"], psnr(f1.rgb, held.rgb))  # 10 grey levels off
    assert math.isclose(view["mean_colour"]["psnr"], psnr(np.full_like(held.rgb, 150), held.rgb))  # (100+200)/2
    assert out["nearest_view_psnr"] > out["mean_colour_psnr"]
    unknown = model_free_baselines([f0, f1], [T0, None], [held])  # a training pose not known: no nearest view
    assert unknown["per_view"][0]["nearest_view"] is None and unknown["nearest_view_psnr"] is None
