"""Scene renders (novel-view synthesis outputs): colour and depth PNGs, raw depth .npy, comparison sheets per held-out view.

Convention:
    * Depth is camera z in probe units (float32 .npy, unscaled), NaN where no second keyframe backs it
      (core/scene/depth_support.py); the PNG colour-maps inverse depth (turbo, near = warm) between the 2nd
      and 98th percentile of the image, NaN black.
    * Sheets are render | ground truth | |render - ground truth| side by side (uint8, error x1).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..types import CameraIntrinsics
from .depth_support import KeyframeDepths


@dataclass
class RenderRequest:
    """A view to render: its name (file stem), pose, intrinsics and optional reference image."""

    name: str
    T_probe_camera: np.ndarray
    camera: CameraIntrinsics
    reference: np.ndarray | None = None  # [H,W,3] uint8


def colorize_depth(depth: np.ndarray) -> np.ndarray:
    """Turbo colour map [H,W,3] uint8 (RGB) of inverse depth; non-finite or non-positive depth is black."""
    valid = np.isfinite(depth) & (depth > 0)
    out = np.zeros((*depth.shape, 3), np.uint8)
    if not valid.any():
        return out
    inv = np.zeros_like(depth, dtype=np.float64)
    inv[valid] = 1.0 / depth[valid]
    lo, hi = np.percentile(inv[valid], [2, 98])
    norm = np.clip((inv - lo) / max(hi - lo, 1e-12), 0, 1)
    colored = cv2.applyColorMap((norm * 255).astype(np.uint8), cv2.COLORMAP_TURBO)[..., ::-1]
    out[valid] = colored[valid]
    return out


def _write_rgb(path: Path, rgb: np.ndarray) -> None:
    if not cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1])):
        raise OSError(f"could not write {path}")


def write_view(out_dir: Path, name: str, rgb: np.ndarray, depth: np.ndarray,
               reference: np.ndarray | None) -> list[Path]:
    """Write <name>_rgb.png, <name>_depth.png, <name>_depth.npy and, with a reference, <name>_sheet.png."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / f"{name}_rgb.png", out_dir / f"{name}_depth.png", out_dir / f"{name}_depth.npy"]
    _write_rgb(paths[0], rgb)
    _write_rgb(paths[1], colorize_depth(depth))
    np.save(paths[2], depth.astype(np.float32))
    if reference is not None:
        err = np.abs(rgb.astype(np.int16) - reference.astype(np.int16)).astype(np.uint8)
        paths.append(out_dir / f"{name}_sheet.png")
        _write_rgb(paths[-1], np.concatenate([rgb, reference, err], axis=1))
    return paths


def write_renders(out_dir: str | os.PathLike, depths: KeyframeDepths, keyframes: list[RenderRequest],
                  held_out: list | None = None) -> list[Path]:
    """Render every keyframe and write it, then write the held-out renders (already rendered, with sheets).

    Args:
        out_dir: results folder; files go to out_dir/renders/.
        depths: the trained branch's keyframe depths (its renders carry NaN where the depth is unsupported).
        keyframes: training views to render now.
        held_out: `novel_view_eval.HeldOutRender` items (render, depth and reference inside).
    Returns:
        the written paths.
    """
    target = Path(out_dir) / "renders"
    written: list[Path] = []
    for req in keyframes:
        rgb, depth = depths.render(req.T_probe_camera, req.camera)
        written += write_view(target, req.name, rgb, depth, req.reference)
    for ho in held_out or []:
        written += write_view(target, ho.name, ho.rgb, ho.depth, ho.reference)
    return written
