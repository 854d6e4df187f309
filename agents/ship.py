"""Ship a trained tuner with the package: a run's validation-selected model, its ONNX policy and
where both came from, in one folder under ``assets/tuners/`` (``train/ship_tuner.py``).

A user evaluates a shipped tuner (``train/evaluate.py --model assets/tuners/NAME``) and drives it
(``surftrack-drive --onnx assets/tuners/NAME/policy.onnx``, the base install) without training.
The folder holds:

- ``model.zip``, ``vecnormalize.pkl``, ``config.yml``: the run's chosen model (``best_model.zip``
  where the run evaluated, else its final one) with its normalisation and the run's config, so the
  folder loads as a run folder (its env kwargs, observation version and tuning limits);
- ``policy.onnx``, ``policy.json``: that model exported (:func:`agents.export.export_onnx`);
- ``PROVENANCE.json`` (``kind: shipped_tuner``): the training command, its git commit and date,
  the budget and seed, the env kwargs it trained on, the export's command, the shipping commit,
  and the SHA-256 of every file (a test checks them);
- ``README.md``: the commands above.

The folder is written beside and renamed into place, so a failed ship leaves the old one whole.
"""

from __future__ import annotations

import json
import logging
import shlex
import shutil
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import yaml

from surftrack_env.common.files import atomic_path, sha256_file
from surftrack_env.common.provenance import git_state

from .export import ExportError, export_onnx, load_model

__all__ = ["PROVENANCE", "ShipError", "ship_tuner"]

log = logging.getLogger(__name__)

PROVENANCE = "PROVENANCE.json"


class ShipError(ExportError):
    """A run that cannot be shipped (no model, no config), or an unwritable target."""


def _chosen(run: Path) -> tuple[Path, Path]:
    for model, vn in (
        ("best_model.zip", "best_vecnormalize.pkl"),
        ("model.zip", "vecnormalize.pkl"),
    ):
        if (run / model).is_file():
            if not (run / vn).is_file():
                raise ShipError(f"{run}: {model} has no {vn} beside it; the run is incomplete")
            return run / model, run / vn
    raise ShipError(
        f"{run}: no best_model.zip or model.zip; give a finished train/train.py run folder"
    )


def _portable(command: str) -> str:
    """A recorded training command with the interpreter as ``python`` and the paths inside its
    checkout relative to it (the checkout is where its ``train/train.py`` lies), so the README
    reads on any machine."""
    tokens = shlex.split(command)
    root = next(
        (
            Path(t).parent.parent
            for t in tokens
            if t.endswith("train/train.py") and Path(t).is_absolute()
        ),
        None,
    )
    out = []
    for i, t in enumerate(tokens):
        if i == 0 and Path(t).name.startswith("python"):
            out.append("python")
        elif root is not None and Path(t).is_absolute() and Path(t).is_relative_to(root):
            out.append(str(Path(t).relative_to(root)))
        else:
            out.append(t)
    return shlex.join(out)


def _readme(name: str, doc: dict[str, Any]) -> str:
    t = doc["training"]
    return f"""# Shipped tuner `{name}`

Trained by `{t["command"]}` (commit {t["git"].get("commit") or "not recorded"}, {t["created"]};
{t["n_timesteps"]} decisions, seed {t["seed"]}), shipped by `{doc["command"]}`. The files'
SHA-256 and the env it trained on: `{PROVENANCE}`. Its measured numbers: docs/results.md.

Evaluate it (no training):

    python train/evaluate.py --model assets/tuners/{name} --profiles exp1,exp2 --eps 0 --seeds 1

Drive it (the base install; a dry run first, against `surftrack-virtual-cell` or the robot):

    surftrack-drive --profile exp1 --onnx assets/tuners/{name}/policy.onnx --dry-run
"""


def ship_tuner(run: str | Path, out: str | Path, *, command: str, profile: str = "exp1") -> Path:
    """Copy ``run``'s chosen model into ``out`` with its ONNX export and provenance.

    Args:
        run: a finished ``train/train.py`` run folder.
        out: the shipped folder (replaced whole when it exists).
        command: the command line that shipped it (provenance).
        profile: the profile the ONNX export is reset on (its base gains; any part can run it).

    Returns:
        ``out``.

    Raises:
        ShipError: no chosen model or config in ``run``.
    """
    run, out = Path(run), Path(out)
    try:
        cfg = yaml.safe_load((run / "config.yml").read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ShipError(
            f"{run}: cannot read its config.yml ({exc}); give a train/train.py run"
        ) from exc
    if not isinstance(cfg, dict):
        raise ShipError(f"{run}/config.yml is not a mapping; give a train/train.py run folder")
    model, vn = _chosen(run)
    tmp = out.with_name(f".{out.name}.partial")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        shutil.copyfile(model, tmp / "model.zip")
        shutil.copyfile(vn, tmp / "vecnormalize.pkl")
        shutil.copyfile(run / "config.yml", tmp / "config.yml")
        m = load_model(tmp)
        export_onnx(m, tmp / "policy.onnx", profile, command=command)
        cmd_file = run / "command.txt"
        doc: dict[str, Any] = {
            "kind": "shipped_tuner",
            "name": out.name,
            "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "command": command,
            "git": git_state(),
            "training": {
                "run": run.name,
                "model": model.name,
                "command": _portable(cmd_file.read_text().strip()) if cmd_file.is_file() else None,
                "command_as_run": cmd_file.read_text().strip() if cmd_file.is_file() else None,
                "git": cfg.get("git") or {},
                "created": cfg.get("created"),
                "algo": cfg.get("algo"),
                "seed": cfg.get("seed"),
                "n_timesteps": cfg.get("n_timesteps"),
                "env_kwargs": cfg.get("env_kwargs"),
            },
        }
        (tmp / "README.md").write_text(_readme(out.name, doc))
        doc["files"] = {p.name: sha256_file(p) for p in sorted(tmp.iterdir()) if p.is_file()}
        with atomic_path(tmp / PROVENANCE) as p:
            p.write_text(json.dumps(doc, indent=2) + "\n")
        if out.exists():
            old = out.with_name(f".{out.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            out.rename(old)
            tmp.rename(out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    log.info("shipped %s (%s) into %s", run, model.name, out)
    return out
