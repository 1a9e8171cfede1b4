"""Configuration of the object branch: its loss terms and stages, loss weights, iteration schedule, learning rates."""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

from ..fields.object_field import ObjectFieldConfig


class ObjectLoss(Enum):
    """Names of the object-branch loss terms (keys of `ObjectBranch.step()`'s dict)."""

    RGB = "rgb"  # L_rgb, photometric l2 on probe pixels
    MASK = "mask"  # L_m, mask l1
    PROJECTION = "projection"  # sum w_x D(x,y) / sum w_x (eq:geo-dis), Huber pixels (misses charged)
    RAY_DISTANCE = "ray_distance"  # L_dis (eq:inter), in units of L
    GEO_OBJ = "geo_obj"  # L_GeoObj = projection + lambda * ray_distance (eq:geo-cons)
    DEFORM = "deform"  # L_d (eq:deform_reg)
    EIKONAL = "eikonal"  # L_r
    TOTAL = "total"  # L_Obj as optimised this step


class Stage(Enum):
    """Training stages of the object branch (Implementation details)."""

    INCREMENTAL = "incremental"  # views are being added; DeformNet frozen
    JOINT = "joint"  # all views in; everything optimised


@dataclass
class ObjectLossConfig:
    """L_Obj = L_rgb + L_m + lambda1 L_GeoObj + lambda2 L_d + lambda3 L_r (Joint training), each switchable.

    Units: D in Huber pixels, L_dis in units of the probe radius L, L_d and L_r unit-free; every
    term is a mean over its samples (the paper writes sums; with means the paper's relative
    weights stay meaningful whatever the number of rays or matches).
    """

    use_rgb: bool = True
    """Photometric l2 loss L_rgb."""
    use_mask: bool = True
    """Mask l1 loss L_m."""
    use_projection: bool = True
    """Projection distance D(x,y) inside L_GeoObj."""
    use_ray_distance: bool = True
    """Ray-to-centre hinge L_dis inside L_GeoObj."""
    use_deform: bool = True
    """Deformation regulariser L_d."""
    use_eikonal: bool = True
    """Eikonal term L_r."""
    rgb_weight: float = 1.0
    """Weight of L_rgb."""
    mask_weight: float = 1.0
    """Weight of L_m."""
    geo_obj_weight: float = 0.01
    """lambda1 (paper: 0.01)."""
    deform_weight: float = 0.001
    """lambda2 (paper: 0.001)."""
    eikonal_weight: float = 0.01
    """lambda3 (paper: 0.01)."""
    ray_distance_weight: float = 10.0
    """lambda of eq:geo-cons (paper: 10)."""
    huber_delta_px: float = 1.0
    """Transition of the Huber function rho, in pixels (not given in the paper)."""
    miss_penalty_px: float = 10.0
    """A match direction whose ray misses the probe (or lands behind the other camera) is charged
    rho(miss_penalty_px), a constant: no gradient, but the loss no longer drops when rays leave the
    probe (which would mislead line searches and step acceptance)."""


