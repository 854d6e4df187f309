"""Training, evaluation, export and the searches: what is done *with* the tuners of
:mod:`surftrack_env.tuners` (SB3 training and fine-tuning, the evaluation pipeline and its report,
ONNX/schedule export, Optuna, the CMA-ES references).

This package needs the ``[train]`` extra (torch, Stable-Baselines3, optuna, cma, tqdm,
matplotlib, onnx); the base install (the env, the cell, the driver, the tuners) does not import it.
"""

from __future__ import annotations

import importlib.util

#: The [train] extra's packages that agents/ imports (module names).
TRAIN_MODULES: tuple[str, ...] = (
    "torch",
    "stable_baselines3",
    "optuna",
    "cma",
    "tqdm",
    "matplotlib",
)

_missing = [m for m in TRAIN_MODULES if importlib.util.find_spec(m) is None]
if _missing:
    raise ModuleNotFoundError(
        f"agents/ (training, evaluation, export, searches) needs the [train] extra; missing "
        f"{', '.join(_missing)}: pip install 'surftrack[train]' (the cell's code — "
        "surftrack-drive, surftrack-virtual-cell, surftrack_env.tuners — runs without it)",
        name=_missing[0],
    )
