"""Where a result came from: the checkout's git state, recorded beside every run's figures
(evaluation reports, the speed benchmark, training runs, a shipped tuner)."""

from __future__ import annotations

import subprocess
from pathlib import Path
from typing import Any

__all__ = ["git_state"]

_REPO = Path(__file__).resolve().parents[2]


def _git(*args: str) -> str | None:
    try:
        r = subprocess.run(["git", *args], cwd=_REPO, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return r.stdout.strip() if r.returncode == 0 else None


def git_state() -> dict[str, Any]:
    """``{"commit": sha, "dirty": bool}`` of the checkout this code runs from (both ``None``
    where git or a checkout is not at hand, e.g. an installed wheel): what
    ``benchmarks/results.py`` shows beside a record."""
    commit = _git("rev-parse", "HEAD")
    status = _git("status", "--porcelain") if commit else None
    return {"commit": commit, "dirty": bool(status) if status is not None else None}
