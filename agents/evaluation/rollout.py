"""Run one tuner for one episode of ``SurfTrack-v0`` and return the episode's log.

The env must have been made with the tuner's action mode (``tuner.action_mode``) and the env
kwargs it requires (``tuner.env_kwargs``); :func:`make_env_kwargs` merges them with the caller's.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["EpisodeResult", "Tuner", "make_env_kwargs", "run_episode"]


@runtime_checkable
class Tuner(Protocol):
    """What evaluate.py runs (docs/interfaces.md)."""

    name: str
    action_mode: str
    env_kwargs: dict

    def reset(self, env: Any) -> None: ...

    def act(self, obs: np.ndarray) -> np.ndarray: ...


@dataclass
class EpisodeResult:
    """One finished episode.

    Attributes:
        log: per-cycle columns (``surftrack_env.sim.cell.LOG_FIELDS``).
        force_d_n: the episode's set-point F_d [N].
        terminated: ended by a safety termination (force limit or contact loss).
        reason: the termination reason ("" when not terminated).
        n_decisions: agent decisions taken.
        reward: sum of the env's rewards.
        wall_s: wall-clock time of the episode, reset included [s].
        reset_info: the env's reset info (profile, F_d, Δx, cell overrides).
        guard_interventions: the force guard's trips in the episode (``info`` of its last step;
            0 without a guard).
    """

    log: dict[str, np.ndarray]
    force_d_n: float
    terminated: bool
    reason: str
    n_decisions: int
    reward: float
    wall_s: float
    reset_info: dict[str, Any] = field(default_factory=dict)
    guard_interventions: int = 0


def make_env_kwargs(base: Mapping[str, Any], tuner: Tuner, profile: Any) -> dict[str, Any]:
    """gym.make kwargs for `tuner` on `profile`: `base` (the user's), then what the tuner requires
    (it wins, with a warning on a conflict), its action mode, and the profile."""
    kw = dict(base)
    for k, v in (tuner.env_kwargs or {}).items():
        if k in kw and kw[k] != v:
            log.warning(
                "%s requires env kwarg %s=%r; overriding the given %r", tuner.name, k, v, kw[k]
            )
        kw[k] = v
    kw["action_mode"] = tuner.action_mode
    kw["profile"] = profile
    return kw


def run_episode(env: Any, tuner: Tuner, seed: int, max_decisions: int = 1_000_000) -> EpisodeResult:
    """Reset `env` with `seed`, let `tuner` act until the episode ends, return its log.

    Args:
        env: a ``SurfTrack-v0`` env (wrapped or not) made with the tuner's action mode.
        tuner: the tuner; ``reset`` is called with the unwrapped env after ``env.reset``.
        seed: episode seed (sensor noise; cell randomisation when enabled).
        max_decisions: guard against an env that never ends.

    Raises:
        RuntimeError: the episode did not end within `max_decisions`.
    """
    t0 = time.perf_counter()
    obs, info = env.reset(seed=int(seed))
    base = env.unwrapped
    tuner.reset(base)
    terminated = truncated = False
    reason = ""
    total = 0.0
    n = 0
    step_info: dict[str, Any] = {}
    while not (terminated or truncated):
        if n >= max_decisions:
            raise RuntimeError(f"episode did not end within {max_decisions} decisions")
        action = np.asarray(tuner.act(obs), dtype=np.float32).reshape(-1)
        obs, r, terminated, truncated, step_info = env.step(action)
        total += float(r)
        n += 1
        if terminated:
            reason = str(step_info.get("termination_reason", "terminated"))
    return EpisodeResult(
        log=base.episode_log(),
        force_d_n=float(base.force_d_n),
        terminated=bool(terminated),
        reason=reason,
        n_decisions=n,
        reward=total,
        wall_s=time.perf_counter() - t0,
        reset_info=dict(info),
        guard_interventions=int(step_info.get("guard_interventions", 0)),
    )
