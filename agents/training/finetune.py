"""Fine-tuning a trained tuner to one new part (``train/train.py --finetune RUN --profile PART``)
or to an identified cell (``--finetune RUN --env-kwargs randomization:posterior:PATH``).

What a fine-tuning run is (docs/training.md, "Fine-tuning to a new part"):

- **the start**: a run folder of ``train/train.py`` — its ``best_model.zip`` when present
  (with ``best_vecnormalize.pkl``), else its newest model (``model.zip`` or the checkpoint with
  the most steps) — or one of its ``.zip`` files; the run's ``config.yml`` gives the algorithm,
  the hyperparameters and the env kwargs;
- **the env**: the run's env kwargs with ``profile`` = the part (fixed) and ``randomize=True``
  (as-printed cell: a fresh part seed per episode, mechanism parameters and set-points drawn as in
  training);
- **the algorithm**: the run's, with its hyperparameters, except a learning rate of
  :data:`FINETUNE_LR_SCALE` × the run's (``--hyperparams learning_rate:X`` sets it) and, for
  off-policy algorithms, ``learning_starts: 0`` and an empty replay buffer (no random warm-up
  of a trained policy; the old buffer holds other parts);
- **normalisation**: the run's VecNormalize statistics, frozen by default
  (``--update-normalization`` keeps updating them);
- **model selection**: the part without randomisation on the printed parts of
  :data:`DEFAULT_EVAL_PART_SEEDS` (≥ 2³¹: training draws part seeds in [1, 2³¹ − 1), so never
  these), evaluated once before the first update too, so ``best_model.zip`` is never worse than
  the start on them;
- **the run folder**: ``<log-folder>/<run>_ft_<part>`` (``_2``, ``_3``… when taken), the same
  layout as a training run plus a ``finetune`` block in ``config.yml``; Ctrl-C and
  ``--resume`` work as for training.

**To an identified cell** (docs/training.md, "Tuning for an identified cell"): with
``--env-kwargs randomization:posterior:PATH`` (a ``surftrack-posterior/1`` file,
:mod:`surftrack_env.posterior_file`) and no ``--profile``, the fine-tuning keeps the run's own
parts (its generator) and each episode's cell is one whole sample of the posterior
(:func:`posterior_of`; a no-go file is refused); its best model is selected on the evaluation
profiles × cells drawn from the posterior; the folder is ``<run>_ft_cell_<sha256[:8]>`` and
``config.yml`` records the file's path and sha256 (``posterior``), which a resume checks
(:func:`check_posterior_unchanged`). With ``--profile`` too, one part on the cell's draws,
selected on its held-out prints on the MAP cell.

This module resolves and checks everything without creating a process: the source model, its
spaces against the env's, the profile.
"""

from __future__ import annotations

import logging
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .checkpoints import ResumeError, companions, read_run_config
from .sb3_factory import TrainConfigError

log = logging.getLogger(__name__)

__all__ = [
    "DEFAULT_EVAL_PART_SEEDS",
    "FINETUNE_EVAL_FREQ",
    "FINETUNE_LR_SCALE",
    "FINETUNE_TIMESTEPS",
    "FIXED_ENV_KEYS",
    "FIXED_HYPERPARAMS",
    "FinetuneError",
    "FinetuneSource",
    "check_finetune_profile",
    "check_model_spaces",
    "check_posterior_unchanged",
    "find_finetune_source",
    "finetune_name",
    "posterior_of",
    "posterior_record",
    "scaled_learning_rate",
]

#: Default fine-tuning budget [decisions]: PPO with 2 envs ran 30–37 decisions/s on a shared
#: 2-core machine (≈ 10–11 min with the evaluations; docs/training.md), ≈ 2 min at the quiet
#: machine's ≈ 250 decisions/s.
FINETUNE_TIMESTEPS = 20_000
#: Default evaluation (and checkpoint) interval of a fine-tuning run [decisions].
FINETUNE_EVAL_FREQ = 5_000
#: Learning rate of a fine-tuning run = this × the run's (unless ``learning_rate`` is given).
FINETUNE_LR_SCALE = 1.0 / 3.0
#: Printed parts of the selection episodes: part seeds training never draws
#: (``SurfTrackEnv`` draws them in [1, 2³¹ − 1)), so the selection is on held-out parts.
DEFAULT_EVAL_PART_SEEDS: tuple[int, ...] = (2**31, 2**31 + 1, 2**31 + 2)
#: Env kwargs a fine-tuning run cannot change: the profile is ``--profile``, the others define
#: what the model's actions and observations mean.
FIXED_ENV_KEYS: tuple[str, ...] = (
    "profile",
    "action_mode",
    "decision_interval",
    "tuning_limits",
    "initial_eps",
)
#: Hyperparameters a fine-tuning run cannot change (the network, its inputs, the budget keys
#: that have their own options).
FIXED_HYPERPARAMS: dict[str, str] = {
    "policy": "the network is the trained one",
    "policy_kwargs": "the network is the trained one",
    "normalize": "the run's statistics are loaded (--update-normalization keeps updating them)",
    "env_kwargs": "use --env-kwargs (the profile is --profile)",
    "n_timesteps": "use --timesteps",
    "n_envs": "use --n-envs",
}


