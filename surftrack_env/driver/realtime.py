"""Helpers of the 10 ms loops (the driver's and the virtual cell's): deadline sleep, a heap made
quiet for the garbage collector, and a preallocated timing recorder.

Why: CPython's cyclic garbage collector runs a *full* collection whenever the objects that
survived younger collections have grown by a quarter since the last one; its pause is
proportional to every tracked object in the process (PyBullet, numpy and the profile included:
~80 000 objects, 15–70 ms on a shared 2-core box). A loop that keeps one Python object per cycle
(a deque of messages, a list of tuples) triggers such a collection every minute or two of a run.
So the loops (1) keep no per-cycle objects: their records are preallocated numpy arrays, and
(2) call :func:`freeze_gc` once set-up is done, which moves everything alive into the
collector's permanent generation: later collections walk only what the loop itself allocates
(transient, freed by reference counting), well under a millisecond.
"""

from __future__ import annotations

import gc
import logging
import math
import time

import numpy as np

__all__ = ["TimingRecorder", "freeze_gc", "set_realtime_priority", "sleep_until"]

log = logging.getLogger(__name__)


def sleep_until(deadline_s: float, spin_s: float = 0.0005) -> None:
    """Wait until ``time.perf_counter() >= deadline_s`` [s]: sleep until ``spin_s`` [s] before
    it, then spin with ``time.sleep(0)`` (which releases the GIL) for the last stretch."""
    while True:
        remaining = deadline_s - time.perf_counter()
        if remaining <= 0.0:
            return
        if remaining > spin_s:
            time.sleep(remaining - spin_s)
        else:
            time.sleep(0)


def set_realtime_priority(priority: int) -> bool:
    """Put the calling thread (and the threads it starts afterwards) under ``SCHED_FIFO`` at
    ``priority`` (1..99), as on a control PC; returns whether it took (a warning says why not:
    no permission, not Linux). The loops sleep between ticks, so they take no more CPU than
    before, only first."""
    import os

    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(max(1, min(99, priority))))
    except (AttributeError, OSError, ValueError) as exc:
        log.warning("cannot use SCHED_FIFO priority %d (%s): normal scheduling", priority, exc)
        return False
    log.info("running under SCHED_FIFO priority %d", priority)
    return True


def freeze_gc() -> None:
    """Collect once, then move every live object to the collector's permanent generation
    (:func:`gc.freeze`), so the collections during a real-time loop only walk objects created
    after this call. Process-wide; call it after set-up, just before a loop starts.

    The frozen objects are counted only when debug logging is on: :func:`gc.get_freeze_count`
    walks every one of them holding the GIL (33 ms for 325 000 objects measured here), which
    stalled every other thread of the process, e.g. an in-process virtual cell's physics."""
    gc.collect()
    gc.freeze()
    if log.isEnabledFor(logging.DEBUG):
        log.debug("garbage collector: %d objects frozen", gc.get_freeze_count())


class TimingRecorder:
    """Per-cycle samples [ms] of a few named quantities in preallocated arrays (no allocation per
    cycle; the newest ``capacity`` cycles are kept).

    Args:
        names: the quantities (e.g. ``("lateness", "busy")``).
        capacity: cycles kept (the oldest are overwritten).
    """

    def __init__(self, names: tuple[str, ...], capacity: int = 1 << 18) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be ≥ 1, got {capacity}")
        self.names = tuple(names)
        self._index = {n: i for i, n in enumerate(self.names)}
        self._data = np.full((len(self.names), capacity), math.nan)
        self._cap = capacity
        self.count = 0
        """Cycles recorded (kept or overwritten)."""

    def record(self, *values_ms: float) -> None:
        """One cycle's samples, in the order of :attr:`names` [ms]."""
        col = self.count % self._cap
        data = self._data
        for i, v in enumerate(values_ms):
            data[i, col] = v
        self.count += 1

    def values(self, name: str) -> np.ndarray:
        """The kept samples of ``name`` [ms], oldest first (a copy)."""
        row = self._data[self._index[name]]
        n = min(self.count, self._cap)
        if self.count <= self._cap:
            return row[:n].copy()
        k = self.count % self._cap
        return np.concatenate([row[k:], row[:k]])

    def percentiles(self, name: str, qs: tuple[float, ...] = (50, 99, 99.9)) -> dict[str, float]:
        """``{"p50": …, "p99": …, "p99.9": …, "max": …}`` of ``name`` [ms] (finite samples)."""
        a = self.values(name)
        a = a[np.isfinite(a)]
        if a.size == 0:
            return {f"p{q:g}": math.nan for q in qs} | {"max": math.nan}
        out = {f"p{q:g}": float(np.percentile(a, q)) for q in qs}
        out["max"] = float(a.max())
        return out
