"""One training run of an SB3 tuner: the run folder of ``docs/interfaces.md``, Ctrl-C and resume.

A run writes ``<log-folder>/<algo>_<id>/``::

    model.zip, vecnormalize.pkl          final model and its VecNormalize statistics
    best_model.zip, best_vecnormalize.pkl  best on the validation profiles × cells, with the statistics
                                         it was evaluated with; evaluations.npz (EvalCallback)
    checkpoints/<algo>_<steps>_steps.zip (+ <algo>_vecnormalize_<steps>_steps.pkl)
    config.yml, args.yml, command.txt, train.log, tb/ (TensorBoard)
    replay_buffer.pkl                    off-policy algorithms only

Ctrl-C (KeyboardInterrupt, also SIGTERM via ``train/train.py``) stops training at the current
step and saves a checkpoint (model, statistics and, off-policy, the replay buffer) and
``model.zip``; ``--resume <run folder or checkpoint>`` continues from it in a *new* run folder
(runs are never modified once finished) with ``reset_num_timesteps=False``, so the step count,
checkpoint names and TensorBoard axes carry on, for the remaining ``n_timesteps − done`` steps.
The best model so far and the evaluation history are carried over.

``--finetune <run folder or .zip> --profile PART`` (:mod:`agents.training.finetune`) starts a new run
folder ``<run>_ft_<part>`` from a trained model, on one part: the same layout, Ctrl-C and resume.
"""

from __future__ import annotations

import logging
import os
import platform
import re
import shutil
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import (
    BaseCallback,
    CallbackList,
    CheckpointCallback,
    ProgressBarCallback,
)
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import SubprocVecEnv, VecEnv

from surftrack_env.common.files import atomic_path, atomic_write_text
from surftrack_env.common.provenance import git_state

from .callbacks import EpisodeStatsCallback, LoggingEvalCallback, SaveVecNormalizeCallback
from .checkpoints import (
    Checkpoint,
    CheckpointNotFoundError,
    CorruptCheckpointError,
    ResumeError,
    find_checkpoint,
)
from .finetune import (
    FinetuneError,
    new_named_dir,
)
from .plan import TrainPlan, TrainRequest, plan_run
from .sb3_envs import (
    close_vec_env,
    eval_cell_draws,
    eval_env_names,
    make_eval_env,
    make_part_eval_env,
    make_train_env,
)
from .sb3_factory import ENV_ID, build_model, dump_yaml, get_algo

log = logging.getLogger(__name__)

__all__ = [
    "Checkpoint",
    "CheckpointNotFoundError",
    "CorruptCheckpointError",
    "FinetuneError",
    "ResumeError",
    "TrainRequest",
    "TrainResult",
    "find_checkpoint",
    "new_run_dir",
    "train",
    "versions",
]


@dataclass
class TrainResult:
    """Outcome of :func:`train`: the run folder, steps reached, whether Ctrl-C stopped it, and
    the wall time / throughput of ``learn`` (evaluations included; ``eval_wall_s`` of them)."""

    run_dir: Path
    num_timesteps: int
    interrupted: bool
    wall_s: float
    env_steps_per_s: float
    eval_wall_s: float


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------


def versions() -> dict[str, str]:
    """Versions that a run depends on (recorded in ``config.yml``)."""
    import gymnasium
    import pybullet  # noqa: F401 - the version comes from the package metadata
    import stable_baselines3
    import torch

    import surftrack_env

    out = {
        "surftrack": surftrack_env.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "gymnasium": gymnasium.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }
    try:
        from importlib.metadata import version

        out["pybullet"] = version("pybullet")
    except Exception:  # metadata missing: not worth failing a run
        pass
    return out


def new_run_dir(log_folder: str | os.PathLike[str], algo: str) -> Path:
    """Create ``<log_folder>/<algo>_<id>`` with the next free id (safe against concurrent runs)."""
    root = Path(log_folder)
    root.mkdir(parents=True, exist_ok=True)
    pat = re.compile(rf"{re.escape(algo)}_(\d+)")
    ids = [int(m.group(1)) for p in root.iterdir() if (m := pat.fullmatch(p.name))]
    i = max(ids, default=0) + 1
    while True:
        path = root / f"{algo}_{i}"
        try:
            path.mkdir()
            return path
        except FileExistsError:
            i += 1


def _space_record(space: Any, bounds: bool) -> dict[str, Any]:
    rec: dict[str, Any] = {"shape": list(space.shape), "dtype": str(space.dtype)}
    if bounds and hasattr(space, "low"):
        rec["low"] = np.asarray(space.low).tolist()
        rec["high"] = np.asarray(space.high).tolist()
    return rec


