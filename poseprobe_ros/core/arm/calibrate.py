"""The arm cell's calibration: closed-form start, checks against the arm, then one joint refinement.

Every fitted keyframe's camera is T_base_camera_i = A_i exp(d_i) X (A_i the flange pose, d_i a small
correction with a prior at the arm's stated accuracy); the probe frame is Z with s metres per unit.
The residuals are the pose chain's own: the probe matches' two-way reprojection (pixels) and the
silhouettes' epipolar tangency, plus a weak prior tying the probe frame to the vision poses (the
only evidence of where the probe is). 13 + 6n unknowns; scipy least_squares. The matches, tangencies and vision
priors are robust (Huber); the arm's prior is not: a camera leaves its flange pose only as far as the arm's stated
accuracy allows, however much wrong vision pulls.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from ..init.geometric_refine import PairMatches
from ..init.silhouette import Silhouette
from ..optim.block_jacobian import chained_jacobian, increment_of, parameter_steps, se3_exp_np
from ..optim.bundle_adjust import so3_log_np, tangency_px, two_view_residuals
from ..init.visual_hull import HullView
from .hand_eye import HandEyeStart, closed_form, motion_problem, scaled
from .probe_centre import probe_centre


@dataclass
class ArmCalibrationConfig:
    """Noise levels and refusal thresholds of the arm cell."""

    arm_rot_sigma_deg: float = field(default=0.05, metadata={"param": True, "above": 0.0})
    """The arm's stated rotation accuracy (forward kinematics), prior of the per-view corrections."""
    arm_trans_sigma_mm: float = field(default=0.5, metadata={"param": True, "above": 0.0})
    """The arm's stated translation accuracy."""
    vision_rot_sigma_deg: float = 1.0
    """How far a vision pose's rotation may be off; only places the probe frame (Z, s)."""
    vision_trans_sigma: float = 0.02
    """The same for translation, as a fraction of the camera-probe distance."""
    disagree_rot_deg: float = 3.0
    """A vision pose further than this from the arm's (after the closed form) is flagged and left out."""
    disagree_trans_frac: float = 0.08
    """The same for the camera centre, as a fraction of the camera-probe distance."""
    max_sigma_mm: float = 10.0
    """Refused when the data leave the hand-eye's translation this uncertain (1 sigma, from the refinement's
    Jacobian): keyframes all at one distance from the probe cannot tell the scale from the camera's offset."""
    max_sigma_scale: float = 0.03
    """The same for the scale (relative); not checked when the probe size is given."""
    max_arm_correction_sigma: float = 8.0
    """Refused when a camera has to leave its flange pose by more than this many of the arm's sigmas to fit the
    matches. On the bundled and development arm bags calibrations stayed within 1.5 sigma (a synthetic cell with
    5 % wrong matches: 3, with 10 %: up to 9); a toy whose vision poses were 1-4 deg off needed 13-15 and gave X
    14 deg wrong (BENCHMARKS.md, "Arm cell")."""
    max_median_reprojection_px: float = 1.0
    """Refused when, with the cameras on the arm, the median match is this far off (pixels, both views): the arm's
    motion and vision disagree. The same bags: 0.14-0.18 px where the calibration held, 2.5 px on that toy. The
    median, not the rms: a few wrong matches must not refuse a good calibration."""
    min_views: int = 3
    min_rotation_deg: float = 10.0
    """The largest flange rotation between keyframes must reach this."""
    min_axis_spread_deg: float = 10.0
    """Two flange rotation axes must be this far apart."""
    scale_sigma: float = 0.02
    """Prior on log s when the probe size is given (the cuboid's own error)."""
    scene_weight: float = 1.0
    """Weight of the full-image (table, background) matches beside the probe's: they break the probe faces'
    planar ambiguity of the relative rotations."""
    max_residual_matches: int = 1500
    """Matches kept in all (the most confident of each pair, shared out evenly): the cost of the numeric Jacobian
    grows with them, the hand-eye's 13 unknowns need far fewer."""
    huber_px: float = 1.5
    """Residuals (in units of their sigma) beyond this count linearly, not squared; not the arm's prior."""
    silhouette_weight: float = 1.0
    max_nfev: int = 60
    frontier_tolerance_mm: float = 3.0
    """How far a frontier point may lie from the support plane or the probe's top and still count as on it (the
    spread on the development arm bags, cameras from the calibration: 1-5 mm)."""


