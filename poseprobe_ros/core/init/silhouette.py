"""Epipolar tangency of the probe's silhouettes: a shape-free check (and residual) of two views' relative pose.

Why: the planes through the baseline of two cameras that touch the probe are the same planes
seen from either camera, whatever the probe's shape. So the range of epipolar planes that meet
silhouette a must equal the range that meets silhouette b; the two extreme planes are tangent to
the object at its frontier points. A wrong relative pose moves these extremes apart; under the
true poses they agree (BENCHMARKS.md, Poses: "What changed and why"). Masks complement the
matches exactly where those are weakest: a small object's matches leave the rotation about an
axis orthogonal to the baseline poorly determined.

Convention: an epipolar plane is identified by the direction of its normal n = b x d (b the
unit baseline from camera a to camera b, d a ray direction, probe frame); n is the same vector
for a point seen from either camera because both centres lie on the baseline. Its angle theta is
measured in a basis (u1, u2) orthogonal to b. Extremes whose outline point touches the image
border are not tangencies (the silhouette is cut there) and are left out (NaN).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class Silhouette:
    """A probe outline in one view."""

    rays: np.ndarray
    """[N,3] camera-frame directions K^-1 [u, v, 1] of the outline pixels."""
    cut: np.ndarray
    """[N] bool: the outline point is within border_px of the image border (not a real edge)."""


def silhouette_outline(mask: np.ndarray, K: np.ndarray, border_px: int = 2) -> Silhouette | None:
    """The outer outline of a probe mask (undistorted pixels), or None for an empty mask."""
    m = np.ascontiguousarray(mask.astype(np.uint8))
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None
    uv = np.concatenate([c[:, 0, :] for c in contours]).astype(np.float64)
    h, w = mask.shape
    cut = ((uv[:, 0] < border_px) | (uv[:, 1] < border_px) | (uv[:, 0] > w - 1 - border_px)
           | (uv[:, 1] > h - 1 - border_px))
    rays = np.column_stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(uv))])
    return Silhouette(rays=rays, cut=cut)


def _plane_angles(T: np.ndarray, sil: Silhouette, b: np.ndarray, u1: np.ndarray, u2: np.ndarray) -> np.ndarray:
    """Angle about the baseline b of the plane through b and each outline ray (u1, u2: b's orthonormal complement).

    The plane normal n = b x d has n.u1 = -d.u2 and n.u2 = d.u1, so no cross product per ray is needed."""
    R = T[:3, :3]
    return np.arctan2(sil.rays @ (R.T @ u1), -(sil.rays @ (R.T @ u2)))


def _soft_extreme(theta: np.ndarray, cut: np.ndarray, softness: float, sign: float) -> tuple[float, bool]:
    """Soft maximum (sign=+1) or minimum (-1) of theta, and whether it sits on a cut outline point.

    Why soft: the hard extreme jumps between outline pixels as the pose moves, and a Gauss-Newton
    solver stalls on such kinks; log-sum-exp at a pixel's angle is smooth and off by a similar small
    amount in both views, which cancels in the difference."""
    if softness <= 0:
        i = int(np.argmax(sign * theta))
        return float(theta[i]), bool(cut[i])
    z = sign * theta / softness
    top = z.max()
    e = np.exp(z - top)
    total = e.sum()
    value = sign * softness * (np.log(total) + top)
    return float(value), bool((e * cut).sum() > 0.5 * total)


def _cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b of two 3-vectors (np.cross costs more in overhead than the optimiser's thousands of calls need)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _pair_angles(T_a: np.ndarray, sil_a: Silhouette, T_b: np.ndarray, sil_b: Silhouette,
                 max_range_deg: float) -> tuple[np.ndarray, np.ndarray] | None:
    """Each outline ray's epipolar-plane angle in views a and b, unwrapped about one reference; None where the
    baseline vanishes or a range wraps past max_range_deg (the epipole inside a silhouette)."""
    base = T_b[:3, 3] - T_a[:3, 3]
    norm = np.linalg.norm(base)
    if norm < 1e-12:
        return None
    b = base / norm
    u1 = _cross3(b, np.array([1.0, 0.0, 0.0] if abs(b[0]) < 0.9 else [0.0, 1.0, 0.0]))
    u1 /= np.linalg.norm(u1)
    u2 = _cross3(b, u1)
    ta = _plane_angles(T_a, sil_a, b, u1, u2)
    tb = _plane_angles(T_b, sil_b, b, u1, u2)
    ref = np.angle(np.exp(1j * ta).mean())  # unwrap both around view a's mean plane
    ta = np.angle(np.exp(1j * (ta - ref)))
    tb = np.angle(np.exp(1j * (tb - ref)))
    lim = np.radians(max_range_deg)
    if ta.max() - ta.min() > lim or tb.max() - tb.min() > lim:
        return None
    return ta, tb


def tangency_residuals(T_a: np.ndarray, sil_a: Silhouette, T_b: np.ndarray, sil_b: Silhouette,
                       max_range_deg: float = 150.0, softness: float = 0.0) -> np.ndarray:
    """[2] differences (radians, a minus b) of the lowest and the highest epipolar-plane angle touching
    each silhouette, under poses T_probe_camera of views a and b; NaN where not a tangency (cut by the
    image border, or the epipole inside a silhouette so that the range wraps). softness > 0 (radians,
    about a pixel's angle) takes smooth extremes, for optimisation."""
    out = np.full(2, np.nan)
    angles = _pair_angles(T_a, sil_a, T_b, sil_b, max_range_deg)
    if angles is None:
        return out
    ta, tb = angles
    for k, sign in enumerate((-1.0, 1.0)):
        ea, cut_a = _soft_extreme(ta, sil_a.cut, softness, sign)
        eb, cut_b = _soft_extreme(tb, sil_b.cut, softness, sign)
        if not (cut_a or cut_b):
            out[k] = ea - eb
    return out


def extreme_rays(T_a: np.ndarray, sil_a: Silhouette, T_b: np.ndarray, sil_b: Silhouette,
                 max_range_deg: float = 150.0) -> list[tuple[np.ndarray, np.ndarray]]:
    """For each extreme epipolar plane of a pair that is a tangency (not cut by the image border), the two outline
    rays that span it, as directions in the poses' frame (T_frame_camera). Where the rays meet is a frontier point:
    on the object's surface whatever its shape."""
    angles = _pair_angles(T_a, sil_a, T_b, sil_b, max_range_deg)
    if angles is None:
        return []
    ta, tb = angles
    out = []
    for pick in (np.argmin, np.argmax):
        ia, ib = int(pick(ta)), int(pick(tb))
        if not (sil_a.cut[ia] or sil_b.cut[ib]):
            out.append((T_a[:3, :3] @ sil_a.rays[ia], T_b[:3, :3] @ sil_b.rays[ib]))
    return out


def tangency_error_deg(T_a: np.ndarray, sil_a: Silhouette, T_b: np.ndarray, sil_b: Silhouette) -> float:
    """Largest valid extreme difference in degrees (0 when neither extreme is a tangency)."""
    r = tangency_residuals(T_a, sil_a, T_b, sil_b)
    r = r[np.isfinite(r)]
    return float(np.degrees(np.abs(r).max())) if len(r) else 0.0


def worst_tangency_deg(T: np.ndarray, sil: Silhouette | None, others) -> float:
    """Largest tangency_error_deg of a view (pose T, outline sil) against (T_other, sil_other) pairs;
    0 when there is nothing to compare (no outline on either side)."""
    if sil is None:
        return 0.0
    return max((tangency_error_deg(T_o, s_o, T, sil) for T_o, s_o in others if s_o is not None), default=0.0)
