"""Object branch: incremental pose optimization and joint refinement of the probe's object NeRF (L_Obj, Joint training).

Design for a 2-core CPU (the paper's 15k iterations of 1024 rays do not fit):
    * geometric steps (most steps) evaluate only L_GeoObj (+ L_d, L_r on random points once
      DeformNet trains): ray casting at matched pixels, no volume rendering;
    * a rendered step (L_rgb + L_m + all other terms, 512 rays x 32 intervals) every
      `render_every` steps;
    * when views are added (>= 3 views; optionally when the joint stage starts), a poses-only L-BFGS solve of
      the geometric terms replaces hundreds of Adam steps (ObjectOptimConfig.pose_lbfgs_iters);
    * DeformNet is frozen at an exactly-zero output while views are added, so those SDF queries
      are plain template lookups.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np
import torch

from ..fields.encodings import c2f_window
from ..fields.object_field import ObjectField, ObjectFieldConfig
from ..geometry.camera import camera_rays, undistort_image
from ..init.geometric_refine import PairMatches
from ..losses.geometric import huber, lift, projection_distance, ray_center_hinge
from ..losses.photometric import mask_l1, rgb_l2
from ..losses.regularizers import deformation_regularizer, eikonal
from ..render.object_renderer import render_rays
from ..types import CameraIntrinsics, Frame
from .pose_params import PoseDeltas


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
    """Steps run by `fit_joint()` once all views are in (paper: 15k in all). Joint steps cost ~10x
    incremental ones (DeformNet in every SDF query): ~0.25 s geometric, ~0.45 s rendered here."""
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


@dataclass
class _View:
    index: int
    camera: CameraIntrinsics
    K: torch.Tensor  # [3,3]
    rgb: torch.Tensor  # [H*W,3] float in [0,1], undistorted
    mask: torch.Tensor  # [H*W] bool, undistorted
    mask_pix: torch.Tensor  # [M] flat indices inside the mask
    box_pix: torch.Tensor  # [B] flat indices inside the grown bounding box
    added_at: int  # branch iteration when added


class ObjectBranch:
    """The probe's object NeRF with per-view pose refinement.

    Usage: add_view() each view (with its initial pose), set_matches(), then step() (or
    fit_incremental() after each view), begin_joint() once all views are in, fit_joint().

    Convention: poses are T_probe_camera 4x4 float64 (OpenCV optical camera, probe frame =
    template frame, origin at the probe's centre); refinement T = T_init @ se3_exp(xi).
    """

    def __init__(self, config: ObjectBranchConfig, template, device: str | torch.device = "cpu") -> None:
        torch.set_flush_denormal(True)  # Softplus backward makes denormals that slow CPU matmuls ~80x
        self.config = config
        self.device = torch.device(device)
        self.template = template
        self.field = ObjectField(template, config.object_field).to(self.device)
        res = config.schedule.feature_resolutions
        if res:
            self.field.set_feature_resolution(int(res[0]))
        self.poses = PoseDeltas(self.device)
        self.views: dict[int, _View] = {}
        self.matches: list[PairMatches] = []
        self._match_t: list[tuple[int, int, torch.Tensor, torch.Tensor, torch.Tensor]] = []
        self.stage = Stage.INCREMENTAL
        self._pose_solve_pending = False
        self.iteration = 0
        self.joint_iteration = 0
        self.rendered_steps = 0
        self._gen = torch.Generator(device="cpu").manual_seed(int(config.seed))
        self.radius = float(template.radius)
        self._set_deform_trainable(False)
        self.field.deform.encoding.set_window(0.0)  # coarse-to-fine: DeformNet starts with raw p only
        self.optimizer = self._make_optimizer()

    # -- set-up ---------------------------------------------------------------------------
    def _make_optimizer(self) -> torch.optim.Optimizer:
        o = self.config.optim
        groups = [
            {"params": [self.field.feature_grid], "lr": o.feature_lr, "name": "feature_grid"},
            {"params": list(self.field.deform.parameters()), "lr": o.mlp_lr, "name": "deform"},
            {"params": list(self.field.color_mlp.parameters()), "lr": o.mlp_lr, "name": "color"},
            {"params": list(self.field.mapping.parameters()), "lr": o.mapping_lr, "name": "mapping"},
        ]
        if o.fused_adam:
            try:
                return torch.optim.Adam(groups, fused=True)
            except (RuntimeError, TypeError):  # device without a fused kernel
                pass
        return torch.optim.Adam(groups)

    def _group(self, name: str) -> dict:
        for g in self.optimizer.param_groups:
            if g["name"] == name:
                return g
        raise KeyError(name)

    def _set_deform_trainable(self, flag: bool) -> None:
        for p in self.field.deform.parameters():
            p.requires_grad_(flag)

    def add_view(self, index: int, frame: Frame, T_probe_camera_init: np.ndarray) -> None:
        """Add a training view with its initial pose (from mask alignment or PnP)."""
        cam = frame.camera
        rgb = undistort_image(frame.rgb, cam)
        mask = undistort_image(np.asarray(frame.mask, dtype=bool), cam, nearest=True)
        h, w = mask.shape
        if rgb.shape[:2] != (h, w) or (h, w) != (cam.height, cam.width):
            raise ValueError(
                f"view {index} (stamp {frame.stamp}): rgb {rgb.shape[:2]}, mask {(h, w)} and camera "
                f"{(cam.height, cam.width)} must have the same size"
            )
        if not mask.any():
            raise ValueError(f"view {index} (stamp {frame.stamp}): the probe mask is empty")
        rows, cols = np.nonzero(mask)
        m = self.config.schedule.bbox_margin
        r0, r1, c0, c1 = rows.min(), rows.max(), cols.min(), cols.max()
        dr, dc = m * (r1 - r0 + 1), m * (c1 - c0 + 1)
        r0, r1 = int(max(r0 - dr, 0)), int(min(r1 + dr, h - 1))
        c0, c1 = int(max(c0 - dc, 0)), int(min(c1 + dc, w - 1))
        rr, cc = np.mgrid[r0 : r1 + 1, c0 : c1 + 1]
        dev = self.device
        view = _View(
            index=int(index),
            camera=cam,
            K=torch.as_tensor(np.asarray(cam.K, dtype=np.float64), dtype=torch.float32, device=dev),
            rgb=torch.as_tensor(rgb.reshape(-1, 3), device=dev).float() / 255.0,
            mask=torch.as_tensor(mask.reshape(-1), device=dev),
            mask_pix=torch.as_tensor(np.flatnonzero(mask.reshape(-1))),
            box_pix=torch.as_tensor((rr * w + cc).reshape(-1)),
            added_at=self.iteration,
        )
        frozen = self.config.optim.freeze_first_view and not self.views
        p = self.poses.add(index, T_probe_camera_init, frozen=frozen)
        self.views[int(index)] = view
        self.optimizer.add_param_group({"params": [p], "lr": self.config.optim.pose_lr_init, "name": f"pose_{int(index)}"})
        self._pose_solve_pending = True
        if self.stage is Stage.JOINT:  # the paper fixes DeformNet while views are being added
            self.stage = Stage.INCREMENTAL
            self._set_deform_trainable(False)
        self._refresh_matches()

    def set_matches(self, matches: list[PairMatches]) -> None:
        """Correspondences between views (pairs whose views are not added yet wait until they are)."""
        self.matches = list(matches)
        self._refresh_matches()

    def _refresh_matches(self) -> None:
        self._match_t = []
        for m in self.matches:
            if m.i in self.views and m.j in self.views and len(m.uv_i):
                t = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float32), device=self.device)  # noqa: E731
                self._match_t.append((m.i, m.j, t(m.uv_i).reshape(-1, 2), t(m.uv_j).reshape(-1, 2), t(m.confidence).reshape(-1)))

    def begin_joint(self) -> None:
        """All views are in: unfreeze DeformNet and optimise everything (joint stage)."""
        self.stage = Stage.JOINT
        self.joint_iteration = 0
        self._set_deform_trainable(True)
        self._pose_solve_pending = self._pose_solve_pending or self.config.optim.pose_solve_at_joint

    # -- optimisation ---------------------------------------------------------------------
    def _update_schedules(self) -> None:
        o, s = self.config.optim, self.config.schedule
        poses_done = self.stage is Stage.JOINT and self.joint_iteration >= o.pose_joint_fraction * s.joint_iters
        for v in self.views.values():
            k = self.iteration - v.added_at
            frac = min(k / max(o.pose_lr_decay_steps, 1), 1.0)
            lr = o.pose_lr_init * (o.pose_lr_final / o.pose_lr_init) ** frac
            self._group(f"pose_{v.index}")["lr"] = 0.0 if poses_done else lr
        if self.stage is Stage.JOINT:  # the window only opens, so re-entering the stage keeps the shape
            frac = self.joint_iteration / max(s.joint_iters, 1)
            enc = self.field.deform.encoding
            enc.set_window(max(float(enc.window), c2f_window(frac, s.c2f_start, s.c2f_end)))
        level = sum(self.rendered_steps >= n for n in s.feature_upsample_renders)
        if s.feature_resolutions:
            res = int(s.feature_resolutions[min(level, len(s.feature_resolutions) - 1)])
            if res != self.field.feature_grid.shape[-1]:
                old = self.field.feature_grid
                self.field.set_feature_resolution(res)
                self._group("feature_grid")["params"] = [self.field.feature_grid]
                self.optimizer.state.pop(old, None)

    def _pose_tensors(self) -> dict[int, torch.Tensor]:
        return {i: self.poses(i) for i in self.views}

    def _geometric_terms(self, T: dict[int, torch.Tensor], charge_misses: bool = True
                         ) -> tuple[torch.Tensor | None, torch.Tensor | None, torch.Tensor | None, float]:
        """(projection mean, hinge mean, lifted points, hit fraction) over a draw of the matches."""
        c, s = self.config.losses, self.config.schedule
        if not self._match_t or not (c.use_projection or c.use_ray_distance):
            return None, None, None, float("nan")
        total = sum(m[2].shape[0] for m in self._match_t)
        keep = min(1.0, s.matches_per_step / max(total, 1))
        num = den = hinge_sum = 0.0
        n_rays = 0
        hits = 0.0
        lifted = []
        centre = self.field.centre
        miss = float(huber(torch.tensor(c.miss_penalty_px), c.huber_delta_px)) if charge_misses else 0.0
        for i, j, uv_i, uv_j, w in self._match_t:
            n = uv_i.shape[0]
            if keep < 1.0:
                sel = torch.randperm(n, generator=self._gen)[: max(1, int(round(n * keep)))].to(self.device)
                uv_i, uv_j, w = uv_i[sel], uv_j[sel], w[sel]
            vi, vj = self.views[i], self.views[j]
            p_x, hit_x, o_x, d_x = lift(self.field.sdf, T[i], vi.K, uv_i, self.field.aabb, s.raycast_samples, s.raycast_secant)
            p_y, hit_y, o_y, d_y = lift(self.field.sdf, T[j], vj.K, uv_j, self.field.aabb, s.raycast_samples, s.raycast_secant)
            if c.use_projection:
                d, count = projection_distance(p_x, hit_x, T[j], vj.K, uv_j, p_y, hit_y, T[i], vi.K, uv_i, c.huber_delta_px)
                num = num + (w * (d + (2.0 - count) * miss)).sum()
                den = den + w.sum()
            if c.use_ray_distance:
                hinge_sum = hinge_sum + ray_center_hinge(torch.cat([o_x, o_y]), torch.cat([d_x, d_y]), centre, self.radius).sum()
            n_rays += 2 * uv_i.shape[0]
            hits += float(hit_x.sum() + hit_y.sum())
            lifted += [p_x[hit_x].detach(), p_y[hit_y].detach()]
        proj = num / den.clamp_min(1e-6) if c.use_projection and torch.is_tensor(den) else None
        hinge = hinge_sum / max(n_rays, 1) if c.use_ray_distance else None
        return proj, hinge, torch.cat(lifted), hits / max(n_rays, 1)

    def _render_batch(self, T: dict[int, torch.Tensor]):
        s = self.config.schedule
        per_view = max(1, s.rays_per_render // max(len(self.views), 1))
        origins, dirs, rgb_t, mask_t = [], [], [], []
        for i, v in self.views.items():
            n_in = int(round(per_view * s.mask_ray_fraction))
            a = v.mask_pix[torch.randint(len(v.mask_pix), (n_in,), generator=self._gen)]
            b = v.box_pix[torch.randint(len(v.box_pix), (per_view - n_in,), generator=self._gen)]
            pix = torch.cat([a, b]).to(self.device)
            w = v.camera.width
            uv = torch.stack([pix % w, pix // w], dim=-1).float()  # [R,2] pixel centres
            o, d = camera_rays(T[i], v.K, uv)
            origins.append(o)
            dirs.append(d)
            rgb_t.append(v.rgb[pix])
            mask_t.append(v.mask[pix])
        out = render_rays(self.field, torch.cat(origins), torch.cat(dirs), s.render_intervals, jitter=True,
                          shade_top_k=s.shade_top_k)
        return out, torch.cat(rgb_t), torch.cat(mask_t)

    def _regularisers(self, geometry) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        c = self.config.losses
        if geometry is None or geometry.deform_jacobian is None:
            return None, None  # D bypassed: SDF == frozen template, nothing to regularise
        l_d = deformation_regularizer(geometry.deform_jacobian, geometry.correction, self.field.half_size) if c.use_deform else None
        l_r = eikonal(geometry.gradient) if c.use_eikonal else None
        return l_d, l_r

    def solve_poses(self, iters: int | None = None) -> float:
        """Poses-only L-BFGS on L_GeoObj's terms with the current SDF; returns the final L_GeoObj.

        Uses every match (no subsampling), so the objective is deterministic for the line search.
        Adam's moments of the pose parameters are reset afterwards.
        """
        n = self.config.optim.pose_lbfgs_iters if iters is None else iters
        params = [self.poses.parameter(i) for i in self.views if self.poses.parameter(i).requires_grad]
        if n <= 0 or not params or not self._match_t or len(self.views) < self.config.optim.pose_solve_min_views:
            return float("nan")
        s = self.config.schedule
        saved = s.matches_per_step
        s.matches_per_step = 1 << 62
        frozen = [p for p in self.field.parameters() if p.requires_grad]
        for p in frozen:
            p.requires_grad_(False)
        c = self.config.losses

        def closure(charge_misses: bool = False):
            # the line search needs a continuous objective: misses are charged only when comparing
            for p in params:
                p.grad = None
            proj, hinge, _, _ = self._geometric_terms(self._pose_tensors(), charge_misses)
            loss = (proj if proj is not None else 0.0) + c.ray_distance_weight * (hinge if hinge is not None else 0.0)
            if torch.is_tensor(loss) and loss.requires_grad:
                loss.backward()
            return loss

        before = [p.detach().clone() for p in params]
        try:
            with torch.no_grad():
                initial = float(closure(True))
            for _ in range(max(1, self.config.optim.pose_lbfgs_rounds)):
                opt = torch.optim.LBFGS(params, lr=1.0, max_iter=n, history_size=20, line_search_fn="strong_wolfe")
                opt.step(closure)
            with torch.no_grad():
                final = float(closure(True))
            if not (final <= initial):  # a line search that left the probe (rays miss): keep the old poses
                with torch.no_grad():
                    for p, b in zip(params, before):
                        p.copy_(b)
                final = initial
        finally:
            s.matches_per_step = saved
            for p in frozen:
                p.requires_grad_(True)
        for p in params:
            self.optimizer.state.pop(p, None)
        return final

    def step(self) -> dict[str, float]:
        """One iteration: a rendered step every `render_every` steps, else a geometric step."""
        total, log = self.loss()
        self.optimizer.zero_grad(set_to_none=True)
        if torch.is_tensor(total) and total.requires_grad:
            total.backward()
            self.optimizer.step()
        self.end_step()
        return log

    def loss(self) -> tuple[torch.Tensor | float, dict[str, float]]:
        """This iteration's weighted L_Obj and its log, without an update: `step()` is loss + backward +
        optimizer step + `end_step()`; the joint training with the scene (core/scene/joint.py) adds L_Sce
        to it before the backward pass."""
        if not self.views:
            raise RuntimeError("ObjectBranch.step(): no view added")
        c, s = self.config.losses, self.config.schedule
        if (self.stage is Stage.INCREMENTAL and s.auto_joint
                and self.iteration - max(v.added_at for v in self.views.values()) >= s.incremental_iters):
            self.begin_joint()
        self._update_schedules()
        if self._pose_solve_pending:
            self._pose_solve_pending = False
            self.solve_poses()
        rendered = (c.use_rgb or c.use_mask) and (self.iteration % max(s.render_every, 1) == 0)
        T = self._pose_tensors()
        terms: dict[ObjectLoss, torch.Tensor] = {}
        proj, hinge, lifted, hit_frac = self._geometric_terms(T)
        if proj is not None:
            terms[ObjectLoss.PROJECTION] = proj
        if hinge is not None:
            terms[ObjectLoss.RAY_DISTANCE] = hinge
        if proj is not None or hinge is not None:
            geo = (proj if proj is not None else 0.0) + c.ray_distance_weight * (hinge if hinge is not None else 0.0)
            terms[ObjectLoss.GEO_OBJ] = geo
        geometry = None
        if rendered:
            out, rgb_t, mask_t = self._render_batch(T)
            if c.use_rgb:
                terms[ObjectLoss.RGB] = rgb_l2(out.rgb, rgb_t, mask_t)
            if c.use_mask:
                terms[ObjectLoss.MASK] = mask_l1(out.opacity, mask_t)
            geometry = out.geometry
            self.rendered_steps += 1
        elif not self.field.deform_bypassed() and (c.use_deform or c.use_eikonal):
            lo, hi = self.field.aabb
            pts = lo + (hi - lo) * torch.rand(s.reg_points, 3, generator=self._gen).to(self.device)
            if lifted is not None and len(lifted):
                pts = torch.cat([pts, lifted])
            geometry = self.field.geometry(pts)
        l_d, l_r = self._regularisers(geometry)
        if l_d is not None:
            terms[ObjectLoss.DEFORM] = l_d
        if l_r is not None:
            terms[ObjectLoss.EIKONAL] = l_r
        weights = {
            ObjectLoss.RGB: c.rgb_weight,
            ObjectLoss.MASK: c.mask_weight,
            ObjectLoss.GEO_OBJ: c.geo_obj_weight,
            ObjectLoss.DEFORM: c.deform_weight,
            ObjectLoss.EIKONAL: c.eikonal_weight,
        }
        total = sum(weights[k] * v for k, v in terms.items() if k in weights)
        log = {k.value: float(v.detach()) for k, v in terms.items()}
        log[ObjectLoss.TOTAL.value] = float(total.detach()) if torch.is_tensor(total) else float(total)
        log["rendered"] = float(rendered)
        log["hit_fraction"] = hit_frac
        return total, log

    def end_step(self) -> None:
        """Count the iteration `loss()` computed (the schedules run on these counters)."""
        self.iteration += 1
        if self.stage is Stage.JOINT:
            self.joint_iteration += 1

    def fit_incremental(self, iters: int | None = None) -> list[dict[str, float]]:
        """Run the incremental stage's steps for the views added so far (DeformNet frozen)."""
        n = self.config.schedule.incremental_iters if iters is None else iters
        return [self.step() for _ in range(n)]

    def fit_joint(self, iters: int | None = None) -> list[dict[str, float]]:
        """Enter the joint stage if needed and run its steps."""
        if self.stage is not Stage.JOINT:
            self.begin_joint()
        n = self.config.schedule.joint_iters if iters is None else iters
        return [self.step() for _ in range(n)]

    # -- queries --------------------------------------------------------------------------
    def T_probe_camera(self, index: int) -> np.ndarray:
        """Current refined T_probe_camera [4,4] float64 of view `index`."""
        return self.poses.matrix(index)

    def sdf(self, points: torch.Tensor) -> torch.Tensor:
        """Current SDF [N] (probe units, negative inside) at probe points [N,3]."""
        return self.field.sdf(points.to(self.device, torch.float32))

    @torch.no_grad()
    def render(self, T_probe_camera: np.ndarray, camera: CameraIntrinsics, chunk: int = 4096) -> dict[str, np.ndarray]:
        """Render the probe in an (undistorted) pinhole view.

        Returns:
            rgb [H,W,3] float32 in [0,1] (black off the probe), opacity [H,W], depth [H,W]
            (camera z in probe units, expected over the rendered weights; 0 where opacity < 0.5).
        """
        h, w = camera.height, camera.width
        K = torch.as_tensor(np.asarray(camera.K, dtype=np.float64), dtype=torch.float32, device=self.device)
        T = torch.as_tensor(np.asarray(T_probe_camera, dtype=np.float64), dtype=torch.float32, device=self.device)
        v, u = torch.meshgrid(torch.arange(h, device=self.device), torch.arange(w, device=self.device), indexing="ij")
        uv = torch.stack([u.reshape(-1), v.reshape(-1)], dim=-1).float()  # [H*W,2]
        rgb = torch.zeros(h * w, 3, device=self.device)
        opa = torch.zeros(h * w, device=self.device)
        dist = torch.zeros(h * w, device=self.device)
        z_axis = T[:3, 2]
        n_int = self.config.schedule.render_intervals
        for a in range(0, h * w, chunk):
            o, d = camera_rays(T, K, uv[a : a + chunk])
            out = render_rays(self.field, o, d, n_int, jitter=False, shade_top_k=self.config.schedule.shade_top_k)
            rgb[a : a + chunk] = out.rgb
            opa[a : a + chunk] = out.opacity
            dist[a : a + chunk] = out.distance / out.opacity.clamp_min(1e-6) * (d @ z_axis)
        depth = torch.where(opa > 0.5, dist, torch.zeros_like(dist))
        return {
            "rgb": rgb.reshape(h, w, 3).cpu().numpy(),
            "opacity": opa.reshape(h, w).cpu().numpy(),
            "depth": depth.reshape(h, w).cpu().numpy(),
        }


def learned_object_branch(config, half_extents: np.ndarray, template_resolution: int = 96,
                          branch_config: ObjectBranchConfig | None = None) -> ObjectBranch:
    """`PoseProbePipeline(object_branch_factory=...)`: the paper's object branch (ObjectBranchConfig defaults
    unless `branch_config`) on a cuboid template of the pipeline's fitted extents, on the pipeline's device."""
    from ..probe.template import CuboidTemplate

    template = CuboidTemplate(np.asarray(half_extents, dtype=np.float64), template_resolution)
    return ObjectBranch(branch_config or ObjectBranchConfig(), template, device=config.device)
