"""Scene NeRF field with BARF coarse-to-fine positional encoding (Scene NeRF with pose refinement, subsec:stage_1).

Convention:
    * Inputs are points in the scene branch's *normalised, contracted* space (see
      `core/scene/sampling.py`): a ball of radius 2, divided by 2 before encoding so that
      the encoded coordinates lie in [-1, 1].
    * `progress` in [0, 1] is the fraction of training done; the c2f window opens
      frequency band k between `c2f_start` and `c2f_end` (BARF's cosine ramp).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from .encodings import PositionalEncoding, c2f_window


@dataclass
class SceneFieldConfig:
    """Size of the scene MLP and its encodings."""

    n_freq_pos: int = 10
    """Positional-encoding frequency bands for points (NeRF/BARF: 10)."""
    n_freq_dir: int = 4
    """Positional-encoding frequency bands for view directions (NeRF/BARF: 4)."""
    c2f_start: float = 0.4
    """Training fraction where the c2f window starts opening (paper, scene NeRF: 0.4)."""
    c2f_end: float = 0.7
    """Training fraction where every band is fully open (paper, scene NeRF: 0.7)."""
    depth: int = 4
    """Hidden layers of the density trunk (BARF: 8; 4 measured faster at equal quality, see scene/README.md)."""
    width: int = 128
    """Units per hidden layer of the trunk (BARF: 256)."""
    color_width: int = 64
    """Units of the single hidden layer of the colour head."""
    density_bias: float = -1.0
    """Pre-activation bias of density: starts the field nearly empty so it fills where the views agree."""


class SceneField(nn.Module):
    """Density + colour MLP of the scene branch: (point, direction) -> (sigma, rgb)."""

    def __init__(self, config: SceneFieldConfig | None = None) -> None:
        super().__init__()
        self.config = config or SceneFieldConfig()
        c = self.config
        self.pos_encoding = PositionalEncoding(3, c.n_freq_pos)
        self.dir_encoding = PositionalEncoding(3, c.n_freq_dir)
        in_pos, in_dir = self.pos_encoding.out_dim, self.dir_encoding.out_dim
        layers: list[nn.Module] = []
        width_in = in_pos
        for _ in range(c.depth):
            layers += [nn.Linear(width_in, c.width), nn.ReLU(inplace=True)]
            width_in = c.width
        self.trunk = nn.Sequential(*layers)
        self.density_head = nn.Linear(c.width, 1)
        nn.init.constant_(self.density_head.bias, c.density_bias)
        self.feature_head = nn.Linear(c.width, c.width)
        self.color_head = nn.Sequential(
            nn.Linear(c.width + in_dir, c.color_width), nn.ReLU(inplace=True), nn.Linear(c.color_width, 3)
        )
        self.set_progress(0.0)

    def set_progress(self, progress: float) -> None:
        """Fraction of training done, in [0, 1]; opens the c2f window of the point encoding."""
        self.pos_encoding.set_window(c2f_window(progress, self.config.c2f_start, self.config.c2f_end))

    def c2f(self) -> torch.Tensor:
        """Current band weights [n_freq_pos] of the point encoding."""
        return self.pos_encoding.band_weights()

    def density(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Volume density sigma [N] (>= 0) and the trunk feature [N, width] at contracted points [N,3]."""
        h = self.trunk(self.pos_encoding(points / 2.0))  # [N,W]
        sigma = nn.functional.softplus(self.density_head(h)[..., 0])  # [N]
        return sigma, h

    def forward(self, points: torch.Tensor, dirs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """sigma [N] and rgb [N,3] in [0,1] for contracted points [N,3] and unit directions [N,3]."""
        if points.shape[-1] != 3 or dirs.shape != points.shape:
            raise ValueError(f"points/dirs must both be [N,3], got {tuple(points.shape)} / {tuple(dirs.shape)}")
        sigma, h = self.density(points)
        d_enc = self.dir_encoding(dirs)  # [N, 3(1+2L)]
        rgb = torch.sigmoid(self.color_head(torch.cat([self.feature_head(h), d_enc], dim=-1)))  # [N,3]
        return sigma, rgb
