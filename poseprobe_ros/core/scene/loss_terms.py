"""The geometric, feature and depth-prior terms of L_Sce on one step's rendered rays: L_GeoSce (eq:geo-dis) and the
match depth prior on the matched rays, L_Fea (eq:fea-con) and the plane-sweep depth prior on the photometric ones."""
from __future__ import annotations

import torch

from ..geometry.camera import project
from ..losses.feature import feature_metric_loss
from ..losses.ray_depth import ray_depth_loss, triangulate_ray_pairs
from ..losses.scene_geometric import scene_projection_loss
from .branch_config import SceneBranchConfig, SceneLoss
from .ray_batch import RayBatch
from .sampling import RenderOutput, opacity_before, s_to_t
from .training_views import SceneView


class SceneLossTerms:
    """The terms of one step at its poses {index: T_probe_camera} and normalised `scale`; `generator` (the
    branch's) draws the rays L_Fea reuses and the view each is reprojected into."""

    def __init__(self, config: SceneBranchConfig, field, views: dict[int, SceneView], poses: dict[int, torch.Tensor],
                 scale: float, generator: torch.Generator, device: torch.device) -> None:
        self.config = config
        self.field = field
        self.views = views
        self.poses = poses
        self.scale = scale
        self.generator = generator
        self.device = device

    def weighted(self, batch: RayBatch, out: RenderOutput) -> dict[SceneLoss, torch.Tensor]:
        """The enabled terms, weighted, in the order the branch sums them."""
        c = self.config
        n_photo = batch.n_photo
        origins, dirs = batch.rays()
        surface = origins + out.depth[:, None] * dirs  # [R,3] normalised units
        losses: dict[SceneLoss, torch.Tensor] = {}
        if c.losses.enabled(SceneLoss.DEPTH_MVS):
            term = self._mvs_depth_prior(batch, dirs[:n_photo], out.weights[:n_photo], out.s_edges[:n_photo])
            if term is not None:
                losses[SceneLoss.DEPTH_MVS] = c.losses.mvs_depth_weight * term
        if c.losses.enabled(SceneLoss.DEPTH) and batch.matched:
            t_mid = self._interval_midpoints(out.s_edges)  # [R,S]
            losses[SceneLoss.DEPTH] = c.losses.depth_weight * self._match_depth_prior(
                batch, origins[n_photo:], dirs[n_photo:], out.weights[n_photo:], t_mid[n_photo:])
        if c.losses.use_geo and batch.matched:
            losses[SceneLoss.GEO_SCE] = c.losses.geo_weight * self._geo_loss(
                batch, surface[n_photo:], out.opacity[n_photo:].detach())
        if c.losses.use_fea and len(self.views) > 1:
            n_fea = min(c.n_feature_rays, n_photo)
            pick = torch.randperm(n_photo, generator=self.generator)[:n_fea].to(self.device)
            losses[SceneLoss.FEA] = c.losses.fea_weight * self._feature_loss(
                [batch.ray_view[k] for k in pick.tolist()], batch.uv[pick], surface[pick], out.opacity[pick])
        return losses

    def _interval_midpoints(self, s_edges: torch.Tensor) -> torch.Tensor:
        """Ray distance t [R,S] of the middle of each sampling interval."""
        return s_to_t(0.5 * (s_edges[:, 1:] + s_edges[:, :-1]), self.config.sampling)

    def _geo_loss(self, batch: RayBatch, surface_n: torch.Tensor, opacity: torch.Tensor) -> torch.Tensor:
        """eq:geo-dis on the rendered surface points of matched pairs (two rays per pair, a then b)."""
        total, weight = torch.zeros((), device=self.device), 0.0
        offset = 0
        min_op, scale, poses = self.config.min_opacity, self.scale, self.poses
        for sample in batch.matched:
            pm, sel, n = sample.pair, sample.sel, sample.n
            s_a, s_b = surface_n[offset: offset + n] / scale, surface_n[offset + n: offset + 2 * n] / scale
            ok_a, ok_b = opacity[offset: offset + n] > min_op, opacity[offset + n: offset + 2 * n] > min_op
            offset += 2 * n
            term = scene_projection_loss(s_a, ok_a, poses[pm.index_b], self.views[pm.index_b].K, pm.uv_b[sel],
                                         s_b, ok_b, poses[pm.index_a], self.views[pm.index_a].K, pm.uv_a[sel],
                                         pm.confidence[sel], self.config.losses.huber_delta)
            total = total + term * n
            weight += n
        return total / max(weight, 1.0)

    def _mvs_depth_prior(self, batch: RayBatch, dirs: torch.Tensor, weights: torch.Tensor,
                         s_edges: torch.Tensor) -> torch.Tensor | None:
        """losses/ray_depth.py on the photometric rays that have a plane-sweep depth (None if no view has priors)."""
        targets, have_any = [], False
        offset = 0
        uv = batch.uv[:batch.n_photo]
        for i, n in zip(sorted(self.views), batch.per_view):
            n = int(n)
            v = self.views[i]
            if v.prior_depth is None:
                targets.append(torch.zeros(n, device=self.device))
            else:
                have_any = True
                px = uv[offset: offset + n].long()
                z = v.prior_depth[px[:, 1], px[:, 0]]  # camera z, probe units
                cos = (dirs[offset: offset + n] @ self.poses[i][:3, 2].detach())  # ray vs optical axis
                targets.append(z / cos.clamp_min(1e-6) * self.scale)  # distance along the ray, normalised
            offset += n
        if not have_any:
            return None
        target = torch.cat(targets)
        t_mid = self._interval_midpoints(s_edges)
        return ray_depth_loss(weights, t_mid, target, target > 0, self.config.losses.depth_sigma_rel)

    def _match_depth_prior(self, batch: RayBatch, origins: torch.Tensor, dirs: torch.Tensor, weights: torch.Tensor,
                           t_mid: torch.Tensor) -> torch.Tensor:
        """losses/ray_depth.py on the matched rays (a then b per pair), depths triangulated from the current poses."""
        c = self.config
        targets, valid = [], []
        offset = 0
        for sample in batch.matched:
            pm, n = sample.pair, sample.n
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
        """The view's XFeat feature maps, extracted on first use and kept on the view."""
        v = self.views[index]
        if v.features is None:
            from .features import extract_feature_maps

            rgb = (v.rgb * 255.0).round().byte().cpu().numpy()
            v.features = [f.to(self.device) for f in extract_feature_maps(rgb)]
        return v.features

    def _feature_loss(self, ray_view: list[int], uv: torch.Tensor, surface_n: torch.Tensor,
                      opacity: torch.Tensor) -> torch.Tensor:
        """eq:fea-con: each ray's surface point reprojected into one other (random) view."""
        from .features import sample_feature_maps

        scale, poses = self.scale, self.poses
        indices = sorted(self.views)
        views_arr = torch.tensor(ray_view)
        other = torch.tensor([indices[(indices.index(i) + 1 + int(r)) % len(indices)]
                              for i, r in zip(ray_view, torch.randint(0, len(indices) - 1, (len(ray_view),),
                                                                       generator=self.generator))])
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