class FinetuneError(TrainConfigError):
    """``--finetune`` cannot start (bad run folder or model, mismatched spaces, bad profile)."""


@dataclass
class FinetuneSource:
    """The trained model a fine-tuning run starts from.

    Attributes:
        run_dir: the run folder (its ``config.yml`` describes the model).
        model_path: the ``.zip`` loaded.
        vecnormalize_path: its VecNormalize statistics (None when the run has none).
        num_timesteps: steps the model was trained for.
        config: the run's ``config.yml``.
    """

    run_dir: Path
    model_path: Path
    vecnormalize_path: Path | None
    num_timesteps: int
    config: dict[str, Any]


def _zip_data(path: Path) -> dict[str, Any]:
    """The deserialised ``data`` of an SB3 zip (spaces, num_timesteps …), without a model."""
    from stable_baselines3.common.save_util import load_from_zip_file

    try:
        data, _, _ = load_from_zip_file(path, device="cpu", load_data=True)
    except Exception as exc:  # damaged zips raise BadZipFile, KeyError, ValueError, pickle errors
        raise FinetuneError(
            f"--finetune {path}: not a readable Stable-Baselines3 model "
            f"({type(exc).__name__}: {exc}); pass a run folder of train/train.py or another of "
            "its .zip files"
        ) from exc
    if not isinstance(data, dict) or "observation_space" not in data:
        raise FinetuneError(f"--finetune {path}: the archive has no model data")
    return data


def _steps(path: Path) -> int:
    n = _zip_data(path).get("num_timesteps")
    return int(n) if isinstance(n, int) else 0


def find_finetune_source(path: str | os.PathLike[str]) -> FinetuneSource:
    """The model ``--finetune PATH`` starts from (files are read; no env, no process).

    A run folder gives its ``best_model.zip`` if present, else whichever of ``model.zip`` and
    ``checkpoints/*_steps.zip`` has the most steps; a ``.zip`` gives itself (its run folder is its
    folder, or the one above ``checkpoints/``).

    Raises:
        FinetuneError: nothing at ``path``, no model, an unreadable model or config, missing
            statistics for a run that normalises.
    """
    p = Path(path)
    if not p.exists():
        raise FinetuneError(f"--finetune {p}: no such run folder or model file")
    if p.is_dir():
        run_dir = p
        if (p / "best_model.zip").is_file():
            model = p / "best_model.zip"
        else:
            cands = [q for q in (p / "model.zip",) if q.is_file()] + sorted(
                (p / "checkpoints").glob("*_steps.zip")
            )
            if not cands:
                raise FinetuneError(
                    f"--finetune {p}: the folder holds no model (best_model.zip, model.zip or "
                    "checkpoints/*_steps.zip); pass a run folder of train/train.py"
                )
            model = max(cands, key=_steps)
    else:
        model = p
        if model.suffix != ".zip":
            raise FinetuneError(f"--finetune {p}: expected a run folder or a model .zip")
        run_dir = model.parent.parent if model.parent.name == "checkpoints" else model.parent
    cfg = read_run_config(
        run_dir, f"--finetune {model}", not_found=FinetuneError, invalid=FinetuneError
    )
    steps = _steps(model)
    vn, _ = companions(model)
    if vn is None and model.name == "best_model.zip" and (run_dir / "vecnormalize.pkl").is_file():
        vn = run_dir / "vecnormalize.pkl"
        log.warning("%s: no best_vecnormalize.pkl beside it; using vecnormalize.pkl", model)
    normalize = cfg.get("normalize")
    enabled = normalize.get("enabled") if isinstance(normalize, dict) else bool(normalize)
    if enabled and vn is None:
        raise FinetuneError(
            f"--finetune {model}: the run normalises observations but the VecNormalize "
            "statistics beside the model are missing (best_vecnormalize.pkl, vecnormalize.pkl or "
            "<algo>_vecnormalize_<steps>_steps.pkl)"
        )
    return FinetuneSource(run_dir, model, vn if enabled else None, steps, cfg)


