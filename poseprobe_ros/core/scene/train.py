"""Standalone scene-branch training (subsec:stage_1) under a wall-clock budget, for benchmarks and tests."""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Callable, Sequence

import numpy as np
import torch

from ..malloc import keep_freed_memory
from ..types import Frame
from .branch import SceneBranch, SceneBranchConfig, SceneLoss

if TYPE_CHECKING:
    from .joint import JointObject


@dataclass
class SceneTrainStats:
    """What a training run did."""

    steps: int = 0
    wall_s: float = 0.0
    step_s: float = 0.0
    stopped: bool = False
    """True when `should_stop` ended the training before its schedule."""
    final_losses: dict[str, float] = field(default_factory=dict)


def downscale_frame(frame: Frame, factor: int) -> Frame:
    """The frame at 1/factor resolution (area-averaged image, nearest mask, K rescaled about pixel centres)."""
    if factor == 1:
        return frame
    import cv2

    cam = frame.camera
    w, h = cam.width // factor, cam.height // factor
    K = np.asarray(cam.K, dtype=np.float64).copy()
    K[0, 0] /= factor
    K[1, 1] /= factor
    K[0, 1] /= factor
    K[0, 2] = (K[0, 2] + 0.5) / factor - 0.5
    K[1, 2] = (K[1, 2] + 0.5) / factor - 0.5
    rgb = cv2.resize(frame.rgb[: h * factor, : w * factor], (w, h), interpolation=cv2.INTER_AREA)
    mask = frame.mask[: h * factor: factor, : w * factor: factor]
    return replace(frame, rgb=rgb, mask=mask, camera=replace(cam, K=K, width=w, height=h))


def fixed_pose_fn(T_probe_camera_list: Sequence[np.ndarray]) -> Callable[[int], torch.Tensor]:
    """pose_fn over constant poses [4,4] (no pose refinement)."""
    poses = [torch.as_tensor(np.asarray(T), dtype=torch.float32) for T in T_probe_camera_list]
    return lambda index: poses[index]



def train_scene(frames: Sequence[Frame], poses, config: SceneBranchConfig | None = None,
                budget_s: float = 600.0, matches: Sequence[tuple[int, int, object]] | None = None,
                pose_parameters: Sequence[torch.Tensor] | None = None, pose_lr: float = 1e-3,
                max_steps: int | None = None, calibrate_steps: int = 8,
                depth_priors: dict[int, np.ndarray] | None = None,
                should_stop: Callable[[], bool] | None = None,
                log: Callable[[str], None] | None = None, log_every: int = 200,
                joint: JointObject | None = None) -> tuple[SceneBranch, SceneTrainStats]:
    """Train the scene branch on `frames` within `budget_s` seconds.

    Args:
        frames: training views; view index = position in the list.
        poses: list of T_probe_camera [4,4] (fixed) or a differentiable pose_fn(index).
        config: branch config; `total_steps` is replaced by what fits the budget (timed over the
            first `calibrate_steps` steps, re-timed every tenth of the schedule) unless `max_steps` is given.
        matches: (index_a, index_b, Matches) full-image matches for L_GeoSce.
        pose_parameters: tensors behind a pose_fn, refined in the first pose_fraction.
        depth_priors: {view index: [H,W] camera z of the undistorted view, 0 = unknown} (plane sweep).
        should_stop: polled every step; True ends the training there (the branch keeps what it learned).
        joint: the learned object branch to train with it (L = lambda L_Obj + L_Sce, core/scene/joint.py);
            pass its poses too (`poses=joint.pose_fn, pose_parameters=joint.pose_parameters()`).
    Returns:
        the trained branch and its stats.
    """
    torch.set_flush_denormal(True)
    keep_freed_memory()  # the step's 100 MB gradient buffers reuse their pages (core/malloc.py)
    config = config or SceneBranchConfig()
    pose_fn = poses if callable(poses) else fixed_pose_fn(poses)
    if max_steps is not None:
        config = replace(config, total_steps=int(max_steps))
    branch = _scene_branch(frames, pose_fn, config, matches, depth_priors)
    opt = _optimizer(branch, pose_parameters, pose_lr)
    t0 = time.perf_counter()
    budget = _BudgetSchedule(budget_s, calibrate_steps, t0) if max_steps is None else None
    step, losses, object_log, stopped = 0, {}, {}, False
    while True:
        now = time.perf_counter()
        if budget is not None:
            budget.update(step, now, branch.config, log)
        if step >= branch.config.total_steps:
            break
        if should_stop is not None and should_stop():
            stopped = True
            if log:
                log(f"scene training stopped at step {step}/{branch.config.total_steps}")
            break
        if budget is not None and budget.overrun():
            # The box got slower than the calibration said: honour the budget, say so.
            if log:
                log(f"budget reached at step {step}/{branch.config.total_steps}; stopping early")
            break
        _set_learning_rates(opt, branch, step, pose_lr)
        losses, object_log = _train_step(branch, opt, step, joint)
        step += 1
        if log and step % log_every == 0:
            log(f"step {step}/{branch.config.total_steps} " + " ".join(
                f"{k.value}={v.item():.4g}" for k, v in losses.items()))
    wall = time.perf_counter() - t0
    final = {k.value: float(v.detach()) for k, v in losses.items()}
    if joint is not None and step:
        final.update(object_log)
    stats = SceneTrainStats(steps=step, wall_s=wall, step_s=wall / max(step, 1), stopped=stopped, final_losses=final)
    return branch, stats