@dataclass
class ObjectScheduleConfig:
    """Iteration budget and sampling. The paper runs 15k iterations of 1024 rays; these defaults fit
    a 2-core CPU: many cheap geometric steps (ray casting at matched pixels only) and a rendered
    step (rgb + mask + all other terms) every `render_every` steps."""

    incremental_iters: int = 100
    """Incremental-stage steps after each added view (paper: 2k per view); `fit_incremental()` runs them."""
    auto_joint: bool = True
    """step() enters the joint stage by itself once `incremental_iters` steps have passed since the
    last added view (a view added later freezes DeformNet again, as while views are added)."""
    joint_iters: int = 300
    """Steps run by `fit_joint()` once all views are in (paper: 15k in all). Joint steps cost more than
    incremental ones: DeformNet is in every SDF query."""
    render_every: int = 10
    """Every k-th step is a rendered step; the others are geometric steps."""
    rays_per_render: int = 512
    """Rays per rendered step, shared equally between views (paper: 1024)."""
    render_intervals: int = 32
    """Intervals per ray inside the probe's AABB in rendered steps."""
    mask_ray_fraction: float = 0.5
    """Share of rendered rays drawn inside the probe mask; the rest come from the mask's
    bounding box grown by `bbox_margin` (silhouette and background)."""
    bbox_margin: float = 0.15
    """Growth of the mask's bounding box on each side, as a share of its size."""
    shade_top_k: int = 4
    """Intervals per ray whose midpoints get colour, normals and L_d/L_r (the heaviest ones)."""
    matches_per_step: int = 768
    """Matches drawn per geometric term evaluation, over all pairs (all when fewer)."""
    raycast_samples: int = 32
    """Samples per ray for the first sign change when lifting matches."""
    raycast_secant: int = 2
    """Secant steps that shrink the sign-change bracket before the differentiable interpolation."""
    reg_points: int = 512
    """Uniform AABB points for L_d, L_r in geometric joint steps."""
    feature_resolutions: tuple[int, ...] = (32, 64)
    """Coarse-to-fine feature grid resolutions (paper: 96 from the start)."""
    feature_upsample_renders: tuple[int, ...] = (60,)
    """Rendered-step counts after which the grid moves to the next resolution."""
    c2f_start: float = 0.5
    """Share of the joint stage where DeformNet's PE window starts opening (paper: 0.5)."""
    c2f_end: float = 1.0
    """Share of the joint stage where the window is fully open (paper: 1.0)."""


@dataclass
class ObjectOptimConfig:
    """Adam learning rates (Implementation details)."""

    pose_lr_init: float = 1e-3
    """Pose learning rate at a view's first step (paper: 1e-3)."""
    pose_lr_final: float = 1e-4
    """Pose learning rate after `pose_lr_decay_steps` (paper: 1e-4, exponential decay)."""
    pose_lr_decay_steps: int = 1000
    """Steps over which each view's pose lr decays (counted from when the view was added)."""
    pose_joint_fraction: float = 0.3
    """Share of the joint stage during which poses still move (paper: poses are optimised only in
    the first 30% of training); afterwards only the shape and appearance train, so DeformNet
    cannot trade shape for pose drift. 1.0 = poses train to the end."""
    feature_lr: float = 0.1
    """Feature voxel grid (paper: 0.1)."""
    mlp_lr: float = 1e-3
    """DeformNet and colour MLP (paper: 1e-3)."""
    mapping_lr: float = 0.01
    """beta, gamma of the mapping S (paper: 0.01)."""
    pose_lbfgs_iters: int = 30
    """Departure for small budgets: L-BFGS iterations of a poses-only solve of the geometric terms
    (projection + hinge, current SDF, all matches) run when a view is added and when the joint
    stage begins; Adam's diagonal scaling crawls along the rotation/translation valley of these
    terms. 0 = the paper's Adam only."""
    pose_lbfgs_rounds: int = 3
    """L-BFGS restarts per solve (each of `pose_lbfgs_iters` iterations, fresh curvature history)."""
    pose_solve_at_joint: bool = True
    """Also run the solve when the joint stage begins (helps camera centres on exact matches; with
    outlier-laden real matches the geometric optimum can be worse than the rendered terms' poses)."""
    pose_solve_min_views: int = 3
    """Smallest number of views for that solve: two views of one planar face leave a 4-dof family
    of poses with the same projection distance, which the solve would wander along."""
    freeze_first_view: bool = False
    """Keep the first added view's pose fixed (gauge); the template already fixes the probe frame."""
    fused_adam: bool = True
    """Use Adam(fused=True) where the device supports it (much faster on CPU)."""


@dataclass
class ObjectBranchConfig:
    """Everything the object branch needs; paper values where the paper gives one."""

    object_field: ObjectFieldConfig = field(default_factory=ObjectFieldConfig)
    """Object field (DeformNet, mapping S, feature grid, colour MLP)."""
    losses: ObjectLossConfig = field(default_factory=ObjectLossConfig)
    """Loss switches and weights."""
    schedule: ObjectScheduleConfig = field(default_factory=ObjectScheduleConfig)
    """Iteration counts and sampling."""
    optim: ObjectOptimConfig = field(default_factory=ObjectOptimConfig)
    """Learning rates."""
    seed: int = 0
    """Seed of the ray and match sampling."""
