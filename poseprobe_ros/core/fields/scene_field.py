"""Scene NeRF field with BARF coarse-to-fine positional encoding (Scene NeRF with pose refinement, subsec:stage_1).

Convention:
    * Inputs are points in the scene branch's *normalised, contracted* space (see
      `core/scene/sampling.py`): a ball of radius 2, divided by 2 before encoding so that
      the encoded coordinates lie in [-1, 1].
    * `progress` in [0, 1] is the fraction of training done; the c2f window opens
      frequency band k between `c2f_start` and `c2f_end` (BARF's cosine ramp).
"""
from __future__ import annotations

import math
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
    """Hidden layers of the density trunk (BARF: 8; 4 trains faster at equal quality on the CPU budget)."""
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


@dataclass
class SceneGridFieldConfig:
    """DVGO-style hybrid field (Preliminaries, eq:queries_color): density and feature voxel grids + shallow colour MLP."""

    resolution: int = 128
    """Voxels per side of the finest feature grid (and of the density grid unless `density_resolution` is set),
    spanning the contracted ball [-2, 2]^3."""
    density_resolution: int | None = None
    """Voxels per side of the finest density grid; None: `resolution`. A coarser density than colour grid keeps
    the geometry as smooth as before while the colour gets finer."""
    coarse_levels: int = 1
    """Coarser grid pairs (resolution / 2, / 4, ...) whose values add to the finest level's: a
    pyramid, so that low frequencies are learned by voxels that many rays share, and the held-out views
    generalise better than from any single grid (BENCHMARKS.md, Ablation: "w/o grid pyramid")."""
    c2f_levels: bool = True
    """Fade the finer pyramid levels in over the c2f window (the grid analogue of BARF's c2f: the
    coarsest level is always on, the finest opens last)."""
    feature_dim: int = 12
    """Feature-grid channels (paper: 12)."""
    n_freq_pos: int = 6
    """c2f positional-encoding bands of the point fed to the colour MLP."""
    n_freq_dir: int = 4
    """Positional-encoding bands of the view direction."""
    c2f_start: float = 0.4
    """Training fraction where the c2f window starts opening (paper, scene NeRF: 0.4)."""
    c2f_end: float = 0.7
    """Training fraction where every band is open (paper, scene NeRF: 0.7)."""
    color_width: int = 128
    """Units of the two hidden layers of the colour MLP (paper's shallow MLP: 128)."""
    density_bias: float = -2.0
    """Pre-activation density offset: initial alpha ~1 % per sample (DVGO's small alpha_init)."""
    grid_lr: float = 0.1
    """Adam learning rate of the voxel grids (paper: 0.1)."""
    view_dependent: bool = False
    """Feed the view direction to the colour MLP. With 3 views, view-dependent colour lets the field
    paint each view's pixels on wrong geometry; off is the few-view choice (see scene/README.md)."""


