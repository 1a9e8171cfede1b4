"""The machine and date lines every benchmark's results JSON starts with (so its figures can be compared)."""
from __future__ import annotations

import os
import platform
import subprocess
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def git_commit(checkout: Path = ROOT) -> str:
    """The checkout's commit, with "+dirty" when tracked files have uncommitted changes: what produced the figures.
    Call it when the run starts (the code that runs is the code loaded then)."""
    def git(*args: str) -> str:
        return subprocess.run(["git", *args], cwd=checkout, capture_output=True, text=True).stdout.strip()

    return git("rev-parse", "--short", "HEAD") + ("+dirty" if git("status", "--porcelain", "--untracked-files=no") else "")


def run_header(threads: int | None = None, load: bool = False) -> dict[str, str]:
    """{"machine": "<host> <n> cpu[, torch <version>, <threads> thread(s)][, load <1-min load>]", "date": "<UTC>"}.

    `threads`: torch's thread count, given by scripts that train (the step costs depend on it); `load`: add the
    1-minute load average (a budgeted run's step count depends on what else the box runs).
    """
    parts = [f"{platform.node()} {os.cpu_count()} cpu"]
    if threads is not None:
        import torch

        parts.append(f"torch {torch.__version__}, {threads} thread{'s' if threads != 1 else ''}")
    if load:
        parts.append(f"load {os.getloadavg()[0]:.1f}")
    return {"machine": ", ".join(parts), "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