def _atomic_save(saver: Any, path: Path) -> None:
    """``saver(tmp)`` then rename to ``path`` (SB3 save functions write where they are told)."""
    with atomic_path(path) as tmp:
        saver(str(tmp))


def _load_for_resume(src: Checkpoint, algo: str, env: VecEnv, device: str) -> BaseAlgorithm:
    cls = get_algo(algo)
    try:
        model = cls.load(str(src.model_path), env=env, device=device)
    except Exception as exc:  # SB3 raises ValueError/KeyError/RuntimeError/... on bad archives
        raise CorruptCheckpointError(
            f"{src.model_path}: cannot be loaded as {cls.__name__} ({type(exc).__name__}: {exc})"
        ) from exc
    if isinstance(model, OffPolicyAlgorithm):
        if src.replay_buffer_path is not None:
            model.load_replay_buffer(str(src.replay_buffer_path))
            log.info("replay buffer restored from %s", src.replay_buffer_path)
        else:
            log.warning("no replay buffer beside %s: continuing with an empty one", src.model_path)
    return model


def _load_for_finetune(plan: TrainPlan, env: VecEnv, device: str) -> BaseAlgorithm:
    """The trained model on the fine-tuning envs, with the changed hyperparameters."""
    init = plan.init
    assert init is not None
    cls = get_algo(plan.algo)
    kwargs = dict(plan.load_kwargs)
    noise = kwargs.pop("action_noise", None)
    if noise is not None:
        from stable_baselines3.common.noise import (
            NormalActionNoise,
            OrnsteinUhlenbeckActionNoise,
        )

        n_act = int(np.prod(env.action_space.shape))
        noise_cls = NormalActionNoise if noise[0] == "normal" else OrnsteinUhlenbeckActionNoise
        kwargs["action_noise"] = noise_cls(mean=np.zeros(n_act), sigma=noise[1] * np.ones(n_act))
    try:
        model = cls.load(str(init.model_path), env=env, device=device, **kwargs)
    except Exception as exc:  # SB3 raises ValueError/KeyError/RuntimeError/... on bad archives
        raise FinetuneError(
            f"{init.model_path}: cannot be loaded as {cls.__name__} for fine-tuning "
            f"({type(exc).__name__}: {exc})"
        ) from exc
    return model


def _carry_over_best(src: Checkpoint, run_dir: Path, cb: LoggingEvalCallback) -> None:
    """Start the new run's evaluation history and best model from the source run's."""
    npz = src.run_dir / "evaluations.npz"
    best = src.run_dir / "best_model.zip"
    if npz.is_file():
        try:
            with np.load(npz) as d:
                ts = [int(t) for t in d["timesteps"] if t <= src.num_timesteps]
                k = len(ts)
                cb.evaluations_timesteps = ts
                cb.evaluations_results = [list(map(float, r)) for r in d["results"][:k]]
                cb.evaluations_length = [list(map(int, r)) for r in d["ep_lengths"][:k]]
        except (OSError, KeyError, ValueError) as exc:
            log.warning("cannot read %s (%s): evaluation history starts afresh", npz, exc)
            return
        if best.is_file() and cb.evaluations_results:
            cb.best_mean_reward = max(float(np.mean(r)) for r in cb.evaluations_results)
            shutil.copy2(best, run_dir / "best_model.zip")
            bvn = src.run_dir / "best_vecnormalize.pkl"
            if bvn.is_file():
                shutil.copy2(bvn, run_dir / "best_vecnormalize.pkl")
            log.info("best model so far carried over (mean return %.1f)", cb.best_mean_reward)


