"""SE(3)/SO(3) exponential and logarithm maps for per-view pose deltas (incremental pose optimization).

Convention:
    * Tangent order, project-wide: xi = (omega_x, omega_y, omega_z, rho_x, rho_y, rho_z),
      ROTATION FIRST (as BARF; unlike kornia's Se3 and nerfstudio, which put translation first).
      Example: se3_exp([0, 0, pi/2, 1, 0, 0]) turns +90 deg about z and moves along x.
    * Pose refinement: T_probe_camera = T_probe_camera_init @ se3_exp(xi), i.e. the delta
      is expressed in the CAMERA frame (right-multiplied).
    * Transforms are T_<to>_<from> 4x4 matrices; `compose(T_a_b, T_b_c) = T_a_c`
      (apply the right-most first: x_a = T_a_b @ T_b_c @ x_c).
    * Every function takes numpy arrays or torch tensors and returns the same kind; batched
      over leading dimensions ("*b 6" -> "*b 4 4"). numpy input is computed in float64.
    * exp/log use Taylor series at small angles so that values AND gradients stay finite
      at the identity (zero-initialised deltas).
"""
from __future__ import annotations

import numpy as np
import torch

_SMALL = 1e-4  # theta^2 below which Taylor series replace the closed forms


def _as_torch(x) -> tuple[torch.Tensor, bool]:
    if isinstance(x, torch.Tensor):
        return x, False
    return torch.as_tensor(np.asarray(x, dtype=np.float64)), True


def _back(x: torch.Tensor, was_numpy: bool):
    return x.detach().cpu().numpy() if was_numpy else x


def hat(omega: torch.Tensor) -> torch.Tensor:
    """Skew matrix [*b,3,3] of omega [*b,3]: hat(w) @ v = cross(w, v)."""
    wx, wy, wz = omega.unbind(-1)
    zero = torch.zeros_like(wx)
    return torch.stack(
        [zero, -wz, wy, wz, zero, -wx, -wy, wx, zero], dim=-1
    ).reshape(*omega.shape[:-1], 3, 3)  # [*b,3,3]


def hat_np(v) -> np.ndarray:
    """Skew matrix [3,3] of a numpy 3-vector."""
    x, y, z = np.asarray(v, dtype=np.float64).reshape(3)
    return np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])


def _vee(W: torch.Tensor) -> torch.Tensor:
    return torch.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], dim=-1)  # [*b,3]


