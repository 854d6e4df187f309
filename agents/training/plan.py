"""What a training run is asked for and how it is planned: :class:`TrainRequest` (the command
line's values), :func:`plan_run` → :class:`TrainPlan` (a new run, a resume, a fine-tuning run or
its resume: everything resolved and checked before any process or file is made).
:func:`agents.training.run.train` runs the plan.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from surftrack_env.common.files import sha256_file

from .checkpoints import (
    Checkpoint,
    ResumeError,
    check_budget,
    check_statistics,
    find_checkpoint,
)
from .finetune import (
    DEFAULT_EVAL_PART_SEEDS,
    FINETUNE_EVAL_FREQ,
    FINETUNE_TIMESTEPS,
    FinetuneError,
    FinetuneSource,
    check_finetune_profile,
    check_model_spaces,
    check_overrides,
    check_part_seeds,
    check_posterior_unchanged,
    find_finetune_source,
    finetune_name,
    posterior_of,
    posterior_record,
    scaled_learning_rate,
)
from .sb3_envs import _settings_of, checked_env_kwargs, reserved_set, resolve_env_kwargs
from .sb3_factory import (
    DEFAULT_EVAL_CELLS,
    DEFAULT_EVAL_PROFILES,
    EVAL_CELL_SEED,
    HyperparameterError,
    TrainSpec,
    get_algo,
    load_hyperparams,
    load_selection,
    resolve_spec,
)

log = logging.getLogger(__name__)

__all__ = ["TrainPlan", "TrainRequest", "plan_run"]


@dataclass
class TrainRequest:
    """What ``train/train.py`` asks for (command-line values; None = the default/the run's).

    Attributes:
        algo: algorithm (default ``"ppo"``; on resume, the run's).
        hyperparams_file: zoo-style YAML (default ``train/hyperparams/<algo>.yml``).
        hyperparams, env_kwargs: overrides (``--hyperparams``, ``--env-kwargs``).
        n_timesteps: total env steps (on resume: the new total, default the run's).
        n_envs: parallel training envs.
        seed: base seed (default 0; on resume, the run's). Env ``rank`` is seeded
            ``seed + done steps + rank``.
        log_folder: parent of the run folders (default ``runs``; on resume, the parent of the
            resumed run's folder).
        resume: run folder or checkpoint ``.zip`` to continue from.
        finetune: run folder or model ``.zip`` to fine-tune on ``finetune_profile``
            (:mod:`agents.training.finetune`; ``n_timesteps`` then counts the fine-tuning's own steps,
            default :data:`~agents.training.finetune.FINETUNE_TIMESTEPS`).
        finetune_profile: the part (CSV path or profile spec) of a fine-tuning run; None with a
            posterior (``env_kwargs`` ``randomization: posterior:PATH``): the fine-tuning to an
            identified cell keeps the run's parts (its generator) and draws the cells from the
            posterior.
        eval_part_seeds: printed parts of a fine-tuning run's selection episodes (default
            :data:`~agents.training.finetune.DEFAULT_EVAL_PART_SEEDS`; on resume, the run's).
        update_normalization: a fine-tuning run keeps updating the loaded VecNormalize
            statistics (default: frozen).
        eval_freq: evaluate every this many env steps (≤ 0: no evaluation, no best model;
            None: 20 000, a fine-tuning run 10 000).
        n_eval_episodes: episodes per evaluation (default: one per evaluation profile).
        eval_profiles: profile specs of the evaluation envs (default
            :data:`~agents.training.sb3_factory.DEFAULT_EVAL_PROFILES`; never held-out ones).
        eval_cells: cells drawn from the plausible set (seed
            :data:`~agents.training.sb3_factory.EVAL_CELL_SEED`) that each evaluation profile also
            runs on, besides the nominal cell (0: the nominal cell only; default the
            hyperparameter file's ``selection: eval_cells``, else
            :data:`~agents.training.sb3_factory.DEFAULT_EVAL_CELLS`; on resume, the run's).
        save_freq: checkpoint every this many env steps (≤ 0: only on Ctrl-C; None: as
            ``eval_freq``'s default).
        device: torch device.
        progress_bar: show SB3's tqdm/rich progress bar.
        verbose: SB3 verbosity (1 prints its rollout tables).
        command, args: the command line and the parsed arguments (written to the run folder).
        callbacks: extra SB3 callbacks (tests use one that raises KeyboardInterrupt).
    """

    algo: str | None = None
    hyperparams_file: str | os.PathLike[str] | None = None
    hyperparams: dict[str, Any] = field(default_factory=dict)
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    n_timesteps: int | None = None
    n_envs: int | None = None
    seed: int | None = None
    log_folder: str | os.PathLike[str] | None = None
    resume: str | os.PathLike[str] | None = None
    finetune: str | os.PathLike[str] | None = None
    finetune_profile: str | None = None
    eval_part_seeds: Sequence[int] | None = None
    update_normalization: bool = False
    eval_freq: int | None = None
    n_eval_episodes: int | None = None
    eval_profiles: Sequence[str] | None = None
    eval_cells: int | None = None
    save_freq: int | None = None
    device: str = "cpu"
    progress_bar: bool = True
    verbose: int = 0
    command: str = ""
    args: dict[str, Any] = field(default_factory=dict)
    callbacks: list[BaseCallback] = field(default_factory=list)


@dataclass
class TrainPlan:
    """Everything a run needs, resolved and checked by :func:`plan_run` before any process or
    file is made: the algorithm, the spec, the seed, the evaluation profiles and the source
    checkpoint (a resume); the step frequencies of the evaluations and checkpoints; for a
    fine-tuning run its source model, its changed hyperparameters and its record."""

    algo: str
    spec: TrainSpec
    seed: int
    eval_profiles: list[str]
    source: Checkpoint | None
    eval_freq: int = 20_000
    save_freq: int = 20_000
    #: fine-tuning: the model to start from (its step count restarts at 0) …
    init: FinetuneSource | None = None
    #: … the hyperparameters changed from the loaded model's (processed, for ``cls.load``)
    load_kwargs: dict[str, Any] = field(default_factory=dict)
    #: a fine-tuning run (new or resumed): selection parts, statistics, folder name, record
    eval_part_seeds: list[int] | None = None
    vecnormalize_training: bool = True
    run_name: str | None = None
    finetune: dict[str, Any] | None = None
    #: the model selection's cells besides the nominal one (drawn with ``eval_cell_seed``)
    eval_cells: int = 0
    eval_cell_seed: int = EVAL_CELL_SEED
    #: a run whose domain randomisation draws from a posterior file: its record (path,
    #: sha256, …; ``config.yml`` ``posterior``) …
    posterior: dict[str, Any] | None = None
    #: … the selection's cells then (drawn from the posterior, no nominal cell) …
    eval_cell_list: list[Any] | None = None
    #: … and a part's selection episodes run on the posterior's MAP cell (its cell options)
    part_eval_cell: dict[str, Any] | None = None


def _eval_cells(value: Any, where: str) -> int:
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if not isinstance(value, int) or isinstance(value, bool) or value < 0:
        raise HyperparameterError(
            f"{where}={value!r} must be an integer >= 0 (0: nominal cell only)"
        )
    return int(value)


def _freqs(req: TrainRequest, finetune: bool) -> tuple[int, int]:
    default = FINETUNE_EVAL_FREQ if finetune else 20_000
    ev = req.eval_freq if req.eval_freq is not None else default
    sv = req.save_freq if req.save_freq is not None else default
    return int(ev), int(sv)


def plan_run(req: TrainRequest) -> TrainPlan:
    """Resolve and validate everything a run needs, creating no process and no file."""
    if req.finetune is not None:
        if req.resume is not None:
            raise FinetuneError(
                "--finetune and --resume cannot be combined; to continue a fine-tuning run, "
                "--resume its folder"
            )
        return _plan_finetune(req)
    if (req.finetune_profile is not None or req.eval_part_seeds is not None) and req.resume is None:
        raise FinetuneError(
            "--profile and --eval-part-seeds belong to --finetune RUN (a training run uses "
            "--env-kwargs profile:... and --eval-profiles)"
        )
    if req.update_normalization:
        raise FinetuneError("--update-normalization belongs to --finetune RUN")
    src = find_checkpoint(req.resume) if req.resume is not None else None
    if src is not None and src.config.get("finetune"):
        return _plan_resume_finetune(req, src)
    if req.finetune_profile is not None or req.eval_part_seeds is not None:
        raise FinetuneError(
            "--profile and --eval-part-seeds belong to --finetune RUN; --resume of a training "
            "run keeps its own profiles"
        )
    eval_freq, save_freq = _freqs(req, False)
    if src is not None:
        cfg = src.config
        algo = str(cfg["algo"]).lower()
        get_algo(algo)
        if req.algo is not None and req.algo.lower() != algo:
            raise ResumeError(
                f"--resume {req.resume}: the run was trained with {algo}, not {req.algo}"
            )
        if req.hyperparams or req.env_kwargs or req.hyperparams_file is not None:
            raise ResumeError(
                "a resumed run keeps the hyperparameters and env kwargs of its config.yml; drop "
                "--hyperparams/--env-kwargs/--conf-file, or start a new run to change them"
            )
        total = req.n_timesteps if req.n_timesteps is not None else int(cfg["n_timesteps"])
        check_budget(src, total)
        block = {**dict(cfg["hyperparams"]), "env_kwargs": dict(cfg["env_kwargs"])}
        spec = resolve_spec(algo, block, n_timesteps=total, n_envs=req.n_envs)
        seed = int(req.seed if req.seed is not None else cfg["seed"])
        prev_eval = (cfg.get("eval") or {}).get("profiles")
        profiles = list(req.eval_profiles or prev_eval or DEFAULT_EVAL_PROFILES)
        check_statistics(spec.normalize, src.vecnormalize_path, f"--resume {src.model_path}")
        # a run recorded before the selection's cells was chosen on the nominal cell only
        prev = cfg.get("eval") or {}
        cells = _eval_cells(prev.get("n_cells", 0), f"{src.run_dir}/config.yml eval.n_cells")
        cell_seed = int(prev.get("cell_seed", EVAL_CELL_SEED))
        if req.eval_cells is not None and req.eval_cells != cells:
            raise ResumeError(
                f"--eval-cells {req.eval_cells}: the resumed run chose its best model so far on "
                f"{cells} drawn cell(s); a resume keeps them (start a new run to change them)"
            )
    else:
        algo = (req.algo or "ppo").lower()
        get_algo(algo)
        block = load_hyperparams(algo, req.hyperparams_file)
        spec = resolve_spec(
            algo, block, req.hyperparams, req.env_kwargs, req.n_timesteps, req.n_envs
        )
        seed = int(req.seed if req.seed is not None else 0)
        profiles = list(req.eval_profiles or DEFAULT_EVAL_PROFILES)
        if req.eval_cells is not None:
            cells = _eval_cells(req.eval_cells, "--eval-cells")
        else:
            sel = load_selection(algo, req.hyperparams_file)
            cells = int(sel.get("eval_cells", DEFAULT_EVAL_CELLS))
        cell_seed = EVAL_CELL_SEED
    spec.env_kwargs = checked_env_kwargs(spec.env_kwargs, profiles if eval_freq > 0 else ())
    # a run on a posterior's cells (randomization: posterior:PATH) records the file and selects
    # its best model on the posterior's draws
    if src is not None:
        rec = src.config.get("posterior")
        post = check_posterior_unchanged(rec, f"--resume {src.run_dir}") if rec else None
    else:
        post = posterior_of(spec.env_kwargs, "--env-kwargs randomization")
    return TrainPlan(
        algo,
        spec,
        seed,
        profiles,
        src,
        eval_freq,
        save_freq,
        eval_cells=cells,
        eval_cell_seed=cell_seed,
        posterior=None if post is None else posterior_record(post),
        eval_cell_list=None if post is None else post.draws(cells, cell_seed),
    )


def _default_learning_rate(algo: str, hyperparams: dict[str, Any]) -> Any:
    if "learning_rate" in hyperparams:
        return hyperparams["learning_rate"]
    import inspect

    return inspect.signature(get_algo(algo).__init__).parameters["learning_rate"].default


def _plan_finetune(req: TrainRequest) -> TrainPlan:
    """A new fine-tuning run (:mod:`agents.training.finetune`): checked without a process or a file."""
    base = find_finetune_source(req.finetune)  # type: ignore[arg-type]
    cfg = base.config
    algo = str(cfg["algo"]).lower()
    cls = get_algo(algo)
    if req.algo is not None and req.algo.lower() != algo:
        raise FinetuneError(
            f"--finetune {base.model_path}: the run was trained with {algo}, not {req.algo}; "
            "fine-tuning continues the run's algorithm (drop --algo)"
        )
    if req.hyperparams_file is not None:
        raise FinetuneError(
            "--finetune uses the run's hyperparameters (config.yml); drop --conf-file and change "
            "single values with --hyperparams"
        )
    check_overrides(req.hyperparams, req.env_kwargs)
    env_req = dict(req.env_kwargs)
    # to an identified cell: the posterior's cells (randomization: posterior:PATH) on the
    # run's own parts when no --profile is given
    post = posterior_of(env_req, "--env-kwargs randomization")
    cell_only = post is not None and req.finetune_profile is None
    if (req.eval_profiles or req.eval_cells is not None) and not cell_only:
        raise FinetuneError(
            "--finetune selects its best model on the part itself, on held-out printed parts "
            "(--eval-part-seeds); drop --eval-profiles/--eval-cells (they belong to a "
            "fine-tuning to an identified cell: --env-kwargs randomization:posterior:PATH "
            "without --profile)"
        )
    if cell_only and req.eval_part_seeds is not None:
        raise FinetuneError(
            "--eval-part-seeds belongs to a fine-tuning to one part (--profile); a fine-tuning "
            "to an identified cell selects on --eval-profiles × cells drawn from the posterior "
            "(--eval-cells)"
        )
    prof: Any = None
    if cell_only:
        profile_spec = cfg["env_kwargs"].get("profile", "exp1")
    else:
        profile_spec, prof = check_finetune_profile(req.finetune_profile)
    run_hp = dict(cfg["hyperparams"])
    overrides = dict(req.hyperparams)
    base_lr = _default_learning_rate(algo, run_hp)
    if "learning_rate" not in overrides:
        overrides["learning_rate"] = scaled_learning_rate(base_lr)
    if issubclass(cls, OffPolicyAlgorithm) and "learning_starts" not in overrides:
        overrides["learning_starts"] = 0  # no random warm-up of a trained policy
    env_over = {**env_req, "profile": profile_spec}
    env_over.setdefault("randomize", True)
    block = {**run_hp, "env_kwargs": dict(cfg["env_kwargs"])}
    total = req.n_timesteps if req.n_timesteps is not None else FINETUNE_TIMESTEPS
    spec = resolve_spec(algo, block, overrides, env_over, total, req.n_envs)
    if post is None:  # the run's own randomisation may be a posterior's (a part on its cell)
        post = posterior_of(spec.env_kwargs, f"{base.run_dir}/config.yml env_kwargs")
    eval_freq, save_freq = _freqs(req, True)
    if cell_only:
        prev_eval = (cfg.get("eval") or {}).get("profiles")
        profiles = list(req.eval_profiles or prev_eval or DEFAULT_EVAL_PROFILES)
        spec.env_kwargs = checked_env_kwargs(spec.env_kwargs, profiles if eval_freq > 0 else ())
        n_cells = (
            _eval_cells(req.eval_cells, "--eval-cells")
            if req.eval_cells is not None
            else DEFAULT_EVAL_CELLS
        )
    else:
        spec.env_kwargs = resolve_env_kwargs(spec.env_kwargs)
    check_model_spaces(base.model_path, spec.env_kwargs)
    check_statistics(
        spec.normalize, base.vecnormalize_path, f"--finetune {base.model_path}", FinetuneError
    )
    if cell_only:
        return _plan_cell_finetune(
            req, base, algo, spec, overrides, base_lr, post, profiles, n_cells, eval_freq, save_freq
        )
    seeds = check_part_seeds(
        req.eval_part_seeds if req.eval_part_seeds is not None else DEFAULT_EVAL_PART_SEEDS
    )
    if prof.part_seed is not None and prof.part_seed in seeds:
        log.warning(
            "the selection part seeds include the profile's own printed part (part_seed %d), "
            "the one evaluate.py tests on: the selection is then not held out from that test",
            prof.part_seed,
        )
    reserved = reserved_set(prof)
    if reserved is not None:
        log.warning(
            "fine-tuning on %s, a profile of the committed %s set: it is no longer held out for "
            "the fine-tuned model (the base model's held-out results are unaffected)",
            prof.name,
            reserved,
        )
    load_kwargs: dict[str, Any] = {
        k: spec.algo_kwargs[k] for k in overrides if k in spec.algo_kwargs
    }
    if spec.action_noise is not None and ({"noise_type", "noise_std"} & set(overrides)):
        load_kwargs["action_noise"] = spec.action_noise  # built in _load_for_finetune
    seed = int(req.seed if req.seed is not None else cfg["seed"])
    name = finetune_name(
        base.run_dir, prof.name if post is None else f"{prof.name}_cell_{post.sha256[:8]}"
    )
    record = {
        "name": name,
        "from": {
            "run": str(base.run_dir),
            "model": str(base.model_path),
            "model_sha256": sha256_file(base.model_path),
            "vecnormalize": str(base.vecnormalize_path) if base.vecnormalize_path else None,
            "num_timesteps": base.num_timesteps,
            "algo": algo,
        },
        "profile": {
            "spec": profile_spec,
            "name": prof.name,
            "sha256": prof.sha256,
            "part_seed": prof.part_seed,
            "reserved_set": reserved,
        },
        "learning_rate": spec.hyperparams.get("learning_rate"),
        "base_learning_rate": base_lr,
        "update_normalization": bool(req.update_normalization),
        "eval_part_seeds": seeds,
        **({"posterior": posterior_record(post)} if post is not None else {}),
    }
    return TrainPlan(
        algo,
        spec,
        seed,
        [profile_spec],
        None,
        eval_freq,
        save_freq,
        init=base,
        load_kwargs=load_kwargs,
        eval_part_seeds=seeds,
        vecnormalize_training=bool(req.update_normalization),
        run_name=name,
        finetune=record,
        posterior=None if post is None else posterior_record(post),
        part_eval_cell=None if post is None else _map_options(post, spec.env_kwargs, prof),
    )


def _map_options(post: Any, env_kwargs: dict[str, Any], prof: Any) -> dict[str, Any]:
    """The cell options of the posterior's MAP cell for ``prof``'s settings (a part's
    selection episodes on the identified cell)."""
    return post.map_cell().options(_settings_of(env_kwargs, prof))


def _load_kwargs(spec: TrainSpec, overrides: dict[str, Any]) -> dict[str, Any]:
    """The hyperparameters a fine-tuning changes from the loaded model's (for ``cls.load``)."""
    out: dict[str, Any] = {k: spec.algo_kwargs[k] for k in overrides if k in spec.algo_kwargs}
    if spec.action_noise is not None and ({"noise_type", "noise_std"} & set(overrides)):
        out["action_noise"] = spec.action_noise  # built in _load_for_finetune
    return out


def _plan_cell_finetune(
    req: TrainRequest,
    base: FinetuneSource,
    algo: str,
    spec: TrainSpec,
    overrides: dict[str, Any],
    base_lr: Any,
    post: Any,
    profiles: list[str],
    n_cells: int,
    eval_freq: int,
    save_freq: int,
) -> TrainPlan:
    """A fine-tuning to an identified cell: the run's parts, each episode's cell one sample of
    the posterior, the best model selected on ``profiles`` × ``n_cells`` posterior draws (seed
    :data:`EVAL_CELL_SEED`); folder ``<run>_ft_cell_<sha256[:8] of the posterior>``."""
    if n_cells < 1:
        raise FinetuneError(
            "--eval-cells 0: a fine-tuning to an identified cell selects its best model on "
            "cells drawn from the posterior; give --eval-cells N ≥ 1"
        )
    seed = int(req.seed if req.seed is not None else base.config["seed"])
    name = finetune_name(base.run_dir, f"cell_{post.sha256[:8]}")
    record = {
        "name": name,
        "from": {
            "run": str(base.run_dir),
            "model": str(base.model_path),
            "model_sha256": sha256_file(base.model_path),
            "vecnormalize": str(base.vecnormalize_path) if base.vecnormalize_path else None,
            "num_timesteps": base.num_timesteps,
            "algo": algo,
        },
        "profile": None,
        "parts": spec.env_kwargs.get("profile"),
        "posterior": posterior_record(post),
        "learning_rate": spec.hyperparams.get("learning_rate"),
        "base_learning_rate": base_lr,
        "update_normalization": bool(req.update_normalization),
        "eval_part_seeds": None,
    }
    return TrainPlan(
        algo,
        spec,
        seed,
        profiles,
        None,
        eval_freq,
        save_freq,
        init=base,
        load_kwargs=_load_kwargs(spec, overrides),
        vecnormalize_training=bool(req.update_normalization),
        run_name=name,
        finetune=record,
        eval_cells=n_cells,
        eval_cell_seed=EVAL_CELL_SEED,
        posterior=posterior_record(post),
        eval_cell_list=post.draws(n_cells, EVAL_CELL_SEED),
    )


def _plan_resume_finetune(req: TrainRequest, src: Checkpoint) -> TrainPlan:
    """``--resume`` of a fine-tuning run: its own part, selection parts and statistics rule."""
    cfg = src.config
    ft = dict(cfg["finetune"])
    algo = str(cfg["algo"]).lower()
    get_algo(algo)
    if req.algo is not None and req.algo.lower() != algo:
        raise ResumeError(f"--resume {req.resume}: the run was trained with {algo}, not {req.algo}")
    if req.hyperparams or req.env_kwargs or req.hyperparams_file is not None:
        raise ResumeError(
            "a resumed run keeps the hyperparameters and env kwargs of its config.yml; drop "
            "--hyperparams/--env-kwargs/--conf-file"
        )
    if req.eval_profiles or req.eval_cells is not None:
        raise ResumeError(
            "a fine-tuning run selects on its part (--eval-part-seeds); drop "
            "--eval-profiles/--eval-cells"
        )
    if req.finetune_profile is not None:
        raise ResumeError("a resumed fine-tuning run keeps its part; drop --profile")
    total = req.n_timesteps if req.n_timesteps is not None else int(cfg["n_timesteps"])
    check_budget(src, total)
    block = {**dict(cfg["hyperparams"]), "env_kwargs": dict(cfg["env_kwargs"])}
    spec = resolve_spec(algo, block, n_timesteps=total, n_envs=req.n_envs)
    rec = ft.get("posterior")
    post = check_posterior_unchanged(rec, f"--resume {src.run_dir}") if rec else None
    if post is not None and ft.get("profile") is None:  # to an identified cell, its parts
        return _plan_resume_cell_finetune(req, src, algo, spec, ft, post)
    profile_spec, prof = check_finetune_profile(spec.env_kwargs.get("profile"))
    want = (ft.get("profile") or {}).get("sha256")
    if want and prof.sha256 != want:
        raise ResumeError(
            f"--resume {src.run_dir}: the part {profile_spec} changed since the run started "
            f"(sha256 {prof.sha256[:12]}… vs {str(want)[:12]}…); start a new --finetune"
        )
    spec.env_kwargs = resolve_env_kwargs(spec.env_kwargs)
    check_statistics(spec.normalize, src.vecnormalize_path, f"--resume {src.model_path}")
    prev = (cfg.get("eval") or {}).get("part_seeds") or ft.get("eval_part_seeds")
    seeds = check_part_seeds(
        req.eval_part_seeds
        if req.eval_part_seeds is not None
        else (prev or DEFAULT_EVAL_PART_SEEDS)
    )
    eval_freq, save_freq = _freqs(req, True)
    seed = int(req.seed if req.seed is not None else cfg["seed"])
    ft["eval_part_seeds"] = seeds
    return TrainPlan(
        algo,
        spec,
        seed,
        [profile_spec],
        src,
        eval_freq,
        save_freq,
        eval_part_seeds=seeds,
        vecnormalize_training=bool(ft.get("update_normalization", False)),
        run_name=str(ft.get("name") or f"{src.run_dir.name}"),
        finetune=ft,
        posterior=rec,
        part_eval_cell=None if post is None else _map_options(post, spec.env_kwargs, prof),
    )


def _plan_resume_cell_finetune(
    req: TrainRequest, src: Checkpoint, algo: str, spec: TrainSpec, ft: dict[str, Any], post: Any
) -> TrainPlan:
    """``--resume`` of a fine-tuning to an identified cell: its parts, its selection profiles
    and its posterior draws (the file unchanged, checked by the caller)."""
    cfg = src.config
    if req.eval_part_seeds is not None:
        raise ResumeError("a fine-tuning to an identified cell has no --eval-part-seeds")
    prev = cfg.get("eval") or {}
    profiles = list(prev.get("profiles") or DEFAULT_EVAL_PROFILES)
    cells = _eval_cells(prev.get("n_cells", DEFAULT_EVAL_CELLS), f"{src.run_dir} eval.n_cells")
    cell_seed = int(prev.get("cell_seed", EVAL_CELL_SEED))
    spec.env_kwargs = checked_env_kwargs(spec.env_kwargs, profiles)
    check_statistics(spec.normalize, src.vecnormalize_path, f"--resume {src.model_path}")
    eval_freq, save_freq = _freqs(req, True)
    return TrainPlan(
        algo,
        spec,
        int(req.seed if req.seed is not None else cfg["seed"]),
        profiles,
        src,
        eval_freq,
        save_freq,
        vecnormalize_training=bool(ft.get("update_normalization", False)),
        run_name=str(ft.get("name") or f"{src.run_dir.name}"),
        finetune=ft,
        eval_cells=cells,
        eval_cell_seed=cell_seed,
        posterior=ft.get("posterior"),
        eval_cell_list=post.draws(cells, cell_seed),
    )
