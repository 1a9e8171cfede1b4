"""Camera placement around the probe: intrinsics, look-at poses, training/eval views and sweeps.

Convention: poses are `T_scene_camera` of the OpenCV optical frame (x right,
y down, z forward). Azimuth/elevation are the direction from the probe centre to
the camera centre in the scene frame (z up, elevation 90 deg = straight above).
The *baseline angle* of two views is the angle between their camera centres seen
from the probe centre.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from poseprobe_ros.core.errors import ConfigError
from poseprobe_ros.core.types import CameraIntrinsics
from poseprobe_ros.synth.render import probe_visibility
from poseprobe_ros.synth.scene import Scene


@dataclass
class ViewConfig:
    """Where the cameras go and what they look like."""

    width: int = 480
    """Image width in pixels."""
    height: int = 360
    """Image height in pixels."""
    fx_range: tuple[float, float] = (400.0, 500.0)
    """Focal length range in pixels at 480 px width (scaled with the width)."""
    principal_jitter_px: float = 6.0
    """Largest offset of (cx, cy) from the image centre, at 480 px width."""
    elevation_deg: tuple[float, float] = (35.0, 70.0)
    """Camera elevation above the table plane, seen from the probe centre."""
    baseline_deg: tuple[float, float] = (25.0, 60.0)
    """Angle between consecutive training views (camera centres seen from the probe centre)."""
    roll_deg: float = 5.0
    """Largest camera roll about the optical axis."""
    fill: tuple[float, float] = (0.6, 0.85)
    """Projected diameter of the probe's bounding sphere as a fraction of the image height."""
    aim_jitter: float = 0.35
    """Look-at target offset from the probe centre, in probe bounding radii."""
    margin_px: int = 4
    """Every probe surface point projects at least this far inside the image."""
    min_visible: float = 0.9
    """Smallest fraction of the probe silhouette that distractors may leave visible."""
    distortion: bool = False
    """Give the camera a random non-zero plumb_bob distortion (the images are distorted)."""
    k1_range: tuple[float, float] = (-0.12, 0.08)
    """Range of the radial coefficient k1 when `distortion` is on."""
    surface_samples: int = 1500
    """Probe surface points used to check that the probe lies inside the image."""

    def __post_init__(self) -> None:
        lo, hi = self.elevation_deg
        if not 0 < lo <= hi < 90:
            raise ConfigError(f"elevation_deg must satisfy 0 < lo <= hi < 90, got {self.elevation_deg}")
        if not 0 < self.baseline_deg[0] <= self.baseline_deg[1] < 180:
            raise ConfigError(f"baseline_deg must satisfy 0 < lo <= hi < 180, got {self.baseline_deg}")
        if self.width < 16 or self.height < 16:
            raise ConfigError(f"image size must be at least 16x16, got {self.width}x{self.height}")


@dataclass(eq=False)
class ViewSpec:
    """One placed camera."""

    T_scene_camera: np.ndarray
    az_deg: float
    el_deg: float
    dist_m: float
    roll_deg: float
    visible: float = 1.0
    extra: dict = field(default_factory=dict)


def sample_intrinsics(rng: np.random.Generator, config: ViewConfig) -> CameraIntrinsics:
    """Pinhole intrinsics with fx in the configured range (fy = fx) and a near-centre principal point."""
    scale = config.width / 480.0
    fx = rng.uniform(*config.fx_range) * scale
    j = config.principal_jitter_px * scale
    cx = (config.width - 1) / 2 + rng.uniform(-j, j)
    cy = (config.height - 1) / 2 + rng.uniform(-j, j)
    K = np.array([[fx, 0, cx], [0, fx, cy], [0, 0, 1.0]])
    D = np.zeros(5)
    if config.distortion:
        D = np.array([rng.uniform(*config.k1_range), rng.uniform(-0.03, 0.03), rng.uniform(-1e-3, 1e-3),
                      rng.uniform(-1e-3, 1e-3), 0.0])
    return CameraIntrinsics(K=K, width=config.width, height=config.height, D=D, distortion_model="plumb_bob")


def look_at(centre: np.ndarray, target: np.ndarray, roll_deg: float = 0.0) -> np.ndarray:
    """T_scene_camera of an optical frame at `centre` whose z axis points at `target` (scene z up)."""
    z = target - centre
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-9:
        raise ConfigError("look_at: the camera looks straight down or up; the roll is undefined")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(np.deg2rad(roll_deg)), np.sin(np.deg2rad(roll_deg))
    x, y = c * x + s * y, -s * x + c * y
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = centre
    return T


