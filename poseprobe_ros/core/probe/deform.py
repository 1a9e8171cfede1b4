"""Implicit deformation field D: p -> (v, Delta s) of the hybrid SDF (eq:qurey_sdf)."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from ..fields.encodings import PositionalEncoding


@dataclass
class DeformNetConfig:
    """DeformNet D (Implementation details: an MLP with three hidden layers of 128 units)."""

    hidden_layers: int = 3
    """Number of hidden layers (paper: 3)."""
    hidden_width: int = 128
    """Units per hidden layer (paper: 128)."""
    n_freqs: int = 6
    """Octaves of the positional encoding of p (coarse-to-fine windowed; not given in the paper)."""
    softplus_beta: float = 100.0
    """Sharpness of the Softplus activations (smooth, so SDF normals and the Jacobian are smooth)."""
    init_scale: float = 0.0
    """Uniform range of the last layer's initial weights; 0 starts D at exactly (v, Delta s) = 0,
    so the initial SDF IS the template and gradients still reach the last layer."""


class DeformNet(nn.Module):
    """MLP on normalised coordinates: x in [-1, 1]^3 (the probe's AABB) -> (v [3], Delta s [1]).

    Convention: inputs and outputs are in normalised AABB units (1 = half the AABB's largest
    side); the object field scales them to probe units.
    """

    def __init__(self, config: DeformNetConfig | None = None) -> None:
        super().__init__()
        self.config = config or DeformNetConfig()
        c = self.config
        self.encoding = PositionalEncoding(3, c.n_freqs)
        layers: list[nn.Module] = []
        width_in = self.encoding.out_dim
        for _ in range(c.hidden_layers):
            layers += [nn.Linear(width_in, c.hidden_width), nn.Softplus(beta=c.softplus_beta)]
            width_in = c.hidden_width
        self.hidden = nn.Sequential(*layers)
        self.head = nn.Linear(width_in, 4)
        with torch.no_grad():
            if c.init_scale > 0:
                self.head.weight.uniform_(-c.init_scale, c.init_scale)
            else:
                self.head.weight.zero_()
            self.head.bias.zero_()

    def forward(self, x_norm: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(v [N,3], Delta s [N]) at normalised points x_norm [N,3]."""
        out = self.head(self.hidden(self.encoding(x_norm)))  # [N,4]
        return out[:, :3], out[:, 3]
