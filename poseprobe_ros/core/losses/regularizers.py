"""Deformation regulariser L_d (eq:deform_reg) and eikonal term L_r of the object NeRF."""
from __future__ import annotations

import torch


def deformation_regularizer(deform_jacobian: torch.Tensor, correction: torch.Tensor, unit: float = 1.0) -> torch.Tensor:
    """L_d = mean_p [ sum_d || dv/dp_d (p) ||_2 + |Delta s(p)| / unit ] (eq:deform_reg, mean instead of sum).

    Args:
        deform_jacobian: [N,3,3] dv/dp, column d the derivative along axis d (dimensionless).
        correction: [N] Delta s in probe units.
        unit: length that makes |Delta s| dimensionless (the field's normalisation half size).
    """
    col_norms = deform_jacobian.norm(dim=-2)  # [N,3], || dv/dp_d || per axis d
    return col_norms.sum(-1).mean() + correction.abs().mean() / unit


def eikonal(gradient: torch.Tensor) -> torch.Tensor:
    """L_r = mean_p | ||grad SDF(p)||_2 - 1 | for SDF gradients [N,3] (mean instead of sum)."""
    return (gradient.norm(dim=-1) - 1.0).abs().mean()