def direction(az_deg: float, el_deg: float) -> np.ndarray:
    """Unit vector [3] from the probe to the camera for azimuth/elevation in degrees."""
    a, e = np.deg2rad(az_deg), np.deg2rad(el_deg)
    return np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])


def baseline_deg(T_scene_camera_a: np.ndarray, T_scene_camera_b: np.ndarray, centre: np.ndarray) -> float:
    """Angle (deg) between two camera centres seen from `centre` (any common frame)."""
    a = T_scene_camera_a[:3, 3] - centre
    b = T_scene_camera_b[:3, 3] - centre
    cos = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def project(points: np.ndarray, camera: CameraIntrinsics, T_scene_camera: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel uv [N,2] (with the camera's distortion) and camera z [N] of scene points [N,3]."""
    T_camera_scene = np.linalg.inv(T_scene_camera)
    p_cam = points @ T_camera_scene[:3, :3].T + T_camera_scene[:3, 3]
    rvec, _ = cv2.Rodrigues(np.eye(3))
    D = np.asarray(camera.D, float) if camera.D.size else np.zeros(5)
    uv, _ = cv2.projectPoints(p_cam.reshape(-1, 1, 3), rvec, np.zeros(3), np.asarray(camera.K, float), D)
    return uv.reshape(-1, 2), p_cam[:, 2]


def _clear_of_objects(scene: Scene, point: np.ndarray, margin_m: float = 0.02) -> bool:
    """Whether a camera centre lies `margin_m` clear of every object (and inside the room)."""
    geo = scene.geometry
    for i, obj in enumerate(geo.objects):
        if i in geo.room_ids:
            if not obj.contains(point, -margin_m):
                return False
        elif obj.contains(point, margin_m):
            return False
    return True


def _place(rng: np.random.Generator, scene: Scene, camera: CameraIntrinsics, config: ViewConfig,
           surface: np.ndarray, az: float, el: float, fill: float | None = None,
           roll: float | None = None, aim: np.ndarray | None = None) -> ViewSpec | None:
    """A camera at (az, el) whose distance makes the probe fill `fill` of the image; None if it cannot."""
    fill = rng.uniform(*config.fill) if fill is None else fill
    roll = rng.uniform(-config.roll_deg, config.roll_deg) if roll is None else roll
    centre = scene.probe_centre_scene
    radius = scene.probe_radius_m
    f = camera.K[0, 0]
    for _ in range(12):
        dist = 2 * radius * f / (fill * camera.height)
        offset = aim if aim is not None else rng.normal(size=3) * config.aim_jitter * radius / np.sqrt(3)
        C = centre + dist * direction(az, el)
        if not _clear_of_objects(scene, C):
            return None
        T = look_at(C, centre + offset, roll)
        uv, z = project(surface, camera, T)
        m = config.margin_px
        inside = (np.all(z > 0.05) and np.all(uv[:, 0] >= m) and np.all(uv[:, 0] <= camera.width - 1 - m)
                  and np.all(uv[:, 1] >= m) and np.all(uv[:, 1] <= camera.height - 1 - m))
        if inside:
            return ViewSpec(T, az, el, float(dist), float(roll))
        fill *= 0.92
        aim = None if aim is None else aim * 0.7
    return None


def _accept(scene: Scene, camera: CameraIntrinsics, config: ViewConfig, view: ViewSpec | None) -> ViewSpec | None:
    if view is None:
        return None
    view.visible = probe_visibility(scene.geometry, camera, view.T_scene_camera)
    return view if view.visible >= config.min_visible else None


def _next_azimuth_step(rng: np.random.Generator, el_a: float, el_b: float, angle: float) -> float | None:
    """Azimuth step (deg) that puts (el_a) and (el_b) `angle` apart on the view sphere, or None."""
    a, b, t = np.deg2rad([el_a, el_b, angle])
    cos_da = (np.cos(t) - np.sin(a) * np.sin(b)) / (np.cos(a) * np.cos(b))
    if not -1.0 <= cos_da <= 1.0:
        return None
    return float(np.degrees(np.arccos(cos_da)))


def sample_training_views(rng: np.random.Generator, scene: Scene, camera: CameraIntrinsics, n: int,
                          config: ViewConfig) -> list[ViewSpec]:
    """n views walking around the probe, consecutive ones baseline_deg apart (randomised)."""
    surface = scene.sample_probe_surface(rng, config.surface_samples)
    views: list[ViewSpec] = []
    for _ in range(400):
        if len(views) == n:
            return views
        if not views:
            az, el = rng.uniform(0, 360), rng.uniform(*config.elevation_deg)
        else:
            prev = views[-1]
            el = rng.uniform(*config.elevation_deg)
            angle = rng.uniform(*config.baseline_deg)
            step = _next_azimuth_step(rng, prev.el_deg, el, angle)
            if step is None:
                continue
            az = prev.az_deg + step
        v = _accept(scene, camera, config, _place(rng, scene, camera, config, surface, az, el))
        if v is not None:
            views.append(v)
    raise ConfigError(f"could not place {n} training views around the probe (placed {len(views)})")


def sample_eval_views(rng: np.random.Generator, scene: Scene, camera: CameraIntrinsics,
                      train: list[ViewSpec], n: int, config: ViewConfig) -> list[ViewSpec]:
    """n held-out views between consecutive training views (or near the first one), each tagged with
    `extra["after"]`, the index of the training view it follows in time."""
    surface = scene.sample_probe_surface(rng, config.surface_samples)
    lo, hi = config.elevation_deg
    out: list[ViewSpec] = []
    for _ in range(400):
        if len(out) == n:
            return out
        k = len(out) % max(1, len(train) - 1) if len(train) > 1 else 0
        if len(train) > 1 and (len(out) < len(train) - 1 or rng.random() < 0.5):
            a, b = train[k], train[k + 1]
            w = rng.uniform(0.35, 0.65)
            az = a.az_deg + w * (b.az_deg - a.az_deg)
            el = a.el_deg + w * (b.el_deg - a.el_deg) + rng.uniform(-5, 5)
            after = k
        else:
            after = int(rng.integers(0, len(train)))
            a = train[after]
            az = a.az_deg + rng.choice([-1, 1]) * rng.uniform(8, 15)
            el = a.el_deg + rng.uniform(-6, 6)
        el = float(np.clip(el, lo, hi))
        v = _accept(scene, camera, config, _place(rng, scene, camera, config, surface, az, el))
        if v is not None:
            v.extra["after"] = after
            out.append(v)
    raise ConfigError(f"could not place {n} evaluation views (placed {len(out)})")


def sample_sweep(rng: np.random.Generator, scene: Scene, camera: CameraIntrinsics, n: int,
                 config: ViewConfig, arc_deg: tuple[float, float] = (150.0, 210.0)) -> list[ViewSpec]:
    """n frames along a smooth arc around the probe (a hand-held sweep): azimuth, elevation,
    distance, roll and aim all vary smoothly; frames the distractors hide are nudged upwards."""
    surface = scene.sample_probe_surface(rng, config.surface_samples)
    lo, hi = config.elevation_deg
    for _attempt in range(20):
        az0, arc = rng.uniform(0, 360), rng.uniform(*arc_deg)
        s = np.linspace(0.0, 1.0, n)
        ph = rng.uniform(0, 2 * np.pi, 4)
        el = (lo + hi) / 2 + (hi - lo) * 0.35 * np.sin(2 * np.pi * s * rng.uniform(0.7, 1.5) + ph[0])
        fill = np.mean(config.fill) + (config.fill[1] - config.fill[0]) * 0.4 * np.sin(2 * np.pi * s + ph[1])
        roll = config.roll_deg * np.sin(2 * np.pi * s * 1.3 + ph[2])
        aim_dir = rng.normal(size=3)
        aim_dir /= np.linalg.norm(aim_dir)
        views: list[ViewSpec] = []
        for i in range(n):
            aim = aim_dir * config.aim_jitter * scene.probe_radius_m * 0.5 * np.sin(2 * np.pi * s[i] + ph[3])
            v = None
            for lift in (0.0, 5.0, 10.0):
                e = float(min(el[i] + lift, hi))
                v = _accept(scene, camera, config, _place(rng, scene, camera, config, surface, az0 + arc * s[i], e,
                                                          fill=float(fill[i]), roll=float(roll[i]), aim=aim))
                if v is not None:
                    break
            if v is None:
                break
            views.append(v)
        if len(views) == n:
            return views
    raise ConfigError(f"could not place a {n}-frame sweep around the probe")
