"""The lifecycle the device emulators share: background threads, a stop event, a context manager.

:class:`ThreadedService` is the base of :class:`~.netft.NetFTServer`,
:class:`~.val3.SimpleMessageServer` and :class:`~.virtual_cell.VirtualCell`: a subclass binds what
it serves in :meth:`~ThreadedService.start` (idempotent) and starts its threads with
:meth:`~ThreadedService._start_threads`; its loops run until :attr:`_stop` is set;
:meth:`~ThreadedService.close` stops and joins them (:meth:`~ThreadedService._stop_threads`) and
releases the rest. ``with server:`` starts and closes it.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import TypeVar

__all__ = ["ThreadedService"]

_S = TypeVar("_S", bound="ThreadedService")


class ThreadedService:
    """Background threads behind ``start()`` / ``close()`` (see the module docstring)."""

    def __init__(self) -> None:
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    def start(self: _S) -> _S:
        """Bind and start the threads (idempotent); returns self."""
        raise NotImplementedError

    def close(self) -> None:
        """Stop the threads and release what :meth:`start` bound."""
        raise NotImplementedError

    def __enter__(self: _S) -> _S:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def started(self) -> bool:
        """Whether :meth:`start` ran since the last :meth:`close`."""
        return bool(self._threads)

    @property
    def running(self) -> bool:
        """Whether a thread is alive (``False`` after close, or once ``lifetime_s`` is over)."""
        return any(t.is_alive() for t in self._threads)

    def _start_threads(self, *targets: tuple[Callable[[], None], str]) -> None:
        """Clear the stop event and start one daemon thread per (target, name)."""
        self._stop.clear()
        for target, name in targets:
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def _stop_threads(self, timeout_s: float = 2.0) -> None:
        """Set the stop event and join every thread (at most ``timeout_s`` each)."""
        self._stop.set()
        for t in self._threads:
            t.join(timeout=timeout_s)
        self._threads = []
