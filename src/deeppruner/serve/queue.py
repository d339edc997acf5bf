"""A bounded, one-at-a-time inference queue for the server.

Inference runs on a single worker thread (the model is not shared between threads and the
machine has few cores); requests wait for it in FIFO order.  At most ``max_waiting``
requests may wait behind the one running; a request beyond that is refused at once
(:class:`QueueFull`, which the app turns into ``503`` with ``Retry-After``).
"""

from __future__ import annotations

import asyncio
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Callable, TypeVar

T = TypeVar("T")

__all__ = ["InferenceQueue", "QueueFull"]


class QueueFull(Exception):
    """The queue holds ``max_waiting`` requests already."""


class InferenceQueue:
    """Runs submitted callables one at a time on one worker thread, with bounded waiting."""

    def __init__(self, max_waiting: int) -> None:
        if max_waiting < 0:
            raise ValueError(f"max_waiting must be >= 0, got {max_waiting}")
        self.max_waiting = max_waiting
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="deeppruner-infer")
        self._lock = threading.Lock()
        self._in_flight = 0  # waiting + running; decremented by the worker when a job ends

    @property
    def waiting(self) -> int:
        """Requests waiting for the worker (not counting the one running)."""
        with self._lock:
            return max(0, self._in_flight - 1)

    @property
    def running(self) -> bool:
        """Whether the worker is busy."""
        with self._lock:
            return self._in_flight > 0

    async def run(self, fn: Callable[[], T]) -> T:
        """Run ``fn`` on the worker thread and await its result; raise :class:`QueueFull`."""
        with self._lock:
            if self._in_flight >= self.max_waiting + 1:
                raise QueueFull()
            self._in_flight += 1

        def job() -> T:
            # The count drops when the work really ends, even if the client has gone away.
            try:
                return fn()
            finally:
                with self._lock:
                    self._in_flight -= 1

        try:
            future = self._executor.submit(job)
        except BaseException:
            with self._lock:
                self._in_flight -= 1
            raise
        return await asyncio.wrap_future(future)

    def shutdown(self) -> None:
        """Stop the worker after the running job (waiting ones still finish)."""
        self._executor.shutdown(wait=True)
