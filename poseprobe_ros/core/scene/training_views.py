"""The scene branch's training data as tensors: undistorted views (image, K, depth prior, feature maps) and the
full-image matches between them, undistorted and filtered by an epipolar RANSAC."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..geometry.camera import undistort_uv
from ..types import CameraIntrinsics


@dataclass
class SceneView:
    """One undistorted training view of the scene branch."""

    rgb: torch.Tensor  # [H,W,3] float32 in [0,1]
    K: torch.Tensor  # [3,3] float32
    width: int
    height: int
    features: list[torch.Tensor] | None = None  # XFeat maps, computed on first use
    prior_depth: torch.Tensor | None = None  # [H,W] camera z (probe units) from plane sweep, 0 = none


@dataclass
class ScenePairMatches:
    """Matches between two views, in undistorted pixels."""

    index_a: int
    index_b: int
    uv_a: torch.Tensor  # [M,2] undistorted
    uv_b: torch.Tensor  # [M,2]
    confidence: torch.Tensor  # [M]


def scene_view(rgb: np.ndarray, camera: CameraIntrinsics, device: torch.device) -> SceneView:
    """The view of an undistorted uint8 image [H,W,3+] taken by `camera`."""
    return SceneView(
        rgb=torch.from_numpy(np.ascontiguousarray(rgb[..., :3])).float().div(255.0).to(device),
        K=torch.as_tensor(np.asarray(camera.K), dtype=torch.float32, device=device),
        width=camera.width, height=camera.height)


def scene_pair_matches(index_a: int, index_b: int, m, cameras: dict[int, CameraIntrinsics], ransac_px: float,
                       device: torch.device) -> ScenePairMatches | None:
    """Matches m (m.uv_a, m.uv_b [M,2] raw image pixels, optional m.confidence [M]) undistorted and kept where
    they agree with one fundamental matrix; None when none is left."""
    uv_a, uv_b = np.asarray(m.uv_a, dtype=np.float64), np.asarray(m.uv_b, dtype=np.float64)
    if len(uv_a) == 0:
        return None
    conf = np.asarray(getattr(m, "confidence", np.ones(len(uv_a))), dtype=np.float64)
    uv_a, uv_b = undistort_uv(uv_a, cameras[index_a]), undistort_uv(uv_b, cameras[index_b])
    keep = epipolar_inliers(uv_a, uv_b, ransac_px)
    uv_a, uv_b, conf = uv_a[keep], uv_b[keep], conf[keep]
    if len(uv_a) == 0:
        return None
    return ScenePairMatches(
        index_a, index_b,
        torch.as_tensor(uv_a, dtype=torch.float32, device=device),
        torch.as_tensor(uv_b, dtype=torch.float32, device=device),
        torch.as_tensor(conf, dtype=torch.float32, device=device))


def epipolar_inliers(uv_a: np.ndarray, uv_b: np.ndarray, ransac_px: float) -> np.ndarray:
    """Boolean [M]: matches consistent with one fundamental matrix (scene matches are fragile); all when
    `ransac_px` <= 0 or fewer than 8 matches."""
    keep = np.ones(len(uv_a), bool)
    if ransac_px <= 0 or len(uv_a) < 8:
        return keep
    import cv2

    _, inl = cv2.findFundamentalMat(uv_a, uv_b, cv2.FM_RANSAC, ransac_px, 0.999)
    return keep if inl is None else inl.ravel().astype(bool)
