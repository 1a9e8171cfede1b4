"""Wall time per pipeline stage (mask_align, matching, pnp, bundle_adjust, refine, mesh), for the run's report."""
from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager


class StageTimer:
    """Wall seconds summed per stage name; a stage left by an exception is not counted."""

    def __init__(self) -> None:
        self._times: dict[str, float] = {}

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Adds the time the `with` block takes to stage `name`."""
        t0 = time.perf_counter()
        yield
        self._times[name] = self._times.get(name, 0.0) + time.perf_counter() - t0

    def totals(self) -> dict[str, float]:
        """A copy of the seconds per stage so far."""
        return dict(self._times)
