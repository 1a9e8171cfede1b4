"""Object field of the pose probe: hybrid SDF T(p + v) + Delta s (eq:qurey_sdf), mapping S (eq:mapping), colour c(feat, n, p, d)."""
from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

from ..probe.deform import DeformNet, DeformNetConfig
from ..probe.sdf import SdfMapping, SdfMappingConfig
from .encodings import PositionalEncoding

# Flush denormals at import, before any parallel op spawns the intra-op threads (they inherit the
# flag only if it is set first): this field's backward makes denormals that slow CPU maths ~4-20x.
torch.set_flush_denormal(True)

# Tetrahedron vertices k_i: sum_i k_i k_i^T = 4 I, so grad f ~ sum_i f(p + h k_i) k_i / (4 h)
# and f(p) ~ mean_i f(p + h k_i), both to O(h^2), from 4 evaluations.
_TETRA = torch.tensor([[1.0, -1.0, -1.0], [-1.0, -1.0, 1.0], [-1.0, 1.0, -1.0], [1.0, 1.0, 1.0]])


@dataclass
class ObjectFieldConfig:
    """Object field (Implementation details: 12-channel 96^3 feature grid, colour MLP 4 x 128)."""

    deform: DeformNetConfig = field(default_factory=DeformNetConfig)
    """DeformNet D."""
    mapping: SdfMappingConfig = field(default_factory=SdfMappingConfig)
    """SDF mapping S (beta, gamma)."""
    feature_channels: int = 12
    """Channels of the feature grid V^(feat) (paper: 12)."""
    feature_resolution: int = 96
    """Voxels per axis of the feature grid (paper: 96; the branch grows it coarse-to-fine)."""
    color_hidden_layers: int = 4
    """Hidden layers of the colour MLP (paper: 4)."""
    color_hidden_width: int = 128
    """Units per hidden layer of the colour MLP (paper: 128)."""
    color_pos_freqs: int = 2
    """Octaves of the positional encoding of p fed to the colour MLP."""
    color_dir_freqs: int = 2
    """Octaves of the positional encoding of the view direction d."""
    sdf_unit_fraction: float = 1.0 / 64.0
    """SDF unit seen by the mapping S, as a share of the AABB's largest side. The paper samples
    every 1.5 voxels of a 96^3 grid (= 1/64 of the side); in that unit beta=10, gamma=2 give an
    opacity rise about one sample step wide, whatever the probe's metric size."""
    normal_step_voxels: float = 0.5
    """Finite-difference step for normals, eikonal and the deformation Jacobian, in voxels of
    the template grid (tetrahedral differences: 4 evaluations, no double backward)."""


@dataclass
class SdfGeometry:
    """SDF and its derivatives at N points (tetrahedral finite differences)."""

    sdf: torch.Tensor
    """[N] SDF in probe units (mean of the 4 stencil values)."""
    gradient: torch.Tensor
    """[N,3] SDF gradient (probe units per probe unit; norm 1 for a true SDF)."""
    deform_jacobian: torch.Tensor | None
    """[N,3,3] dv/dp (column d = derivative along axis d), None while D is bypassed."""
    correction: torch.Tensor | None
    """[N] Delta s in probe units, None while D is bypassed."""

    @property
    def normal(self) -> torch.Tensor:
        return F.normalize(self.gradient, dim=-1, eps=1e-9)  # [N,3]