def train(req: TrainRequest) -> TrainResult:
    """Run (or resume) one training and write its run folder.

    Raises:
        TrainConfigError (AlgorithmError, HyperparameterError, ResumeError...): bad input,
            raised before any simulation.
    """
    plan = plan_run(req)
    spec, algo, src, init = plan.spec, plan.algo, plan.source, plan.init
    done = src.num_timesteps if src is not None else 0
    env_seed = plan.seed + done
    norm_kw = spec.normalize_kwargs if spec.normalize else None
    do_eval = plan.eval_freq > 0
    part_seeds = plan.eval_part_seeds
    # the validation profiles on the nominal cell and on cells drawn from the plausible set
    # (a run on a posterior's cells: drawn from the posterior, no nominal cell)
    if part_seeds is not None:
        cells = []
    elif plan.eval_cell_list is not None:
        cells = list(plan.eval_cell_list)
    else:
        cells = eval_cell_draws(plan.eval_cells, plan.eval_cell_seed)
    eval_names = (
        [f"part_seed_{s}" for s in part_seeds]
        if part_seeds is not None
        else eval_env_names(plan.eval_profiles, cells)
    )
    n_eval = req.n_eval_episodes or len(eval_names)
    if do_eval and n_eval % len(eval_names):
        log.warning(
            "n_eval_episodes=%d is not a multiple of the %d evaluation envs: some profiles "
            "or parts get more episodes than others",
            n_eval,
            len(eval_names),
        )
    stats = None
    if spec.normalize:
        if src is not None:
            stats = src.vecnormalize_path
        elif init is not None:
            stats = init.vecnormalize_path

    venv = make_train_env(
        spec.env_kwargs,
        spec.n_envs,
        env_seed,
        normalize_kwargs=norm_kw,
        vecnormalize_path=stats,
        vecnormalize_training=plan.vecnormalize_training,
    )
    eval_env: VecEnv | None = None
    file_handler: logging.Handler | None = None
    try:
        if src is not None:
            model = _load_for_resume(src, algo, venv, req.device)
            model.set_random_seed(env_seed)
            model.verbose = req.verbose
        elif init is not None:
            model = _load_for_finetune(plan, venv, req.device)
            model.set_random_seed(env_seed)
            model.verbose = req.verbose
        else:
            model = build_model(spec, venv, plan.seed, req.device, verbose=req.verbose)
        log_folder = req.log_folder
        if log_folder is None:
            if src is not None:
                log_folder = src.run_dir.parent
            elif init is not None:
                log_folder = init.run_dir.parent
            else:
                log_folder = "runs"
        if plan.run_name is not None:
            run_dir = new_named_dir(log_folder, plan.run_name)
        else:
            run_dir = new_run_dir(log_folder, algo)
        file_handler = logging.FileHandler(run_dir / "train.log", encoding="utf-8")
        file_handler.setFormatter(
            logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s")
        )
        logging.getLogger().addHandler(file_handler)
        log.info("run folder %s", run_dir)
        model.tensorboard_log = str(run_dir / "tb")

        cfg: dict[str, Any] = {
            "algo": algo,
            "env_id": ENV_ID,
            "hyperparams": spec.hyperparams,
            "env_kwargs": spec.env_kwargs,
            "seed": plan.seed,
            "n_timesteps": spec.n_timesteps,
            "n_envs": spec.n_envs,
            "vec_env": "subproc" if isinstance(venv.unwrapped, SubprocVecEnv) else "dummy",
            "device": req.device,
            "observation_space": _space_record(venv.observation_space, bounds=False),
            "action_space": _space_record(venv.action_space, bounds=True),
            "normalize": spec.normalize_record(),
            "eval": {
                "profiles": plan.eval_profiles if do_eval else [],
                "freq": plan.eval_freq if do_eval else 0,
                "n_episodes": n_eval if do_eval else 0,
                "deterministic": True,
                **({"part_seeds": part_seeds} if part_seeds is not None else {}),
                **(
                    {
                        "n_cells": plan.eval_cells,
                        "cell_seed": plan.eval_cell_seed,
                        "cells": [c.to_dict() for c in cells],
                        **(
                            {"cell_set": f"posterior:{plan.posterior['path']}"}
                            if plan.posterior is not None
                            else {}
                        ),
                    }
                    if part_seeds is None
                    else {}
                ),
            },
            "checkpoints": {"freq": plan.save_freq},
            "versions": versions(),
            "git": git_state(),
            "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "resumed_from": (
                {"path": str(src.model_path), "run": str(src.run_dir), "num_timesteps": done}
                if src is not None
                else None
            ),
            **({"finetune": plan.finetune} if plan.finetune is not None else {}),
            **({"posterior": plan.posterior} if plan.posterior is not None else {}),
            "training": {"status": "running", "num_timesteps": done},
        }
        atomic_write_text(run_dir / "config.yml", dump_yaml(cfg))
        atomic_write_text(run_dir / "args.yml", dump_yaml(req.args))
        atomic_write_text(run_dir / "command.txt", req.command.rstrip("\n") + "\n")

        pbar = ProgressBarCallback() if req.progress_bar else None
        callbacks: list[BaseCallback] = [EpisodeStatsCallback()]
        if plan.save_freq > 0:
            callbacks.append(
                CheckpointCallback(
                    save_freq=max(plan.save_freq // spec.n_envs, 1),
                    save_path=str(run_dir / "checkpoints"),
                    name_prefix=algo,
                    save_vecnormalize=True,
                )
            )
        eval_cb: LoggingEvalCallback | None = None
        if do_eval:
            if part_seeds is not None:
                part_kw = dict(spec.env_kwargs)
                if plan.part_eval_cell is not None:  # a part on an identified cell: its MAP
                    part_kw["cell"] = {**dict(part_kw.get("cell") or {}), **plan.part_eval_cell}
                eval_env = make_part_eval_env(
                    part_kw,
                    spec.env_kwargs["profile"],
                    part_seeds,
                    plan.seed + 10_000 + done,
                    norm_kw,
                )
            else:
                eval_env = make_eval_env(
                    spec.env_kwargs,
                    plan.eval_profiles,
                    plan.seed + 10_000 + done,
                    norm_kw,
                    cells=cells,
                )
            eval_cb = LoggingEvalCallback(
                eval_env,
                n_eval_episodes=n_eval,
                eval_freq=max(plan.eval_freq // spec.n_envs, 1),
                log_path=str(run_dir),
                best_model_save_path=str(run_dir),
                deterministic=True,
                callback_on_new_best=(
                    SaveVecNormalizeCallback(run_dir / "best_vecnormalize.pkl")
                    if spec.normalize
                    else None
                ),
                profile_names=eval_names,
                eval_at_start=init is not None,
            )
            if src is not None:
                _carry_over_best(src, run_dir, eval_cb)
            callbacks.append(eval_cb)
        callbacks.extend(req.callbacks)
        if pbar is not None:
            callbacks.append(pbar)

        remaining = spec.n_timesteps - done
        log.info(
            "training %s on %s for %d steps (%s, %d env%s)%s",
            algo.upper(),
            ENV_ID,
            remaining,
            cfg["vec_env"],
            spec.n_envs,
            "s" if spec.n_envs > 1 else "",
            f", resuming at {done} steps"
            if src is not None
            else (f", fine-tuning {init.model_path}" if init is not None else ""),
        )
        t0 = time.perf_counter()
        interrupted = False
        try:
            model.learn(
                total_timesteps=remaining,
                callback=CallbackList(callbacks),
                reset_num_timesteps=src is None,
                tb_log_name=algo.upper(),
            )
        except KeyboardInterrupt:
            interrupted = True
            if pbar is not None:
                pbar.on_training_end()
            log.warning("interrupted at %d steps: saving a checkpoint", model.num_timesteps)
        wall = time.perf_counter() - t0
        n = int(model.num_timesteps)
        eval_wall = eval_cb.eval_wall_s if eval_cb is not None else 0.0
        _save_final(model, run_dir, algo, interrupted)
        rate = (n - done) / wall if wall > 0 else 0.0
        cfg["training"] = {
            "status": "interrupted" if interrupted else "finished",
            "num_timesteps": n,
            "wall_s": round(wall, 1),
            "eval_wall_s": round(eval_wall, 1),
            "env_steps_per_s": round(rate, 1),
        }
        atomic_write_text(run_dir / "config.yml", dump_yaml(cfg))
        log.info(
            "%s at %d steps in %.0f s (%.1f env steps/s incl. %.0f s of evaluation); run folder %s",
            "interrupted" if interrupted else "finished",
            n,
            wall,
            rate,
            eval_wall,
            run_dir,
        )
        if interrupted:
            log.warning("continue with: python train/train.py --resume %s", run_dir)
        return TrainResult(run_dir, n, interrupted, wall, rate, eval_wall)
    finally:
        close_vec_env(venv)
        if eval_env is not None:
            eval_env.close()
        if file_handler is not None:
            logging.getLogger().removeHandler(file_handler)
            file_handler.close()


def _save_final(model: BaseAlgorithm, run_dir: Path, algo: str, interrupted: bool) -> None:
    """model.zip (+ vecnormalize.pkl, replay_buffer.pkl); on Ctrl-C also a checkpoint."""
    vn = model.get_vec_normalize_env()
    off_policy = isinstance(model, OffPolicyAlgorithm)
    _atomic_save(model.save, run_dir / "model.zip")
    if vn is not None:
        _atomic_save(vn.save, run_dir / "vecnormalize.pkl")
    if off_policy:
        _atomic_save(model.save_replay_buffer, run_dir / "replay_buffer.pkl")  # type: ignore[attr-defined]
    if interrupted:
        ck = run_dir / "checkpoints"
        ck.mkdir(exist_ok=True)
        n = model.num_timesteps
        _atomic_save(model.save, ck / f"{algo}_{n}_steps.zip")
        if vn is not None:
            _atomic_save(vn.save, ck / f"{algo}_vecnormalize_{n}_steps.pkl")
        if off_policy:
            shutil.copy2(run_dir / "replay_buffer.pkl", ck / f"{algo}_replay_buffer_{n}_steps.pkl")
        log.info("checkpoint %s", ck / f"{algo}_{n}_steps.zip")