def _scene_branch(frames: Sequence[Frame], pose_fn, config: SceneBranchConfig,
                  matches: Sequence[tuple[int, int, object]] | None,
                  depth_priors: dict[int, np.ndarray] | None) -> SceneBranch:
    """A fresh branch holding the frames as views 0..n-1, their matches and depth priors."""
    branch = SceneBranch(pose_fn, config)
    for i, frame in enumerate(frames):
        branch.add_view(i, frame)
    if matches:
        branch.set_matches(matches)
    if depth_priors:
        branch.set_depth_priors(depth_priors)
    return branch


def _optimizer(branch: SceneBranch, pose_parameters: Sequence[torch.Tensor] | None,
               pose_lr: float) -> torch.optim.Optimizer:
    """Adam over the branch's parameter groups and, when given, a "poses" group."""
    groups = branch.parameter_groups()
    if pose_parameters:
        groups.append({"name": "poses", "params": list(pose_parameters), "lr": pose_lr})
    return torch.optim.Adam(groups, fused=True) if branch.device.type in ("cpu", "cuda") else torch.optim.Adam(groups)


def _set_learning_rates(opt: torch.optim.Optimizer, branch: SceneBranch, step: int, pose_lr: float) -> None:
    """The branch's rates at `step`; the poses' decays x0.1 over the first pose_fraction (paper: 1e-3 -> 1e-4)."""
    pose_lr_end = pose_lr * 0.1
    frac = step / max(branch.config.total_steps, 1)
    for g in opt.param_groups:
        if g["name"] == "poses":
            g["lr"] = pose_lr * (pose_lr_end / pose_lr) ** min(frac / branch.config.pose_fraction, 1.0)
        else:
            g["lr"] = branch.learning_rates(step)[g["name"]]


def _train_step(branch: SceneBranch, opt: torch.optim.Optimizer, step: int,
                joint: JointObject | None) -> tuple[dict[SceneLoss, torch.Tensor], dict[str, float]]:
    """One update of L_Sce (+ lambda L_Obj with `joint`): the scene's loss terms and the object branch's log."""
    opt.zero_grad(set_to_none=True)
    losses = branch.loss(step)
    total = sum(losses.values())
    object_log: dict[str, float] = {}
    if joint is not None:
        joint.zero_grad()
        obj_total, object_log = joint.loss()
        total = total + obj_total
    total.backward()
    losses.update(branch.add_direct_gradients())
    if not branch.poses_trainable(step):
        for g in opt.param_groups:
            if g["name"] == "poses":
                for p in g["params"]:
                    p.grad = None
    opt.step()
    if joint is not None:
        joint.step()
    return losses, object_log


class _BudgetSchedule:
    """Sets the branch's `total_steps` to what fits the wall-clock budget, from the measured cost of its steps."""

    def __init__(self, budget_s: float, calibrate_steps: int, t0: float) -> None:
        self.budget_s = budget_s
        self.calibrate_steps = calibrate_steps
        self.t0 = t0
        self.t_cal, self.step_cal = t0, 0
        self.next_calibration = calibrate_steps
        self.scheduled = False

    def update(self, step: int, now: float, config: SceneBranchConfig, log: Callable[[str], None] | None) -> None:
        """Re-time at `step` (clock `now`) when due and reschedule `config.total_steps`.

        Due whenever the window since the last timing holds a tenth of the schedule (at least `calibrate_steps`
        steps) or a twentieth of the budget, whichever comes first: a step's cost grows as the c2f window opens
        finer grid levels, and a budget too short for `calibrate_steps` steps still gets a schedule (and with it
        a c2f window).
        """
        if step == 2 and not self.scheduled:
            self.t_cal, self.step_cal = now, 2  # the first steps also extract features: not representative
        if step > self.step_cal and (step >= self.next_calibration or now - self.t_cal >= 0.05 * self.budget_s):
            per_step = (now - self.t_cal) / (step - self.step_cal)
            remaining = self.budget_s - (now - self.t0)
            config.total_steps = step + max(int(remaining / per_step), 0)  # 0 left: ends here
            self.t_cal, self.step_cal = now, step
            self.next_calibration = step + max(config.total_steps // 10, self.calibrate_steps)
            if log and not self.scheduled:
                log(f"{per_step * 1e3:.0f} ms/step -> {config.total_steps} steps in {self.budget_s:.0f} s")
            self.scheduled = True

    def overrun(self) -> bool:
        """True past 1.15x the budget: the box got slower than the last timing said."""
        return time.perf_counter() - self.t0 > 1.15 * self.budget_s


__all__ = ["train_scene", "fixed_pose_fn", "downscale_frame", "SceneTrainStats", "SceneLoss"]