@dataclass
class ArmView:
    """One keyframe as the arm cell sees it."""

    stamp: str
    T_base_flange: np.ndarray | None
    arm_note: str
    """'exact', 'interpolated', or why the arm gave no pose."""
    T_probe_camera: np.ndarray | None
    """The vision pose (reported or held back), None when vision refused the view."""
    vision_note: str
    K: np.ndarray
    silhouette: Silhouette | None = None
    mask: np.ndarray | None = None
    """The undistorted probe mask (the visual hull's input)."""


@dataclass
class ArmCalibration:
    """The arm cell's answer, or its refusal (ok False, reason says why and what would fix it)."""

    ok: bool
    reason: str
    base_frame: str = ""
    X: np.ndarray | None = None
    Z: np.ndarray | None = None
    """T_base_probe_frame: the pose chain's probe frame (poses_tum.txt, probe_mesh.ply) in the base frame."""
    T_base_probe: np.ndarray | None = None
    """Z's axes, origin moved to the probe's centre from the visual hull (Z when the hull is empty)."""
    centre_from: str = ""
    scale: float = float("nan")
    T_base_camera: dict[int, np.ndarray] = field(default_factory=dict)
    source: dict[int, str] = field(default_factory=dict)
    """Per keyframe: 'arm+vision', or 'arm only: ...' with the reason vision was not used."""
    n_views: int = 0
    residual_rot_deg: float = float("nan")
    residual_trans_mm: float = float("nan")
    reprojection_px: float = float("nan")
    sigma_rot_deg: float = float("nan")
    """1-sigma uncertainty of X's rotation (worst axis) from the refinement's Jacobian."""
    sigma_trans_mm: float = float("nan")
    sigma_scale: float = float("nan")
    start: HandEyeStart | None = None
    wall_s: float = 0.0
    """Seconds the calibration took (set by the caller that timed it)."""

    def hand_eye_json(self) -> dict:
        """hand_eye.json of CONTRACT.md section 3."""
        return {"base_frame": self.base_frame, "T_flange_camera": self.X.tolist(),
                "T_base_probe": self.T_base_probe.tolist(), "T_base_probe_frame": self.Z.tolist(),
                "probe_centre_from": self.centre_from, "scale_m_per_unit": self.scale, "n_views": self.n_views,
                "residual_rot_deg": self.residual_rot_deg, "residual_trans_mm": self.residual_trans_mm,
                "reprojection_px": self.reprojection_px, "sigma_rot_deg": self.sigma_rot_deg,
                "sigma_trans_mm": self.sigma_trans_mm, "sigma_scale": self.sigma_scale,
                "views": {v: s for v, s in sorted(self.source.items())}}


