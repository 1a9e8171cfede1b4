"""Random tabletop scenes around a pose probe (box, can or toy) with exact object poses.

Convention: the *scene* frame has z up, the table top at z = 0 and the floor at
z = -table_height (metres). The probe frame has its origin at the centre of the
probe's bounding box and its axes along the probe's body axes (z up); its
bounding-box size is `probe_size_m`. The ground-truth *world* frame is the scene
frame moved by a random rigid `T_world_scene` (rotated and offset), so the world
origin is never the probe centre and the world z axis is not the table normal.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from poseprobe_ros.core.errors import ConfigError
from poseprobe_ros.synth import textures as tx
from poseprobe_ros.synth.primitives import Box, Cylinder, Material, Primitive, Sphere
from poseprobe_ros.synth.render import SceneGeometry

PROBE_KINDS = ("box", "can", "toy")
PROBE_TEXTURES = ("rich", "plain")
TABLE_TEXTURES = ("wood", "tablecloth", "tiles")
WALL_STYLES = ("mixed", "shelves")


@dataclass
class SceneConfig:
    """What goes into a random scene."""

    probe_kind: str = "box"
    """Probe shape: "box" (cuboid), "can" (cylinder) or "toy" (2-4 boxes/spheres/cylinders)."""
    n_distractors: tuple[int, int] = (2, 4)
    """Inclusive range of distractor objects placed on the table."""
    texture_px: int = 512
    """Side length of the square textures (probe faces, distractors, room tiles)."""
    world_offset_m: tuple[float, float] = (0.3, 1.0)
    """Range of the distance between the world origin and the scene origin."""
    probe_texture: str = "rich"
    """"rich" (a photo per face) or "plain" (painted faces, one small logo: few matches)."""
    table_texture: str = "wood"
    """"wood", "tablecloth" (a repeated check) or "tiles"."""
    wall_style: str = "mixed"
    """"mixed" (brick, grass, noise, tiles) or "shelves" (rows of identical boxes)."""

    def __post_init__(self) -> None:
        if self.probe_kind not in PROBE_KINDS:
            raise ConfigError(f"probe_kind must be one of {PROBE_KINDS}, got {self.probe_kind!r}")
        if not 0 <= self.n_distractors[0] <= self.n_distractors[1]:
            raise ConfigError(f"n_distractors must be a range lo <= hi, got {self.n_distractors}")
        for name, allowed in (("probe_texture", PROBE_TEXTURES), ("table_texture", TABLE_TEXTURES),
                              ("wall_style", WALL_STYLES)):
            if getattr(self, name) not in allowed:
                raise ConfigError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")


@dataclass
class Scene:
    """A built scene: what to render plus its ground truth."""

    geometry: SceneGeometry
    T_world_scene: np.ndarray
    T_scene_probe: np.ndarray
    probe_size_m: np.ndarray  # [3] bounding-box size in the probe frame
    probe_kind: str
    probe_parts: list[dict] = field(default_factory=list)
    distractors: list[dict] = field(default_factory=list)
    table_height_m: float = 0.75

    @property
    def T_world_probe(self) -> np.ndarray:
        return self.T_world_scene @ self.T_scene_probe

    @property
    def probe_centre_scene(self) -> np.ndarray:
        return self.T_scene_probe[:3, 3].copy()

    @property
    def probe_radius_m(self) -> float:
        """Radius of the probe's bounding sphere (half the bounding-box diagonal)."""
        return float(np.linalg.norm(self.probe_size_m) / 2)

    def probe_primitives(self) -> list[Primitive]:
        return [self.geometry.objects[i] for i in self.geometry.probe_ids]

    def sample_probe_surface(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n points [n,3] on the probe's surface (scene frame), spread over its parts by area."""
        parts = self.probe_primitives()
        areas = np.array([_area(p) for p in parts])
        counts = rng.multinomial(n, areas / areas.sum())
        return np.concatenate([p.sample_surface(rng, int(c)) for p, c in zip(parts, counts)])


def _area(p: Primitive) -> float:
    if isinstance(p, Box):
        h = p.half
        return 8 * (h[0] * h[1] + h[1] * h[2] + h[0] * h[2])
    if isinstance(p, Cylinder):
        return 2 * np.pi * p.radius * (2 * p.half_height + p.radius)
    return 4 * np.pi * p.radius**2


def _T(R: np.ndarray | None = None, t=(0.0, 0.0, 0.0)) -> np.ndarray:
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = t
    return T


def _rot_z(deg: float) -> np.ndarray:
    return Rotation.from_euler("z", deg, degrees=True).as_matrix()


def _probe_material(rng: np.random.Generator, size: int, n_faces: int, plain: bool = False) -> Material:
    if plain:  # painted faces, a small logo on one of them
        colour, logo = rng.uniform(0.3, 0.9, 3), int(rng.integers(n_faces))
        return Material(tuple(tx.plain_face(rng, size, colour, logo=k == logo) for k in range(n_faces)))
    # a different photo on each face where possible, so that faces are told apart by matching
    order = [str(n) for n in rng.permutation(tx.PROBE_PHOTOS)]
    return Material(tuple(tx.random_surface(rng, size, names=(order[k % len(order)],)) for k in range(n_faces)))


def _cylinder_material(rng: np.random.Generator, size: int, radius: float, half_height: float,
                       plain: bool = False) -> Material:
    """Side: a strip of photo crops about as wide (per crop) as the cylinder is tall; caps: photos."""
    if plain:
        return _probe_material(rng, size, 3, plain=True)
    n = int(np.clip(np.round(2 * np.pi * radius / (2 * half_height)), 3, 6))
    side = tx.label_strip(rng, size // 2, n)
    caps = _probe_material(rng, size, 2).textures
    return Material((side, *caps))


def _toy_parts(rng: np.random.Generator, size: int, plain: bool = False) -> list[Primitive]:
    """2-4 primitives that touch or interpenetrate, in a toy frame with the base on z = 0."""
    bw, bd, bh = rng.uniform(0.06, 0.13), rng.uniform(0.05, 0.11), rng.uniform(0.04, 0.09)
    parts: list[Primitive] = []
    if rng.random() < 0.6:
        parts.append(Box(_T(t=(0, 0, bh / 2)), _probe_material(rng, size, 6, plain), "toy_base", half=np.array([bw, bd, bh]) / 2))
    else:
        r = min(bw, bd) / 2
        parts.append(Cylinder(_T(t=(0, 0, bh / 2)), _cylinder_material(rng, size, r, bh / 2, plain), "toy_base", radius=r, half_height=bh / 2))
        bw = bd = 2 * r
    n_parts = int(rng.integers(2, 5))
    # second part sits on top of the base
    kind = rng.choice(["sphere", "box", "cylinder"])
    ox, oy = rng.uniform(-0.2, 0.2) * bw, rng.uniform(-0.2, 0.2) * bd
    if kind == "sphere":
        r = rng.uniform(0.45, 0.7) * min(bw, bd) / 2 + 0.01
        parts.append(Sphere(_T(t=(ox, oy, bh + 0.8 * r)), _probe_material(rng, size, 1, plain), "toy_head", radius=r))
        top = bh + 1.8 * r
    elif kind == "box":
        h = np.array([rng.uniform(0.4, 0.8) * bw, rng.uniform(0.4, 0.8) * bd, rng.uniform(0.03, 0.07)]) / 2
        parts.append(Box(_T(_rot_z(rng.uniform(0, 90)), (ox, oy, bh + h[2])), _probe_material(rng, size, 6, plain), "toy_head", half=h))
        top = bh + 2 * h[2]
    else:
        r, hh = rng.uniform(0.3, 0.45) * min(bw, bd), rng.uniform(0.02, 0.04)
        parts.append(Cylinder(_T(t=(ox, oy, bh + hh)), _cylinder_material(rng, size, r, hh, plain), "toy_head", radius=r, half_height=hh))
        top = bh + 2 * hh
    # further parts: horizontal arms out of the base's sides, or a knob on top
    for k in range(n_parts - 2):
        if k == 0 or rng.random() < 0.5:
            side = 1.0 if k == 0 else -1.0
            r, L = rng.uniform(0.01, 0.02), rng.uniform(0.04, 0.08)
            R_arm = Rotation.from_euler("y", 90, degrees=True).as_matrix()  # cylinder z -> toy x
            x = side * (bw / 2 + L / 2 - 0.01)
            z = max(bh * rng.uniform(0.4, 0.7), r + 0.005)  # keep the arm above the table
            parts.append(Cylinder(_T(R_arm, (x, 0.0, z)), _probe_material(rng, size, 3, plain),
                                  f"toy_arm{k}", radius=r, half_height=L / 2))
        else:
            r = rng.uniform(0.012, 0.022)
            parts.append(Sphere(_T(t=(ox, oy, top + 0.7 * r)), _probe_material(rng, size, 1, plain), f"toy_knob{k}", radius=r))
    return parts


def _bbox(parts: list[Primitive]) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounds (lo, hi) [3] of primitives placed with axis-permuting rotations."""
    pts = np.concatenate([p.corners_local() @ p.R.T + p.p for p in parts])
    return pts.min(axis=0), pts.max(axis=0)


def _make_probe(rng: np.random.Generator, kind: str, size: int, plain: bool = False) -> tuple[list[Primitive], np.ndarray]:
    """Probe primitives in the probe frame (origin at the bounding-box centre) and the box size [3]."""
    if kind == "box":
        half = np.array([rng.uniform(0.05, 0.16), rng.uniform(0.05, 0.16), rng.uniform(0.07, 0.24)]) / 2
        return [Box(_T(), _probe_material(rng, size, 6, plain), "probe", half=half)], 2 * half
    if kind == "can":
        r, hh = rng.uniform(0.03, 0.06), rng.uniform(0.05, 0.11)
        return [Cylinder(_T(), _cylinder_material(rng, size, r, hh, plain), "probe", radius=r, half_height=hh)], np.array([2 * r, 2 * r, 2 * hh])
    parts = _toy_parts(rng, size, plain)
    lo, hi = _bbox(parts)
    centre = (lo + hi) / 2
    for p in parts:
        p.T_scene_local[:3, 3] -= centre
    return parts, hi - lo


def _distractor(rng: np.random.Generator, size: int) -> tuple[str, Primitive, float, float]:
    """A random distractor in a frame with its base at z = 0: (kind, primitive, footprint radius, height)."""
    kind = str(rng.choice(["ball", "jar", "book", "block"]))
    pick = rng.random()
    if pick < 0.4:
        tex = tx.tinted(rng, str(rng.choice(tx.GRAY_PHOTOS)), size, rng.uniform(0.3, 1.0, 3))
    elif pick < 0.7:
        tex = tx.palette_noise(rng, size)
    else:
        tex = tx.photo_crop(rng, size)
    mat = Material((tex,))
    if kind == "ball":
        r = rng.uniform(0.025, 0.045)
        return kind, Sphere(_T(t=(0, 0, r)), mat, kind, radius=r), r, 2 * r
    if kind == "jar":
        r, h = rng.uniform(0.02, 0.04), rng.uniform(0.05, 0.12)
        return kind, Cylinder(_T(t=(0, 0, h / 2)), mat, kind, radius=r, half_height=h / 2), r, h
    if kind == "book":
        half = np.array([rng.uniform(0.05, 0.09), rng.uniform(0.04, 0.065), rng.uniform(0.01, 0.02)])
    else:
        half = np.full(3, rng.uniform(0.02, 0.035)) * rng.uniform(0.8, 1.2, 3)
    return kind, Box(_T(t=(0, 0, half[2])), mat, kind, half=half), float(np.hypot(half[0], half[1])), 2 * half[2]


def build_scene(seed: int, config: SceneConfig | None = None) -> Scene:
    """A random scene for `seed`: room, table, probe, distractors, light and world frame."""
    config = config or SceneConfig()
    rng = np.random.default_rng(seed)
    size = config.texture_px
    objects: list[Primitive] = []

    # room: one box seen from the inside; walls, floor and ceiling tile their textures
    table_h = rng.uniform(0.72, 0.78)
    half_room = np.array([rng.uniform(1.6, 2.4), rng.uniform(1.6, 2.4), 1.3])
    room_centre = (rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4), -table_h + half_room[2])
    wall = tx.shelves if config.wall_style == "shelves" else tx.wall_texture
    walls = [wall(rng, size) for _ in range(4)]
    floor = tx.wood(rng, size) if rng.random() < 0.3 else tx.tiles(rng, size)
    ceiling = np.clip(0.6 + 0.4 * tx.palette_noise(rng, size), 0, 1)
    objects.append(Box(_T(t=room_centre), Material((*walls, ceiling, floor), tile_m=1.0), "room", inside=True, half=half_room))
    room_ids = (0,)

    # table: a slab with its top at z = 0, on four legs
    top_half = np.array([rng.uniform(0.45, 0.65), rng.uniform(0.35, 0.5), 0.018])
    table = {"wood": tx.wood, "tablecloth": tx.tablecloth, "tiles": tx.tiles}[config.table_texture]
    table_mat = Material((table(rng, size),), tile_m=rng.uniform(0.35, 0.6))
    objects.append(Box(_T(t=(0, 0, -top_half[2])), table_mat, "table_top", half=top_half))
    leg_mat = Material((tx.palette_noise(rng, size),), tile_m=0.3)
    leg_h = table_h - 2 * top_half[2]
    for sx in (-1, 1):
        for sy in (-1, 1):
            xy = (sx * (top_half[0] - 0.06), sy * (top_half[1] - 0.06))
            objects.append(Box(_T(t=(*xy, -table_h + leg_h / 2)), leg_mat, "table_leg", half=np.array([0.025, 0.025, leg_h / 2])))

    # probe: standing on the table near its centre, random yaw
    parts, probe_size = _make_probe(rng, config.probe_kind, size, config.probe_texture == "plain")
    probe_xy = rng.uniform(-0.08, 0.08, 2)
    T_scene_probe = _T(_rot_z(rng.uniform(0, 360)), (probe_xy[0], probe_xy[1], probe_size[2] / 2))
    probe_ids = []
    for p in parts:
        p.T_scene_local = T_scene_probe @ p.T_scene_local
        probe_ids.append(len(objects))
        objects.append(p)
    probe_parts = [_describe(p, np.linalg.inv(T_scene_probe)) for p in parts]

    # distractors: on the table, clear of the probe and of each other
    placed: list[tuple[np.ndarray, float]] = [(probe_xy, float(np.hypot(probe_size[0], probe_size[1]) / 2))]
    distractors = []
    n_dis = int(rng.integers(config.n_distractors[0], config.n_distractors[1] + 1))
    for _ in range(n_dis):
        for _attempt in range(50):
            kind, prim, foot, height = _distractor(rng, size)
            ang = rng.uniform(0, 2 * np.pi)
            # close enough to share the frame with the probe, far enough not to touch it
            xy = probe_xy + (placed[0][1] + foot + rng.uniform(0.03, 0.2)) * np.array([np.cos(ang), np.sin(ang)])
            inside = np.all(np.abs(xy) + foot < top_half[:2] - 0.02)
            clear = all(np.linalg.norm(xy - c) > foot + r + 0.03 for c, r in placed)
            if inside and clear:
                prim.T_scene_local = _T(_rot_z(rng.uniform(0, 360)), (xy[0], xy[1], 0.0)) @ prim.T_scene_local
                placed.append((xy, foot))
                objects.append(prim)
                distractors.append({"kind": kind, "xy_scene": xy.tolist(), "height_m": float(height)})
                break

    el, az = np.deg2rad(rng.uniform(45, 75)), rng.uniform(0, 2 * np.pi)
    light = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])

    # ground-truth world frame: a random rotation and an offset from the scene origin
    R_ws = Rotation.random(random_state=int(rng.integers(0, 2**31))).as_matrix()
    direction = rng.normal(size=3)
    t_ws = direction / np.linalg.norm(direction) * rng.uniform(*config.world_offset_m)
    T_world_scene = _T(R_ws, t_ws)

    geometry = SceneGeometry(objects=objects, probe_ids=tuple(probe_ids), light_dir=light, room_ids=room_ids)
    return Scene(geometry=geometry, T_world_scene=T_world_scene, T_scene_probe=T_scene_probe,
                 probe_size_m=np.asarray(probe_size, float), probe_kind=config.probe_kind,
                 probe_parts=probe_parts, distractors=distractors, table_height_m=float(table_h))


def _describe(p: Primitive, T_probe_scene: np.ndarray) -> dict:
    """JSON-able description of a probe part in the probe frame."""
    T_probe_part = T_probe_scene @ p.T_scene_local
    d: dict = {"shape": type(p).__name__.lower(), "T_probe_part": T_probe_part.round(9).tolist()}
    if isinstance(p, Box):
        d["size_m"] = (2 * np.asarray(p.half)).tolist()
    elif isinstance(p, Cylinder):
        d["radius_m"], d["height_m"] = float(p.radius), float(2 * p.half_height)
    else:
        d["radius_m"] = float(p.radius)
    return d
