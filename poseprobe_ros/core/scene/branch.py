"""Scene NeRF branch (subsec:stage_1) and its loss L_Sce = L_rgb + l4 L_GeoSce + l5 L_Fea + l6 L_Dist (Joint training).

Convention:
    * Poses come from `pose_fn(index) -> torch [4,4] T_probe_camera` (differentiable), so the
      object branch's pose parameters are the ones refined; gradients reach them only during
      the first `pose_fraction` of training (paper: 30 %), later poses are detached.
    * Internally the branch works in the normalised probe frame of `sampling.py`
      (x_n = scale * x_probe); `scale` is fixed from the poses when the first loss is taken.
    * Images are undistorted to the pinhole K on `add_view`; all uv are undistorted pixels.
"""
from __future__ import annotations

from typing import Callable, Sequence

import numpy as np
import torch

from ..errors import PoseProbeError
from ..fields.scene_field import SceneField, SceneGridField
from ..geometry.camera import undistort_image
from ..losses.distortion import distortion_loss
from ..types import CameraIntrinsics, Frame
from .branch_config import SceneBranchConfig, SceneLoss, SceneLossConfig
from .loss_terms import SceneLossTerms
from .ray_batch import draw_ray_batch
from .sampling import render_rays, scene_scale
from .training_views import ScenePairMatches, SceneView, scene_pair_matches, scene_view
from .view_render import render_view, rgb_to_uint8

PoseFn = Callable[[int], torch.Tensor]


class SceneBranchError(PoseProbeError):
    """The scene branch was used before it had what it needs (views, poses)."""


