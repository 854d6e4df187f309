"""Memory stays flat over many envs (issue 25, item 4).

Creating and closing ``SurfTrack-v0`` in a loop grew RSS by ≈ 2 MB per cycle: PyBullet's
``createVisualShape`` keeps a reference to the vertex and index lists it is given, and every reset
built the part's visual mesh (surftrack_env/sim/workpiece.py). The mesh is now built only when
something renders."""

from __future__ import annotations

import gc
import os
from pathlib import Path

import gymnasium as gym
import pytest

import surftrack_env  # noqa: F401  (registers SurfTrack-v0)
from surftrack_env.profiles import load_profile_set

_STATM = Path("/proc/self/statm")


def _rss_mb() -> float:
    """Resident set size of this process [MiB] (Linux /proc)."""
    pages = int(_STATM.read_text().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def _cycle(profile, seed: int) -> None:
    """make, reset, 3 steps, close: the loop of the issue."""
    env = gym.make("SurfTrack-v0", profile=profile)
    try:
        env.reset(seed=seed)
        for _ in range(3):
            env.step(env.action_space.sample())
    finally:
        env.close()


def _growth_mb(n: int) -> float:
    """RSS growth [MiB] of `n` cycles after a warm-up (run in a fresh process: the test process
    may hold other tests' threads, a Ray session's among them, that allocate as they please)."""
    profiles = load_profile_set("heldout")[:6]
    for i in range(2 * len(profiles)):  # every profile seen once: its tables and caches built
        _cycle(profiles[i % len(profiles)], i)
    gc.collect()
    before = _rss_mb()
    for i in range(n):
        _cycle(profiles[i % len(profiles)], i)
    gc.collect()
    return _rss_mb() - before


@pytest.mark.skipif(not _STATM.exists(), reason="RSS read from /proc (Linux)")
def test_200_env_cycles_keep_rss_flat() -> None:
    import multiprocessing as mp

    with mp.get_context("spawn").Pool(1) as pool:
        grown = pool.apply(_growth_mb, (200,))
    # the leak grew ≈ 1.6–2.4 MB per cycle (≥ 300 MB here); without it ≈ 3 MB in all
    assert grown < 20.0, f"200 env create/close cycles grew RSS by {grown:.1f} MB"