class SceneGridField(nn.Module):
    """sigma = softplus(interp(p, V_density) + b), c = MLP(interp(p, V_feat), gamma_c2f(p), gamma(d))."""

    def __init__(self, config: SceneGridFieldConfig | None = None) -> None:
        super().__init__()
        self.config = config or SceneGridFieldConfig()
        c = self.config
        # Levels coarsest first; the last one is the finest (`density_grid`, `feature_grid`).
        def pyramid(finest: int) -> list[int]:
            return [max(finest // 2 ** k, 2) for k in range(c.coarse_levels, -1, -1)]

        self.density_grids = nn.ParameterList(
            [nn.Parameter(torch.zeros(1, 1, n, n, n)) for n in pyramid(self.density_resolution)])
        self.feature_grids = nn.ParameterList(
            [nn.Parameter(torch.empty(1, c.feature_dim, n, n, n).uniform_(-1e-2, 1e-2)) for n in pyramid(c.resolution)])
        self.register_buffer("level_weights", torch.ones(c.coarse_levels + 1), persistent=False)
        self.pos_encoding = PositionalEncoding(3, c.n_freq_pos)
        self.dir_encoding = PositionalEncoding(3, c.n_freq_dir)
        dir_dim = self.dir_encoding.out_dim if c.view_dependent else 0
        self.color_mlp = nn.Sequential(
            nn.Linear(c.feature_dim + self.pos_encoding.out_dim + dir_dim, c.color_width),
            nn.ReLU(inplace=True), nn.Linear(c.color_width, c.color_width), nn.ReLU(inplace=True),
            nn.Linear(c.color_width, 3))
        self.set_progress(0.0)

    @property
    def density_resolution(self) -> int:
        """Voxels per side of the finest density grid."""
        return self.config.density_resolution or self.config.resolution

    @property
    def density_grid(self) -> nn.Parameter:
        """Finest density grid [1,1,n,n,n]."""
        return self.density_grids[-1]

    @property
    def feature_grid(self) -> nn.Parameter:
        """Finest feature grid [1,F,n,n,n]."""
        return self.feature_grids[-1]

    def set_progress(self, progress: float) -> None:
        """Fraction of training done, in [0, 1]; opens the c2f window of the point encoding and the pyramid."""
        window = c2f_window(progress, self.config.c2f_start, self.config.c2f_end)
        self.pos_encoding.set_window(window)
        n_levels = len(self.density_grids)
        if self.config.c2f_levels and n_levels > 1:
            # Level j >= 1 opens over the j-th (n_levels - 1)-th share of the window, cosine ramp as BARF's bands.
            j = torch.arange(1, n_levels, dtype=torch.float32)
            ramp = (1.0 - torch.cos(math.pi * (window * (n_levels - 1) - (j - 1)).clamp(0.0, 1.0))) / 2.0
            self.level_weights.copy_(torch.cat([torch.ones(1), ramp]))
        else:
            self.level_weights.fill_(1.0)

    def c2f(self) -> torch.Tensor:
        """Current band weights [n_freq_pos] of the point encoding."""
        return self.pos_encoding.band_weights()

    def parameter_groups(self, mlp_lr: float) -> list[dict]:
        """Grids at the paper's grid lr, the colour MLP at `mlp_lr`."""
        return [{"name": "scene_grid", "params": [*self.density_grids, *self.feature_grids], "lr": self.config.grid_lr},
                {"name": "scene_field", "params": list(self.color_mlp.parameters()), "lr": mlp_lr}]

    @staticmethod
    def _interp(grid: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        # grid_sample wants (x, y, z) -> (W, H, D) order in [-1, 1]: contracted points / 2.
        g = (points / 2.0)[None, None, None]  # [1,1,1,N,3]
        return torch.nn.functional.grid_sample(grid, g, mode="bilinear", align_corners=True)[0, :, 0, 0].T  # [N,C]

    def _interp_levels(self, grids: nn.ParameterList, points: torch.Tensor) -> torch.Tensor:
        """Sum over the pyramid of the level-weighted interpolations [N,C]; closed levels are skipped."""
        out = None
        for weight, grid in zip(self.level_weights.tolist(), grids):
            if weight == 0.0:
                continue
            v = self._interp(grid, points)
            v = v if weight == 1.0 else v * weight
            out = v if out is None else out + v
        return out

    def density(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """sigma [N] and the interpolated feature [N, feature_dim] at contracted points [N,3]."""
        sigma = nn.functional.softplus(self._interp_levels(self.density_grids, points)[:, 0] + self.config.density_bias)
        return sigma, points

    def total_variation(self, points: torch.Tensor, max_points: int | None = None,
                        generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Squared forward differences (density, features) of the voxels holding contracted `points` [N,3].

        `max_points`: regularise the voxels of at most this many randomly chosen points.

        Only the finest level, and only the voxels this step's rays touch (the ones the photometric loss moves):
        a full-grid TV would cost as much as the whole step on a CPU.
        Returns (mean density TV, mean feature TV per channel), each a differentiable scalar. Training adds the
        same gradient without autograd (`add_total_variation_grad`); this form is its reference.
        """
        points = self.tv_sample(points, max_points, generator)
        tv_d, tv_f = ((self._forward_differences(grid, points)[2] ** 2).mean()
                      for grid in (self.density_grid, self.feature_grid))
        return tv_d, tv_f

    @torch.no_grad()
    def add_total_variation_grad(self, points: torch.Tensor, density_weight: float,
                                 feature_weight: float) -> tuple[float, float]:
        """Add the gradient of `density_weight * tv_d + feature_weight * tv_f` (`total_variation` at the voxels of
        `points`, already subsampled by `tv_sample`) straight into the finest grids' `.grad`; call it after the
        backward pass. Returns (tv_d, tv_f).

        Why not autograd: the gather's backward writes a zero-filled gradient the size of the whole grid and
        autograd then adds it to grid_sample's, two passes over 100 MB for a few thousand voxels (DVGO adds its
        TV gradient the same way); the step it saves is in BENCHMARKS.md, "Step cost".
        """
        tvs = []
        for grid, weight in ((self.density_grid, density_weight), (self.feature_grid, feature_weight)):
            flat, nbr, diff = self._forward_differences(grid, points)  # diff [C,3,M]
            tvs.append(float((diff ** 2).mean()))
            if weight == 0.0:
                continue
            g = diff * (2.0 * weight / diff.numel())  # d(weight * mean(diff^2)) / d(neighbour value)
            if grid.grad is None:  # e.g. a level closed by c2f, which no ray reached this step
                grid.grad = torch.zeros_like(grid)
            grad = grid.grad.view(grid.shape[1], -1)
            grad.index_add_(1, nbr.reshape(-1), g.reshape(grid.shape[1], -1))
            grad.index_add_(1, flat, -g.sum(1))
        return tvs[0], tvs[1]

    @staticmethod
    def tv_sample(points: torch.Tensor, max_points: int | None = None,
                  generator: torch.Generator | None = None) -> torch.Tensor:
        """At most `max_points` of the contracted `points` [N,3], drawn at random, whose voxels the TV takes."""
        if max_points is not None and len(points) > max_points:
            # A random subset: the TV gradient is a smoothness prior, it needs coverage, not every sample.
            pick = torch.randint(0, len(points), (max_points,), generator=generator).to(points.device)
            points = points[pick]
        return points

    @staticmethod
    def _forward_differences(grid: torch.Tensor, points: torch.Tensor
                             ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """For `grid` [1,C,n,n,n]: the flat indices of the M distinct voxels holding contracted points [N,3] [M],
        of their +x, +y, +z neighbours [3,M], and the neighbours' values minus the voxel's [C,3,M]."""
        n = grid.shape[-1]
        idx = ((points.detach() / 2.0 + 1.0) * 0.5 * (n - 1)).floor().long().clamp(0, n - 2)  # [N,3] (x,y,z)
        # grid layout [1,C,D,H,W] = [1,C,z,y,x]
        flat = torch.unique((idx[:, 2] * n + idx[:, 1]) * n + idx[:, 0])  # [M] (1-D unique: 10x cheaper than rows)
        nbr = torch.stack([flat + 1, flat + n, flat + n * n])
        values = grid.reshape(grid.shape[1], -1)
        return flat, nbr, values[:, nbr] - values[:, flat][:, None]

    def forward(self, points: torch.Tensor, dirs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """sigma [N] and rgb [N,3] in [0,1] for contracted points [N,3] and unit directions [N,3]."""
        if points.shape[-1] != 3 or dirs.shape != points.shape:
            raise ValueError(f"points/dirs must both be [N,3], got {tuple(points.shape)} / {tuple(dirs.shape)}")
        sigma, _ = self.density(points)
        return sigma, self.color(points, dirs)

    def color(self, points: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
        """rgb [N,3] in [0,1] at contracted points [N,3] seen along unit directions [N,3]."""
        feat = self._interp_levels(self.feature_grids, points)  # [N,F]
        parts = [feat, self.pos_encoding(points / 2.0)]
        if self.config.view_dependent:
            parts.append(self.dir_encoding(dirs))
        x = torch.cat(parts, dim=-1)
        return torch.sigmoid(self.color_mlp(x))
