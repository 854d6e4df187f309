"""Optuna hyperparameter search for SB3 tuners on ``SurfTrack-v0``.

Each trial trains a fresh model for a short budget (``trial_timesteps``) with hyperparameters
drawn by a small per-algorithm sampler (:data:`SAMPLERS`) on top of the algorithm's YAML block,
evaluates it ``n_evaluations`` times on the validation profiles (the same evaluation as training
uses) and reports each evaluation to Optuna, whose pruner (median by default) stops
unpromising trials early. The objective is the last evaluation's mean episode return.

Storage (:func:`make_storage`): Optuna's journal file ``<log-folder>/optuna.journal`` by default,
which several processes on one machine append to under a file lock (nothing to create, so nothing
to race on); ``sqlite:///FILE`` works too (its schema is created under a file lock). For workers
on several machines pass a database URL (``postgresql://user:pw@host/db``, ``mysql+pymysql://...``)
whose study was created once beforehand. The same command then joins the same study
(``load_if_exists=True``; each worker's sampler is seeded from ``seed`` and its process id, so
workers do not draw the same start-up trials). Neither file storage is safe over a network file
system.

The best trial's hyperparameters are written as a zoo-style file
``<log-folder>/optuna/<study>_best.yml`` (usable with ``train.py --conf-file``).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import optuna
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import sync_envs_normalization

from surftrack_env.common.files import atomic_write_text
from surftrack_env.common.jsonio import to_jsonable

from . import sb3_envs as envs
from . import sb3_factory as factory
from .callbacks import LoggingEvalCallback

log = logging.getLogger(__name__)

__all__ = [
    "SAMPLERS",
    "HPORequest",
    "TrialEvalCallback",
    "make_storage",
    "optimize",
    "sample_ppo",
    "sample_recurrentppo",
    "sample_sac",
    "sample_td3",
]

_NETS = {"64x64": [64, 64], "128x128": [128, 128], "256x256": [256, 256]}


def sample_ppo(trial: optuna.Trial, n_envs: int, budget: int) -> dict[str, Any]:
    """PPO hyperparameters. A rollout (``n_steps · n_envs``) is capped at the trial's ``budget``
    and the batch at the rollout (the capped values are what the trial records and uses)."""
    n_steps = trial.suggest_categorical("n_steps", [128, 256, 512, 1024])
    n_steps = min(n_steps, max(budget // n_envs, 8))
    batch_size = trial.suggest_categorical("batch_size", [64, 128, 256])
    net = trial.suggest_categorical("net_arch", list(_NETS))
    return {
        "n_steps": n_steps,
        "batch_size": min(batch_size, n_steps * n_envs),
        "gamma": trial.suggest_categorical("gamma", [0.95, 0.98, 0.99, 0.995]),
        "gae_lambda": trial.suggest_categorical("gae_lambda", [0.9, 0.95, 0.98]),
        "learning_rate": trial.suggest_float("learning_rate", 1e-5, 1e-3, log=True),
        "ent_coef": trial.suggest_float("ent_coef", 1e-8, 1e-2, log=True),
        "clip_range": trial.suggest_categorical("clip_range", [0.1, 0.2, 0.3]),
        "n_epochs": trial.suggest_categorical("n_epochs", [5, 10, 20]),
        "policy_kwargs": {
            "net_arch": _NETS[net],
            "log_std_init": trial.suggest_float("log_std_init", -2.0, 0.0),
        },
    }


def _off_policy_common(trial: optuna.Trial, budget: int) -> dict[str, Any]:
    """Keys SAC and TD3 share (gradient steps = env steps collected, the zoo's usual choice;
    ``learning_starts`` capped at half the trial's ``budget``)."""
    return {
        "learning_rate": trial.suggest_float("learning_rate", 1e-5, 1e-3, log=True),
        "batch_size": trial.suggest_categorical("batch_size", [64, 128, 256, 512]),
        "gamma": trial.suggest_categorical("gamma", [0.95, 0.98, 0.99]),
        "tau": trial.suggest_categorical("tau", [0.005, 0.01, 0.02, 0.05]),
        "learning_starts": min(
            trial.suggest_categorical("learning_starts", [100, 1000, 2000]), budget // 2
        ),
        "train_freq": trial.suggest_categorical("train_freq", [1, 4, 8]),
        "gradient_steps": -1,
    }


def sample_sac(trial: optuna.Trial, n_envs: int, budget: int) -> dict[str, Any]:
    """SAC hyperparameters (gradient steps = env steps collected, the zoo's usual choice;
    ``learning_starts`` capped at half the trial's ``budget``)."""
    net = trial.suggest_categorical("net_arch", list(_NETS))
    return {
        **_off_policy_common(trial, budget),
        "policy_kwargs": {"net_arch": _NETS[net]},
    }


def sample_td3(trial: optuna.Trial, n_envs: int, budget: int) -> dict[str, Any]:
    """TD3 hyperparameters (Gaussian exploration noise of tuned std; ``learning_starts`` capped
    at half the trial's ``budget``)."""
    net = trial.suggest_categorical("net_arch", list(_NETS))
    return {
        **_off_policy_common(trial, budget),
        "noise_type": "normal",
        "noise_std": trial.suggest_float("noise_std", 0.05, 0.5, log=True),
        "policy_kwargs": {"net_arch": _NETS[net]},
    }


def sample_recurrentppo(trial: optuna.Trial, n_envs: int, budget: int) -> dict[str, Any]:
    """RecurrentPPO hyperparameters: PPO's, and the LSTM's size (small: the deployed policy
    runs in a 10 ms cycle)."""
    out = sample_ppo(trial, n_envs, budget)
    out["policy_kwargs"]["lstm_hidden_size"] = trial.suggest_categorical(
        "lstm_hidden_size", [16, 32, 64]
    )
    return out


#: Hyperparameter samplers per algorithm.
SAMPLERS: dict[str, Callable[[optuna.Trial, int, int], dict[str, Any]]] = {
    "ppo": sample_ppo,
    "sac": sample_sac,
    "td3": sample_td3,
    "recurrentppo": sample_recurrentppo,
}


@dataclass
class HPORequest:
    """A hyperparameter search (see the module docstring; CLI: ``train.py --optimize``)."""

    algo: str = "ppo"
    hyperparams_file: str | os.PathLike[str] | None = None
    hyperparams: dict[str, Any] = field(default_factory=dict)
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    n_envs: int | None = None
    n_trials: int = 10
    max_total_trials: int | None = None
    trial_timesteps: int = 20_000
    n_evaluations: int = 2
    storage: str | None = None
    study_name: str | None = None
    log_folder: str | os.PathLike[str] = "runs"
    sampler: str = "tpe"
    pruner: str = "median"
    n_startup_trials: int = 5
    eval_profiles: Sequence[str] | None = None
    n_eval_episodes: int | None = None
    seed: int | None = None
    device: str = "cpu"


class TrialEvalCallback(LoggingEvalCallback):
    """Evaluation that reports to an Optuna trial and stops training when it is pruned."""

    def __init__(self, *args: Any, trial: optuna.Trial, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.trial = trial
        self.is_pruned = False

    def _on_step(self) -> bool:
        evaluating = self.eval_freq > 0 and self.n_calls % self.eval_freq == 0
        cont = super()._on_step()
        if evaluating:
            self.trial.report(self.last_mean_reward, self.n_evals)
            if self.trial.should_prune():
                self.is_pruned = True
                return False
        return cont


def make_storage(url: str) -> optuna.storages.BaseStorage:
    """The Optuna storage for `url`, safe for workers that open it at the same time.

    - a path (no ``://``, e.g. ``runs/optuna.journal``): Optuna's :class:`JournalStorage` on
      that file — appends under a file lock, no schema to create: the storage for several
      processes on one machine (the default);
    - ``sqlite:///FILE``: an RDB storage whose schema is created by one process at a time
      (Optuna's file lock on ``FILE.lock``), with a 60 s busy timeout;
    - any other database URL (``postgresql://…``, ``mysql+pymysql://…``) for workers on several
      machines: create its schema and study once before they start (``optuna create-study
      --storage URL --study-name NAME --direction maximize``, see docs/training.md).
    """
    from optuna.storages.journal import JournalFileBackend, JournalFileOpenLock, JournalStorage

    if "://" not in url:
        path = Path(url)
        path.parent.mkdir(parents=True, exist_ok=True)
        return JournalStorage(JournalFileBackend(str(path), JournalFileOpenLock(f"{path}.lock")))
    if not url.startswith("sqlite:///"):
        return optuna.storages.RDBStorage(url)
    db = Path(url[len("sqlite:///") :])
    db.parent.mkdir(parents=True, exist_ok=True)
    lock = JournalFileOpenLock(f"{db}.lock")  # a lock older than 30 s is stale
    lock.acquire()  # the first worker creates the tables (alembic) while the others wait
    try:
        return optuna.storages.RDBStorage(url, engine_kwargs={"connect_args": {"timeout": 60}})
    finally:
        lock.release()


def _study(req: HPORequest, storage: Any, name: str) -> optuna.Study:
    if req.sampler not in ("tpe", "random"):
        raise factory.TrainConfigError(f"unknown sampler {req.sampler!r}; valid: tpe, random")
    if req.pruner not in ("median", "none"):
        raise factory.TrainConfigError(f"unknown pruner {req.pruner!r}; valid: median, none")
    seed = None if req.seed is None else (req.seed * 100_003 + os.getpid()) % 2**31
    sampler: optuna.samplers.BaseSampler = (
        optuna.samplers.TPESampler(n_startup_trials=req.n_startup_trials, seed=seed)
        if req.sampler == "tpe"
        else optuna.samplers.RandomSampler(seed=seed)
    )
    pruner: optuna.pruners.BasePruner = (
        optuna.pruners.MedianPruner(
            n_startup_trials=req.n_startup_trials, n_warmup_steps=req.n_evaluations // 3
        )
        if req.pruner == "median"
        else optuna.pruners.NopPruner()
    )
    # create_study(load_if_exists=True) is one insert of the study row: two workers meeting here
    # get the same study (Optuna catches the duplicate and loads it)
    return optuna.create_study(
        storage=storage,
        study_name=name,
        direction="maximize",
        sampler=sampler,
        pruner=pruner,
        load_if_exists=True,
    )


def optimize(req: HPORequest) -> optuna.Study:
    """Run ``n_trials`` trials of a (possibly shared) study; returns the study.

    Raises:
        TrainConfigError: bad algorithm, hyperparameters, env kwargs or profiles (before any
            trial starts).
    """
    algo = req.algo.lower()
    factory.get_algo(algo)
    if algo not in SAMPLERS:
        raise factory.TrainConfigError(
            f"no hyperparameter sampler for {algo}; valid: {', '.join(SAMPLERS)}"
        )
    if req.trial_timesteps < 1 or req.n_evaluations < 1 or req.n_trials < 1:
        raise factory.TrainConfigError(
            "--trial-timesteps, --n-evaluations and --n-trials must be >= 1"
        )
    block = factory.load_hyperparams(algo, req.hyperparams_file)
    base = factory.resolve_spec(
        algo, block, req.hyperparams, req.env_kwargs, req.trial_timesteps, req.n_envs
    )
    profiles = list(req.eval_profiles or factory.DEFAULT_EVAL_PROFILES)
    env_kwargs = envs.checked_env_kwargs(base.env_kwargs, profiles)
    n_eval = req.n_eval_episodes or len(profiles)
    full_budget = int(block.get("n_timesteps", req.trial_timesteps))
    base_block = {**block, **req.hyperparams}
    base_block.pop("env_kwargs", None)

    log_folder = Path(req.log_folder)
    log_folder.mkdir(parents=True, exist_ok=True)
    url = req.storage or str((log_folder / "optuna.journal").resolve())
    name = req.study_name or f"surftrack-{algo}"
    study = _study(req, make_storage(url), name)
    log.info("study %r on %s: %d trials so far", name, url, len(study.trials))

    def objective(trial: optuna.Trial) -> float:
        sampled = SAMPLERS[algo](trial, base.n_envs, req.trial_timesteps)
        hp = {**base_block, **sampled, "env_kwargs": env_kwargs}
        spec: factory.TrainSpec = factory.resolve_spec(
            algo, hp, n_timesteps=req.trial_timesteps, n_envs=base.n_envs
        )
        trial.set_user_attr("hyperparams", to_jsonable(spec.hyperparams))
        seed = (req.seed or 0) + 1_000 * trial.number
        norm_kw = spec.normalize_kwargs if spec.normalize else None
        venv = envs.make_train_env(env_kwargs, spec.n_envs, seed, normalize_kwargs=norm_kw)
        eval_env = envs.make_eval_env(env_kwargs, profiles, seed + 10_000, norm_kw)
        try:
            model = factory.build_model(spec, venv, seed, req.device, verbose=0)
            cb = TrialEvalCallback(
                eval_env,
                trial=trial,
                n_eval_episodes=n_eval,
                eval_freq=max(req.trial_timesteps // req.n_evaluations // spec.n_envs, 1),
                deterministic=True,
            )
            model.learn(req.trial_timesteps, callback=cb)
            if cb.is_pruned:
                raise optuna.TrialPruned()
            if cb.n_evals == 0:  # the budget ended before the first evaluation
                if spec.normalize:
                    sync_envs_normalization(venv, eval_env)
                mean, _ = evaluate_policy(model, eval_env, n_eval_episodes=n_eval)
                return float(mean)
            return float(cb.last_mean_reward)
        except (AssertionError, ValueError) as exc:  # e.g. NaN in a diverging trial
            if isinstance(exc, factory.TrainConfigError):
                log.warning("trial %d: %s", trial.number, exc)
            else:
                log.warning("trial %d diverged (%s): pruned", trial.number, exc)
            raise optuna.TrialPruned() from exc
        finally:
            envs.close_vec_env(venv)
            eval_env.close()

    callbacks = []
    if req.max_total_trials is not None:
        callbacks.append(
            optuna.study.MaxTrialsCallback(
                req.max_total_trials,
                states=(optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED),
            )
        )
    try:
        study.optimize(objective, n_trials=req.n_trials, callbacks=callbacks, gc_after_trial=True)
    finally:
        _write_best(study, log_folder, name, algo, env_kwargs, full_budget)
    return study


def _write_best(
    study: optuna.Study,
    log_folder: Path,
    name: str,
    algo: str,
    env_kwargs: dict[str, Any],
    n_timesteps: int,
) -> None:
    states = [t.state for t in study.trials]
    counts = {s.name.lower(): states.count(s) for s in set(states)}
    log.info("study %r: %s", name, counts)
    try:
        best = study.best_trial
    except ValueError:
        log.warning("study %r has no completed trial yet", name)
        return
    hp = dict(best.user_attrs.get("hyperparams") or {})
    hp["n_timesteps"] = n_timesteps
    hp["env_kwargs"] = env_kwargs
    out = log_folder / "optuna" / f"{name}_best.yml"
    out.parent.mkdir(parents=True, exist_ok=True)
    header = (
        f"# best trial {best.number} of study {name!r}: mean validation return "
        f"{best.value:.2f}\n# train with: python train/train.py --algo {algo} --conf-file {out}\n"
    )
    atomic_write_text(out, header + factory.dump_yaml({factory.ENV_ID: hp}))
    log.info("best trial %d (%.2f): %s → %s", best.number, best.value, best.params, out)
