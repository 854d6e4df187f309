"""The drive log: one row per control cycle, flushed as written (a crash leaves every finished
cycle on disk), with the run's configuration first and its summary last — a pass log
(:mod:`surftrack_env.pass_log`, ``surftrack-pass-log/1``: the simulated pass writes the same
format; :func:`~surftrack_env.pass_log.read_pass_log` reads and checks it).

Formats: CSV (any suffix but ``.jsonl``; written and read with :mod:`csv`, header and summary as
``#`` comment lines, so ``pandas.read_csv(path, comment="#")`` reads it) or JSON lines
(``.jsonl``: ``{"type": "header"|"cycle"|"summary", ...}``). Columns: :data:`LOG_COLUMNS`.
:func:`read_drive_log` reads both back; :func:`drive_log_columns` turns the rows into the
simulated cell's kind of log (column → array, ``phase`` as :class:`~surftrack_env.episode.Phase`
integers), so ``agents.evaluation.metrics`` selects a drive log's samples as it selects a simulated one's.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np

from ..episode import PHASES
from ..pass_log import pass_log_header
from .errors import DriverConfigError

__all__ = ["LOG_COLUMNS", "DriveLog", "drive_log_columns", "read_drive_log"]

LOG_COLUMNS: tuple[str, ...] = (
    "cycle",
    "t_s",
    "phase",
    "force_d_n",
    "x_d_mm",
    "x_c_mm",
    "z_c_mm",
    "force_n",
    "fx_n",
    "fy_n",
    "fz_n",
    "eps",
    "kp",
    "ki",
    "kd",
    "guard_kp_factor",
    *(f"q_meas_{i}" for i in range(1, 7)),
    *(f"q_cmd_{i}" for i in range(1, 7)),
    "tool_x_mm",
    "tool_y_mm",
    "tool_z_mm",
    "tracking_mm",
    "sensor_seq",
    "sensor_age_ms",
    "state_age_ms",
    "lateness_ms",
    "period_ms",
    "sensor_wait_ms",
    "compute_ms",
    "send_ms",
    "busy_ms",
    "flags",
    "event",
)
"""Drive-log columns. phase: the cycle's label, the episode's phase *after* the cycle
(``"approach"``, ``"track"``, ``"retract"``, ``"done"``: :data:`~surftrack_env.episode.PHASES`,
the simulated cell's convention); force_d_n: the set-point F_d of the cycle [N];
x_d/x_c/z_c/force_n are the controller's (x_c, z_c: ball centre of θ_c in {P}; force_n: F_n of
eq. (4)); fx..fz the sensor force in {S} [N]; q_* [rad];
tool_*: FK of the command in {P} [mm]; tracking_mm: measured vs previous command [mm]; timing in
ms (:mod:`.timing`); flags: :class:`~.safety.CycleFlag` bits; event: the phase change or the stop
reason of the cycle."""

_TEXT_COLUMNS = ("phase", "event", "segment")
_INT_COLUMNS = ("cycle", "flags", "sensor_seq")


class DriveLog:
    """Per-cycle log, one line per cycle, flushed as written (see the module docstring).

    Args:
        path: the file (its folder is created); ``.jsonl`` → JSON lines, else CSV.
        columns: the columns, in file order (default :data:`LOG_COLUMNS`; an identification
            pass adds :data:`~surftrack_env.pass_log.IDENT_COLUMNS`).
    """

    def __init__(self, path: str | os.PathLike[str], columns: Sequence[str] = LOG_COLUMNS) -> None:
        cols = tuple(columns)
        missing = [c for c in LOG_COLUMNS if c not in cols]
        if missing:
            raise DriverConfigError(f"a drive log needs the columns {missing} (LOG_COLUMNS)")
        self.columns = cols
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.jsonl = self.path.suffix.lower() == ".jsonl"
        self._fh: IO[str] | None = open(  # noqa: SIM115 - closed by close()
            self.path, "w", encoding="utf-8", newline=""
        )
        self._csv = csv.writer(self._fh, lineterminator="\n")
        self._cells: list[str] = [""] * len(cols)  # reused by every row
        self.rows = 0

    def _open_file(self) -> IO[str]:
        if self._fh is None:
            raise DriverConfigError(f"drive log {self.path} is closed")
        return self._fh

    def _write(self, line: str) -> None:
        fh = self._open_file()
        fh.write(line + "\n")
        fh.flush()

    def _write_cells(self, cells: Sequence[str]) -> None:
        fh = self._open_file()
        self._csv.writerow(cells)
        fh.flush()

    def _write_meta(self, kind: str, meta: Mapping[str, Any]) -> None:
        if self.jsonl:
            self._write(json.dumps({"type": kind, **meta}, default=str))
        else:
            self._write(f"# {kind} " + json.dumps(meta, default=str))

    def header(self, meta: dict[str, Any]) -> None:
        """Write the run's configuration (first line) and, for CSV, the column names: the pass
        log's header (:func:`~surftrack_env.pass_log.pass_log_header`, ``source`` "driver"),
        with ``meta`` over it."""
        base = pass_log_header(self.columns, "driver", text_columns=_TEXT_COLUMNS)
        self._write_meta("header", {**base, **meta})
        if not self.jsonl:
            self._write_cells(self.columns)

    def row(self, values: dict[str, Any]) -> None:
        """Write one cycle (missing columns are empty / null)."""
        if self.jsonl:
            rec = {"type": "cycle"}
            for c in self.columns:
                v = values.get(c)
                rec[c] = None if isinstance(v, float) and not math.isfinite(v) else v
            self._write(json.dumps(rec))
        else:
            cells = self._cells
            for i, c in enumerate(self.columns):
                cells[i] = _csv_cell(values.get(c))
            self._write_cells(cells)
        self.rows += 1

    def summary(self, summary: dict[str, Any]) -> None:
        """Write the end-of-run summary (last line), with ``rows``, the cycle rows written (the
        pass log's end: a log without it was cut short)."""
        self._write_meta("summary", {**summary, "rows": self.rows})

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


def _csv_cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.9g}"
    return str(v)


