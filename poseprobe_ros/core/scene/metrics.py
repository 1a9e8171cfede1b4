"""Novel-view image metrics of the evaluation protocol (Metrics): PSNR, SSIM (Wang et al. 2004), LPIPS where available."""
from __future__ import annotations

import numpy as np
from skimage.metrics import structural_similarity


def _unit(image: np.ndarray) -> np.ndarray:
    if image.dtype == np.uint8:
        return image.astype(np.float64) / 255.0
    return np.asarray(image, dtype=np.float64)


def psnr(rendered: np.ndarray, reference: np.ndarray) -> float:
    """PSNR in dB of two images [H,W,3] (uint8, or float in [0,1]); inf when identical."""
    a, b = _unit(rendered), _unit(reference)
    if a.shape != b.shape:
        raise ValueError(f"image shapes differ: {a.shape} vs {b.shape}")
    mse = float(np.mean((a - b) ** 2))
    return float("inf") if mse == 0.0 else float(-10.0 * np.log10(mse))


def ssim(rendered: np.ndarray, reference: np.ndarray) -> float:
    """SSIM of two images [H,W,3]: 11x11 Gaussian window, sigma 1.5, population covariance (Wang 2004)."""
    a, b = _unit(rendered), _unit(reference)
    if a.shape != b.shape:
        raise ValueError(f"image shapes differ: {a.shape} vs {b.shape}")
    return float(structural_similarity(a, b, data_range=1.0, channel_axis=-1, gaussian_weights=True,
                                       sigma=1.5, use_sample_covariance=False))


def lpips_or_reason(rendered: np.ndarray, reference: np.ndarray) -> tuple[float | None, str | None]:
    """(LPIPS-AlexNet, None) when the `lpips` package and its backbone weights are on disk, else (None, reason).

    Nothing is downloaded: with HF/torch hubs offline a missing backbone gives the reason string.
    """
    try:
        import lpips  # noqa: F401
    except ImportError:
        return None, "lpips not computed: the `lpips` package (AlexNet backbone weights) is not installed offline"
    try:
        import torch

        import lpips as lp

        net = lp.LPIPS(net="alex", verbose=False, pretrained=True)
        to_t = lambda x: torch.from_numpy(_unit(x)).float().permute(2, 0, 1)[None] * 2 - 1  # noqa: E731
        with torch.no_grad():
            return float(net(to_t(rendered), to_t(reference)).item()), None
    except (OSError, RuntimeError) as exc:  # weights absent locally
        return None, f"lpips not computed: backbone weights unavailable offline ({exc.__class__.__name__})"
