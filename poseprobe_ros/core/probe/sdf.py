"""Learnable SDF scale mapping S(p) = beta (sigmoid(gamma SDF(p)) - 0.5) (eq:mapping)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn


def _softplus_inverse(y: float) -> float:
    return y + math.log(-math.expm1(-y))


@dataclass
class SdfMappingConfig:
    """Mapping S of eq:mapping (Implementation details: beta=10, gamma=2 at the start, lr 0.01)."""

    beta_init: float = 10.0
    """Initial beta (after Softplus)."""
    gamma_init: float = 2.0
    """Initial gamma (after Softplus)."""


class SdfMapping(nn.Module):
    """S = beta * (sigmoid(gamma * sdf) - 0.5), beta = softplus(b), gamma = softplus(g).

    Softplus keeps beta, gamma > 0, so sign(S) = sign(SDF) and S is bounded by +-beta/2.

    Convention: `sdf` is in the mapping's SDF unit (the object field divides probe-unit SDF by
    its `sdf_unit` first); see ObjectFieldConfig.sdf_unit_fraction.
    """

    def __init__(self, config: SdfMappingConfig | None = None) -> None:
        super().__init__()
        self.config = config or SdfMappingConfig()
        self.raw_beta = nn.Parameter(torch.tensor(_softplus_inverse(self.config.beta_init)))
        self.raw_gamma = nn.Parameter(torch.tensor(_softplus_inverse(self.config.gamma_init)))

    @property
    def beta(self) -> torch.Tensor:
        return F.softplus(self.raw_beta)

    @property
    def gamma(self) -> torch.Tensor:
        return F.softplus(self.raw_gamma)

    def forward(self, sdf: torch.Tensor) -> torch.Tensor:
        """S [*] of SDF values [*] (same shape)."""
        return self.beta * (torch.sigmoid(self.gamma * sdf) - 0.5)
