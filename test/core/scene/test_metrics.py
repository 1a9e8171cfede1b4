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
