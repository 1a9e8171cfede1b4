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

import math
from dataclasses import dataclass, field as dc_field
from enum import Enum
from typing import Callable, Sequence

import numpy as np
import torch

from ..errors import PoseProbeError
from ..fields.scene_field import SceneField, SceneFieldConfig, SceneGridField, SceneGridFieldConfig
from ..geometry.camera import camera_rays, project, undistort_image, undistort_uv
from ..losses.distortion import distortion_loss
from ..losses.feature import feature_metric_loss
from ..losses.ray_depth import ray_depth_loss, triangulate_ray_pairs
from ..losses.scene_geometric import scene_projection_loss
from ..types import CameraIntrinsics, Frame
from .sampling import SamplingConfig, opacity_before, render_rays, s_to_t, scene_scale

PoseFn = Callable[[int], torch.Tensor]


class SceneBranchError(PoseProbeError):
    """The scene branch was used before it had what it needs (views, poses)."""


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
    the plane sweep's wrong depths are confident ones (periodic texture passes its NCC and distinctness tests):
    measured with ground-truth poses, 400x300 / 480x360, 1400 steps, held-out PSNR with test-time refinement,
    3 % -> 6 %: synthetic box 17.00 -> 17.36, DTU scan37 15.47 -> 15.47 (SSIM 0.570 -> 0.561; BENCHMARKS.md)."""
    depth_max_gap_px: float = 2.0
    """A match gives a depth only if its two rays pass within this many pixels (at that depth)."""

    def weight(self, term: SceneLoss) -> float:
        return {SceneLoss.RGB: self.rgb_weight, SceneLoss.GEO_SCE: self.geo_weight,
                SceneLoss.FEA: self.fea_weight, SceneLoss.DIST: self.dist_weight, SceneLoss.TV: self.tv_weight,
                SceneLoss.DEPTH: self.depth_weight, SceneLoss.DEPTH_MVS: self.mvs_depth_weight}[term]

    def enabled(self, term: SceneLoss) -> bool:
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


@dataclass
class _View:
    rgb: torch.Tensor  # [H,W,3] float32 in [0,1]
    K: torch.Tensor  # [3,3] float32
    width: int
    height: int
    features: list[torch.Tensor] | None = None  # XFeat maps, computed on first use
    prior_depth: torch.Tensor | None = None  # [H,W] camera z (probe units) from plane sweep, 0 = none


@dataclass
class _PairMatches:
    index_a: int
    index_b: int
    uv_a: torch.Tensor  # [M,2] undistorted
    uv_b: torch.Tensor  # [M,2]
    confidence: torch.Tensor  # [M]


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
        self.views: dict[int, _View] = {}
        self.cameras: dict[int, CameraIntrinsics] = {}  # as captured, with distortion
        self.matches: list[_PairMatches] = []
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
        self.views[index] = _View(
            rgb=torch.from_numpy(np.ascontiguousarray(rgb[..., :3])).float().div(255.0).to(self.device),
            K=torch.as_tensor(np.asarray(frame.camera.K), dtype=torch.float32, device=self.device),
            width=frame.camera.width, height=frame.camera.height)

    def set_matches(self, matches: Sequence[tuple[int, int, object]]) -> None:
        """Full-image matches for L_GeoSce: (index_a, index_b, m) with m.uv_a, m.uv_b [M,2], m.confidence [M].

        uv are raw (distorted) image pixels, as the matcher returns them.
        """
        self.matches = []
        for index_a, index_b, m in matches:
            if index_a not in self.views or index_b not in self.views:
                raise SceneBranchError(f"matches between views {index_a} and {index_b}: add both views first")
            uv_a, uv_b = np.asarray(m.uv_a, dtype=np.float64), np.asarray(m.uv_b, dtype=np.float64)
            if len(uv_a) == 0:
                continue
            conf = np.asarray(getattr(m, "confidence", np.ones(len(uv_a))), dtype=np.float64)
            uv_a, uv_b = self._undistort(index_a, uv_a), self._undistort(index_b, uv_b)
            keep = self._epipolar_inliers(uv_a, uv_b)
            uv_a, uv_b, conf = uv_a[keep], uv_b[keep], conf[keep]
            if len(uv_a) == 0:
                continue
            self.matches.append(_PairMatches(
                index_a, index_b,
                torch.as_tensor(uv_a, dtype=torch.float32, device=self.device),
                torch.as_tensor(uv_b, dtype=torch.float32, device=self.device),
                torch.as_tensor(conf, dtype=torch.float32, device=self.device)))

    def set_depth_priors(self, priors: dict[int, np.ndarray]) -> None:
        """Dense depth priors {index: [H,W] camera z in probe units, 0 where unknown} of undistorted views."""
        for index, depth in priors.items():
            v = self.views.get(index)
            if v is None:
                raise SceneBranchError(f"depth prior for view {index}: add the view first")
            if depth.shape != (v.height, v.width):
                raise SceneBranchError(f"depth prior for view {index}: shape {depth.shape} != {(v.height, v.width)}")
            v.prior_depth = torch.as_tensor(np.nan_to_num(depth), dtype=torch.float32, device=self.device)

    def _epipolar_inliers(self, uv_a: np.ndarray, uv_b: np.ndarray) -> np.ndarray:
        """Boolean [M]: matches consistent with one fundamental matrix (scene matches are fragile)."""
        keep = np.ones(len(uv_a), bool)
        if self.config.match_ransac_px <= 0 or len(uv_a) < 8:
            return keep
        import cv2

        _, inl = cv2.findFundamentalMat(uv_a, uv_b, cv2.FM_RANSAC, self.config.match_ransac_px, 0.999)
        return keep if inl is None else inl.ravel().astype(bool)

    def _undistort(self, index: int, uv: np.ndarray) -> np.ndarray:
        return undistort_uv(uv, self.cameras[index])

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

    def _rays(self, index: int, uv: torch.Tensor, T: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        o, d = camera_rays(T, self.views[index].K, uv)
        return o * self.scale, d  # normalised origins [N,3], unit dirs [N,3]

    def _random_pixels(self, index: int, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        v = self.views[index]
        flat = torch.randint(0, v.width * v.height, (n,), generator=self._generator).to(self.device)
        uv = torch.stack([flat % v.width, flat // v.width], dim=-1).float()  # [n,2]
        return uv, v.rgb.reshape(-1, 3)[flat]  # [n,2], [n,3]

    def loss(self, step: int) -> dict[SceneLoss, torch.Tensor]:
        """Weighted loss terms at training `step`; sum their values for L_Sce."""
        c = self.config
        scale = self._ensure_scale()
        self.field.set_progress(step / max(c.total_steps, 1))
        live = self.poses_trainable(step)
        indices = sorted(self.views)
        poses = {i: self._pose(i, live) for i in indices}

        # 1. Random photometric rays, split evenly across views.
        per_view = np.full(len(indices), c.n_rays // len(indices))
        per_view[: c.n_rays % len(indices)] += 1
        ray_view, ray_uv, ray_rgb, origins, dirs = [], [], [], [], []
        for i, n in zip(indices, per_view):
            uv, rgb = self._random_pixels(i, int(n))
            o, d = self._rays(i, uv, poses[i])
            ray_view += [i] * int(n)
            ray_uv.append(uv), ray_rgb.append(rgb), origins.append(o), dirs.append(d)
        n_photo = int(per_view.sum())

        # 2. Matched pairs for L_GeoSce and the match depth prior: both ends rendered in the same batch.
        render_matches = (c.losses.use_geo or c.losses.enabled(SceneLoss.DEPTH)) and self.matches and len(indices) > 1
        pair_info = []
        if render_matches:
            for pm, n in zip(self.matches, self._split(c.n_match_rays, [len(m.confidence) for m in self.matches])):
                if n == 0:
                    continue
                sel = torch.randint(0, len(pm.confidence), (n,), generator=self._generator).to(self.device)
                for index, uv in ((pm.index_a, pm.uv_a[sel]), (pm.index_b, pm.uv_b[sel])):
                    o, d = self._rays(index, uv, poses[index])
                    v = self.views[index]
                    ray_rgb.append(self._lookup_rgb(v, uv))
                    ray_uv.append(uv), origins.append(o), dirs.append(d)
                pair_info.append((pm, sel, n))

        out = render_rays(self.field, torch.cat(origins), torch.cat(dirs), c.sampling, stratified=True)
        target = torch.cat(ray_rgb)
        losses: dict[SceneLoss, torch.Tensor] = {}
        losses[SceneLoss.RGB] = c.losses.rgb_weight * ((out.rgb - target) ** 2).mean()
        if c.losses.use_dist:
            losses[SceneLoss.DIST] = c.losses.dist_weight * distortion_loss(out.weights, out.s_edges)
        if c.losses.enabled(SceneLoss.TV) and isinstance(self.field, SceneGridField):
            # Its gradient goes in after the backward pass (add_direct_gradients): drawn here, in step order.
            self._tv_points = self.field.tv_sample(out.points.reshape(-1, 3).detach(), c.losses.tv_points or None,
                                                   self._generator)
        all_dirs = torch.cat(dirs)
        all_origins = torch.cat(origins)
        surface = all_origins + out.depth[:, None] * all_dirs  # [R,3] normalised units

        if c.losses.enabled(SceneLoss.DEPTH_MVS):
            term = self._mvs_depth_prior(indices, per_view, torch.cat(ray_uv)[:n_photo], all_dirs[:n_photo],
                                         out.weights[:n_photo], out.s_edges[:n_photo], poses, scale)
            if term is not None:
                losses[SceneLoss.DEPTH_MVS] = c.losses.mvs_depth_weight * term
        if c.losses.enabled(SceneLoss.DEPTH) and pair_info:
            t_mid = s_to_t(0.5 * (out.s_edges[:, 1:] + out.s_edges[:, :-1]), c.sampling)  # [R,S]
            losses[SceneLoss.DEPTH] = c.losses.depth_weight * self._depth_prior(
                pair_info, all_origins[n_photo:], all_dirs[n_photo:], out.weights[n_photo:], t_mid[n_photo:])
        if c.losses.use_geo and pair_info:
            losses[SceneLoss.GEO_SCE] = c.losses.geo_weight * self._geo_loss(
                pair_info, surface[n_photo:], out.opacity[n_photo:].detach(), poses, scale)
        if c.losses.use_fea and len(indices) > 1:
            n_fea = min(c.n_feature_rays, n_photo)
            pick = torch.randperm(n_photo, generator=self._generator)[:n_fea].to(self.device)
            losses[SceneLoss.FEA] = c.losses.fea_weight * self._feature_loss(
                [ray_view[k] for k in pick.tolist()], torch.cat(ray_uv)[pick], surface[pick],
                out.opacity[pick], poses, scale)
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

    @staticmethod
    def _split(total: int, sizes: list[int]) -> list[int]:
        """`total` samples shared across groups in proportion to their size."""
        n = sum(sizes)
        if n == 0:
            return [0] * len(sizes)
        return [int(round(total * s / n)) for s in sizes]

    @staticmethod
    def _lookup_rgb(v: _View, uv: torch.Tensor) -> torch.Tensor:
        u = uv[:, 0].round().long().clamp(0, v.width - 1)
        r = uv[:, 1].round().long().clamp(0, v.height - 1)
        return v.rgb[r, u]  # [N,3]

    def _geo_loss(self, pair_info, surface_n: torch.Tensor, opacity: torch.Tensor, poses,
                  scale: float) -> torch.Tensor:
        """eq:geo-dis on the rendered surface points of matched pairs (two rays per pair, a then b)."""
        total, weight = torch.zeros((), device=self.device), 0.0
        offset = 0
        min_op = self.config.min_opacity
        for pm, sel, n in pair_info:
            s_a, s_b = surface_n[offset: offset + n] / scale, surface_n[offset + n: offset + 2 * n] / scale
            ok_a, ok_b = opacity[offset: offset + n] > min_op, opacity[offset + n: offset + 2 * n] > min_op
            offset += 2 * n
            term = scene_projection_loss(s_a, ok_a, poses[pm.index_b], self.views[pm.index_b].K, pm.uv_b[sel],
                                         s_b, ok_b, poses[pm.index_a], self.views[pm.index_a].K, pm.uv_a[sel],
                                         pm.confidence[sel], self.config.losses.huber_delta)
            total = total + term * n
            weight += n
        return total / max(weight, 1.0)

    def _mvs_depth_prior(self, indices, per_view, uv, dirs, weights, s_edges, poses, scale):
        """losses/ray_depth.py on the photometric rays that have a plane-sweep depth (None if no view has priors)."""
        targets, have_any = [], False
        offset = 0
        for i, n in zip(indices, per_view):
            n = int(n)
            v = self.views[i]
            if v.prior_depth is None:
                targets.append(torch.zeros(n, device=self.device))
            else:
                have_any = True
                px = uv[offset: offset + n].long()
                z = v.prior_depth[px[:, 1], px[:, 0]]  # camera z, probe units
                cos = (dirs[offset: offset + n] @ poses[i][:3, 2].detach())  # ray vs optical axis
                targets.append(z / cos.clamp_min(1e-6) * scale)  # distance along the ray, normalised
            offset += n
        if not have_any:
            return None
        target = torch.cat(targets)
        t_mid = s_to_t(0.5 * (s_edges[:, 1:] + s_edges[:, :-1]), self.config.sampling)
        return ray_depth_loss(weights, t_mid, target, target > 0, self.config.losses.depth_sigma_rel)

    def _depth_prior(self, pair_info, origins: torch.Tensor, dirs: torch.Tensor, weights: torch.Tensor,
                     t_mid: torch.Tensor) -> torch.Tensor:
        """losses/ray_depth.py on the matched rays (a then b per pair), depths triangulated from the current poses."""
        c = self.config
        targets, valid = [], []
        offset = 0
        for pm, _, n in pair_info:
            a, b = slice(offset, offset + n), slice(offset + n, offset + 2 * n)
            offset += 2 * n
            with torch.no_grad():
                t_a, t_b, gap = triangulate_ray_pairs(origins[a], dirs[a], origins[b], dirs[b])
                f = 0.5 * float(self.views[pm.index_a].K[0, 0] + self.views[pm.index_b].K[0, 0])
                near = c.sampling.near
                ok = (t_a > near) & (t_b > near) & (gap * f < c.losses.depth_max_gap_px * torch.minimum(t_a, t_b))
            targets += [t_a, t_b]
            valid += [ok, ok]
        return ray_depth_loss(weights, t_mid, torch.cat(targets), torch.cat(valid), c.losses.depth_sigma_rel)

    def _features(self, index: int) -> list[torch.Tensor]:
        v = self.views[index]
        if v.features is None:
            from .features import extract_feature_maps

            rgb = (v.rgb * 255.0).round().byte().cpu().numpy()
            v.features = [f.to(self.device) for f in extract_feature_maps(rgb)]
        return v.features

    def _feature_loss(self, ray_view: list[int], uv: torch.Tensor, surface_n: torch.Tensor,
                      opacity: torch.Tensor, poses, scale: float) -> torch.Tensor:
        """eq:fea-con: each ray's surface point reprojected into one other (random) view."""
        from .features import sample_feature_maps

        indices = sorted(self.views)
        views_arr = torch.tensor(ray_view)
        other = torch.tensor([indices[(indices.index(i) + 1 + int(r)) % len(indices)]
                              for i, r in zip(ray_view, torch.randint(0, len(indices) - 1, (len(ray_view),),
                                                                       generator=self._generator))])
        feats_i: list[list[torch.Tensor]] = []
        feats_j: list[list[torch.Tensor]] = []
        gammas = []
        for i in indices:
            for j in indices:
                sel = ((views_arr == i) & (other == j)).nonzero()[:, 0].to(self.device)
                if i == j or len(sel) == 0:
                    continue
                vj = self.views[j]
                p = surface_n[sel] / scale  # probe units [n,3]
                uv_j, z_j = project(p, poses[j], vj.K)
                inside = (z_j > 1e-6) & (uv_j[:, 0] >= 0) & (uv_j[:, 0] <= vj.width - 1) \
                    & (uv_j[:, 1] >= 0) & (uv_j[:, 1] <= vj.height - 1)
                with torch.no_grad():
                    # Occlusion: density accumulated from camera j up to just before the point.
                    o_j = poses[j][:3, 3].detach()[None].expand_as(p) * scale
                    to_p = surface_n[sel].detach() - o_j
                    dist = to_p.norm(dim=-1)
                    occ = opacity_before(self.field, o_j, to_p / dist[:, None].clamp_min(1e-9), dist * 0.9,
                                         self.config.occlusion_samples, self.config.sampling.near)
                gamma = inside.float() * (1.0 - occ) * (opacity[sel].detach() > self.config.min_opacity).float()
                uv_j_safe = torch.where(inside[:, None], uv_j, torch.zeros_like(uv_j))
                feats_i.append(sample_feature_maps(self._features(i), uv[sel]))
                feats_j.append(sample_feature_maps(self._features(j), uv_j_safe))
                gammas.append(gamma)
        if not gammas:
            return torch.zeros((), device=self.device)
        n_layers = len(feats_i[0])
        fi = [torch.cat([f[k] for f in feats_i]) for k in range(n_layers)]
        fj = [torch.cat([f[k] for f in feats_j]) for k in range(n_layers)]
        return feature_metric_loss(fi, fj, torch.cat(gammas))

    # ---- rendering --------------------------------------------------------------------------------------------
    @torch.no_grad()
    def render(self, T_probe_camera: np.ndarray, camera: CameraIntrinsics,
               stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Render a view: (rgb uint8 [H,W,3], depth float32 [H,W]) of the undistorted pinhole camera.

        Convention: depth is the camera z (OpenCV optical axis) of the expected surface, in
        probe units. `stride` > 1 renders every stride-th pixel (a smaller image).
        """
        rgb, depth, _ = self.render_float(T_probe_camera, camera, stride)
        return (rgb.clamp(0, 1) * 255.0).round().byte().cpu().numpy(), depth.cpu().numpy().astype(np.float32)

    @torch.no_grad()
    def render_float(self, T_probe_camera, camera: CameraIntrinsics, stride: int = 1):
        """(rgb [H,W,3] float in [0,1], z-depth [H,W] probe units, opacity [H,W]) as torch tensors."""
        scale = self._ensure_scale()
        T = torch.as_tensor(np.asarray(T_probe_camera), dtype=torch.float32, device=self.device) \
            if not isinstance(T_probe_camera, torch.Tensor) else T_probe_camera.to(self.device, torch.float32)
        K = torch.as_tensor(np.asarray(camera.K), dtype=torch.float32, device=self.device)
        h, w = math.ceil(camera.height / stride), math.ceil(camera.width / stride)
        v, u = torch.meshgrid(torch.arange(0, camera.height, stride), torch.arange(0, camera.width, stride),
                              indexing="ij")
        uv = torch.stack([u.reshape(-1), v.reshape(-1)], dim=-1).float().to(self.device)  # [HW,2]
        rgbs, depths, opac = [], [], []
        for start in range(0, len(uv), self.config.render_chunk):
            o, d = camera_rays(T, K, uv[start: start + self.config.render_chunk])
            out = render_rays(self.field, o * scale, d, self.config.sampling, stratified=False)
            z_cam = (d @ T[:3, 2])  # cos between ray and optical axis [n]
            rgbs.append(out.rgb), depths.append(out.depth * z_cam / scale), opac.append(out.opacity)
        return (torch.cat(rgbs).reshape(h, w, 3), torch.cat(depths).reshape(h, w),
                torch.cat(opac).reshape(h, w))
