"""Analytic primitives for the synthetic-scene ray caster: boxes, cylinders, spheres.

Convention: each primitive lives in its own local frame, placed in the scene by
`T_scene_local` (4x4 float64). Boxes are axis-aligned in their local frame
(half extents `half`), cylinders run along local z (radius, half height), spheres
sit at the local origin. Face ids: box 0..5 = +x, -x, +y, -y, +z, -z; cylinder
0 = side, 1 = top cap, 2 = bottom cap; sphere 0. Texture coordinates (u, v) are
in [0, 1] across a face (u right, v down as seen from outside, upright images on
side faces) unless the material tiles, in which case they are metres / tile size.
Arrays of points and directions are column-major [3, N] (x, y, z rows): numpy's
[N,3] @ [3,3] is 30x slower here than three fused row updates.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

EPS = 1e-5  # minimum ray parameter: avoids self-hits of shadow rays


@dataclass
class Material:
    """Albedo textures of one primitive."""

    textures: tuple[np.ndarray, ...]
    """One float32 [h, w, 3] texture per face id, or a single one used for every face."""
    tile_m: float | None = None
    """None: each texture is stretched over its face; else it repeats every tile_m metres."""

    def texture(self, face: int) -> np.ndarray:
        return self.textures[face if len(self.textures) > 1 else 0]


@dataclass
class Primitive:
    """Base: the rigid placement in the scene and the material."""

    T_scene_local: np.ndarray
    material: Material
    name: str = ""
    inside: bool = field(default=False)
    """True for the room: rays start inside the solid and hit its far side."""

    @property
    def R(self) -> np.ndarray:
        return self.T_scene_local[:3, :3]

    @property
    def p(self) -> np.ndarray:
        return self.T_scene_local[:3, 3]

    @property
    def bounding_radius(self) -> float:
        """Radius of a sphere about the local origin that encloses the primitive."""
        return float(np.linalg.norm(self.half_extents()))

    def to_local(self, points: np.ndarray) -> list[np.ndarray]:
        """Scene-frame points [3] or [3,N] in the local frame: R^T (x - p), as rows [x, y, z]."""
        R = self.R.astype(np.float32)
        p = self.p.astype(np.float32)
        pts = np.asarray(points, np.float32)
        rel = [pts[j] - p[j] for j in range(3)]
        return [rel[0] * R[0, k] + rel[1] * R[1, k] + rel[2] * R[2, k] for k in range(3)]

    def dirs_to_local(self, dirs: np.ndarray) -> list[np.ndarray]:
        """Scene-frame directions [3,N] in the local frame (R^T d), as rows."""
        R = self.R.astype(np.float32)
        return [dirs[0] * R[0, k] + dirs[1] * R[1, k] + dirs[2] * R[2, k] for k in range(3)]

    def intersect(self, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """Ray parameter t [N] of the first hit, inf where missed.

        Args: origins [3] (shared) or [3,N] and unit dirs [3,N], scene frame.
        """
        return self._intersect_local(self.to_local(origins), self.dirs_to_local(dirs))

    def surface(self, points_scene: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Scene-frame normals [3,N], texture uv [2,N] and face ids [N] of surface points [3,N]."""
        x, y, z = self.to_local(points_scene)
        n_local, uv, face = self._surface_local(x, y, z)
        if self.inside:
            n_local = [-c for c in n_local]
        R = self.R.astype(np.float32)
        normals = np.stack([R[k, 0] * n_local[0] + R[k, 1] * n_local[1] + R[k, 2] * n_local[2] for k in range(3)])
        return normals, uv, face

    def contains(self, point: np.ndarray, margin: float = 0.0) -> bool:
        """Whether a scene-frame point [3] lies inside the solid grown by `margin` metres."""
        local = (np.asarray(point, float) - self.p) @ self.R
        return self._contains_local(local, margin)

    def _contains_local(self, p: np.ndarray, margin: float) -> bool:
        raise NotImplementedError

    def sample_surface(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n points [n,3] on the surface, in the scene frame (for projection checks)."""
        return self._sample_local(rng, n) @ self.R.T + self.p

    def corners_local(self) -> np.ndarray:
        """The 8 corners [8,3] of the local bounding box."""
        h = self.half_extents()
        s = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
        return s * h

    def half_extents(self) -> np.ndarray:
        raise NotImplementedError

    def _intersect_local(self, o: list, d: list) -> np.ndarray:
        raise NotImplementedError

    def _surface_local(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> tuple[list, np.ndarray, np.ndarray]:
        raise NotImplementedError

    def _sample_local(self, rng: np.random.Generator, n: int) -> np.ndarray:
        raise NotImplementedError

    def _tile_uv(self, a: np.ndarray, b: np.ndarray, ha: float, hb: float) -> np.ndarray:
        """uv [2,N] from two in-face coordinates a (right) and b (up), in [-ha, ha] x [-hb, hb]."""
        if self.material.tile_m is not None:
            return np.stack([a / self.material.tile_m, -b / self.material.tile_m])
        return np.stack([(a / ha + 1) * 0.5, (1 - b / hb) * 0.5])


@dataclass
class Box(Primitive):
    """Axis-aligned box in its local frame: |x| <= half[0], |y| <= half[1], |z| <= half[2]."""

    half: np.ndarray = field(default_factory=lambda: np.ones(3) * 0.5)

    def half_extents(self) -> np.ndarray:
        return np.asarray(self.half, float)

    def _intersect_local(self, o: list, d: list) -> np.ndarray:
        # slab test, one axis at a time on contiguous columns
        tmin = tmax = None
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            for k in range(3):
                h = np.float32(self.half[k])
                inv = np.float32(1.0) / np.where(np.abs(d[k]) < 1e-12, np.float32(1e-12), d[k])
                t1 = (-h - o[k]) * inv
                t2 = (h - o[k]) * inv
                lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
                tmin = lo if tmin is None else np.maximum(tmin, lo)
                tmax = hi if tmax is None else np.minimum(tmax, hi)
        if self.inside:
            return np.where(tmax > EPS, tmax, np.inf).astype(np.float32)
        hit = (tmax >= tmin) & (tmin > EPS)
        return np.where(hit, tmin, np.inf).astype(np.float32)

    def _surface_local(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> tuple[list, np.ndarray, np.ndarray]:
        h = np.asarray(self.half, np.float32)
        q = np.stack([x / h[0], y / h[1], z / h[2]])
        axis = np.abs(q).argmax(axis=0)
        sign = np.where(np.take_along_axis(q, axis[None], 0)[0] < 0, -1.0, 1.0).astype(np.float32)
        n = [np.where(axis == k, sign, np.float32(0)) for k in range(3)]
        face = (2 * axis + (sign < 0)).astype(np.int64)
        uv = np.zeros((2, len(x)), np.float32)
        # right/up in-face axes as seen from outside each face (images upright on the sides)
        layout = {
            0: (y, z, h[1], h[2]), 1: (-y, z, h[1], h[2]),
            2: (-x, z, h[0], h[2]), 3: (x, z, h[0], h[2]),
            4: (x, y, h[0], h[1]), 5: (x, -y, h[0], h[1]),
        }
        for f, (a, b, ha, hb) in layout.items():
            sel = face == f
            if np.any(sel):
                uv[:, sel] = self._tile_uv(a[sel], b[sel], ha, hb)
        return n, uv, face

    def _contains_local(self, p: np.ndarray, margin: float) -> bool:
        return bool(np.all(np.abs(p) <= np.asarray(self.half) + margin))

    def _sample_local(self, rng: np.random.Generator, n: int) -> np.ndarray:
        h = np.asarray(self.half, float)
        areas = np.array([h[1] * h[2], h[1] * h[2], h[0] * h[2], h[0] * h[2], h[0] * h[1], h[0] * h[1]])
        face = rng.choice(6, size=n, p=areas / areas.sum())
        pts = rng.uniform(-1, 1, (n, 3)) * h
        axis = face // 2
        pts[np.arange(n), axis] = np.where(face % 2 == 0, 1.0, -1.0) * h[axis]
        return pts


@dataclass
class Cylinder(Primitive):
    """Capped cylinder along local z: x^2 + y^2 <= radius^2, |z| <= half_height."""

    radius: float = 0.05
    half_height: float = 0.05

    def half_extents(self) -> np.ndarray:
        return np.array([self.radius, self.radius, self.half_height])

    def _intersect_local(self, o: list, d: list) -> np.ndarray:
        r, hz = np.float32(self.radius), np.float32(self.half_height)
        ox, oy, oz = o
        dx, dy, dz = d
        a = dx * dx + dy * dy
        b = ox * dx + oy * dy
        c = ox * ox + oy * oy - r * r
        disc = b * b - a * c
        with np.errstate(divide="ignore", invalid="ignore"):
            t_side = (-b - np.sqrt(np.maximum(disc, 0))) / a
            z_side = oz + t_side * dz
            ok_side = (disc >= 0) & (a > 1e-12) & (t_side > EPS) & (np.abs(z_side) <= hz)
            t_best = np.where(ok_side, t_side, np.inf)
            for zc in (hz, -hz):
                t_cap = (zc - oz) / dz
                xc, yc = ox + t_cap * dx, oy + t_cap * dy
                ok = (np.abs(dz) > 1e-12) & (t_cap > EPS) & (xc * xc + yc * yc <= r * r)
                t_best = np.where(ok & (t_cap < t_best), t_cap, t_best)
        return t_best.astype(np.float32)

    def _surface_local(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> tuple[list, np.ndarray, np.ndarray]:
        r, hz = np.float32(self.radius), np.float32(self.half_height)
        rho = np.sqrt(x * x + y * y)
        cap = np.abs(z) / hz > rho / r
        top = cap & (z > 0)
        face = np.where(cap, np.where(top, 1, 2), 0).astype(np.int64)
        inv_rho = 1.0 / np.maximum(rho, np.float32(1e-9))
        n = [np.where(cap, np.float32(0), x * inv_rho), np.where(cap, np.float32(0), y * inv_rho),
             np.where(cap, np.sign(z), np.float32(0)).astype(np.float32)]
        ang = np.arctan2(y, x)
        if self.material.tile_m is not None:
            side_uv = np.stack([ang * r, -z]) / np.float32(self.material.tile_m)
        else:
            side_uv = np.stack([ang / np.float32(2 * np.pi) + np.float32(0.5), (hz - z) / (2 * hz)])
        cap_uv = self._tile_uv(x, np.where(top, y, -y), r, r)
        uv = np.where(cap[None], cap_uv, side_uv).astype(np.float32)
        return n, uv, face

    def _contains_local(self, p: np.ndarray, margin: float) -> bool:
        return bool(np.hypot(p[0], p[1]) <= self.radius + margin and abs(p[2]) <= self.half_height + margin)

    def _sample_local(self, rng: np.random.Generator, n: int) -> np.ndarray:
        r, hz = self.radius, self.half_height
        side_area, cap_area = 2 * np.pi * r * 2 * hz, np.pi * r * r
        kind = rng.choice(3, size=n, p=np.array([side_area, cap_area, cap_area]) / (side_area + 2 * cap_area))
        ang = rng.uniform(0, 2 * np.pi, n)
        rad = np.where(kind == 0, r, r * np.sqrt(rng.uniform(0, 1, n)))
        z = np.where(kind == 0, rng.uniform(-hz, hz, n), np.where(kind == 1, hz, -hz))
        return np.stack([rad * np.cos(ang), rad * np.sin(ang), z], axis=1)


@dataclass
class Sphere(Primitive):
    """Sphere of `radius` at the local origin."""

    radius: float = 0.05

    def half_extents(self) -> np.ndarray:
        return np.full(3, self.radius)

    def _intersect_local(self, o: list, d: list) -> np.ndarray:
        b = o[0] * d[0] + o[1] * d[1] + o[2] * d[2]
        c = o[0] * o[0] + o[1] * o[1] + o[2] * o[2] - np.float32(self.radius) ** 2
        disc = b * b - c
        t = -b - np.sqrt(np.maximum(disc, 0))
        return np.where((disc >= 0) & (t > EPS), t, np.inf).astype(np.float32)

    def _surface_local(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> tuple[list, np.ndarray, np.ndarray]:
        inv = 1.0 / np.maximum(np.sqrt(x * x + y * y + z * z), np.float32(1e-9))
        n = [x * inv, y * inv, z * inv]
        u = np.arctan2(n[1], n[0]) / np.float32(2 * np.pi) + np.float32(0.5)
        v = np.arccos(np.clip(n[2], -1, 1)) / np.float32(np.pi)
        return n, np.stack([u, v]).astype(np.float32), np.zeros(len(x), np.int64)

    def _contains_local(self, p: np.ndarray, margin: float) -> bool:
        return bool(np.linalg.norm(p) <= self.radius + margin)

    def _sample_local(self, rng: np.random.Generator, n: int) -> np.ndarray:
        v = rng.normal(size=(n, 3))
        return v / np.linalg.norm(v, axis=1, keepdims=True) * self.radius
