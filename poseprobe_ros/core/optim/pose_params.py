"""Per-view se(3) pose deltas of the incremental pose optimization: T_probe_camera = T_probe_camera_init @ se3_exp(xi)."""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ..geometry.se3 import se3_exp


class PoseDeltas(nn.Module):
    """Zero-initialised twists xi_v = (omega, rho) [6] per view, one Parameter each.

    Convention: rotation first (core.geometry.se3); the delta is right-multiplied, i.e. expressed
    in the camera frame. rho is stored in units of the view's initial camera-to-probe distance
    |t_init| (so the paper's pose learning rate means the same image motion for rotation and
    translation at any scene scale): xi = (omega, rho_stored * |t_init|). Composition runs in
    float64 and the pose handed to rendering is float32 (pose gradients stay out of bf16).
    """

    def __init__(self, device: str | torch.device = "cpu") -> None:
        super().__init__()
        self.device = torch.device(device)
        self.deltas = nn.ParameterDict()
        self._init: dict[int, torch.Tensor] = {}
        self._unit: dict[int, float] = {}

    def add(self, index: int, T_probe_camera_init: np.ndarray, frozen: bool = False) -> nn.Parameter:
        """Register view `index` with its initial pose [4,4]; returns its delta Parameter [6]."""
        T = np.asarray(T_probe_camera_init, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"view {index}: T_probe_camera_init must be a finite 4x4 matrix, got shape {T.shape}")
        key = str(int(index))
        if key in self.deltas:
            raise ValueError(f"view {index} is already registered")
        p = nn.Parameter(torch.zeros(6, device=self.device), requires_grad=not frozen)
        self.deltas[key] = p
        self._init[int(index)] = torch.as_tensor(T, device=self.device)
        self._unit[int(index)] = max(float(np.linalg.norm(T[:3, 3])), 1e-6)
        return p

    @property
    def indices(self) -> list[int]:
        return sorted(int(k) for k in self.deltas.keys())

    def parameter(self, index: int) -> nn.Parameter:
        return self.deltas[str(int(index))]

    def twist(self, index: int) -> torch.Tensor:
        """xi [6] (omega rad, rho probe units) of view `index`, float64."""
        p = self.parameter(index).double()
        scale = torch.ones(6, dtype=torch.float64, device=p.device)
        scale[3:] = self._unit[int(index)]
        return p * scale

    def forward(self, index: int) -> torch.Tensor:
        """Current T_probe_camera [4,4] float32 of view `index`, differentiable in its delta."""
        T = self._init[int(index)] @ se3_exp(self.twist(index))
        return T.float()

    def matrix(self, index: int) -> np.ndarray:
        """Current T_probe_camera [4,4] float64 numpy of view `index`."""
        with torch.no_grad():
            T = self._init[int(index)] @ se3_exp(self.twist(index))
        return T.cpu().numpy()
