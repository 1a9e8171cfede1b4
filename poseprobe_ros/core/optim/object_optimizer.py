"""The object branch's Adam optimiser: one named parameter group per part of the object field (poses join later)."""
from __future__ import annotations

import torch

from ..fields.object_field import ObjectField
from .object_config import ObjectOptimConfig


def object_optimizer(field: ObjectField, config: ObjectOptimConfig) -> torch.optim.Optimizer:
    """Adam over the feature grid, DeformNet, colour MLP and mapping S at their learning rates (fused if it can)."""
    groups = [
        {"params": [field.feature_grid], "lr": config.feature_lr, "name": "feature_grid"},
        {"params": list(field.deform.parameters()), "lr": config.mlp_lr, "name": "deform"},
        {"params": list(field.color_mlp.parameters()), "lr": config.mlp_lr, "name": "color"},
        {"params": list(field.mapping.parameters()), "lr": config.mapping_lr, "name": "mapping"},
    ]
    if config.fused_adam:
        try:
            return torch.optim.Adam(groups, fused=True)
        except (RuntimeError, TypeError):  # device without a fused kernel
            pass
    return torch.optim.Adam(groups)


def param_group(optimizer: torch.optim.Optimizer, name: str) -> dict:
    """The optimiser's parameter group called `name` (KeyError if none)."""
    for g in optimizer.param_groups:
        if g["name"] == name:
            return g
    raise KeyError(name)
