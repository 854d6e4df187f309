"""Compile the per-cycle kernels once (``python -m surftrack_env.warmup``).

numba compiles a kernel at its first call and caches the machine code next to the sources
(``surftrack_env/kernels/__pycache__``); every later process loads it in milliseconds. A fresh
checkout therefore spends ≈ 13 s compiling on its first run. ``make setup`` runs this module, and
the test session runs it before its first test, so that processes started with a deadline (a
virtual cell, a training worker) never compile: one short episode of each cell — as-printed and
ideal, on both plants where they apply, tracking and lift-off — calls every kernel with the array
types it always sees.
"""

from __future__ import annotations

import logging
import time

import numpy as np

log = logging.getLogger(__name__)


def warm_up() -> float:
    """Run one short episode of each cell; returns the wall time [s] (≈ 0.5 s once compiled)."""
    from .env import SurfTrackEnv
    from .profiles import SegmentBuilder

    t0 = time.perf_counter()
    profile = (
        SegmentBuilder()
        .flat(8.0)
        .build("warmup", contact_start_mm=2.5, contact_end_mm=4.0, trim_windows_mm=())
    )
    for realism, plant in (
        ("as_printed", "pybullet"),
        ("ideal", "pybullet"),
        ("as_printed", "servo"),
    ):
        env = SurfTrackEnv(profile=profile, realism=realism, plant=plant, action_mode="eps_gains")
        try:
            env.reset(seed=0)
            action = np.zeros(env.action_space.shape, dtype=np.float32)
            while True:
                _, _, terminated, truncated, _ = env.step(action)
                if terminated or truncated:
                    break
        finally:
            env.close()
    dt = time.perf_counter() - t0
    log.info("kernels ready in %.1f s", dt)
    return dt


def main() -> int:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    warm_up()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
