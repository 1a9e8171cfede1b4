"""Cheap geometric refinement of all poses and the cuboid: projection distance D(x, y) (eq:geo-dis) + ray-to-probe hinge (eq:inter), eq:geo-cons.

Convention: poses are T_probe_camera = T_init @ se3_exp(xi) (delta in the camera frame, xi
rotation first). The probe frame is the cuboid's own frame (centre at the origin, edges along
the axes), so the cuboid fixes the rigid gauge; with an unknown probe size the product of the
half extents stays at its initial value (the scale gauge); with a known size the extents are fixed.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..geometry import se3
from ..geometry.camera import camera_rays, project
from ..probe.raycast import raycast_surface
from ..probe.template import box_sdf


@dataclass
class GeometricRefineConfig:
    """Weights and schedule of the geometric refinement."""

    huber_px: float = 2.0
    """Huber threshold of rho in eq:geo-dis (pixels)."""
    ray_weight: float = 10.0
    """lambda of eq:geo-cons (weight of the ray-to-probe hinge, eq:inter)."""
    n_samples: int = 48
    """Ray-casting samples per ray (inside the cuboid's box; the secant steps do the rest)."""
    n_secant: int = 2
    """Secant steps before the differentiable interpolation."""
    lbfgs_iters: int = 10
    """L-BFGS iterations per refinement step."""
    outlier_px: float = 6.0
    """Matches whose projection distance exceeds max(outlier_px, 3 x the median distance) are dropped
    (from step 5 on; earlier, a wrong cuboid makes correct matches look like outliers)."""
    min_step_gain: float = 1e-3
    """Refinement by yield: once a step (from step 5 on) lowers the loss by less than this fraction and a new
    outlier pass changes no match, the fit has converged and further steps are skipped until the problem changes
    (a new view or adjustment). 0: always run the steps asked for (BENCHMARKS.md, Refinement by yield)."""
    fit_extents: bool = True
    """Learn the cuboid's proportions when its size is unknown."""
    fit_poses: bool = True
    """Move the poses as well (False: only the cuboid's proportions are fitted, the poses stay as the
    bundle adjustment left them -- the cuboid is too crude a surface to pull poses towards)."""
    fix_first_view: bool = False
    """Keep the first view's pose fixed as well (the cuboid already fixes the gauge)."""
    dtype: str = "float64"
    """Optimisation dtype (pose gradients must not be bf16)."""


@dataclass
class PairMatches:
    """Undistorted probe matches between two registered views."""

    i: int
    j: int
    uv_i: np.ndarray
    """[N,2]"""
    uv_j: np.ndarray
    """[N,2]"""
    confidence: np.ndarray
    """[N]"""


def _huber(r: torch.Tensor, delta: float) -> torch.Tensor:
    return torch.where(r < delta, 0.5 * r * r / delta, r - 0.5 * delta)


class GeometricRefiner:
    """Joint L-BFGS over per-view se(3) deltas and the cuboid's log half extents.

    Args:
        poses: view index -> T_probe_camera [4,4] (initial).
        Ks: view index -> K [3,3].
        pairs: matches between registered views.
        half_extents: [3] initial cuboid.
        metric: the size is known (extents fixed).
    """

    def __init__(self, poses: dict[int, np.ndarray], Ks: dict[int, np.ndarray], pairs: list[PairMatches],
                 half_extents: np.ndarray, metric: bool, config: GeometricRefineConfig | None = None) -> None:
        self.config = cfg = config or GeometricRefineConfig()
        self.dtype = getattr(torch, cfg.dtype)
        self.order = sorted(poses)
        self.slot = {v: k for k, v in enumerate(self.order)}
        self.T_init = torch.as_tensor(np.stack([poses[v] for v in self.order]), dtype=self.dtype)
        self.K = {v: torch.as_tensor(Ks[v], dtype=self.dtype) for v in self.order}
        self.xi = torch.zeros(len(self.order), 6, dtype=self.dtype, requires_grad=True)
        self.log_h0 = torch.as_tensor(np.log(np.asarray(half_extents, dtype=np.float64)), dtype=self.dtype)
        self.a = torch.zeros(3, dtype=self.dtype, requires_grad=bool(cfg.fit_extents and not metric))
        self.pairs = [p for p in pairs if p.i in self.slot and p.j in self.slot and len(p.uv_i) > 0]
        self._t = [(torch.as_tensor(p.uv_i, dtype=self.dtype), torch.as_tensor(p.uv_j, dtype=self.dtype),
                    torch.as_tensor(p.confidence, dtype=self.dtype)) for p in self.pairs]
        self.active = [torch.ones(len(p.uv_i), dtype=torch.bool) for p in self.pairs]
        self._new_optimizer()
        self.n_steps = 0
        self.converged = False
        """The last step gained less than min_step_gain and the outliers did not change: nothing left to gain."""
        self._last_total: float | None = None

    def _new_optimizer(self) -> None:
        params = ([self.xi] if self.config.fit_poses else []) + ([self.a] if self.a.requires_grad else [])
        if not params:
            self.opt = None
            return
        self.opt = torch.optim.LBFGS(params, lr=1.0, max_iter=self.config.lbfgs_iters, history_size=20,
                                     line_search_fn="strong_wolfe")

    # -- current state ------------------------------------------------------------------
    def _poses_t(self) -> torch.Tensor:
        xi = self.xi
        if self.config.fix_first_view:
            xi = torch.cat([torch.zeros_like(xi[:1]), xi[1:]])
        return self.T_init @ se3.se3_exp(xi)  # [V,4,4]

    def half_extents_t(self) -> torch.Tensor:
        a = self.a - self.a.mean()  # scale gauge: the product of the half extents stays fixed
        return torch.exp(self.log_h0 + a)

    def poses(self) -> dict[int, np.ndarray]:
        with torch.no_grad():
            T = self._poses_t().numpy()
        return {v: T[self.slot[v]].astype(np.float64) for v in self.order}

    def half_extents(self) -> np.ndarray:
        with torch.no_grad():
            return self.half_extents_t().numpy().astype(np.float64)

    def sdf(self, points: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            h = self.half_extents_t().to(points.dtype)
        return box_sdf(points, h)

    # -- loss -----------------------------------------------------------------------------
    def _one_direction(self, T_i, K_i, uv_i, T_j, K_j, uv_j, h):
        o, d = camera_rays(T_i, K_i, uv_i)
        aabb = torch.stack([-1.6 * h, 1.6 * h]).detach()
        far = float(T_i[:3, 3].detach().norm() + 4 * h.detach().max())
        pts, _, hit = raycast_surface(lambda p: box_sdf(p, h), o, d, 0.0, far, self.config.n_samples,
                                      aabb=aabb, n_secant=self.config.n_secant)
        uv_p, z = project(pts, T_j, K_j)
        r = (uv_p - uv_j).norm(dim=-1)
        ok = hit & (z > 0)
        # eq:inter: distance from the probe centre (origin) to the ray, beyond the probe's radius
        along = (-o * d).sum(-1, keepdim=True)
        dis = (o + along * d).norm(dim=-1)
        hinge = torch.relu(dis - h.norm()) / h.norm()
        return r, ok, hinge

    def losses(self) -> tuple[torch.Tensor, dict[str, float], list[torch.Tensor]]:
        """Total loss, its terms, and the per-pair symmetric projection distances (pixels)."""
        T = self._poses_t()
        h = self.half_extents_t()
        dsum = torch.zeros((), dtype=self.dtype)
        wsum = torch.zeros((), dtype=self.dtype)
        hsum = torch.zeros((), dtype=self.dtype)
        n_rays = 0
        dists = []
        for p, (uv_i, uv_j, w), act in zip(self.pairs, self._t, self.active):
            Ti, Tj = T[self.slot[p.i]], T[self.slot[p.j]]
            ri, oki, hi = self._one_direction(Ti, self.K[p.i], uv_i, Tj, self.K[p.j], uv_j, h)
            rj, okj, hj = self._one_direction(Tj, self.K[p.j], uv_j, Ti, self.K[p.i], uv_i, h)
            big = torch.full_like(ri, 1e6)
            dists.append((torch.where(oki, ri, big) + torch.where(okj, rj, big)).detach() / 2)
            for r, ok, hg in ((ri, oki, hi), (rj, okj, hj)):
                m = ok & act
                ww = w * m
                dsum = dsum + (ww * _huber(torch.where(m, r, torch.zeros_like(r)), self.config.huber_px)).sum()
                wsum = wsum + ww.sum()
                hsum = hsum + (hg * act).sum()
                n_rays += int(act.sum())
        geo = dsum / wsum.clamp_min(1e-9)
        ray = hsum / max(n_rays, 1)
        total = geo + self.config.ray_weight * ray
        return total, {"geo_dis": float(geo.detach()), "ray_dis": float(ray.detach()), "total": float(total.detach())}, dists

    def _reject_outliers(self) -> bool:
        """Deactivate matches whose projection distance exceeds max(outlier_px, 3 x the median); whether that
        changed which matches are active."""
        with torch.no_grad():
            _, _, dists = self.losses()
        allowed = torch.cat([d[a] for d, a in zip(dists, self.active)]) if dists else torch.zeros(0)
        allowed = allowed[allowed < 1e5]
        thr = max(self.config.outlier_px, 3.0 * float(allowed.median())) if len(allowed) else self.config.outlier_px
        changed = False
        for k, dist in enumerate(dists):
            active = dist < thr
            changed |= not torch.equal(active, self.active[k])
            self.active[k] = active
        if changed:
            self._new_optimizer()  # the objective changed: old curvature pairs no longer apply
        return changed

    def step(self) -> dict[str, float]:
        """One L-BFGS round (lbfgs_iters iterations); returns the loss terms after it."""
        if not self.pairs or self.opt is None:
            self.converged = True  # nothing to fit
            return {"geo_dis": 0.0, "ray_dis": 0.0, "total": 0.0}

        def closure():
            self.opt.zero_grad()
            total, _, _ = self.losses()
            total.backward()
            return total

        self.opt.step(closure)
        self.n_steps += 1
        with torch.no_grad():
            total, terms, _ = self.losses()
        last, self._last_total = self._last_total, float(total)
        gain = 1.0 if last is None else (last - float(total)) / max(abs(last), 1e-12)
        stalled = self.config.min_step_gain > 0 and self.n_steps >= 5 and gain < self.config.min_step_gain
        if self.n_steps % 5 == 0 or stalled:
            changed = self._reject_outliers()
            self.converged = stalled and not changed
            if changed:
                with torch.no_grad():
                    total, terms, _ = self.losses()
                self._last_total = float(total)
        terms["active_matches"] = float(sum(int(a.sum()) for a in self.active))
        return terms
