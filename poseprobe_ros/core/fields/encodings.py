"""Positional encoding with BARF's coarse-to-fine frequency window (Implementation details: c2f PE 0.5-1.0)."""
from __future__ import annotations

import math

import torch
from torch import nn


def c2f_window(fraction: float, start: float, end: float) -> float:
    """Share of the frequency bands that are open, in [0, 1], at training fraction `fraction`.

    Convention: 0 before `start`, 1 after `end`, linear in between (the paper's "frequency
    widths ranging from 0.5 to 1" for the object NeRF: start=0.5, end=1.0).
    """
    if end <= start:
        return 1.0 if fraction >= end else 0.0
    return float(min(max((fraction - start) / (end - start), 0.0), 1.0))


class PositionalEncoding(nn.Module):
    """gamma(x) = [x, sin(2^k pi x), cos(2^k pi x)]_k, band k weighted by the c2f window.

    Band k gets weight (1 - cos(pi * clamp(alpha - k, 0, 1))) / 2 with alpha = window * n_freqs
    (BARF), so a closed window leaves only the raw input and the encoding grows smoothly.

    Args:
        in_dim: size of the last input dimension.
        n_freqs: number of octaves L.
        include_input: prepend x itself (never windowed).
    """

    def __init__(self, in_dim: int = 3, n_freqs: int = 6, include_input: bool = True) -> None:
        super().__init__()
        self.in_dim = int(in_dim)
        self.n_freqs = int(n_freqs)
        self.include_input = include_input
        self.register_buffer("freqs", (2.0 ** torch.arange(self.n_freqs, dtype=torch.float32)) * math.pi)
        # Saved with the module (as BARF saves its progress) so a reloaded field encodes the same way.
        self.register_buffer("window", torch.tensor(1.0))

    @property
    def out_dim(self) -> int:
        return self.in_dim * (2 * self.n_freqs + int(self.include_input))

    def set_window(self, window: float) -> None:
        """Open a share `window` in [0, 1] of the frequency bands (1 = all of them)."""
        self.window.fill_(float(min(max(window, 0.0), 1.0)))

    def band_weights(self) -> torch.Tensor:
        """Weights [n_freqs] of the bands at the current window."""
        k = torch.arange(self.n_freqs, dtype=self.freqs.dtype, device=self.freqs.device)
        alpha = self.window * self.n_freqs
        return (1.0 - torch.cos(math.pi * (alpha - k).clamp(0.0, 1.0))) / 2.0

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Encode x [..., in_dim] -> [..., out_dim]."""
        if x.shape[-1] != self.in_dim:
            raise ValueError(f"expected last dimension {self.in_dim}, got {tuple(x.shape)}")
        if self.n_freqs == 0:
            return x
        ang = x[..., None, :] * self.freqs[:, None]  # [..., L, in_dim]
        w = self.band_weights()[:, None]  # [L, 1]
        enc = torch.cat([torch.sin(ang) * w, torch.cos(ang) * w], dim=-1)  # [..., L, 2*in_dim]
        enc = enc.flatten(-2)  # [..., 2*L*in_dim]
        return torch.cat([x, enc], dim=-1) if self.include_input else enc