class SceneBranch:
    """The scene NeRF, its views and its losses; the pipeline owns the optimiser and sums the losses.

    Method contract: `add_view(index, frame)`, `set_matches(list)`, `loss(step) -> dict` (backward their sum,
    then `add_direct_gradients()`), `parameter_groups()`, `learning_rate(step)`, `render(T_probe_camera, camera)`.
    """

    def __init__(self, pose_fn: PoseFn, config: SceneBranchConfig | None = None) -> None:
        self.config = config or SceneBranchConfig()
        self.device = torch.device(self.config.device)
        if self.config.representation == "grid":
            self.field = SceneGridField(self.config.grid).to(self.device)
        elif self.config.representation == "mlp":
            self.field = SceneField(self.config.field).to(self.device)
        else:
            raise SceneBranchError(f"representation must be 'mlp' or 'grid', got {self.config.representation!r}")
        self.pose_fn = pose_fn
        self.views: dict[int, SceneView] = {}
        self.cameras: dict[int, CameraIntrinsics] = {}  # as captured, with distortion
        self.matches: list[ScenePairMatches] = []
        self.scale: float | None = None
        self._generator = torch.Generator().manual_seed(0)
        self._tv_points: torch.Tensor | None = None  # the TV's sample points, drawn by `loss`

    # ---- data -----------------------------------------------------------------------------------------------
    def add_view(self, index: int, frame: Frame) -> None:
        """Register training view `index` (the index `pose_fn` takes)."""
        rgb = undistort_image(frame.rgb, frame.camera)
        if rgb.shape[:2] != (frame.camera.height, frame.camera.width):
            raise SceneBranchError(
                f"view {index} (stamp {frame.stamp}): image {rgb.shape[:2]} does not match camera "
                f"{frame.camera.height}x{frame.camera.width}")
        self.cameras[index] = frame.camera
        self.views[index] = scene_view(rgb, frame.camera, self.device)

    def set_matches(self, matches: Sequence[tuple[int, int, object]]) -> None:
        """Full-image matches for L_GeoSce: (index_a, index_b, m) with m.uv_a, m.uv_b [M,2], m.confidence [M].

        uv are raw (distorted) image pixels, as the matcher returns them.
        """
        self.matches = []
        for index_a, index_b, m in matches:
            if index_a not in self.views or index_b not in self.views:
                raise SceneBranchError(f"matches between views {index_a} and {index_b}: add both views first")
            pair = scene_pair_matches(index_a, index_b, m, self.cameras, self.config.match_ransac_px, self.device)
            if pair is not None:
                self.matches.append(pair)

    def set_depth_priors(self, priors: dict[int, np.ndarray]) -> None:
        """Dense depth priors {index: [H,W] camera z in probe units, 0 where unknown} of undistorted views."""
        for index, depth in priors.items():
            v = self.views.get(index)
            if v is None:
                raise SceneBranchError(f"depth prior for view {index}: add the view first")
            if depth.shape != (v.height, v.width):
                raise SceneBranchError(f"depth prior for view {index}: shape {depth.shape} != {(v.height, v.width)}")
            v.prior_depth = torch.as_tensor(np.nan_to_num(depth), dtype=torch.float32, device=self.device)

    # ---- optimisation ---------------------------------------------------------------------------------------
    def parameter_groups(self) -> list[dict]:
        """Named Adam groups: "scene_field" (MLPs, lr_start) and, for the grid field, "scene_grid"."""
        if isinstance(self.field, SceneGridField):
            return self.field.parameter_groups(self.config.lr_start)
        return [{"name": "scene_field", "params": list(self.field.parameters()), "lr": self.config.lr_start}]

    def learning_rate(self, step: int) -> float:
        """Exponential decay lr_start -> lr_end over total_steps."""
        c = self.config
        frac = min(max(step / max(c.total_steps, 1), 0.0), 1.0)
        return c.lr_start * (c.lr_end / c.lr_start) ** frac

    def learning_rates(self, step: int) -> dict[str, float]:
        """Learning rate per parameter-group name at `step` (grids decay x0.1, MLPs lr_start -> lr_end)."""
        frac = min(max(step / max(self.config.total_steps, 1), 0.0), 1.0)
        rates = {"scene_field": self.learning_rate(step)}
        if isinstance(self.field, SceneGridField):
            rates["scene_grid"] = self.config.grid.grid_lr * 0.1 ** frac
        return rates

    def poses_trainable(self, step: int) -> bool:
        """True while poses are refined (first pose_fraction of training)."""
        return step < self.config.pose_fraction * self.config.total_steps

    def _pose(self, index: int, live: bool) -> torch.Tensor:
        T = self.pose_fn(index).to(self.device, torch.float32)  # [4,4]
        return T if live else T.detach()

    def _ensure_scale(self) -> float:
        if self.scale is None:
            if not self.views:
                raise SceneBranchError("scene branch has no views; call add_view first")
            with torch.no_grad():
                poses = [self.pose_fn(i).detach().double().cpu().numpy() for i in sorted(self.views)]
            self.scale = scene_scale(poses, self.config.sampling.camera_radius)
        return self.scale

    def loss(self, step: int) -> dict[SceneLoss, torch.Tensor]:
        """Weighted loss terms at training `step`; sum their values for L_Sce."""
        c = self.config
        scale = self._ensure_scale()
        self.field.set_progress(step / max(c.total_steps, 1))
        live = self.poses_trainable(step)
        poses = {i: self._pose(i, live) for i in sorted(self.views)}
        # Matched pairs for L_GeoSce and the match depth prior: both ends rendered in the photometric rays' batch.
        render_matches = (c.losses.use_geo or c.losses.enabled(SceneLoss.DEPTH)) and self.matches and len(poses) > 1
        batch = draw_ray_batch(self.views, self.matches if render_matches else [], poses, scale, c.n_rays,
                               c.n_match_rays, self._generator, self.device)
        out = render_rays(self.field, *batch.rays(), c.sampling, stratified=True)
        losses: dict[SceneLoss, torch.Tensor] = {}
        losses[SceneLoss.RGB] = c.losses.rgb_weight * ((out.rgb - batch.rgb) ** 2).mean()
        if c.losses.use_dist:
            losses[SceneLoss.DIST] = c.losses.dist_weight * distortion_loss(out.weights, out.s_edges)
        if c.losses.enabled(SceneLoss.TV) and isinstance(self.field, SceneGridField):
            # Its gradient goes in after the backward pass (add_direct_gradients): drawn here, in step order.
            self._tv_points = self.field.tv_sample(out.points.reshape(-1, 3).detach(), c.losses.tv_points or None,
                                                   self._generator)
        terms = SceneLossTerms(c, self.field, self.views, poses, scale, self._generator, self.device)
        losses.update(terms.weighted(batch, out))
        return losses

    def add_direct_gradients(self) -> dict[SceneLoss, torch.Tensor]:
        """Call after the backward pass of `loss`: adds the gradients of the terms written without autograd
        (the grid TV, SceneGridField.add_total_variation_grad) and returns their weighted values, for the log."""
        if self._tv_points is None:
            return {}
        c = self.config.losses
        tv_d, tv_f = self.field.add_total_variation_grad(self._tv_points, c.tv_weight, c.tv_feature_weight)
        self._tv_points = None
        return {SceneLoss.TV: torch.tensor(c.tv_weight * tv_d + c.tv_feature_weight * tv_f)}

    # ---- rendering --------------------------------------------------------------------------------------------
    @torch.no_grad()
    def render(self, T_probe_camera: np.ndarray, camera: CameraIntrinsics,
               stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Render a view: (rgb uint8 [H,W,3], depth float32 [H,W]) of the undistorted pinhole camera.

        Convention: depth is the camera z (OpenCV optical axis) of the expected surface, in
        probe units. `stride` > 1 renders every stride-th pixel (a smaller image).
        """
        rgb, depth, _ = self.render_float(T_probe_camera, camera, stride)
        return rgb_to_uint8(rgb), depth.cpu().numpy().astype(np.float32)

    def render_float(self, T_probe_camera, camera: CameraIntrinsics, stride: int = 1):
        """(rgb [H,W,3] float in [0,1], z-depth [H,W] probe units, opacity [H,W]) as torch tensors."""
        return render_view(self.field, T_probe_camera, camera, self._ensure_scale(), self.config.sampling,
                           self.config.render_chunk, self.device, stride)


__all__ = ["SceneBranch", "SceneBranchConfig", "SceneBranchError", "SceneLoss", "SceneLossConfig", "PoseFn"]
