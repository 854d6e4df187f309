"""SB3 callbacks of a training run (composed by :mod:`agents.training.run` and :mod:`agents.training.hpo`).

- :class:`LoggingEvalCallback`: SB3's evaluation with each result through :mod:`logging` and
  TensorBoard per evaluation env, optionally scoring the starting model (fine-tuning);
- :class:`SaveVecNormalizeCallback`: the VecNormalize statistics of a new best model;
- :class:`EpisodeStatsCallback`: per-episode SurfTrack statistics for TensorBoard.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback

from surftrack_env.common.files import atomic_path

__all__ = ["EpisodeStatsCallback", "LoggingEvalCallback", "SaveVecNormalizeCallback"]

log = logging.getLogger(__name__)


class SaveVecNormalizeCallback(BaseCallback):
    """Save the training VecNormalize statistics to ``path`` (used on a new best model, so that
    ``best_model.zip`` has the statistics it was evaluated with: ``best_vecnormalize.pkl``)."""

    def __init__(self, path: str | os.PathLike[str], verbose: int = 0) -> None:
        super().__init__(verbose)
        self.path = Path(path)

    def _on_step(self) -> bool:
        vn = self.model.get_vec_normalize_env()
        if vn is not None:
            with atomic_path(self.path) as tmp:
                vn.save(str(tmp))
        return True


class LoggingEvalCallback(EvalCallback):
    """EvalCallback that reports each evaluation through :mod:`logging` and TensorBoard with the
    return per evaluation env (``eval/return/<profile>``), instead of print.

    ``profile_names[i]`` names eval env ``i`` (one env per profile and cell, ``<profile>@<cell>``,
    see :func:`~agents.training.sb3_envs.make_eval_env`); SB3's own ``evaluations.npz`` lists
    episodes in the order they *finished*, not by env. A recurrent policy is evaluated as SB3's
    ``evaluate_policy`` does: ``model.predict(obs, state=..., episode_start=...)``, the state
    zeroed at each episode's start and advanced once per decision.
    """

    def __init__(
        self,
        *args: Any,
        profile_names: Sequence[str] = (),
        eval_at_start: bool = False,
        **kwargs: Any,
    ) -> None:
        kwargs.setdefault("verbose", 0)
        super().__init__(*args, **kwargs)
        self.profile_names = [str(p) for p in profile_names]
        self.eval_at_start = bool(eval_at_start)
        self.n_evals = 0
        self.eval_wall_s = 0.0
        self.last_returns_by_env: dict[int, list[float]] = {}

    def _log_success_callback(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        super()._log_success_callback(locals_, globals_)
        info = locals_.get("info") or {}
        if locals_.get("done") and "episode" in info:
            self.last_returns_by_env.setdefault(int(locals_["i"]), []).append(
                float(info["episode"]["r"])
            )

    def _on_training_start(self) -> None:
        # fine-tuning: score the starting model too, so that the best model is never worse
        # than it on the evaluation episodes (the history then starts at the start's steps)
        super()._on_training_start()
        if self.eval_at_start and self.eval_freq > 0:
            calls = self.n_calls
            self.n_calls = 0
            try:
                self._on_step()
            finally:
                self.n_calls = calls

    def _name(self, i: int) -> str:
        return self.profile_names[i] if i < len(self.profile_names) else f"env{i}"

    def _on_step(self) -> bool:
        evaluating = self.eval_freq > 0 and self.n_calls % self.eval_freq == 0
        if evaluating:
            self.last_returns_by_env = {}
        best_before = self.best_mean_reward
        t0 = time.perf_counter()
        cont = super()._on_step()
        if evaluating:
            self.eval_wall_s += time.perf_counter() - t0
            self.n_evals += 1
            per = {self._name(i): float(np.mean(r)) for i, r in self.last_returns_by_env.items()}
            for name, value in per.items():
                self.logger.record(f"eval/return/{name}", value)
            log.info(
                "eval %d at %d steps: mean return %.1f over %d episodes (%s)%s",
                self.n_evals,
                self.num_timesteps,
                self.last_mean_reward,
                self.n_eval_episodes,
                ", ".join(f"{k} {v:.1f}" for k, v in sorted(per.items())),
                " — new best" if self.best_mean_reward > best_before else "",
            )
        return cont


class EpisodeStatsCallback(BaseCallback):
    """TensorBoard ``surftrack/*``: mean per-decision force and smoothness reward terms and the
    fraction of episodes ending in a safety termination (force limit or contact loss)."""

    def _on_step(self) -> bool:
        infos = self.locals.get("infos") or []
        dones = self.locals.get("dones")
        for i, info in enumerate(infos):
            terms = info.get("reward_terms")
            if terms:
                self.logger.record_mean("surftrack/reward_force", terms["force"])
                self.logger.record_mean("surftrack/reward_smooth", terms["smooth"])
            if dones is not None and bool(dones[i]):
                self.logger.record_mean("surftrack/terminated", float("termination_reason" in info))
        return True
