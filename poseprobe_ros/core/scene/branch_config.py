"""Configuration of the scene branch: the terms of L_Sce, their weights and switches, the field, sampling and schedule."""
from __future__ import annotations

from dataclasses import dataclass, field as dc_field
from enum import Enum

from ..fields.scene_field import SceneFieldConfig, SceneGridFieldConfig
from .sampling import SamplingConfig


class SceneLoss(Enum):
    """Terms of L_Sce."""

    RGB = "scene_rgb"
    GEO_SCE = "scene_geo"
    FEA = "scene_fea"
    DIST = "scene_dist"
    TV = "scene_tv"
    DEPTH = "scene_depth"
    DEPTH_MVS = "scene_depth_mvs"


@dataclass
class SceneLossConfig:
    """Weights (paper: lambda_4 = 0.01, lambda_5 = 0.001, lambda_6 = 0.001) and ablation switches."""

    rgb_weight: float = 1.0
    """Weight of the photometric l2 loss."""
    geo_weight: float = 0.01
    """lambda_4, projection-distance loss on full-image matches."""
    fea_weight: float = 0.001
    """lambda_5, multi-layer feature-metric consistency."""
    dist_weight: float = 0.001
    """lambda_6, compact distribution (distortion) regularisation."""
    use_geo: bool = True
    """Ablation switch for L_GeoSce."""
    use_fea: bool = True
    """Ablation switch for L_Fea."""
    use_dist: bool = True
    """Ablation switch for L_Dist."""
    huber_delta: float = 1.0
    """Huber transition of rho in eq:geo-dis, pixels."""
    tv_weight: float = 1e-3
    """Total variation of the density grid at the voxels the rays touch (not in the paper: a few-view
    smoothness prior for the voxel-grid field, which the paper's MLP gets from its architecture)."""
    tv_feature_weight: float = 1e-2
    """Total variation of the feature grid, same voxels."""
    use_tv: bool = True
    """Ablation switch for the TV terms (grid field only; inactive while both weights are 0)."""
    tv_points: int = 4096
    """TV is taken at the voxels of this many of the step's sample points, drawn at random (0 = all)."""
    depth_weight: float = 1.0
    """Sparse depth prior on matched rays (losses/ray_depth.py, DS-NeRF; not in the paper)."""
    use_depth: bool = True
    """Ablation switch for the depth prior (inactive while its weight is 0)."""
    mvs_depth_weight: float = 1.0
    """Dense depth prior from plane-sweep stereo (scene/plane_sweep.py, `set_depth_priors`); not in the paper."""
    use_mvs_depth: bool = True
    """Ablation switch for the dense depth prior (inactive while its weight is 0 or no priors are set)."""
    depth_sigma_rel: float = 0.06
    """Width of the depth prior's target distribution, as a fraction of the triangulated depth. Wide, because
    the plane sweep's wrong depths are confident ones (periodic texture passes its NCC and distinctness tests;
    BENCHMARKS.md)."""
    depth_max_gap_px: float = 2.0
    """A match gives a depth only if its two rays pass within this many pixels (at that depth)."""

    def weight(self, term: SceneLoss) -> float:
        """The weight of `term` in L_Sce."""
        return {SceneLoss.RGB: self.rgb_weight, SceneLoss.GEO_SCE: self.geo_weight,
                SceneLoss.FEA: self.fea_weight, SceneLoss.DIST: self.dist_weight, SceneLoss.TV: self.tv_weight,
                SceneLoss.DEPTH: self.depth_weight, SceneLoss.DEPTH_MVS: self.mvs_depth_weight}[term]

    def enabled(self, term: SceneLoss) -> bool:
        """Whether `term` is taken at all (its switch on and, for the priors and TV, a weight above 0)."""
        return {SceneLoss.RGB: True, SceneLoss.GEO_SCE: self.use_geo,
                SceneLoss.FEA: self.use_fea, SceneLoss.DIST: self.use_dist,
                SceneLoss.TV: self.use_tv and (self.tv_weight > 0 or self.tv_feature_weight > 0),
                SceneLoss.DEPTH: self.use_depth and self.depth_weight > 0,
                SceneLoss.DEPTH_MVS: self.use_mvs_depth and self.mvs_depth_weight > 0}[term]


@dataclass
class SceneBranchConfig:
    """Everything the scene branch needs; paper values as defaults where the paper gives one."""

    representation: str = "grid"
    """"mlp" (BARF-style c2f MLP, SceneField) or "grid" (DVGO-style voxel grids + colour MLP, SceneGridField)."""
    field: SceneFieldConfig = dc_field(default_factory=SceneFieldConfig)
    """Scene MLP and c2f encoding (representation "mlp")."""
    grid: SceneGridFieldConfig = dc_field(default_factory=SceneGridFieldConfig)
    """Voxel-grid field (representation "grid")."""
    sampling: SamplingConfig = dc_field(default_factory=SamplingConfig)
    """Ray sampling in the normalised, contracted scene."""
    losses: SceneLossConfig = dc_field(default_factory=SceneLossConfig)
    """Loss weights and ablation switches."""
    total_steps: int = 66000
    """Scene training iterations (paper: 66K); drives the c2f window and the pose window."""
    pose_fraction: float = 0.3
    """Poses receive gradients only in this first fraction of training (paper: 30 %)."""
    n_rays: int = 1024
    """Random pixel rays per step (paper: 1024)."""
    n_match_rays: int = 256
    """Matched pairs per step for L_GeoSce and the match depth prior (each renders two rays)."""
    n_feature_rays: int = 256
    """Photometric rays per step reused for L_Fea (reprojected into another view)."""
    match_ransac_px: float = 2.0
    """Epipolar RANSAC threshold (pixels) that filters scene matches before L_GeoSce; 0 keeps all."""
    occlusion_samples: int = 16
    """Samples of the occlusion test from the other view (SPARF-style accumulated density)."""
    min_opacity: float = 0.5
    """A rendered depth counts as valid (for L_Fea) only where the ray's opacity exceeds this."""
    lr_start: float = 1e-3
    """Adam learning rate of the scene MLP at step 0, decayed exponentially..."""
    lr_end: float = 1e-4
    """...to this at the last step."""
    render_chunk: int = 8192
    """Rays per chunk when rendering whole images."""
    device: str = "cpu"
    """torch device; float32 throughout (bf16 corrupts pose gradients, MEASURED.md)."""