class ObjectField(nn.Module):
    """SDF(p) = T(p + v(p)) + Delta s(p) on a frozen cuboid template, plus a colour field.

    Convention: every point is in the probe frame, probe units; the template's AABB bounds the
    field. D works in normalised units (AABB centre 0, largest half side 1) and is scaled here.

    Args:
        template: a CuboidTemplate (frozen grid, `aabb` [2,3], `sdf(points)`, `resolution`).
        config: field configuration.
    """

    def __init__(self, template, config: ObjectFieldConfig | None = None) -> None:
        super().__init__()
        self.config = config or ObjectFieldConfig()
        c = self.config
        self.template = template
        aabb = torch.as_tensor(template.aabb, dtype=torch.float32).reshape(2, 3)
        self.register_buffer("aabb", aabb.clone())
        self.register_buffer("centre", aabb.mean(0))
        self.half_size = float((aabb[1] - aabb[0]).max()) / 2.0
        self.sdf_unit = c.sdf_unit_fraction * 2.0 * self.half_size
        voxel = float(((aabb[1] - aabb[0]) / (template.resolution - 1)).min())
        self.fd_step = c.normal_step_voxels * voxel
        self.register_buffer("tetra", _TETRA.clone())
        self.deform = DeformNet(c.deform)
        self.mapping = SdfMapping(c.mapping)
        r = int(c.feature_resolution)
        self.feature_grid = nn.Parameter(torch.zeros(1, c.feature_channels, r, r, r))  # [1,C,D,H,W]
        self.pos_encoding = PositionalEncoding(3, c.color_pos_freqs)
        self.dir_encoding = PositionalEncoding(3, c.color_dir_freqs)
        width_in = c.feature_channels + 3 + self.pos_encoding.out_dim + self.dir_encoding.out_dim
        layers: list[nn.Module] = []
        for _ in range(c.color_hidden_layers):
            layers += [nn.Linear(width_in, c.color_hidden_width), nn.ReLU(inplace=True)]
            width_in = c.color_hidden_width
        layers.append(nn.Linear(width_in, 3))
        self.color_mlp = nn.Sequential(*layers)

    # -- geometry -------------------------------------------------------------------------
    def normalise(self, points: torch.Tensor) -> torch.Tensor:
        """Normalised coordinates [N,3] (AABB centre 0, largest half side 1) of probe points [N,3]."""
        return (points - self.centre) / self.half_size

    def deform_bypassed(self) -> bool:
        """True while D is frozen at an exactly-zero output layer: then SDF == template, skip D."""
        head = self.deform.head
        return (not head.weight.requires_grad) and not bool(head.weight.any() or head.bias.any())

    def _deformed(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        v, ds = self.deform(self.normalise(points))  # normalised units
        v = v * self.half_size  # [N,3]
        ds = ds * self.half_size  # [N]
        return self.template.sdf(points + v) + ds, v, ds

    def sdf(self, points: torch.Tensor) -> torch.Tensor:
        """SDF [N] in probe units at probe points [N,3] (eq:qurey_sdf), negative inside."""
        if points.ndim != 2 or points.shape[-1] != 3:
            raise ValueError(f"points must be [N,3], got {tuple(points.shape)}")
        if self.deform_bypassed():
            return self.template.sdf(points)
        return self._deformed(points)[0]

    def geometry(self, points: torch.Tensor) -> SdfGeometry:
        """SDF, gradient, deformation Jacobian and correction at points [N,3] from one tetrahedral stencil."""
        n = points.shape[0]
        h = self.fd_step
        stencil = (points[:, None, :] + h * self.tetra).reshape(-1, 3)  # [N*4,3]
        if self.deform_bypassed():
            s = self.template.sdf(stencil).reshape(n, 4)
            jac = corr = None
        else:
            s, v, ds = self._deformed(stencil)
            s = s.reshape(n, 4)
            v = v.reshape(n, 4, 3)
            jac = torch.einsum("nki,kd->nid", v, self.tetra) / (4.0 * h)  # [N,3,3]
            corr = ds.reshape(n, 4).mean(-1)
        grad = s @ self.tetra / (4.0 * h)  # [N,3]
        return SdfGeometry(sdf=s.mean(-1), gradient=grad, deform_jacobian=jac, correction=corr)

    def mapped(self, sdf: torch.Tensor) -> torch.Tensor:
        """S (eq:mapping) of probe-unit SDF values [*] (same shape)."""
        return self.mapping(sdf / self.sdf_unit)

    # -- appearance -----------------------------------------------------------------------
    def features(self, points: torch.Tensor) -> torch.Tensor:
        """Trilinear features [N,C] of the feature grid at probe points [N,3] (border-clamped)."""
        lo, hi = self.aabb[0], self.aabb[1]
        g = (2.0 * (points - lo) / (hi - lo) - 1.0).reshape(1, -1, 1, 1, 3)  # [1,N,1,1,3]
        f = F.grid_sample(self.feature_grid, g, mode="bilinear", padding_mode="border", align_corners=True)
        return f.reshape(self.feature_grid.shape[1], -1).T  # [N,C]

    def color(self, points: torch.Tensor, normals: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
        """Colour [N,3] in [0,1] from feature, normal, position and view direction (all [N,3])."""
        x = torch.cat(
            [self.features(points), normals, self.pos_encoding(self.normalise(points)), self.dir_encoding(dirs)],
            dim=-1,
        )  # [N, width_in]
        return torch.sigmoid(self.color_mlp(x))

    @torch.no_grad()
    def set_feature_resolution(self, resolution: int) -> None:
        """Resample the feature grid to `resolution`^3 (coarse-to-fine); replaces the Parameter."""
        if resolution == self.feature_grid.shape[-1]:
            return
        new = F.interpolate(self.feature_grid.data, size=(resolution,) * 3, mode="trilinear", align_corners=True)
        self.feature_grid = nn.Parameter(new.contiguous())