def check_model_spaces(model_path: Path, env_kwargs: Mapping[str, Any]) -> None:
    """Refuse a model whose observation or action space differs from the fine-tuning env's.

    The env is constructed (no cell is built before ``reset``) with ``env_kwargs``.

    Raises:
        FinetuneError: with both spaces and what to do.
    """
    import gymnasium as gym

    import surftrack_env  # noqa: F401 - registers SurfTrack-v0

    data = _zip_data(model_path)
    try:
        env = gym.make("SurfTrack-v0", **env_kwargs)
    except (TypeError, ValueError) as exc:
        raise FinetuneError(f"env_kwargs {dict(env_kwargs)!r}: {exc}") from exc
    try:
        obs_env, act_env = env.observation_space, env.action_space
    finally:
        env.close()
    obs_m, act_m = data.get("observation_space"), data.get("action_space")
    if getattr(obs_m, "shape", None) != obs_env.shape:
        raise FinetuneError(
            f"--finetune {model_path}: the model observes {getattr(obs_m, 'shape', obs_m)} "
            f"but SurfTrack-v0 gives observations of shape {obs_env.shape}; the model was "
            "trained on another environment or observation version — fine-tune a model trained "
            "by this version of train/train.py, or train a new one"
        )
    if getattr(act_m, "shape", None) != act_env.shape:
        raise FinetuneError(
            f"--finetune {model_path}: the model has actions of shape "
            f"{getattr(act_m, 'shape', act_m)} but SurfTrack-v0 with action_mode="
            f"{env_kwargs.get('action_mode')!r} has {act_env.shape} ('eps': 1, 'eps_gains': 4); "
            "the run's config.yml does not describe this model"
        )


def check_finetune_profile(spec: Any) -> tuple[str, Any]:
    """``(spec as stored, Profile)`` of ``--profile``: one fixed part, readable.

    Any single profile is allowed — a CSV of the user's own part, ``exp1``/``exp2``, and the
    committed sets (``heldout:<i>`` included: fine-tuning is specialisation to a new part, and
    the committed held-out parts are the new parts at hand for experiments; such a run is
    recorded in ``config.yml`` and that profile is no longer held out *for the fine-tuned
    model*). A CSV path is stored absolute, so that resume and export find it from anywhere.

    Raises:
        FinetuneError: ``generator`` (not one part), a missing or malformed file, a bad index.
    """
    from surftrack_env.profiles import ProfileError, get_profile

    if spec is None:
        raise FinetuneError(
            "--finetune needs --profile PART (a CSV path, exp1, heldout:<i> …), or a posterior "
            "of an identified cell (--env-kwargs randomization:posterior:PATH) to fine-tune on "
            "the run's own parts"
        )
    s = str(spec).strip()
    if s.partition(":")[0] == "generator":
        raise FinetuneError(
            f"--profile {s!r}: fine-tuning specialises to one part; give a CSV path or a fixed "
            "profile (exp1, exp2, heldout:<i>, validation:<i>), or train on the generator"
        )
    p = Path(s)
    if p.suffix.lower() == ".csv" and not p.is_file():
        raise FinetuneError(f"--profile {s}: no such profile file")
    try:
        prof = get_profile(s)
    except ProfileError as exc:
        raise FinetuneError(f"--profile {s!r}: {exc}") from exc
    if p.is_file():
        s = str(p.resolve())
    return s, prof


def finetune_name(run_dir: Path, profile_name: str) -> str:
    """``<run>_ft_<part>`` (file-name-safe)."""
    part = re.sub(r"[^A-Za-z0-9_.-]+", "_", profile_name).strip("_") or "part"
    return f"{run_dir.resolve().name}_ft_{part}"


def new_named_dir(log_folder: str | os.PathLike[str], name: str) -> Path:
    """Create ``<log_folder>/<name>``, or ``<name>_2``, ``<name>_3`` … if taken."""
    root = Path(log_folder)
    root.mkdir(parents=True, exist_ok=True)
    i = 1
    while True:
        path = root / (name if i == 1 else f"{name}_{i}")
        try:
            path.mkdir()
            return path
        except FileExistsError:
            i += 1


