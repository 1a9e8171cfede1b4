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

import numpy as np
import torch

from ..fields.encodings import c2f_window
from ..fields.object_field import ObjectField
from ..init.geometric_refine import PairMatches
from ..types import CameraIntrinsics, Frame
from .object_config import (ObjectBranchConfig, ObjectLoss, ObjectLossConfig, ObjectOptimConfig,
                            ObjectScheduleConfig, Stage)
from .object_losses import ObjectLossTerms, geo_obj
from .object_optimizer import object_optimizer, param_group
from .object_render import render_object
from .object_views import MatchTensors, ObjectView, match_tensors, object_view
from .pose_params import PoseDeltas
from .pose_solve import lbfgs_pose_solve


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
        self.views: dict[int, ObjectView] = {}
        self.matches: list[PairMatches] = []
        self._match_t: list[MatchTensors] = []
        self.stage = Stage.INCREMENTAL
        self._pose_solve_pending = False
        self.iteration = 0
        self.joint_iteration = 0
        self.rendered_steps = 0
        self.radius = float(template.radius)
        self.loss_terms = ObjectLossTerms(self.field, config, self.radius, self.device)
        self._set_deform_trainable(False)
        self.field.deform.encoding.set_window(0.0)  # coarse-to-fine: DeformNet starts with raw p only
        self.optimizer = object_optimizer(self.field, config.optim)

    # -- set-up ---------------------------------------------------------------------------
    def _set_deform_trainable(self, flag: bool) -> None:
        for p in self.field.deform.parameters():
            p.requires_grad_(flag)

    def add_view(self, index: int, frame: Frame, T_probe_camera_init: np.ndarray) -> None:
        """Add a training view with its initial pose (from mask alignment or PnP)."""
        view = object_view(index, frame, self.config.schedule.bbox_margin, self.iteration, self.device)
        frozen = self.config.optim.freeze_first_view and not self.views
        p = self.poses.add(index, T_probe_camera_init, frozen=frozen)
        self.views[int(index)] = view
        self.optimizer.add_param_group({"params": [p], "lr": self.config.optim.pose_lr_init, "name": f"pose_{int(index)}"})
        self._pose_solve_pending = True
        if self.stage is Stage.JOINT:  # the paper fixes DeformNet while views are being added
            self.stage = Stage.INCREMENTAL
            self._set_deform_trainable(False)
        self._match_t = match_tensors(self.matches, self.views, self.device)

    def set_matches(self, matches: list[PairMatches]) -> None:
        """Correspondences between views (pairs whose views are not added yet wait until they are)."""
        self.matches = list(matches)
        self._match_t = match_tensors(self.matches, self.views, self.device)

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
            param_group(self.optimizer, f"pose_{v.index}")["lr"] = 0.0 if poses_done else lr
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
                param_group(self.optimizer, "feature_grid")["params"] = [self.field.feature_grid]
                self.optimizer.state.pop(old, None)

    def _pose_tensors(self) -> dict[int, torch.Tensor]:
        return {i: self.poses(i) for i in self.views}

    def solve_poses(self, iters: int | None = None) -> float:
        """Poses-only L-BFGS on L_GeoObj's terms with the current SDF; returns the final L_GeoObj.

        Uses every match (no subsampling), so the objective is deterministic for the line search.
        Adam's moments of the pose parameters are reset afterwards.
        """
        n = self.config.optim.pose_lbfgs_iters if iters is None else iters
        params = [self.poses.parameter(i) for i in self.views if self.poses.parameter(i).requires_grad]
        if n <= 0 or not params or not self._match_t or len(self.views) < self.config.optim.pose_solve_min_views:
            return float("nan")

        def objective(charge_misses: bool):
            proj, hinge, _, _ = self.loss_terms.geometric(self.views, self._match_t, self._pose_tensors(),
                                                          charge_misses, subsample=False)
            return geo_obj(proj, hinge, self.config.losses.ray_distance_weight)

        final = lbfgs_pose_solve(params, self.field, objective, n, self.config.optim.pose_lbfgs_rounds)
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
        terms, hit_frac = self.loss_terms.collect(self.views, self._match_t, self._pose_tensors(), rendered)
        if rendered:
            self.rendered_steps += 1
        total = self.loss_terms.weighted_total(terms)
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

    def render(self, T_probe_camera: np.ndarray, camera: CameraIntrinsics, chunk: int = 4096) -> dict[str, np.ndarray]:
        """Render the probe in an (undistorted) pinhole view: rgb, opacity and depth (`render_object`)."""
        s = self.config.schedule
        return render_object(self.field, T_probe_camera, camera, s.render_intervals, s.shade_top_k, self.device, chunk)


def learned_object_branch(config, half_extents: np.ndarray, template_resolution: int = 96,
                          branch_config: ObjectBranchConfig | None = None) -> ObjectBranch:
    """The paper's object branch (ObjectBranchConfig defaults unless `branch_config`) on a cuboid template of the
    pose pipeline's fitted extents, on its device (joint training, core/scene/joint.py)."""
    from ..probe.template import CuboidTemplate

    template = CuboidTemplate(np.asarray(half_extents, dtype=np.float64), template_resolution)
    return ObjectBranch(branch_config or ObjectBranchConfig(), template, device=config.device)


__all__ = ["ObjectBranch", "ObjectBranchConfig", "ObjectLoss", "ObjectLossConfig", "ObjectOptimConfig",
           "ObjectScheduleConfig", "Stage", "learned_object_branch"]
