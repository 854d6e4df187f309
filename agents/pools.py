"""The spawned worker pool that the evaluation and the CMA-ES searches run episodes in.

:func:`spawn_pool` starts ``jobs`` spawned processes that leave Ctrl-C to the parent;
:func:`close_pool` shuts one down: waiting for the queue after a clean exit, and after an
interruption or a failure dropping the queue and stopping the episodes still running, so that
Ctrl-C returns at once.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor

__all__ = ["close_pool", "spawn_pool"]


def _worker_init() -> None:
    import signal

    # Ctrl-C is the parent's to handle: it cancels the queue and stops the workers
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")


def spawn_pool(jobs: int) -> ProcessPoolExecutor:
    """A pool of ``jobs`` spawned worker processes that ignore SIGINT."""
    return ProcessPoolExecutor(
        max_workers=jobs, mp_context=mp.get_context("spawn"), initializer=_worker_init
    )


def close_pool(pool: ProcessPoolExecutor, failed: bool) -> None:
    """Shut ``pool`` down: wait for it (``failed`` false), or drop its queue and terminate the
    processes it started (interrupted or failed)."""
    if not failed:
        pool.shutdown(wait=True)
        return
    procs = list(getattr(pool, "_processes", {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        if p.is_alive():
            p.terminate()
    for p in procs:
        p.join(timeout=5)