def _csv_value(column: str, text: str) -> Any:
    if column in _TEXT_COLUMNS:
        return text
    if column in _INT_COLUMNS:
        return int(text) if text else None
    return float(text) if text else None


def read_drive_log(path: str | os.PathLike[str]) -> tuple[dict, list[dict[str, Any]], dict | None]:
    """Read a drive log back: (header, cycle rows, summary or ``None`` if the run died first).

    CSV cells come back as float (or '' → ``None``; ``phase``/``event`` as str, ``cycle``/
    ``flags``/``sensor_seq`` as int).
    """
    p = Path(path)
    header: dict = {}
    summary: dict | None = None
    rows: list[dict[str, Any]] = []
    lines = p.read_text(encoding="utf-8").splitlines()
    if p.suffix.lower() == ".jsonl":
        for ln in lines:
            if not ln.strip():
                continue
            rec = json.loads(ln)
            kind = rec.pop("type")
            if kind == "header":
                header = rec
            elif kind == "summary":
                summary = rec
            else:
                rows.append(rec)
        return header, rows, summary
    table: list[str] = []
    for ln in lines:
        if ln.startswith("# header "):
            header = json.loads(ln[len("# header ") :])
        elif ln.startswith("# summary "):
            summary = json.loads(ln[len("# summary ") :])
        elif ln:
            table.append(ln)
    reader = csv.reader(table)
    cols = next(reader, None)
    if cols is not None:
        for cells in reader:
            rows.append({c: _csv_value(c, v) for c, v in zip(cols, cells, strict=True)})
    return header, rows, summary


def drive_log_columns(rows: Sequence[Mapping[str, Any]]) -> dict[str, np.ndarray]:
    """The rows of :func:`read_drive_log` as columns: ``phase`` → :class:`~surftrack_env.episode.
    Phase` integers (as the simulated cell's log), ``event`` → str, the others → float (a missing
    value NaN)."""
    out: dict[str, np.ndarray] = {}
    for c in LOG_COLUMNS:
        vals = [r.get(c) for r in rows]
        if c == "phase":
            out[c] = np.array([PHASES.index(v) for v in vals], dtype=int)
        elif c == "event":
            out[c] = np.array(["" if v is None else str(v) for v in vals], dtype=object)
        else:
            out[c] = np.array([math.nan if v is None else v for v in vals], dtype=float)
    return out
