"""Run folders and checkpoints of train/train.py: what ``--resume`` and ``--finetune`` read.

Only files are read here (no env, no model is built): a run folder's ``config.yml``, the step
count stored in an SB3 zip, the VecNormalize statistics and replay buffer that belong to a model
file, and the checkpoint a ``--resume PATH`` continues from (:func:`find_checkpoint`).
"""

from __future__ import annotations

import json
import logging
import os
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from surftrack_env.common.config_text import load_yaml

from .sb3_envs import with_legacy_defaults
from .sb3_factory import TrainConfigError

__all__ = [
    "Checkpoint",
    "CheckpointNotFoundError",
    "CorruptCheckpointError",
    "ResumeError",
    "check_budget",
    "check_statistics",
    "check_vecnormalize",
    "companions",
    "find_checkpoint",
    "read_run_config",
    "zip_timesteps",
]

log = logging.getLogger(__name__)


class ResumeError(TrainConfigError):
    """``--resume`` cannot continue from the given path."""


class CheckpointNotFoundError(ResumeError, FileNotFoundError):
    """No run folder / checkpoint at the path, or a folder without any checkpoint."""


class CorruptCheckpointError(ResumeError):
    """A file that is not a readable SB3 checkpoint (or its statistics are unreadable)."""


@dataclass
class Checkpoint:
    """A model to resume from, with the files that belong to it."""

    run_dir: Path
    model_path: Path
    vecnormalize_path: Path | None
    replay_buffer_path: Path | None
    num_timesteps: int
    config: dict[str, Any]


def zip_timesteps(path: Path) -> int:
    """``num_timesteps`` stored in an SB3 zip, reading only its JSON ``data`` entry."""
    try:
        with zipfile.ZipFile(path) as zf:
            data = json.loads(zf.read("data").decode("utf-8"))
    except (OSError, zipfile.BadZipFile, KeyError, ValueError) as exc:
        raise CorruptCheckpointError(
            f"{path}: not a readable Stable-Baselines3 checkpoint ({type(exc).__name__}: {exc}); "
            "pick another checkpoint from the run's checkpoints/ folder"
        ) from exc
    n = data.get("num_timesteps") if isinstance(data, dict) else None
    if not isinstance(n, int) or n < 0:
        raise CorruptCheckpointError(f"{path}: its data has no valid num_timesteps ({n!r})")
    return n


def read_run_config(
    run_dir: Path,
    option: str,
    *,
    not_found: type[TrainConfigError] = CheckpointNotFoundError,
    invalid: type[TrainConfigError] = ResumeError,
) -> dict[str, Any]:
    """The ``config.yml`` of a train/train.py run folder, checked for the keys a run needs.

    Args:
        run_dir: the run folder.
        option: how the user named it, for the messages (``"--resume runs/ppo_1"``).
        not_found, invalid: the error raised when the file is missing / unreadable or incomplete.
    """
    path = run_dir / "config.yml"
    if not path.is_file():
        raise not_found(
            f"{option}: no config.yml in {run_dir}; it needs the run folder written by "
            "train/train.py (its config.yml holds the algorithm, hyperparameters and env kwargs "
            "the model was trained with)"
        )
    try:
        cfg = load_yaml(path.read_text(encoding="utf-8"), where=str(path))
    except (OSError, ValueError) as exc:
        raise invalid(f"{path}: cannot read it ({exc})") from exc
    missing = [
        k
        for k in ("algo", "hyperparams", "env_kwargs", "seed", "n_timesteps")
        if not isinstance(cfg, dict) or k not in cfg
    ]
    if missing:
        raise invalid(f"{path}: not a train/train.py config (missing {', '.join(missing)})")
    if not isinstance(cfg["hyperparams"], dict) or not isinstance(cfg["env_kwargs"], dict):
        raise invalid(f"{path}: hyperparams and env_kwargs must be mappings")
    with_legacy_defaults(cfg["env_kwargs"])
    return cfg


def check_statistics(
    normalize: bool,
    path: Path | None,
    option: str,
    error: type[TrainConfigError] = CheckpointNotFoundError,
) -> None:
    """A model of a run that normalises observations needs its VecNormalize statistics: present
    at ``path`` and readable."""
    if not normalize:
        return
    if path is None:
        raise error(
            f"{option}: the run normalises observations but the VecNormalize statistics beside "
            "the model are missing (best_vecnormalize.pkl, vecnormalize.pkl or "
            "<algo>_vecnormalize_<steps>_steps.pkl)"
        )
    check_vecnormalize(path)


