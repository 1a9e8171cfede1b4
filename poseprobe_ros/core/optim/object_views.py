"""The object branch's training data as tensors: each view's undistorted image, mask and ray-sampling pixel sets,
and the matches between views that are both added."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..geometry.camera import undistort_image
from ..init.geometric_refine import PairMatches
from ..types import CameraIntrinsics, Frame

MatchTensors = tuple[int, int, torch.Tensor, torch.Tensor, torch.Tensor]
"""(view i, view j, uv_i [M,2], uv_j [M,2], confidence [M]) of one pair of added views."""


@dataclass
class ObjectView:
    """One training view of the object branch."""

    index: int
    camera: CameraIntrinsics
    K: torch.Tensor  # [3,3]
    rgb: torch.Tensor  # [H*W,3] float in [0,1], undistorted
    mask: torch.Tensor  # [H*W] bool, undistorted
    mask_pix: torch.Tensor  # [M] flat indices inside the mask
    box_pix: torch.Tensor  # [B] flat indices inside the grown bounding box
    added_at: int  # branch iteration when added


def object_view(index: int, frame: Frame, bbox_margin: float, added_at: int, device: torch.device) -> ObjectView:
    """The view's tensors; rendered rays are drawn inside its mask and its bounding box grown by `bbox_margin`."""
    cam = frame.camera
    rgb = undistort_image(frame.rgb, cam)
    mask = undistort_image(np.asarray(frame.mask, dtype=bool), cam, nearest=True)
    h, w = mask.shape
    if rgb.shape[:2] != (h, w) or (h, w) != (cam.height, cam.width):
        raise ValueError(
            f"view {index} (stamp {frame.stamp}): rgb {rgb.shape[:2]}, mask {(h, w)} and camera "
            f"{(cam.height, cam.width)} must have the same size"
        )
    if not mask.any():
        raise ValueError(f"view {index} (stamp {frame.stamp}): the probe mask is empty")
    rows, cols = np.nonzero(mask)
    r0, r1, c0, c1 = rows.min(), rows.max(), cols.min(), cols.max()
    dr, dc = bbox_margin * (r1 - r0 + 1), bbox_margin * (c1 - c0 + 1)
    r0, r1 = int(max(r0 - dr, 0)), int(min(r1 + dr, h - 1))
    c0, c1 = int(max(c0 - dc, 0)), int(min(c1 + dc, w - 1))
    rr, cc = np.mgrid[r0 : r1 + 1, c0 : c1 + 1]
    return ObjectView(
        index=int(index),
        camera=cam,
        K=torch.as_tensor(np.asarray(cam.K, dtype=np.float64), dtype=torch.float32, device=device),
        rgb=torch.as_tensor(rgb.reshape(-1, 3), device=device).float() / 255.0,
        mask=torch.as_tensor(mask.reshape(-1), device=device),
        mask_pix=torch.as_tensor(np.flatnonzero(mask.reshape(-1))),
        box_pix=torch.as_tensor((rr * w + cc).reshape(-1)),
        added_at=added_at,
    )


def match_tensors(matches: list[PairMatches], views: dict[int, ObjectView], device: torch.device) -> list[MatchTensors]:
    """The non-empty pairs of `matches` whose two views are added, as tensors on `device`."""
    out = []
    for m in matches:
        if m.i in views and m.j in views and len(m.uv_i):
            t = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float32), device=device)  # noqa: E731
            out.append((m.i, m.j, t(m.uv_i).reshape(-1, 2), t(m.uv_j).reshape(-1, 2), t(m.confidence).reshape(-1)))
    return out
