"""A synthetic arm cell for the arm tests: cameras around a point cloud 'probe', their flange poses, matches."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from poseprobe_ros.core.arm.calibrate import ArmView
from poseprobe_ros.core.arm.hand_eye import scaled
from poseprobe_ros.core.init.geometric_refine import PairMatches

K = np.array([[400.0, 0.0, 240.0], [0.0, 400.0, 180.0], [0.0, 0.0, 1.0]])


def rigid(rotvec, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = Rotation.from_rotvec(rotvec).as_matrix(), t
    return T


def look_at(centre: np.ndarray, target: np.ndarray, roll_deg: float = 0.0) -> np.ndarray:
    """T_base_camera of an OpenCV camera at `centre` looking at `target` (z up in the base frame)."""
    z = target - centre
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=1) @ Rotation.from_rotvec([0, 0, np.radians(roll_deg)]).as_matrix()
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, centre
    return T


@dataclass
class ArmScene:
    X: np.ndarray
    Z: np.ndarray
    scale: float
    cameras: list[np.ndarray]
    flanges: list[np.ndarray]
    points_probe: np.ndarray


def arm_scene(n_views: int = 4, seed: int = 0, azimuths=None, elevations=None, distances=None) -> ArmScene:
    """Cameras 0.35-0.65 m from a probe at 0.6 m from the base, spread in azimuth and elevation; X a few cm.
    Equal `distances` make the orbit whose scale and camera offset trade off (calibrate refuses it)."""
    rng = np.random.default_rng(seed)
    X = rigid(rng.normal(0, 0.2, 3), rng.uniform(-0.05, 0.05, 3))
    scale = 0.08  # metres per probe unit
    Z = rigid([0, 0, rng.uniform(0, 6.28)], [0.6, 0.1, 0.1])
    az = np.radians(azimuths if azimuths is not None else np.linspace(-40, 40, n_views))
    el = np.radians(elevations if elevations is not None else np.linspace(20, 55, n_views)[::-1])
    dist = distances if distances is not None else np.linspace(0.35, 0.65, n_views)[rng.permutation(n_views)]
    cams = []
    for a, e, r in zip(az, el, dist):
        c = Z[:3, 3] + r * np.array([-np.cos(e) * np.cos(a), -np.cos(e) * np.sin(a), np.sin(e)])
        cams.append(look_at(c, Z[:3, 3], roll_deg=rng.uniform(-10, 10)))
    flanges = [C @ np.linalg.inv(X) for C in cams]
    points = rng.uniform(-1.0, 1.0, (400, 3))
    return ArmScene(X, Z, scale, cams, flanges, points)


def probe_pose(scene: ArmScene, k: int) -> np.ndarray:
    """The true T_probe_camera of view k, in probe units."""
    return scaled(np.linalg.inv(scene.Z) @ scene.cameras[k], 1.0 / scene.scale)


def project(scene: ArmScene, k: int) -> np.ndarray:
    T = np.linalg.inv(probe_pose(scene, k))
    p = scene.points_probe @ T[:3, :3].T + T[:3, 3]
    uv = p @ K.T
    return uv[:, :2] / uv[:, 2:]


def matches(scene: ArmScene, px_noise: float = 0.3, seed: int = 1) -> list[PairMatches]:
    rng = np.random.default_rng(seed)
    uv = [project(scene, k) for k in range(len(scene.cameras))]
    out = []
    for i in range(len(uv)):
        for j in range(i + 1, len(uv)):
            out.append(PairMatches(i, j, uv[i] + rng.normal(0, px_noise, uv[i].shape),
                                   uv[j] + rng.normal(0, px_noise, uv[j].shape), np.ones(len(uv[i]))))
    return out


def noisy_vision(T: np.ndarray, rng, rot_deg: float, trans_frac: float) -> np.ndarray:
    noise = rigid(np.radians(rot_deg) * rng.normal(0, 1, 3) / np.sqrt(3),
                  trans_frac * np.linalg.norm(T[:3, 3]) * rng.normal(0, 1, 3) / np.sqrt(3))
    return T @ noise


def arm_views(scene: ArmScene, vision_rot_deg: float = 0.5, vision_trans_frac: float = 0.01, seed: int = 2,
              flange_noise=None) -> list[ArmView]:
    rng = np.random.default_rng(seed)
    views = []
    for k, A in enumerate(scene.flanges):
        B = noisy_vision(probe_pose(scene, k), rng, vision_rot_deg, vision_trans_frac)
        views.append(ArmView(str(k), A if flange_noise is None else flange_noise(A), "exact", B, "test", K))
    return views