def _disagreement(start: HandEyeStart, A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    """(rotation deg, centre offset / distance) between vision's pose and the arm's prediction of it."""
    predicted = scaled(np.linalg.inv(start.Z) @ A @ start.X, 1.0 / start.scale)
    rot = np.degrees(np.linalg.norm(Rotation.from_matrix(predicted[:3, :3].T @ B[:3, :3]).as_rotvec()))
    return float(rot), float(np.linalg.norm(predicted[:3, 3] - B[:3, 3]) / max(np.linalg.norm(B[:3, 3]), 1e-9))


def _consistent_subset(views: list[ArmView], fit: list[int], cfg: ArmCalibrationConfig, scale: float | None,
                       source: dict[int, str]) -> tuple[list[int], HandEyeStart | None, str]:
    """Drop, worst first, vision poses that disagree with the arm; (kept views, start, refusal reason)."""
    while True:
        why = motion_problem([views[k].T_base_flange for k in fit], cfg.min_views, cfg.min_rotation_deg,
                             cfg.min_axis_spread_deg)
        if why:
            return fit, None, why
        start = closed_form([views[k].T_base_flange for k in fit], [views[k].T_probe_camera for k in fit], scale)
        gaps = {k: _disagreement(start, views[k].T_base_flange, views[k].T_probe_camera) for k in fit}
        worst = max(fit, key=lambda k: max(gaps[k][0] / cfg.disagree_rot_deg, gaps[k][1] / cfg.disagree_trans_frac))
        rot, frac = gaps[worst]
        if rot <= cfg.disagree_rot_deg and frac <= cfg.disagree_trans_frac:
            return fit, start, ""
        source[worst] = (f"arm only: vision pose disagrees with the arm by {rot:.1f} deg, {100 * frac:.0f} % of the "
                         f"distance (flagged, not used)")
        fit = [k for k in fit if k != worst]


class _Problem:
    """Parameters: xi_X (6), xi_Z (6), log s (1), d_i (6 per fitted view).

    The residuals are blocks over the views' probe-frame poses P_k (matches and tangencies of a pair, the vision
    prior of a view) followed by the arm and scale priors, which are linear in the parameters. The Jacobian
    chains each block's finite differences in its own views' poses (block_jacobian.py: a pair's from one of its
    poses) with the poses' in the parameters, instead of one full evaluation per parameter."""

    def __init__(self, views, fit, start, pairs, scene_pairs, cfg, scale_prior):
        self.views, self.fit, self.start, self.cfg, self.scale_prior = views, fit, start, cfg, scale_prior
        col = {k: 13 + 6 * n for n, k in enumerate(fit)}
        self.col = col
        self.n_params = 13 + 6 * len(fit)
        weighted = [(p, w) for p, w in [(p, 1.0) for p in pairs] + [(p, cfg.scene_weight) for p in scene_pairs]
                    if p.i in col and p.j in col and len(p.uv_i)]
        cap = max(30, cfg.max_residual_matches // max(len(weighted), 1))
        self.pairs = [(q, w * np.sqrt(np.clip(q.confidence, 1e-3, None))) for q, w in
                      ((_most_confident(p, cap), w) for p, w in weighted)]
        with_sil = [k for k in fit if views[k].silhouette is not None] if cfg.silhouette_weight > 0 else []
        self.sil_pairs = [(a, b) for n, a in enumerate(with_sil) for b in with_sil[n + 1:]]
        self.arm_w = np.r_[np.full(3, 1.0 / np.radians(cfg.arm_rot_sigma_deg)),
                           np.full(3, 1000.0 / cfg.arm_trans_sigma_mm)]
        robust = [((p.i, p.j), partial(self._distance, p, w), True) for p, w in self.pairs]
        robust += [((a, b), partial(self._tangency, a, b), True) for a, b in self.sil_pairs]
        robust += [((k,), partial(self._vision_prior, k), False) for k in fit]
        self.blocks = [(vs, partial(self._robustly, fn), relative) for vs, fn, relative in robust]
        """(views, residual function, whether it sees only the views' relative pose)"""
        self._prior_jac = self._linear_prior_jacobian()
        self._last = None

    def unpack(self, x):
        X = self.start.X @ se3_exp_np(x[0:6])
        Z = self.start.Z @ se3_exp_np(x[6:12])
        s = self.start.scale * float(np.exp(x[12]))
        base = {k: self.views[k].T_base_flange @ se3_exp_np(x[c:c + 6]) @ X for k, c in self.col.items()}
        return X, Z, s, base

    def probe_poses(self, Z, s, base) -> dict[int, np.ndarray]:
        Zi = np.linalg.inv(Z)
        return {k: scaled(Zi @ T, 1.0 / s) for k, T in base.items()}

    def poses_at(self, x) -> dict[int, np.ndarray]:
        _, Z, s, base = self.unpack(x)
        return self.probe_poses(Z, s, base)

    def residuals(self, x):
        P = self.poses_at(x)
        parts = [fn(P) for _, fn, _ in self.blocks]
        self._last = (x.copy(), P, parts)  # the solver asks for the Jacobian where it last evaluated
        return np.concatenate(parts + [self._linear_priors(x)])

    def jacobian(self, x):
        if self._last is None or not np.array_equal(self._last[0], x):
            self.residuals(x)
        _, P, r0 = self._last
        dP = {k: (0, D) for k, D in self._pose_jacobians(x, P).items()}
        return np.vstack([chained_jacobian(self.blocks, P, r0, dP, self.n_params), self._prior_jac])

    def _pose_jacobians(self, x, P) -> dict[int, np.ndarray]:
        """d(P_k's right se(3) increment) / dx, [6, n_params] per view, by forward differences of the poses; each
        step recomputes only the factor of P_k = Z^-1 A_k exp(d_k) X / s that it moves."""
        X, Z, s, base = self.unpack(x)
        Zi = np.linalg.inv(Z)
        arm = {k: self.views[k].T_base_flange @ se3_exp_np(x[c:c + 6]) for k, c in self.col.items()}
        out = {k: np.zeros((6, self.n_params)) for k in self.fit}
        h = parameter_steps(x)
        for c in range(self.n_params):
            x1 = x.copy()
            x1[c] += h[c]
            if c < 6:
                X1 = self.start.X @ se3_exp_np(x1[0:6])
                moved = {k: scaled(Zi @ (arm[k] @ X1), 1.0 / s) for k in self.fit}
            elif c < 12:
                Zi1 = np.linalg.inv(self.start.Z @ se3_exp_np(x1[6:12]))
                moved = {k: scaled(Zi1 @ base[k], 1.0 / s) for k in self.fit}
            elif c == 12:
                s1 = self.start.scale * float(np.exp(x1[12]))
                moved = {k: scaled(Zi @ base[k], 1.0 / s1) for k in self.fit}
            else:
                k = self.fit[(c - 13) // 6]
                c0 = self.col[k]
                moved = {k: scaled(Zi @ (self.views[k].T_base_flange @ se3_exp_np(x1[c0:c0 + 6]) @ X), 1.0 / s)}
            for k, P1 in moved.items():
                out[k][:, c] = increment_of(P[k], P1) / (x1[c] - x[c])
        return out

    def _linear_priors(self, x):
        out = [self.arm_w * x[c:c + 6] for c in self.col.values()]
        if self.scale_prior is not None:
            s = self.start.scale * float(np.exp(x[12]))
            out.append(np.array([np.log(s / self.scale_prior) / self.cfg.scale_sigma]))
        return np.concatenate(out) if out else np.zeros(0)

    def _linear_prior_jacobian(self):
        J = np.zeros((6 * len(self.col) + (self.scale_prior is not None), self.n_params))
        for n, c in enumerate(self.col.values()):
            J[6 * n:6 * n + 6, c:c + 6] = np.diag(self.arm_w)
        if self.scale_prior is not None:
            J[-1, 12] = 1.0 / self.cfg.scale_sigma
        return J

    def _robustly(self, block, P: dict[int, np.ndarray]) -> np.ndarray:
        return _robust(block(P), self.cfg.huber_px)

    def _distance(self, p: PairMatches, w: np.ndarray, P: dict[int, np.ndarray]) -> np.ndarray:
        return two_view_residuals(P[p.i], self.views[p.i].K, p.uv_i, P[p.j], self.views[p.j].K, p.uv_j, w)

    def _tangency(self, a: int, b: int, P: dict[int, np.ndarray]) -> np.ndarray:
        va, vb = self.views[a], self.views[b]
        return tangency_px(P[a], va.K, va.silhouette, P[b], vb.K, vb.silhouette, self.cfg.silhouette_weight)

    def _vision_prior(self, k: int, P: dict[int, np.ndarray]) -> np.ndarray:
        B = self.views[k].T_probe_camera
        rot = so3_log_np(B[:3, :3].T @ P[k][:3, :3]) / np.radians(self.cfg.vision_rot_sigma_deg)
        dist = max(np.linalg.norm(B[:3, 3]), 1e-9)
        return np.r_[rot, (P[k][:3, 3] - B[:3, 3]) / (self.cfg.vision_trans_sigma * dist)]


def _most_confident(pair: PairMatches, n: int) -> PairMatches:
    """The pair's n most confident matches (all of them when it has fewer)."""
    if len(pair.uv_i) <= n:
        return pair
    keep = np.sort(np.argsort(-pair.confidence, kind="stable")[:n])
    return PairMatches(pair.i, pair.j, pair.uv_i[keep], pair.uv_j[keep], pair.confidence[keep])


def _pose_gap(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(rotation deg, translation distance) between two poses."""
    rot = np.degrees(np.linalg.norm(Rotation.from_matrix(T_a[:3, :3].T @ T_b[:3, :3]).as_rotvec()))
    return float(rot), float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))


def calibrate_arm_cell(views: list[ArmView], pairs: list[PairMatches], base_frame: str,
                       config: ArmCalibrationConfig | None = None, metric_probe: bool = False,
                       scene_pairs: list[PairMatches] | None = None,
                       previous: ArmCalibration | None = None) -> ArmCalibration:
    """X, Z, s and every keyframe's T_base_camera from the keyframes' flange and vision poses and the probe matches.

    Args:
        views: the keyframes, indexed as the pairs' i and j.
        pairs: the pose chain's probe matches between views (undistorted pixels).
        scene_pairs: its full-image matches between views, where computed.
        metric_probe: the vision poses are in metres already (probe_size given): s starts at 1 with a prior.
        previous: the latest calibration of this cell; the refinement starts from its X, Z and s where they fit the
            current data better than the closed form does (after a new keyframe or refinement they are near).
    """
    cfg = config or ArmCalibrationConfig()
    source: dict[int, str] = {}
    for k, v in enumerate(views):
        if v.T_base_flange is None:
            source[k] = f"no pose: {v.arm_note}"
        elif v.T_probe_camera is None:
            source[k] = f"arm only: vision refused ({v.vision_note})"
    fit = [k for k, v in enumerate(views) if v.T_base_flange is not None and v.T_probe_camera is not None]
    fit, start, why = _consistent_subset(views, fit, cfg, 1.0 if metric_probe else None, source)
    if start is None:
        return ArmCalibration(False, why, base_frame, source=source, n_views=len(fit))
    problem = _refinement(views, fit, start, pairs, scene_pairs or [], cfg, 1.0 if metric_probe else None, previous)
    sol = least_squares(problem.residuals, np.zeros(problem.n_params), jac=problem.jacobian, x_scale="jac",
                        method="trf", max_nfev=cfg.max_nfev)
    X, Z, s, base = problem.unpack(sol.x)
    P = problem.probe_poses(Z, s, base)
    px = [two_view_residuals(P[p.i], views[p.i].K, p.uv_i, P[p.j], views[p.j].K, p.uv_j, np.ones(len(p.uv_i)))
          for p, _ in problem.pairs]
    reproj = float(np.sqrt(np.mean(np.concatenate(px) ** 2))) if px else float("nan")
    per_match = np.concatenate([np.linalg.norm(r.reshape(-1, 2), axis=1) for r in px]) if px else np.zeros(0)
    why = _fit_contradicts_arm(problem, sol.x, float(np.median(per_match)) if len(per_match) else 0.0)
    if why:
        return ArmCalibration(False, why, base_frame, source=source, n_views=len(fit), start=start,
                              reprojection_px=reproj)
    sigma = _uncertainty(sol.jac, X)
    why = _underdetermined(sigma, cfg, metric_probe)
    if why:
        return ArmCalibration(False, why, base_frame, source=source, n_views=len(fit), start=start)
    for k, v in enumerate(views):
        if k not in base and v.T_base_flange is not None:
            base[k] = v.T_base_flange @ X
        source.setdefault(k, "arm+vision")
    gaps = [_pose_gap(Z @ scaled(views[k].T_probe_camera, s), base[k]) for k in fit]
    T_base_probe, centre_from = _centred_probe(views, base, Z, s, cfg)
    return ArmCalibration(True, f"calibrated from {len(fit)} views", base_frame, X, Z, T_base_probe, centre_from,
                          s, base, source, len(fit), float(np.sqrt(np.mean([g[0] ** 2 for g in gaps]))),
                          float(1000.0 * np.sqrt(np.mean([g[1] ** 2 for g in gaps]))), reproj, *sigma, start)


def _refinement(views, fit, start, pairs, scene_pairs, cfg, scale_prior, previous) -> _Problem:
    """The joint problem around the closed-form start, or around the previous answer where its cost is lower."""
    problem = _Problem(views, fit, start, pairs, scene_pairs, cfg, scale_prior)
    if previous is None or not previous.ok or previous.X is None:
        return problem
    warm = _Problem(views, fit, HandEyeStart(previous.X, previous.Z, previous.scale), pairs, scene_pairs, cfg,
                    scale_prior)
    x0 = np.zeros(problem.n_params)
    return warm if np.sum(warm.residuals(x0) ** 2) < np.sum(problem.residuals(x0) ** 2) else problem


def _robust(r: np.ndarray, f: float) -> np.ndarray:
    """Residuals whose squares are twice Huber's cost at scale f (r itself within f): the robust loss applied to
    chosen blocks only, since scipy's `loss` would soften the arm's prior too."""
    a = np.abs(r)
    return np.where(a <= f, r, np.sign(r) * np.sqrt(np.maximum(2.0 * f * a - f * f, 0.0)))


def _fit_contradicts_arm(problem: _Problem, x: np.ndarray, median_px: float) -> str:
    """Why the fit cannot be trusted ('' when it can): the cameras had to leave their flange poses beyond the arm's
    stated accuracy, or, on the arm, they leave the matches far off. Either way the images and the arm disagree."""
    cfg = problem.cfg
    d = x[13:].reshape(-1, 6)
    rot = np.degrees(np.linalg.norm(d[:, :3], axis=1))
    mm = 1000.0 * np.linalg.norm(d[:, 3:], axis=1)
    worst = float(max(np.max(rot) / cfg.arm_rot_sigma_deg, np.max(mm) / cfg.arm_trans_sigma_mm)) if len(d) else 0.0
    if worst > cfg.max_arm_correction_sigma:
        return (f"the images and the arm's poses disagree: to fit the matches the cameras had to leave their flange "
                f"poses by up to {np.max(rot):.2f} deg / {np.max(mm):.1f} mm (the arm's stated accuracy: "
                f"{cfg.arm_rot_sigma_deg:g} deg / {cfg.arm_trans_sigma_mm:g} mm); check the flange stamps, that the "
                f"probe did not move, and the views' confidence")
    if median_px > cfg.max_median_reprojection_px:
        return (f"the arm's motion and vision disagree: with the cameras on the arm the median match is "
                f"{median_px:.1f} px off (> {cfg.max_median_reprojection_px:g}), so some vision pose is wrong; add "
                f"keyframes with more probe texture in view, or check the views' confidence")
    return ""


def _uncertainty(jac, X: np.ndarray) -> tuple[float, float, float]:
    """1-sigma (X rotation deg, X translation mm, relative scale), worst axis, from the Jacobian at the solution
    (the residuals are in units of their own sigma: pixels at about 1 px, priors at their stated accuracy)."""
    J = jac.toarray() if hasattr(jac, "toarray") else np.asarray(jac)
    cov = np.linalg.pinv(J.T @ J)
    # xi_X is applied on the right: its translation part is in the camera frame, its length is the same in metres
    rot = float(np.degrees(np.sqrt(np.max(np.linalg.eigvalsh(cov[0:3, 0:3])))))
    trans = float(1000.0 * np.sqrt(np.max(np.linalg.eigvalsh(cov[3:6, 3:6]))))
    return rot, trans, float(np.sqrt(cov[12, 12]))


def _underdetermined(sigma: tuple[float, float, float], cfg: ArmCalibrationConfig, metric_probe: bool) -> str:
    """Why the keyframes do not determine the hand-eye well enough ('' when they do), with the fix."""
    rot, trans, scale = sigma
    if trans > cfg.max_sigma_mm or (not metric_probe and scale > cfg.max_sigma_scale):
        return (f"the keyframes leave the hand-eye undetermined (+-{trans:.0f} mm, scale +-{100 * scale:.1f} %): "
                f"seen from about one distance, the scale and the camera's offset along its axis trade off; vary the "
                f"distance to the probe between keyframes (e.g. 0.3 and 0.6 m) or give probe_size")
    return ""


def _centred_probe(views: list[ArmView], base: dict[int, np.ndarray], Z: np.ndarray, s: float,
                   cfg: ArmCalibrationConfig) -> tuple[np.ndarray, str]:
    """T_base_probe with Z's axes and its origin at the probe's centre from its silhouettes (probe_centre.py), else
    Z itself."""
    posed = {k: T for k, T in sorted(base.items()) if views[k].mask is not None}
    hull = [HullView(T, views[k].K, views[k].mask) for k, T in posed.items()]
    out = Z.copy()
    if len(hull) < 2:
        return out, "probe frame (fewer than two masks)"
    centre, how = probe_centre(hull, {k: views[k].silhouette for k in posed}, posed, Z[:3, 3], 2.0 * s,
                               1e-3 * cfg.frontier_tolerance_mm)
    if centre is not None:
        out[:3, 3] = centre
    return out, how
