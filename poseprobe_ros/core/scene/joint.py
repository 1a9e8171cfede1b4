"""Joint training of the scene branch with the learned object branch (paper, "Joint training").

L = lambda L_Obj + L_Sce: every scene step also takes one step of the object branch's losses, and both
branches see the same poses -- the object branch's pose parameters -- so that the probe's SDF and
the scene field pull on the cameras together.

Pose schedule: the poses follow the scene's (refined in the first `pose_fraction` of the scene steps,
Adam `pose_lr` decayed x0.1, then held), with gradients from both losses. The object branch's own
optimiser keeps its field, DeformNet and mapping, and does not step the poses here: its pose schedule
belongs to the pose pipeline's refinement, which usually ended before the scene stage starts.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

from ..optim.object_branch import Stage
from ..types import Frame


@dataclass
class JointObject:
    """The object branch's part of a joint scene training.

    Args:
        branch: a learned object branch (`core.optim.object_branch.ObjectBranch`) holding the views.
        view_ids: the object branch's view index of each scene view (scene view i = view_ids[i]).
        weight: lambda (the paper gives no value; 1 by default).
    """

    branch: object
    view_ids: Sequence[int]
    weight: float = 1.0

    def __post_init__(self) -> None:
        missing = [v for v in self.view_ids if v not in self.branch.views]
        if missing:
            raise ValueError(f"joint training: views {missing} are not in the object branch "
                             f"(it has {sorted(self.branch.views)})")
        if self.branch.stage is not Stage.JOINT:
            # DeformNet trains only in the object branch's joint stage; entering it is the caller's step
            # (`begin_joint()`, once every view is in), not a side effect of building this wrapper.
            raise ValueError(f"joint training: the object branch is in stage {self.branch.stage.name}, "
                             "not JOINT; call its begin_joint() once every view is added")

    def pose_fn(self, index: int) -> torch.Tensor:
        """T_probe_camera [4,4] of scene view `index`, differentiable in the object branch's pose delta."""
        return self.branch.poses(self.view_ids[index])

    def pose_parameters(self) -> list[torch.nn.Parameter]:
        """The refinable pose deltas of the scene's views (a frozen gauge view has none)."""
        params = [self.branch.poses.parameter(v) for v in self.view_ids]
        return [p for p in params if p.requires_grad]

    def zero_grad(self) -> None:
        self.branch.optimizer.zero_grad(set_to_none=True)

    def loss(self) -> tuple[torch.Tensor | float, dict[str, float]]:
        """lambda L_Obj of this step and the object branch's log (keys prefixed 'object/')."""
        total, log = self.branch.loss()
        return self.weight * total, {f"object/{k}": v for k, v in log.items()}

    def step(self) -> None:
        """The object branch's update after the joint backward pass (its poses are the scene optimiser's)."""
        for p in self.branch.poses.parameters():
            p.grad = None
        self.branch.optimizer.step()
        self.branch.end_step()

    def warm_up(self, steps: int) -> None:
        """`steps` steps of L_Obj alone with the poses held: the probe's shape leaves the cuboid template
        before its L_GeoObj (matches lifted onto that shape) pulls on the cameras."""
        for _ in range(int(steps)):
            self.zero_grad()
            total, _ = self.branch.loss()
            if torch.is_tensor(total) and total.requires_grad:
                total.backward()
            self.step()


def joint_object_from_pipeline(pipeline, frames: Sequence[Frame], poses: Sequence[np.ndarray],
                               weight: float = 1.0, warmup_steps: int = 0) -> JointObject:
    """A fresh learned object branch on the pose pipeline's result, for the joint training: the pipeline's
    probe extents as its cuboid template, `frames` (registered keyframes) at `poses`, the pipeline's probe
    matches between them.

    Without the object branch's L-BFGS pose solve: the poses come from the pipeline's shape-free bundle
    adjustment, and the solve fits them to the matches lifted onto the (still cuboid) template instead,
    which is wrong for a probe that is not a cuboid. For the same reason the branch is built here and not run
    inside the pipeline's refinement (BENCHMARKS.md, "Joint training with the learned object branch").

    Args:
        pipeline: a `core.pipeline.PoseProbePipeline` that registered the frames.
        warmup_steps: object-branch steps with the poses held before the joint training (`JointObject.warm_up`).
    """
    from ..optim.object_branch import ObjectBranchConfig, learned_object_branch

    index = {e.stamp: i for i, e in enumerate(pipeline.estimates())}
    unknown = [str(f.stamp) for f in frames if f.stamp not in index]
    if unknown:
        raise ValueError(f"joint training: frames {unknown} are not views of the pipeline")
    config = ObjectBranchConfig()
    config.optim.pose_lbfgs_iters = 0
    branch = learned_object_branch(pipeline.config, pipeline.half_extents, branch_config=config)
    ids = [index[f.stamp] for f in frames]
    for i, f, T in zip(ids, frames, poses):
        branch.add_view(i, f, np.asarray(T, dtype=np.float64))
    branch.set_matches(pipeline.pair_matches())
    branch.begin_joint()  # every view is in
    joint = JointObject(branch, ids, weight)
    joint.warm_up(warmup_steps)
    return joint


__all__ = ["JointObject", "joint_object_from_pipeline"]
