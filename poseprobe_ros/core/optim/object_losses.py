"""The terms of L_Obj on one draw of rays and matches: L_GeoObj at the lifted matches, L_rgb and L_m on rendered rays,
L_d and L_r where the SDF was queried; one sampling generator keeps the draws in step order."""
from __future__ import annotations

import torch

from ..fields.object_field import ObjectField
from ..geometry.camera import camera_rays
from ..losses.geometric import huber, lift, projection_distance, ray_center_hinge
from ..losses.photometric import mask_l1, rgb_l2
from ..losses.regularizers import deformation_regularizer, eikonal
from ..render.object_renderer import render_rays
from .object_config import ObjectBranchConfig, ObjectLoss
from .object_views import MatchTensors, ObjectView

Poses = dict[int, torch.Tensor]
"""T_probe_camera [4,4] per view index, differentiable in the pose deltas."""


def geo_obj(proj: torch.Tensor | None, hinge: torch.Tensor | None, ray_distance_weight: float):
    """L_GeoObj = projection + lambda * ray_distance (eq:geo-cons); a missing term counts 0."""
    return (proj if proj is not None else 0.0) + ray_distance_weight * (hinge if hinge is not None else 0.0)


class ObjectLossTerms:
    """L_Obj's terms for the object field; `generator` (seeded from the config) draws the rays, matches and points."""

    def __init__(self, field: ObjectField, config: ObjectBranchConfig, radius: float, device: torch.device) -> None:
        self.field = field
        self.config = config
        self.radius = radius
        self.device = device
        self.generator = torch.Generator(device="cpu").manual_seed(int(config.seed))

    def geometric(self, views: dict[int, ObjectView], matches: list[MatchTensors], T: Poses,
                  charge_misses: bool = True, subsample: bool = True
                  ) -> tuple[torch.Tensor | None, torch.Tensor | None, torch.Tensor | None, float]:
        """(projection mean, hinge mean, lifted points, hit fraction) over a draw of the matches (all of them
        unless `subsample`); a match whose ray misses is charged a constant when `charge_misses`."""
        c, s = self.config.losses, self.config.schedule
        if not matches or not (c.use_projection or c.use_ray_distance):
            return None, None, None, float("nan")
        total = sum(m[2].shape[0] for m in matches)
        keep = min(1.0, s.matches_per_step / max(total, 1)) if subsample else 1.0
        num = den = hinge_sum = 0.0
        n_rays = 0
        hits = 0.0
        lifted = []
        centre = self.field.centre
        miss = float(huber(torch.tensor(c.miss_penalty_px), c.huber_delta_px)) if charge_misses else 0.0
        for i, j, uv_i, uv_j, w in matches:
            n = uv_i.shape[0]
            if keep < 1.0:
                sel = torch.randperm(n, generator=self.generator)[: max(1, int(round(n * keep)))].to(self.device)
                uv_i, uv_j, w = uv_i[sel], uv_j[sel], w[sel]
            vi, vj = views[i], views[j]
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

    def collect(self, views: dict[int, ObjectView], matches: list[MatchTensors], T: Poses,
                rendered: bool) -> tuple[dict[ObjectLoss, torch.Tensor], float]:
        """This step's unweighted terms and the matches' hit fraction; `rendered` adds L_rgb and L_m."""
        c = self.config.losses
        terms: dict[ObjectLoss, torch.Tensor] = {}
        proj, hinge, lifted, hit_frac = self.geometric(views, matches, T)
        if proj is not None:
            terms[ObjectLoss.PROJECTION] = proj
        if hinge is not None:
            terms[ObjectLoss.RAY_DISTANCE] = hinge
        if proj is not None or hinge is not None:
            terms[ObjectLoss.GEO_OBJ] = geo_obj(proj, hinge, c.ray_distance_weight)
        geometry = None
        if rendered:
            out, rgb_t, mask_t = self._render_batch(views, T)
            if c.use_rgb:
                terms[ObjectLoss.RGB] = rgb_l2(out.rgb, rgb_t, mask_t)
            if c.use_mask:
                terms[ObjectLoss.MASK] = mask_l1(out.opacity, mask_t)
            geometry = out.geometry
        elif not self.field.deform_bypassed() and (c.use_deform or c.use_eikonal):
            geometry = self.field.geometry(self._regularisation_points(lifted))
        l_d, l_r = self._regularisers(geometry)
        if l_d is not None:
            terms[ObjectLoss.DEFORM] = l_d
        if l_r is not None:
            terms[ObjectLoss.EIKONAL] = l_r
        return terms, hit_frac

    def weighted_total(self, terms: dict[ObjectLoss, torch.Tensor]) -> torch.Tensor | float:
        """L_Obj: the weighted sum of the terms that carry a weight (the parts of L_GeoObj do not)."""
        c = self.config.losses
        weights = {
            ObjectLoss.RGB: c.rgb_weight,
            ObjectLoss.MASK: c.mask_weight,
            ObjectLoss.GEO_OBJ: c.geo_obj_weight,
            ObjectLoss.DEFORM: c.deform_weight,
            ObjectLoss.EIKONAL: c.eikonal_weight,
        }
        return sum(weights[k] * v for k, v in terms.items() if k in weights)

    def _render_batch(self, views: dict[int, ObjectView], T: Poses):
        s = self.config.schedule
        per_view = max(1, s.rays_per_render // max(len(views), 1))
        origins, dirs, rgb_t, mask_t = [], [], [], []
        for i, v in views.items():
            n_in = int(round(per_view * s.mask_ray_fraction))
            a = v.mask_pix[torch.randint(len(v.mask_pix), (n_in,), generator=self.generator)]
            b = v.box_pix[torch.randint(len(v.box_pix), (per_view - n_in,), generator=self.generator)]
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

    def _regularisation_points(self, lifted: torch.Tensor | None) -> torch.Tensor:
        """Uniform points in the AABB and the lifted matches: where a geometric step takes L_d and L_r."""
        lo, hi = self.field.aabb
        pts = lo + (hi - lo) * torch.rand(self.config.schedule.reg_points, 3, generator=self.generator).to(self.device)
        if lifted is not None and len(lifted):
            pts = torch.cat([pts, lifted])
        return pts

    def _regularisers(self, geometry) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        c = self.config.losses
        if geometry is None or geometry.deform_jacobian is None:
            return None, None  # D bypassed: SDF == frozen template, nothing to regularise
        l_d = deformation_regularizer(geometry.deform_jacobian, geometry.correction, self.field.half_size) if c.use_deform else None
        l_r = eikonal(geometry.gradient) if c.use_eikonal else None
        return l_d, l_r
