"""Keyframe selection from a live stream: probe visible, image sharp, enough baseline to the last keyframe.

The paper takes 3-6 sparse views; from a stream we keep a frame as the next keyframe
when (1) the probe mask covers at least `min_mask_fraction` of the image, (2) the
image is not blurred (variance of the Laplacian inside the probe's box, against an
absolute floor and against the recent frames' median), and (3) its baseline to the
last keyframe is large enough: the median triangulation angle of ORB matches after
removing the relative rotation of the essential matrix (pure rotation gives ~0), unless the
frame is a still shot, stamped `still_gap_s` after the previous frame (no closer frame follows
it to wait for: an arm that stops for each shot).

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


def _median_angle_deg(rays_a: np.ndarray, rays_b: np.ndarray) -> float:
    """Median angle (degrees) between corresponding rays [N,3]."""
    cos = np.sum(rays_a * rays_b, axis=1) / (np.linalg.norm(rays_a, axis=1) * np.linalg.norm(rays_b, axis=1))
    return float(np.degrees(np.median(np.arccos(np.clip(cos, -1.0, 1.0)))))


class KeyframeSelector:
    """Decides, frame by frame, which stream frames become keyframes (state: the last keyframe's features)."""

    def __init__(self, config: KeyframeSelectionConfig | None = None) -> None:
        self.config = config or KeyframeSelectionConfig()
        self._orb = cv2.ORB_create(nfeatures=self.config.n_features)
        self._matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        self._recent: deque[float] = deque(maxlen=self.config.sharpness_window)
        self._last: tuple | None = None  # (keypoints uv [N,2], descriptors, K)

    def reset(self) -> None:
        self._recent.clear()
        self._last = None

    def consider(self, rgb: np.ndarray, mask: np.ndarray, camera: CameraIntrinsics, force: bool = False,
                 gap_s: float | None = None) -> Decision:
        """Measure a frame and decide; call `commit` with the decision once the keyframe is really added.

        `gap_s`: seconds since the previous frame's stamp (None for the first); see `still_gap_s`.
        """
        cfg = self.config
        frac = mask_fraction(mask)
        grey, small_mask, K = _working(rgb, mask, camera, cfg.work_width)
        sharp = sharpness(grey, small_mask)
        reference = float(np.median(self._recent)) if self._recent else 0.0
        self._recent.append(sharp)
        metrics = {"mask_fraction": frac, "sharpness": sharp, "sharpness_reference": reference}
        kps, desc = self._orb.detectAndCompute(grey, None)
        uv = np.array([kp.pt for kp in kps], dtype=np.float64).reshape(-1, 2)
        features = (uv, desc, K)
        if force:
            return Decision(True, "forced (~/add_keyframe)", metrics, features)
        if frac < cfg.min_mask_fraction:
            return Decision(False, f"probe not visible (mask {frac:.4f} < {cfg.min_mask_fraction:g} of the image)", metrics)
        floor = max(cfg.min_sharpness, cfg.relative_sharpness * reference)
        if sharp < floor:
            return Decision(False, f"blurred (Laplacian variance {sharp:.1f} < {floor:.1f})", metrics)
        if self._last is None:
            return Decision(True, "first keyframe", metrics, features)
        angle, n = self._baseline(features)
        metrics.update(baseline_deg=angle, matches=n)
        if n < cfg.min_matches:
            return Decision(True, f"overlap lost ({n} matches < {cfg.min_matches}): new keyframe", metrics, features)
        if angle < cfg.min_baseline_deg:
            if is_still_shot(gap_s, cfg):
                return Decision(True, f"still shot ({gap_s:.1f} s after the previous frame; baseline {angle:.1f} deg)",
                                metrics, features)
            return Decision(False, f"baseline {angle:.1f} deg < {cfg.min_baseline_deg:g} deg", metrics)
        return Decision(True, f"baseline {angle:.1f} deg over {n} matches", metrics, features)

    def commit(self, decision: Decision) -> None:
        """The decided frame is now a keyframe: baselines are measured against it from here on."""
        if decision._features is not None:
            self._last = decision._features

    def _baseline(self, features: tuple) -> tuple[float, int]:
        uv_b, desc_b, K_b = features
        uv_a, desc_a, K_a = self._last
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