def check_budget(src: Checkpoint, total: int) -> None:
    """A resumed run must have steps left: ``total`` (the new budget) above what ``src`` did."""
    if total <= src.num_timesteps:
        raise ResumeError(
            f"--resume {src.model_path}: it already has {src.num_timesteps} steps and the "
            f"budget is {total}; pass --timesteps T with T > {src.num_timesteps} (the new "
            "total) to train further"
        )


def companions(model: Path) -> tuple[Path | None, Path | None]:
    """(VecNormalize pickle, replay buffer pickle) belonging to a model zip, if present."""
    m = re.fullmatch(r"(.+)_(\d+)_steps\.zip", model.name)
    if m and model.parent.name == "checkpoints":
        prefix, steps = m.group(1), m.group(2)
        vn = model.with_name(f"{prefix}_vecnormalize_{steps}_steps.pkl")
        rb = model.with_name(f"{prefix}_replay_buffer_{steps}_steps.pkl")
    elif model.name == "best_model.zip":
        vn, rb = model.with_name("best_vecnormalize.pkl"), None
    else:
        vn, rb = model.with_name("vecnormalize.pkl"), model.with_name("replay_buffer.pkl")
    return (vn if vn.is_file() else None), (rb if rb is not None and rb.is_file() else None)


def find_checkpoint(path: str | os.PathLike[str]) -> Checkpoint:
    """The checkpoint ``--resume PATH`` continues from.

    A run folder resumes from whichever of ``checkpoints/*_steps.zip`` and ``model.zip`` has the
    most steps; a ``.zip`` from itself (its run folder is its folder, or the one above
    ``checkpoints/``). Only files are read; no env is created.

    Raises:
        CheckpointNotFoundError: nothing at ``path``, no checkpoint, or no ``config.yml``.
        CorruptCheckpointError: the checkpoint is not a readable SB3 zip.
        ResumeError: an unreadable config.
    """
    p = Path(path)
    if not p.exists():
        raise CheckpointNotFoundError(f"--resume {p}: no such run folder or checkpoint file")
    if p.is_dir():
        run_dir = p
        cands = sorted((p / "checkpoints").glob("*_steps.zip")) + [
            q for q in (p / "model.zip",) if q.is_file()
        ]
        if not cands:
            raise CheckpointNotFoundError(
                f"--resume {p}: the folder holds no checkpoint (checkpoints/*_steps.zip or "
                "model.zip)"
            )
        best: tuple[int, Path] | None = None
        errors = []
        for c in cands:
            try:
                n = zip_timesteps(c)
            except CorruptCheckpointError as exc:
                errors.append(str(exc))
                log.warning("skipping %s", exc)
                continue
            if best is None or n > best[0]:
                best = (n, c)
        if best is None:
            raise CorruptCheckpointError(
                f"--resume {p}: no readable checkpoint: " + "; ".join(errors)
            )
        steps, model = best
    else:
        model = p
        if model.suffix != ".zip":
            raise CorruptCheckpointError(
                f"--resume {p}: expected a run folder or an SB3 checkpoint .zip"
            )
        steps = zip_timesteps(model)
        run_dir = model.parent.parent if model.parent.name == "checkpoints" else model.parent
    cfg = read_run_config(run_dir, f"--resume {p}")
    vn, rb = companions(model)
    return Checkpoint(run_dir, model, vn, rb, steps, cfg)


def check_vecnormalize(path: Path) -> None:
    import pickle

    from stable_baselines3.common.vec_env import VecNormalize

    try:
        with path.open("rb") as fh:
            obj = pickle.load(fh)
    except Exception as exc:  # unpickling can raise almost anything on a damaged file
        raise CorruptCheckpointError(
            f"{path}: cannot read the VecNormalize statistics ({type(exc).__name__}: {exc})"
        ) from exc
    if not isinstance(obj, VecNormalize):
        raise CorruptCheckpointError(f"{path}: not a VecNormalize pickle ({type(obj).__name__})")
