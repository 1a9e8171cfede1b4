"""Poses-only L-BFGS on a deterministic objective with the field held: Adam's diagonal scaling crawls along the
rotation/translation valley of the geometric terms, a quasi-Newton solve crosses it in a few iterations."""
from __future__ import annotations

from typing import Callable, Sequence

import torch

Objective = Callable[[bool], "torch.Tensor | float"]
"""objective(charge_misses) -> loss; the line search wants it continuous, so misses are charged only to compare."""


def lbfgs_pose_solve(params: Sequence[torch.nn.Parameter], field: torch.nn.Module, objective: Objective,
                     iters: int, rounds: int) -> float:
    """Minimise `objective` over `params` (`rounds` restarts of `iters` iterations, `field` frozen meanwhile);
    returns its final value, and keeps the old poses when the solve made it worse."""
    frozen = [p for p in field.parameters() if p.requires_grad]
    for p in frozen:
        p.requires_grad_(False)

    def closure(charge_misses: bool = False):
        for p in params:
            p.grad = None
        loss = objective(charge_misses)
        if torch.is_tensor(loss) and loss.requires_grad:
            loss.backward()
        return loss

    before = [p.detach().clone() for p in params]
    try:
        with torch.no_grad():
            initial = float(closure(True))
        for _ in range(max(1, rounds)):
            opt = torch.optim.LBFGS(params, lr=1.0, max_iter=iters, history_size=20, line_search_fn="strong_wolfe")
            opt.step(closure)
        with torch.no_grad():
            final = float(closure(True))
        if not (final <= initial):  # a line search that left the probe (rays miss): keep the old poses
            with torch.no_grad():
                for p, b in zip(params, before):
                    p.copy_(b)
            final = initial
    finally:
        for p in frozen:
            p.requires_grad_(True)
    return final
