"""Keyframe selection from a live stream: probe visible, image sharp, enough baseline to the last keyframe.

The paper takes 3-6 sparse views; from a stream we keep a frame as the next keyframe
when (1) the probe mask covers at least `min_mask_fraction` of the image, (2) the
image is not blurred (variance of the Laplacian inside the probe's box, against an
absolute floor and against the recent frames' median), and (3) its baseline to the
last keyframe is large enough: the median triangulation angle of ORB matches after
removing the relative rotation of the essential matrix (pure rotation gives ~0), unless the
frame is a still shot, stamped `still_gap_s` after the previous frame (no closer frame follows
it to wait for: an arm that stops for each shot). With `coverage_margin` set, once `max_keyframes` are kept, a
later frame that lies farther along the motion from every keyframe than the two closest keyframes lie from each other replaces one of those two
(`coverage_margin`), so that the keyframes spread over the whole motion instead of its first stretch. How far
along the motion a frame lies is the image motion travelled since the stream's start: the median angle between
matched rays of consecutive measured frames, summed (ORB matches between far-apart views are too few and too
wrong to compare them directly, and the rotation of an essential matrix between neighbouring frames is off by
several degrees on the bundled sweep).

Convention: images are uint8 RGB [H,W,3], masks bool [H,W], K pixels (OpenCV);
everything is measured at a working width of `work_width` pixels.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import cv2
import numpy as np

from poseprobe_ros.core.types import CameraIntrinsics


@dataclass
class KeyframeSelectionConfig:
    """Thresholds of stream keyframe selection (views mode only applies `min_mask_fraction`)."""

    max_keyframes: int = field(default=6, metadata={"param": True, "range": (1, None)})
    """Keyframes kept at most (the paper's sparse setting is 3-6 views)."""
    min_mask_fraction: float = field(default=0.005, metadata={"param": True, "range": (0.0, 1.0)})
    """Probe mask area / image area below which the probe counts as not visible."""
    min_sharpness: float = field(default=5.0, metadata={"param": True, "range": (0.0, None)})
    """Absolute floor on the variance of the Laplacian (grey levels^2) inside the probe's box."""
    relative_sharpness: float = field(default=0.5, metadata={"param": True, "range": (0.0, None)})
    """A frame sharper than this fraction of the recent frames' median is not blurred."""
    sharpness_window: int = 15
    """Recent frames whose median sharpness is the reference."""
    min_baseline_deg: float = field(default=15.0, metadata={"param": True, "range": (0.0, 180.0)})
    """Median triangulation angle (rotation removed) to the last keyframe for a new keyframe."""
    still_gap_s: float = field(default=0.5, metadata={"param": True, "range": (0.0, None)})
    """A frame stamped at least this long after the previous one is a still shot (an arm or a hand stopped to take
    it): it is kept without the baseline rule, since no closer frame follows; <= 0 turns this off."""
    min_matches: int = field(default=30, metadata={"param": True, "range": (0, None)})
    """Fewer verified matches than this to the last keyframe = overlap lost: accepted as a keyframe."""
    coverage_margin: float = field(default=0.0, metadata={"param": True, "range": (0.0, None)})
    """> 0: with max_keyframes kept, a frame farther along the motion (image motion travelled) from every keyframe
    than this x the two closest keyframes are from each other replaces one of those two (not the first keyframe),
    so stream keyframes cover the whole motion (1.5 was benchmarked). Off by default: on a generator sweep of a can
    the wider keyframes gave a view 9.6 deg off that the trust check passed (BENCHMARKS.md, "Stream keyframes that
    cover the motion")."""
    n_features: int = 1500
    """ORB features per image for the baseline measurement."""
    work_width: int = 640
    """Images wider than this are measured downscaled to this width."""


@dataclass
class Decision:
    """Whether a frame becomes a keyframe, why, and the measurements behind it."""

    accept: bool
    reason: str
    metrics: dict = field(default_factory=dict)
    _features: tuple | None = None
    replaces: object | None = None
    """The key (given to commit) of the keyframe this frame replaces; None: it is added."""


def is_still_shot(gap_s: float | None, config: KeyframeSelectionConfig) -> bool:
    """A frame `gap_s` seconds after the previous one is a still shot (`still_gap_s`); the first frame is not."""
    return config.still_gap_s > 0 and gap_s is not None and gap_s >= config.still_gap_s


def mask_fraction(mask: np.ndarray) -> float:
    """Fraction of pixels that are probe (mask True)."""
    return float(np.count_nonzero(mask)) / float(max(mask.size, 1))


def sharpness(grey: np.ndarray, mask: np.ndarray) -> float:
    """Variance of the Laplacian of `grey` [H,W] uint8 inside the bounding box of `mask` (whole image if empty)."""
    ys, xs = np.nonzero(mask)
    if ys.size:
        grey = grey[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1]
    if grey.shape[0] < 3 or grey.shape[1] < 3:
        return 0.0
    return float(cv2.Laplacian(grey, cv2.CV_64F, ksize=3).var())


def _working(rgb: np.ndarray, mask: np.ndarray, camera: CameraIntrinsics, width: int):
    scale = min(1.0, width / float(rgb.shape[1]))
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    K = np.asarray(camera.K, dtype=np.float64).copy()
    if scale < 1.0:
        size = (max(1, round(rgb.shape[1] * scale)), max(1, round(rgb.shape[0] * scale)))
        grey = cv2.resize(grey, size, interpolation=cv2.INTER_AREA)
        mask = cv2.resize(mask.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0
        K[:2] *= scale
    return grey, mask, K


def baseline_deg(K_a: np.ndarray, uv_a: np.ndarray, K_b: np.ndarray, uv_b: np.ndarray) -> tuple[float, int]:
    """Median triangulation angle (degrees) of matches uv_a[i] <-> uv_b[i] after removing the relative rotation.

    Args:
        K_a, K_b: [3,3] intrinsics of the two images. uv_a, uv_b: [N,2] pixel coordinates.
    Returns:
        (median angle over essential-matrix inliers, number of inliers); (0.0, 0) when degenerate.
    """
    if len(uv_a) < 8:
        return 0.0, 0
    xa = cv2.undistortPoints(uv_a.reshape(-1, 1, 2).astype(np.float64), K_a, None).reshape(-1, 2)  # [N,2]
    xb = cv2.undistortPoints(uv_b.reshape(-1, 1, 2).astype(np.float64), K_b, None).reshape(-1, 2)  # [N,2]
    focal = 0.5 * (K_a[0, 0] + K_a[1, 1])
    raw = _median_angle_deg(np.c_[xa, np.ones(len(xa))], np.c_[xb, np.ones(len(xb))])
    if raw * np.pi / 180.0 * focal < 1.0:
        return raw, len(xa)  # (almost) no image motion: the essential matrix is undefined, baseline ~0
    E, inl = cv2.findEssentialMat(xa, xb, np.eye(3), method=cv2.RANSAC, prob=0.999, threshold=1.0 / focal)
    if E is None or E.shape != (3, 3):
        return raw, 0
    _, R_b_a, _, inl = cv2.recoverPose(E, xa, xb, np.eye(3), mask=inl)
    keep = inl.ravel() > 0
    if keep.sum() < 8:
        return 0.0, int(keep.sum())
    rays_a = np.c_[xa[keep], np.ones(keep.sum())]  # [M,3]
    rays_b = np.c_[xb[keep], np.ones(keep.sum())]  # [M,3]
    rays_a = (R_b_a @ rays_a.T).T  # rotate a's rays into b: what remains is parallax from translation
    return _median_angle_deg(rays_a, rays_b), int(keep.sum())


def _apart_deg(a: tuple, b: tuple) -> float | None:
    """How far apart along the motion two tracked frames lie (deg of image motion); None on different stretches."""
    (travelled_a, stretch_a), (travelled_b, stretch_b) = a, b
    return abs(travelled_a - travelled_b) if stretch_a == stretch_b else None


def _median_angle_deg(rays_a: np.ndarray, rays_b: np.ndarray) -> float:
    """Median angle (degrees) between corresponding rays [N,3]."""
    cos = np.sum(rays_a * rays_b, axis=1) / (np.linalg.norm(rays_a, axis=1) * np.linalg.norm(rays_b, axis=1))
    return float(np.degrees(np.median(np.arccos(np.clip(cos, -1.0, 1.0)))))


class KeyframeSelector:
    """Decides, frame by frame, which stream frames become keyframes (state: the last keyframe's features and where
    along the motion every keyframe lies)."""

    def __init__(self, config: KeyframeSelectionConfig | None = None) -> None:
        self.config = config or KeyframeSelectionConfig()
        self._orb = cv2.ORB_create(nfeatures=self.config.n_features)
        self._matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        self._recent: deque[float] = deque(maxlen=self.config.sharpness_window)
        self._last: tuple | None = None  # the last keyframe's features (keypoints uv [N,2], descriptors, K)
        self._previous: tuple | None = None  # (features, along) of the last frame measured
        self._stretches = 0
        self._kept: dict = {}  # key -> (motion travelled deg, stretch) of every committed keyframe

    def reset(self) -> None:
        self._recent.clear()
        self._last = self._previous = None
        self._kept.clear()

    def consider(self, rgb: np.ndarray, mask: np.ndarray, camera: CameraIntrinsics, force: bool = False,
                 gap_s: float | None = None, full: bool = False) -> Decision:
        """Measure a frame and decide; call `commit` with the decision once the keyframe is really added.

        `gap_s`: seconds since the previous frame's stamp (None for the first); see `still_gap_s`.
        `full`: max_keyframes are kept: the frame is only accepted to replace one (`coverage_margin`).
        """
        cfg = self.config
        frac = mask_fraction(mask)
        grey, small_mask, K = _working(rgb, mask, camera, cfg.work_width)
        sharp = sharpness(grey, small_mask)
        reference = float(np.median(self._recent)) if self._recent else 0.0
        self._recent.append(sharp)
        metrics = {"mask_fraction": frac, "sharpness": sharp, "sharpness_reference": reference}
        features = self._features(grey, K)
        along = self._track(features)
        if force and not full:
            return Decision(True, "forced (~/add_keyframe)", metrics, (features, along))
        if frac < cfg.min_mask_fraction:
            return Decision(False, f"probe not visible (mask {frac:.4f} < {cfg.min_mask_fraction:g} of the image)", metrics)
        floor = max(cfg.min_sharpness, cfg.relative_sharpness * reference)
        if sharp < floor:
            return Decision(False, f"blurred (Laplacian variance {sharp:.1f} < {floor:.1f})", metrics)
        if full:
            if cfg.coverage_margin <= 0:
                return Decision(False, "keyframes full (coverage_margin 0: no replacement)", metrics)
            return self._replacement(features, along, metrics)
        if self._last is None:
            return Decision(True, "first keyframe", metrics, (features, along))
        angle, n = self._baseline(self._last, features)
        metrics.update(baseline_deg=angle, matches=n)
        if n < cfg.min_matches:
            return Decision(True, f"overlap lost ({n} matches < {cfg.min_matches}): new keyframe", metrics,
                            (features, along))
        if angle < cfg.min_baseline_deg:
            if is_still_shot(gap_s, cfg):
                return Decision(True, f"still shot ({gap_s:.1f} s after the previous frame; baseline {angle:.1f} deg)",
                                metrics, (features, along))
            return Decision(False, f"baseline {angle:.1f} deg < {cfg.min_baseline_deg:g} deg", metrics)
        return Decision(True, f"baseline {angle:.1f} deg over {n} matches", metrics, (features, along))

    def commit(self, decision: Decision, key: object = None) -> None:
        """The decided frame is now keyframe `key`: baselines are measured against it from here on; the keyframe it
        replaces (decision.replaces) is forgotten."""
        if decision._features is None:
            return
        if decision.replaces is not None:
            self._kept.pop(decision.replaces, None)
        features, along = decision._features
        self._kept[len(self._kept) if key is None else key] = along
        self._last = features

    def _track(self, features: tuple) -> tuple[float, int]:
        """(image motion travelled since the stretch began, deg; stretch): the previous measured frame's plus the
        motion between the two; a frame too different from the previous one to match starts a new stretch."""
        step = None if self._previous is None else self._motion_deg(self._previous[0], features)
        if step is None:
            self._stretches += 1
            along = (0.0, self._stretches)
        else:
            travelled, stretch = self._previous[1]
            along = (travelled + step, stretch)
        self._previous = (features, along)
        return along

    def _replacement(self, features: tuple, along: tuple, metrics: dict) -> Decision:
        """With the keyframes full: replace one of the closest two keyframes by this frame when it lies farther along
        the motion from every keyframe than those two from each other (by coverage_margin); never the first one."""
        cfg = self.config
        keys = list(self._kept)
        if len(keys) < 3:
            return Decision(False, "keyframes full", metrics)
        apart = {k: _apart_deg(along, self._kept[k]) for k in keys}
        if any(t is None for t in apart.values()):
            return Decision(False, "keyframes full; the stream lost track of the motion since some keyframe (too few "
                            "matches between consecutive frames): no replacement", metrics)
        spacing = {(a, b): _apart_deg(self._kept[a], self._kept[b]) for n, a in enumerate(keys) for b in keys[n + 1:]}
        if any(t is None for t in spacing.values()):
            return Decision(False, "keyframes full; keyframes on separate stretches of the stream: no replacement",
                            metrics)
        nearest = min(apart.values())
        pair, closest = min(spacing.items(), key=lambda item: item[1])
        metrics.update(apart_deg=apart, nearest_keyframe_deg=nearest, closest_keyframes_deg=closest)
        if nearest <= cfg.coverage_margin * closest:
            return Decision(False, f"keyframes full; {nearest:.1f} deg of image motion from the nearest keyframe: "
                            f"no more coverage (<= {cfg.coverage_margin:g} x {closest:.1f} deg between the closest "
                            f"two)", metrics)
        # of the closest two, drop the one (never the first keyframe) whose other neighbour is nearer: it adds less
        candidates = [k for k in pair if k != keys[0]]
        others = {k: min(t for p, t in spacing.items() if k in p and p != pair) for k in candidates}
        drop = min(candidates, key=lambda k: (others[k], -keys.index(k)))
        return Decision(True, f"replaces keyframe {drop}: {nearest:.1f} deg of image motion from every keyframe, "
                        f"the closest two {closest:.1f} deg apart", metrics, (features, along), replaces=drop)

    def _motion_deg(self, a: tuple, b: tuple) -> float | None:
        """Median angle (deg) between the rays of two frames' matched features, rotation included: how far the image
        moved; None with fewer than min_matches ratio-test matches."""
        uv_a, desc_a, K_a = a
        uv_b, desc_b, K_b = b
        if desc_a is None or desc_b is None or len(desc_a) < 2 or len(desc_b) < 2:
            return None
        pairs = self._matcher.knnMatch(desc_a, desc_b, k=2)
        good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < 0.8 * p[1].distance]
        if len(good) < max(self.config.min_matches, 8):
            return None
        xa = cv2.undistortPoints(uv_a[[m.queryIdx for m in good]].reshape(-1, 1, 2), K_a, None).reshape(-1, 2)
        xb = cv2.undistortPoints(uv_b[[m.trainIdx for m in good]].reshape(-1, 1, 2), K_b, None).reshape(-1, 2)
        return _median_angle_deg(np.c_[xa, np.ones(len(xa))], np.c_[xb, np.ones(len(xb))])

    def _features(self, grey: np.ndarray, K: np.ndarray) -> tuple:
        """What a frame's baselines are measured from: ORB keypoints [N,2], their descriptors and K."""
        kps, desc = self._orb.detectAndCompute(grey, None)
        return np.array([kp.pt for kp in kps], dtype=np.float64).reshape(-1, 2), desc, K

    def _baseline(self, last: tuple, features: tuple) -> tuple[float, int]:
        """(baseline_deg, ratio-test matches) between two frames' features."""
        uv_b, desc_b, K_b = features
        uv_a, desc_a, K_a = last
        if desc_a is None or desc_b is None or len(desc_a) < 2 or len(desc_b) < 2:
            return 0.0, 0
        pairs = self._matcher.knnMatch(desc_a, desc_b, k=2)
        good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < 0.8 * p[1].distance]
        if len(good) < 8:
            return 0.0, len(good)
        ia = np.array([m.queryIdx for m in good])
        ib = np.array([m.trainIdx for m in good])
        angle, _ = baseline_deg(K_a, uv_a[ia], K_b, uv_b[ib])
        return angle, len(good)  # overlap = ratio-test matches (the essential inliers can be few when degenerate)
