"""Object photometric l2 loss L_rgb and mask l1 loss L_m (L_Obj, Joint training)."""
from __future__ import annotations

import torch


def rgb_l2(rgb: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Mean squared error of rendered rgb [N,3] against target [N,3] (both in [0, 1]).

    Args:
        mask: optional [N] bool; only these rays count (the object branch models the probe only,
            so its colour is supervised on probe pixels). Returns 0 when no ray counts.
    """
    err = ((rgb - target) ** 2).mean(-1)  # [N]
    if mask is not None:
        err = err[mask]
    return err.mean() if err.numel() else rgb.sum() * 0.0


def mask_l1(opacity: torch.Tensor, target_mask: torch.Tensor) -> torch.Tensor:
    """Mean |opacity - mask| of rendered opacities [N] against the probe mask [N] (bool or 0/1)."""
    return (opacity - target_mask.to(opacity)).abs().mean()
