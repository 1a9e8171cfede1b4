"""Requests to the session (reset, save, train_scene, ...): queued with a Future each, run by the worker.

Any thread submits; the worker takes them one by one and runs the handler registered for the name.
A handler returns the Future's result, or DEFERRED when another thread resolves the Future later.
"""
from __future__ import annotations

import threading
from collections import deque
from concurrent.futures import Future
from typing import Any, Callable

import numpy as np

from poseprobe_ros.core.errors import PoseProbeError
from poseprobe_ros.core.types import Stamp

DEFERRED = object()
"""A handler's result meaning: the Future is resolved elsewhere (e.g. by the scene training thread)."""

Handler = Callable[[Any, Future], Any]


class CommandHandler:
    """Command queue + latest render request; `run` dispatches to `handlers[name](payload, future)`."""

    def __init__(self, handlers: dict[str, Handler], wake: threading.Condition | None = None,
                 stop: threading.Event | None = None, log: Callable[[str, str], None] | None = None) -> None:
        self.handlers = handlers
        self._wake = wake or threading.Condition(threading.RLock())
        self._stop = stop or threading.Event()
        self._log = log or (lambda level, text: None)
        self.commands: deque[tuple[str, Any, Future]] = deque()
        self.render_request: tuple[np.ndarray, Stamp] | None = None

    def submit(self, name: str, payload: Any = None) -> Future:
        """Queue a command; the Future fails at once when the session is stopping."""
        future: Future = Future()
        if not self.push(name, payload, future):
            future.set_exception(PoseProbeError("session is stopping"))
        return future

    def push(self, name: str, payload: Any, future: Future) -> bool:
        """Queue a command with a Future of the caller's; False (nothing queued) when stopping."""
        with self._wake:
            if self._stop.is_set():
                return False
            self.commands.append((name, payload, future))
            self._wake.notify_all()
        return True

    def request_render(self, T_probe_camera: np.ndarray, stamp: Stamp) -> None:
        """Render at a pose (the latest request wins)."""
        with self._wake:
            self.render_request = (np.asarray(T_probe_camera, dtype=np.float64), stamp)
            self._wake.notify_all()

    def take_render(self) -> tuple[np.ndarray, Stamp] | None:
        with self._wake:
            request, self.render_request = self.render_request, None
        return request

    def pending(self) -> bool:
        """A command or a render request waits (refinement yields to them)."""
        return bool(self.commands) or self.render_request is not None

    def take(self) -> tuple[str, Any, Future] | None:
        with self._wake:
            return self.commands.popleft() if self.commands else None

    def run(self, name: str, payload: Any, future: Future) -> None:
        """Run one command and resolve its Future; a non-PoseProbeError is re-raised (a worker error)."""
        try:
            handler = self.handlers.get(name)
            if handler is None:
                raise PoseProbeError(f"unknown command {name!r}")
            result = handler(payload, future)
        except Exception as exc:
            future.set_exception(exc)
            if not isinstance(exc, PoseProbeError):
                raise
            self._log("error", f"{name} failed: {exc}")
        else:
            if result is not DEFERRED:
                future.set_result(result)

    def fail_pending(self, on_drop: Callable[[str, Any], None] | None = None) -> None:
        """The worker is stopping: nobody will run what still waits, so its callers hear so now."""
        with self._wake:
            pending, self.commands = list(self.commands), deque()
        for name, payload, future in pending:
            if on_drop is not None:
                on_drop(name, payload)
            if not future.done():
                future.set_exception(PoseProbeError(f"{name}: the session stopped before it ran"))