def scaled_learning_rate(value: Any, scale: float = FINETUNE_LR_SCALE) -> Any:
    """The run's ``learning_rate`` (a number or rl-zoo's ``lin_<value>``) × ``scale``."""
    if isinstance(value, bool):
        raise FinetuneError(f"the run's learning_rate {value!r} is not a number")
    if isinstance(value, int | float):
        return float(f"{float(value) * scale:.6g}")
    m = re.fullmatch(r"lin_([-+0-9.eE]+)", str(value).strip())
    if m is None:
        raise FinetuneError(
            f"the run's learning_rate {value!r} cannot be scaled; pass --hyperparams "
            "learning_rate:<value>"
        )
    return f"lin_{float(m.group(1)) * scale:g}"


def check_overrides(hyperparams: Mapping[str, Any], env_kwargs: Mapping[str, Any]) -> None:
    """Refuse ``--hyperparams``/``--env-kwargs`` a fine-tuning run cannot change."""
    for key in hyperparams:
        if key in FIXED_HYPERPARAMS:
            raise FinetuneError(
                f"--finetune: hyperparameter {key!r} cannot change ({FIXED_HYPERPARAMS[key]})"
            )
    for key in env_kwargs:
        if key in FIXED_ENV_KEYS:
            why = (
                "give the part with --profile"
                if key == "profile"
                else "it defines what the model's actions and observations mean"
            )
            raise FinetuneError(f"--finetune: env kwarg {key!r} cannot change ({why})")


def check_part_seeds(seeds: Sequence[Any]) -> list[int]:
    """The selection part seeds as ints ≥ 0 (at least one, no repeats)."""
    out: list[int] = []
    for s in seeds:
        if isinstance(s, bool) or not isinstance(s, int) or s < 0 or s >= 2**63:
            raise FinetuneError(f"--eval-part-seeds: {s!r} is not an integer in [0, 2^63)")
        out.append(int(s))
    if not out or len(set(out)) != len(out):
        raise FinetuneError(f"--eval-part-seeds: give one or more distinct seeds, got {out}")
    return out


def posterior_of(env_kwargs: Mapping[str, Any], where: str, tuning: bool = True) -> Any:
    """The posterior file a run's domain randomisation draws its cells from
    (``randomization: posterior:PATH``, :mod:`surftrack_env.posterior_file`), read and checked,
    with its path made absolute in ``env_kwargs`` (in place, so that the run's record and a
    resume find it from anywhere); None when the randomisation is another.

    Args:
        where: names the option in errors (``--env-kwargs randomization``).
        tuning: refuse a no-go posterior (:meth:`Posterior.require_go`): a tuner is never made
            for a cell the identification could not back.

    Raises:
        FinetuneError: an unreadable or invalid posterior file, or a no-go one.
    """
    from surftrack_env.posterior_file import PosteriorFileError, posterior_path, read_posterior_file

    spec = env_kwargs.get("randomization")
    try:
        path = posterior_path(spec) if isinstance(spec, str) else None
        if path is None:
            return None
        post = read_posterior_file(path)
        if tuning:
            post.require_go(where)
    except PosteriorFileError as exc:
        raise FinetuneError(f"{where}: {exc}") from None
    if isinstance(env_kwargs, dict):
        env_kwargs["randomization"] = f"posterior:{path.resolve()}"
    return post


def posterior_record(post: Any) -> dict[str, Any]:
    """What a run folder's ``config.yml`` records of the posterior it drew its cells from
    (:meth:`~surftrack_env.posterior_file.Posterior.record`, the path absolute)."""
    rec = post.record()
    rec["path"] = str(Path(rec["path"]).resolve()) if rec.get("path") else None
    return rec


def check_posterior_unchanged(record: Mapping[str, Any], where: str) -> Any:
    """The posterior a run recorded, read again; refused when its file changed (another sha256)
    or is gone: a resumed run draws the cells it started with.

    Raises:
        ResumeError: the file is missing, invalid or changed.
    """
    from surftrack_env.posterior_file import PosteriorFileError, read_posterior_file

    path = record.get("path")
    try:
        post = read_posterior_file(str(path))
    except PosteriorFileError as exc:
        raise ResumeError(f"{where}: the run's posterior file: {exc}") from None
    want = record.get("sha256")
    if want and post.sha256 != want:
        raise ResumeError(
            f"{where}: the posterior file {path} changed since the run started (sha256 "
            f"{str(post.sha256)[:12]}… vs {str(want)[:12]}…); start a new --finetune on it"
        )
    return post