def _coeffs(theta2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A = sin(t)/t, B = (1-cos t)/t^2, C = (t - sin t)/t^3, Taylor-guarded in t^2."""
    small = theta2 < _SMALL
    t2 = torch.where(small, torch.ones_like(theta2), theta2)
    t = torch.sqrt(t2)
    A = torch.where(small, 1 - theta2 / 6 + theta2**2 / 120, torch.sin(t) / t)
    B = torch.where(small, 0.5 - theta2 / 24 + theta2**2 / 720, (1 - torch.cos(t)) / t2)
    C = torch.where(small, 1.0 / 6 - theta2 / 120 + theta2**2 / 5040, (t - torch.sin(t)) / (t2 * t))
    return A, B, C


def _so3_exp_t(omega: torch.Tensor) -> torch.Tensor:
    theta2 = (omega * omega).sum(-1)[..., None, None]  # [*b,1,1]
    A, B, _ = _coeffs(theta2)
    W = hat(omega)
    eye = torch.eye(3, dtype=omega.dtype, device=omega.device).expand_as(W)
    return eye + A * W + B * (W @ W)


def so3_exp(omega):
    """Rotation matrix [*b,3,3] of the axis-angle vector omega [*b,3] (Rodrigues)."""
    w, np_in = _as_torch(omega)
    return _back(_so3_exp_t(w), np_in)


def _so3_log_t(R: torch.Tensor) -> torch.Tensor:
    v = _vee(R - R.transpose(-1, -2)) / 2  # = sin(theta) * axis  [*b,3]
    c = ((R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1) / 2).clamp(-1.0, 1.0)  # cos(theta)
    s2 = (v * v).sum(-1)
    small = s2 < _SMALL
    s = torch.sqrt(torch.where(small, torch.ones_like(s2), s2))
    theta = torch.atan2(s, c)
    # theta/sin(theta) via its series in sin^2 near the identity (valid while cos > 0).
    factor = torch.where(small, 1 + s2 / 6 + 3 * s2**2 / 40, theta / s)
    omega = factor[..., None] * v
    # Near pi, sin(theta) ~ 0 loses the axis: take it from the symmetric part (1-c) a a^T.
    near_pi = (c < -0.99)
    if bool(near_pi.any()):
        eye = torch.eye(3, dtype=R.dtype, device=R.device)
        S = (R + R.transpose(-1, -2)) / 2 - c[..., None, None] * eye  # [*b,3,3]
        diag = torch.diagonal(S, dim1=-2, dim2=-1)  # [*b,3]
        k = diag.argmax(-1)
        col = torch.gather(S, -1, k[..., None, None].expand(*S.shape[:-1], 1))[..., 0]  # [*b,3]
        axis = col / col.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        sign = torch.where((axis * v).sum(-1) < 0, -torch.ones_like(c), torch.ones_like(c))
        theta_pi = torch.atan2(torch.sqrt(s2), c)
        omega_pi = (sign * theta_pi)[..., None] * axis
        omega = torch.where(near_pi[..., None], omega_pi, omega)
    return omega


def so3_log(R):
    """Axis-angle vector [*b,3] of a rotation matrix [*b,3,3]; |omega| in [0, pi]."""
    Rt, np_in = _as_torch(R)
    return _back(_so3_log_t(Rt), np_in)


def _se3_exp_t(xi: torch.Tensor) -> torch.Tensor:
    omega, rho = xi[..., :3], xi[..., 3:]
    theta2 = (omega * omega).sum(-1)[..., None, None]
    A, B, C = _coeffs(theta2)
    W = hat(omega)
    W2 = W @ W
    eye = torch.eye(3, dtype=xi.dtype, device=xi.device).expand_as(W)
    R = eye + A * W + B * W2
    V = eye + B * W + C * W2
    t = (V @ rho[..., None])[..., 0]  # [*b,3]
    top = torch.cat([R, t[..., None]], dim=-1)  # [*b,3,4]
    bottom = torch.zeros(*xi.shape[:-1], 1, 4, dtype=xi.dtype, device=xi.device)
    bottom[..., 0, 3] = 1
    return torch.cat([top, bottom], dim=-2)  # [*b,4,4]


def se3_exp(xi):
    """4x4 transform [*b,4,4] of a twist xi [*b,6] = (omega, rho), rotation first."""
    x, np_in = _as_torch(xi)
    return _back(_se3_exp_t(x), np_in)


def _se3_log_t(T: torch.Tensor) -> torch.Tensor:
    R, t = T[..., :3, :3], T[..., :3, 3]
    omega = _so3_log_t(R)
    theta2 = (omega * omega).sum(-1)[..., None, None]
    A, B, _ = _coeffs(theta2)
    small = theta2 < _SMALL
    t2 = torch.where(small, torch.ones_like(theta2), theta2)
    # V^-1 = I - W/2 + D W^2, D = (1 - A/(2B)) / theta^2
    D = torch.where(small, 1.0 / 12 + theta2 / 720 + theta2**2 / 30240, (1 - A / (2 * B)) / t2)
    W = hat(omega)
    eye = torch.eye(3, dtype=T.dtype, device=T.device).expand_as(W)
    Vinv = eye - W / 2 + D * (W @ W)
    rho = (Vinv @ t[..., None])[..., 0]
    return torch.cat([omega, rho], dim=-1)  # [*b,6]


def se3_log(T):
    """Twist [*b,6] = (omega, rho), rotation first, of a 4x4 transform [*b,4,4]."""
    Tt, np_in = _as_torch(T)
    return _back(_se3_log_t(Tt), np_in)


def invert(T_a_b):
    """T_b_a [*b,4,4] from T_a_b, using R^T (exact for rigid transforms)."""
    if isinstance(T_a_b, torch.Tensor):
        R, t = T_a_b[..., :3, :3], T_a_b[..., :3, 3:]
        Rt = R.transpose(-1, -2)
        out = torch.zeros_like(T_a_b)
        out[..., :3, :3] = Rt
        out[..., :3, 3:] = -Rt @ t
        out[..., 3, 3] = 1
        return out
    T = np.asarray(T_a_b, dtype=np.float64)
    out = np.zeros_like(T)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3:] = -Rt @ T[..., :3, 3:]
    out[..., 3, 3] = 1
    return out


def compose(*transforms):
    """T_a_z = T_a_b @ T_b_c @ ... @ T_y_z (right-most applied first)."""
    if not transforms:
        raise ValueError("compose needs at least one transform")
    out = transforms[0]
    for T in transforms[1:]:
        out = out @ T
    return out


def transform_points(T_a_b, points_b):
    """Points [*b,N,3] in frame a from points in frame b (T_a_b [4,4] or [*b,4,4])."""
    R, t = T_a_b[..., :3, :3], T_a_b[..., :3, 3]
    return points_b @ R.swapaxes(-1, -2) + t[..., None, :]


def is_se3(T, atol: float = 1e-6) -> bool:
    """True if T [4,4] is a rigid transform (orthonormal R, det +1, last row 0 0 0 1)."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[:3, :3]
    return (
        np.allclose(R @ R.T, np.eye(3), atol=atol)
        and abs(np.linalg.det(R) - 1) < atol
        and np.allclose(T[3], [0, 0, 0, 1], atol=atol)
    )


def rotation_angle_deg(R_a, R_b) -> float:
    """Geodesic angle (degrees) between two rotations [3,3]."""
    R = np.asarray(R_a, dtype=np.float64).T @ np.asarray(R_b, dtype=np.float64)
    c = (np.trace(R) - 1) / 2
    s = np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2
    return float(np.degrees(np.arctan2(s, c)))  # atan2 stays accurate near 0 and pi, unlike arccos
