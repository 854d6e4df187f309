"""The pass log: one per-cycle format for the simulated cell and the real one (the driver).

A pass is one run of the force loop on a cell — a drive on the robot (``surftrack-drive``), a drive
against the virtual cell, or an episode of the in-process simulator. Each writes the same file,
so what reads a log (the identification of issue 33, the evaluation's statistics) reads either.

**The file** (CSV, UTF-8, ``\\n`` line ends)::

    # header {"schema": "surftrack-pass-log/1", "source": "driver", "columns": [...], ...}
    cycle,t_s,phase,force_d_n,...          <- the column names, as "columns" lists them
    1,0.01,approach,15,...                 <- one row per control cycle, cycle = 1, 2, 3, ...
    ...
    # summary {"rows": 4123, ...}          <- last line: the end of the pass

- The **header is the first line**, a ``#`` comment holding one JSON object, not a sidecar: the
  log is one file, so a header cannot be lost, swapped or left stale beside its rows; the driver
  flushes it before the first cycle, so even a pass killed at once is recognisable; and the
  drive log already had this shape, so ``pandas.read_csv(path, comment="#")`` and
  :func:`surftrack_env.driver.log.read_drive_log` read a pass log unchanged. Its keys:
  ``schema`` (:data:`PASS_LOG_SCHEMA`), ``source`` (``"driver"`` or ``"sim"``), ``columns`` (every
  column, in file order: :data:`PASS_LOG_COLUMNS` and the source's own), ``text_columns`` (the
  columns that are not numbers), and what the writer records of the run (the profile, the
  configuration, the gains' source, the cell).
- **Rows**: a number in a numeric column, empty where the cycle had none (NaN; e.g. a retract
  cycle has no controller force); ``phase`` is the name (:data:`~surftrack_env.episode.PHASES`).
- The **summary is the last line** and holds ``rows``, the number of cycle rows. The simulator
  writes the whole file at once, atomically (:func:`write_pass_log`, through
  :func:`~surftrack_env.common.files.atomic_path`); the driver flushes row by row
  (:class:`~surftrack_env.driver.log.DriveLog`), so a crash leaves every finished cycle on disk
  but no summary.

**Reading** (:func:`read_pass_log`) checks, each failure a :class:`PassLogError` naming the file,
the line and what to do: the schema (a first line that is no header, an unknown schema, the
drive log of before this format); the columns (a required one missing, a column line other than
the header's list); every row (the number of cells, a number that does not parse, an unknown
phase, no cycle/time/phase); the cycle count (1, 2, 3, … with no gap and no repeat); and the end:
a **truncated** file — no summary line, a last line cut short (no line end), or a summary whose
``rows`` is not the count read — is an error unless ``allow_truncated=True``, which returns the
whole rows read and ``truncated=True`` (a pass that stopped mid-way is still a record of the
cycles it ran). JSON lines (a ``.jsonl`` drive log, ``{"type": "header"|"cycle"|"summary"}``) are
read and checked the same way.

**Columns** (:data:`PASS_LOG_COLUMNS`, in every pass log; frames and units):

- ``cycle`` (1, 2, …), ``t_s`` (the cycle's time since the run started [s]), ``phase`` (the
  episode's phase after the cycle's update, the one labelling convention of
  :mod:`surftrack_env.episode`);
- ``force_d_n``: the set-point F_d in force during the cycle [N];
- ``force_n``: the measured normal force F_n the controller used (eq. (4)) [N];
- ``x_d_mm``: the controller's desired x [mm in {P}];
- ``eps``, ``kp``, ``ki``, ``kd``: the gains the cycle ran with (after the guard's factor);
- ``guard_kp_factor``: the force guard's factor on the tuner's K_p, K_i, K_d in the cycle
  (:mod:`surftrack_env.guard`; 1.0 exactly where it did not act, or where no guard ran);
- ``q_cmd_1..6``: the joint command sent in the cycle [rad]; ``q_meas_1..6``: the joint angles
  the cycle read (the robot's joint state; in the simulator the link's delayed read) [rad].

Optional columns a source adds (declared in ``columns``): the simulator's ``force_true_n`` (the
true normal contact force [N], which no real cell has), ``x_c_mm`` and its controller internals;
the driver's sensor force ``fx_n..fz_n`` in {S} [N], timing [ms], ``flags`` and ``event``.

**The identification pass** (:mod:`surftrack_env.ident_pass`; the driver's ``--identify`` and
the simulated pass write the same) adds :data:`IDENT_COLUMNS`: ``segment`` (the program's
segment of the cycle, a text column of :data:`~surftrack_env.ident_pass.SEGMENTS` names — read
back as :class:`~surftrack_env.ident_pass.Segment` integers, an empty cell or a log without the
column as ``NONE``) and ``relay_mm_s`` (the relay's signed output ±u of the cycle [mm/s, + into
the part], 0 outside the relay), and its header an ``identification`` object (the
:class:`~surftrack_env.ident_pass.IdentPassConfig`, :meth:`~surftrack_env.ident_pass.
IdentPassConfig.to_dict`). They are optional columns of the same schema ``/1``: a reader of an
older log, or of a normal pass, finds no ``segment`` and reads on (``PassLog.segment`` is then
all ``NONE``), so old logs stay readable and no schema bump is needed.

:func:`pass_log_data` makes the :class:`PassLog` a file would read back, in memory (values at
the file's 9 significant digits), for a simulated pass that needs no file.

This module imports no simulator and no training package (the base install reads and writes it).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .common.files import atomic_path
from .episode import PHASES
from .ident_pass import SEGMENTS

__all__ = [
    "DRIVE_LOG_SCHEMA_V1",
    "IDENT_COLUMNS",
    "PASS_LOG_COLUMNS",
    "PASS_LOG_SCHEMA",
    "Q_CMD_COLUMNS",
    "Q_MEAS_COLUMNS",
    "SIM_COLUMN_NAMES",
    "PassLog",
    "PassLogData",
    "PassLogError",
    "pass_log_data",
    "pass_log_header",
    "profile_record",
    "read_pass_log",
    "sim_pass_columns",
    "write_pass_log",
]

#: The schema of this format (the header's ``schema``).
PASS_LOG_SCHEMA = "surftrack-pass-log/1"
#: The drive log's schema before the pass log (no F_d per cycle): read by
#: :func:`surftrack_env.driver.log.read_drive_log`, refused by :func:`read_pass_log`.
DRIVE_LOG_SCHEMA_V1 = "surftrack-drive-log/1"

#: The joint command of the cycle [rad], joints 1..6.
Q_CMD_COLUMNS: tuple[str, ...] = tuple(f"q_cmd_{i}" for i in range(1, 7))
#: The joint angles the cycle read [rad], joints 1..6.
Q_MEAS_COLUMNS: tuple[str, ...] = tuple(f"q_meas_{i}" for i in range(1, 7))

#: The columns of every pass log (module docstring); a source may add its own.
PASS_LOG_COLUMNS: tuple[str, ...] = (
    "cycle",
    "t_s",
    "phase",
    "force_d_n",
    "force_n",
    "x_d_mm",
    "eps",
    "kp",
    "ki",
    "kd",
    "guard_kp_factor",
    *Q_CMD_COLUMNS,
    *Q_MEAS_COLUMNS,
)

#: The identification pass's columns (module docstring): the segment and the relay's output.
IDENT_COLUMNS: tuple[str, ...] = ("segment", "relay_mm_s")

#: The simulated cell's log names (``surftrack_env.sim.cell.LOG_FIELDS``) that the pass log
#: spells otherwise; every other field keeps its name.
SIM_COLUMN_NAMES: dict[str, str] = {"force_meas_n": "force_n"}

_REQUIRED_VALUES = ("cycle", "t_s", "phase")  # never empty in a row
_DEFAULT_TEXT = ("phase", "event", "segment")
_HEADER = "# header "
_SUMMARY = "# summary "


class PassLogError(ValueError):
    """A pass log that cannot be read as one (the message names the file, the line where there
    is one, and what to do)."""


@dataclass(frozen=True)
class PassLog:
    """A pass log read back by :func:`read_pass_log`.

    Attributes:
        path: the file (``None``: made in memory, :func:`pass_log_data`).
        header: the header's JSON object (``schema``, ``source``, ``columns``, …).
        columns: column → array, one value per cycle: ``phase`` as
            :class:`~surftrack_env.episode.Phase` integers (as the simulated cell's log) and
            ``segment`` as :class:`~surftrack_env.ident_pass.Segment` integers, the other text
            columns as str arrays, every other column float (an empty cell NaN).
        summary: the summary's JSON object (``None`` for a truncated log).
        truncated: whether the log ended before its summary (only with ``allow_truncated``).
    """

    path: Path | None
    header: dict[str, Any]
    columns: dict[str, np.ndarray]
    summary: dict[str, Any] | None
    truncated: bool = False
    names: tuple[str, ...] = field(default=())

    @property
    def source(self) -> str:
        """Who wrote it: ``"driver"`` or ``"sim"``."""
        return str(self.header.get("source", ""))

    @property
    def n_cycles(self) -> int:
        """The number of cycle rows."""
        return len(self.columns["cycle"])

    @property
    def identification(self) -> dict[str, Any] | None:
        """The identification pass's configuration from the header (``None``: not one)."""
        ident = self.header.get("identification")
        return ident if isinstance(ident, dict) else None

    @property
    def segment(self) -> np.ndarray:
        """The identification segment of each cycle (:class:`~surftrack_env.ident_pass.
        Segment` integers; all 0 = ``NONE`` in a log without the column)."""
        seg = self.columns.get("segment")
        return np.zeros(self.n_cycles, dtype=int) if seg is None else seg

    def q_cmd_rad(self) -> np.ndarray:
        """The joint commands, (cycles, 6) [rad]."""
        return np.column_stack([self.columns[c] for c in Q_CMD_COLUMNS])

    def q_meas_rad(self) -> np.ndarray:
        """The joint angles read, (cycles, 6) [rad]."""
        return np.column_stack([self.columns[c] for c in Q_MEAS_COLUMNS])


def profile_record(profile: Any) -> dict[str, Any]:
    """What a pass log's header records of the run's profile (a
    :class:`~surftrack_env.profiles.Profile`): its name and checksum, the contact range and the
    trim windows [mm], the same for the driver and the simulated cell."""
    return {
        "name": profile.name,
        "sha256": profile.sha256,
        "contact_start_mm": profile.contact_start_mm,
        "contact_end_mm": profile.contact_end_mm,
        "trim_windows_mm": [list(w) for w in profile.trim_windows_mm],
    }


def pass_log_header(
    columns: Sequence[str],
    source: str,
    meta: Mapping[str, Any] | None = None,
    text_columns: Sequence[str] = _DEFAULT_TEXT,
) -> dict[str, Any]:
    """The header object of a pass log of ``columns`` written by ``source`` (``"driver"``,
    ``"sim"``), with the writer's ``meta`` (a ``schema``, ``source``, ``columns`` or
    ``text_columns`` in it is replaced).

    Raises:
        PassLogError: ``columns`` lacks one of :data:`PASS_LOG_COLUMNS` or repeats one.
    """
    cols = list(columns)
    missing = [c for c in PASS_LOG_COLUMNS if c not in cols]
    if missing:
        raise PassLogError(f"a pass log needs the columns {missing} (PASS_LOG_COLUMNS)")
    if len(set(cols)) != len(cols):
        raise PassLogError(f"repeated column names in {cols}")
    return {
        **dict(meta or {}),
        "schema": PASS_LOG_SCHEMA,
        "source": str(source),
        "columns": cols,
        "text_columns": [c for c in text_columns if c in cols],
    }


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, str):
        return v
    if isinstance(v, bool | np.bool_):
        return str(int(v))
    if isinstance(v, int | np.integer):
        return str(int(v))
    x = float(v)
    return f"{x:.9g}" if math.isfinite(x) else ""


def sim_pass_columns(log: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The simulated cell's log (``PolishingCell.log_columns()``, ``env.episode_log()``) in the
    pass log's names: ``cycle`` 1..N added, ``force_meas_n`` → ``force_n``
    (:data:`SIM_COLUMN_NAMES`), every other field kept (``phase`` as Phase integers).

    Raises:
        PassLogError: the log lacks a field the pass log needs (a log of before the joints and
            F_d were logged).
    """
    n = len(np.asarray(log["t_s"]))
    out: dict[str, np.ndarray] = {"cycle": np.arange(1, n + 1)}
    for k, v in log.items():
        out[SIM_COLUMN_NAMES.get(k, k)] = np.asarray(v)
    missing = [c for c in PASS_LOG_COLUMNS if c not in out]
    if missing:
        raise PassLogError(f"the simulated log lacks {missing}: it cannot be a pass log")
    return out


def _names_for_text(cols: dict[str, np.ndarray]) -> None:
    """``phase`` and ``segment`` given as integers → their names (in place)."""
    for c, names in (("phase", PHASES), ("segment", SEGMENTS)):
        v = cols.get(c)
        if v is not None and v.dtype.kind in "iuf":
            cols[c] = np.array([names[int(x)] for x in v], dtype=object)


def write_pass_log(
    path: str | os.PathLike[str],
    columns: Mapping[str, Sequence[Any] | np.ndarray],
    source: str,
    meta: Mapping[str, Any] | None = None,
    summary: Mapping[str, Any] | None = None,
) -> Path:
    """Write a whole pass log at once, atomically (a reader sees the old file or the whole new
    one, never part of it).

    Args:
        path: the CSV file (its folder is created).
        columns: column → one value per cycle, every one of :data:`PASS_LOG_COLUMNS` among
            them (the file has those first, in that order, then the others in their order);
            ``phase`` as Phase integers or names; ``cycle`` must count 1, 2, 3, …
            (:func:`sim_pass_columns` makes a simulated log so).
        source: who ran the pass (``"sim"``, ``"driver"``).
        meta: what the header records of the run (JSON-able).
        summary: what the summary records (``rows`` is set here).

    Returns:
        The path written.

    Raises:
        PassLogError: a column of :data:`PASS_LOG_COLUMNS` missing, columns of unequal length,
            or a cycle count that is not 1..N.
    """
    p = Path(path)
    missing = [c for c in PASS_LOG_COLUMNS if c not in columns]
    if missing:
        raise PassLogError(f"{p}: a pass log needs the columns {missing} (PASS_LOG_COLUMNS)")
    names = [*PASS_LOG_COLUMNS, *(c for c in columns if c not in PASS_LOG_COLUMNS)]
    header = pass_log_header(names, source, meta)
    cols = {c: np.asarray(columns[c]) for c in names}
    lengths = {len(v) for v in cols.values()}
    if len(lengths) > 1:
        raise PassLogError(f"{p}: the columns have unequal lengths {sorted(lengths)}")
    n = lengths.pop() if lengths else 0
    if n and not np.array_equal(cols["cycle"], np.arange(1, n + 1)):
        raise PassLogError(f"{p}: the cycle column must count 1..{n}")
    _names_for_text(cols)
    buf = io.StringIO()
    buf.write(_HEADER + json.dumps(header, default=str) + "\n")
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(names)
    lists = [cols[c].tolist() for c in names]
    for row in zip(*lists, strict=True):
        w.writerow([_cell(v) for v in row])
    buf.write(_SUMMARY + json.dumps({**dict(summary or {}), "rows": n}, default=str) + "\n")
    with atomic_path(p) as tmp:
        tmp.write_text(buf.getvalue(), encoding="utf-8", newline="")
    return p


# ---------------------------------------------------------------------------------- reading


def _fail(path: Path, line: int | None, msg: str) -> PassLogError:
    where = f"{path}" if line is None else f"{path}, line {line}"
    return PassLogError(f"{where}: {msg}")


def _check_header(path: Path, header: Any, line: int) -> dict[str, Any]:
    if not isinstance(header, dict):
        raise _fail(path, line, "the header is not a JSON object")
    schema = header.get("schema")
    if schema == DRIVE_LOG_SCHEMA_V1:
        raise _fail(
            path,
            line,
            f"a drive log of schema {DRIVE_LOG_SCHEMA_V1} (before the pass log: no F_d per "
            "cycle); read it with surftrack_env.driver.log.read_drive_log, or drive the pass "
            f"again to get a {PASS_LOG_SCHEMA} log",
        )
    if schema != PASS_LOG_SCHEMA:
        raise _fail(
            path,
            line,
            f"unknown schema {schema!r}; this reader knows {PASS_LOG_SCHEMA!r} (a newer "
            "surftrack wrote it? update; else it is no pass log)",
        )
    cols = header.get("columns")
    if not isinstance(cols, list) or not all(isinstance(c, str) for c in cols):
        raise _fail(path, line, "the header's 'columns' is not a list of names")
    missing = [c for c in PASS_LOG_COLUMNS if c not in cols]
    if missing:
        raise _fail(
            path,
            line,
            f"missing columns {missing}: a pass log has every one of PASS_LOG_COLUMNS; "
            "write it with surftrack_env.pass_log (the driver's DriveLog, write_pass_log)",
        )
    return header


def _number(path: Path, line: int, col: str, v: Any) -> float:
    if v is None or v == "":
        if col in _REQUIRED_VALUES:
            raise _fail(path, line, f"corrupt row: no value in column {col!r}")
        return math.nan
    if isinstance(v, bool) or not isinstance(v, str | int | float):
        raise _fail(path, line, f"corrupt row: column {col!r} holds {v!r}, not a number")
    try:
        return float(v)
    except ValueError:
        raise _fail(path, line, f"corrupt row: column {col!r} holds {v!r}, not a number") from None


_Parsed = tuple[Any, list[str], list[tuple[int, list[Any]]], Any, int | None]


def _read_csv(path: Path, text: str) -> _Parsed:
    """(header, column names, [(line, cells)], summary or None, the line number of a last line
    cut short or None) of a CSV pass log; a cut line is left out of the rows."""
    lines = text.split("\n")
    # a file ends with "\n": the split's last element is "" (anything else: cut short)
    cut = lines.pop() if lines else ""
    if not lines or not lines[0].startswith(_HEADER):
        first = (lines[0] if lines else cut)[:60]
        raise _fail(
            path,
            1,
            f"not a pass log: the first line must be '{_HEADER.strip()} {{json}}', got {first!r}",
        )
    try:
        header = json.loads(lines[0][len(_HEADER) :])
    except json.JSONDecodeError as exc:
        raise _fail(path, 1, f"the header is not valid JSON: {exc}") from None
    _check_header(path, header, 1)
    names: list[str] | None = None
    rows: list[tuple[int, list[Any]]] = []
    summary: Any = None
    for i, ln in enumerate(lines[1:], start=2):
        if summary is not None:
            raise _fail(path, i, "a line after the summary (two passes in one file?)")
        if ln.startswith(_SUMMARY):
            try:
                summary = json.loads(ln[len(_SUMMARY) :])
            except json.JSONDecodeError as exc:
                raise _fail(path, i, f"the summary is not valid JSON: {exc}") from None
            continue
        if ln.startswith("#") or not ln:
            continue
        cells = next(csv.reader([ln]))
        if names is None:
            names = cells
            if names != header["columns"]:
                raise _fail(
                    path,
                    i,
                    f"the column line {names[:4]}… differs from the header's columns "
                    f"{header['columns'][:4]}…: the file was edited or spliced",
                )
            continue
        rows.append((i, cells))
    if names is None:
        names = list(header["columns"])
    return header, names, rows, summary, (len(lines) + 1 if cut else None)


def _read_jsonl(path: Path, text: str) -> _Parsed:
    """:func:`_read_csv` of a JSON-lines pass log."""
    lines = text.split("\n")
    cut = lines.pop() if lines else ""
    header: Any = None
    rows: list[tuple[int, list[Any]]] = []
    summary: Any = None
    names: list[str] = []
    for i, ln in enumerate(lines, start=1):
        if not ln.strip():
            continue
        try:
            rec = json.loads(ln)
        except json.JSONDecodeError as exc:
            raise _fail(path, i, f"corrupt row: not valid JSON ({exc})") from None
        kind = rec.pop("type", None) if isinstance(rec, dict) else None
        if header is None:
            if kind != "header":
                raise _fail(path, i, "not a pass log: the first record must be the header")
            header = _check_header(path, rec, i)
            names = list(header["columns"])
        elif summary is not None:
            raise _fail(path, i, "a record after the summary (two passes in one file?)")
        elif kind == "summary":
            summary = rec
        elif kind == "cycle":
            rows.append((i, [rec.get(c) for c in names]))
        else:
            raise _fail(path, i, f"corrupt row: unknown record type {kind!r}")
    if header is None:
        raise _fail(path, 1, "not a pass log: no header record")
    return header, names, rows, summary, (len(lines) + 1 if cut else None)


def _typed_columns(
    names: Sequence[str], data: Mapping[str, Sequence[Any]], text_cols: set[str]
) -> dict[str, np.ndarray]:
    """The reader's column types: ``phase``/``segment`` names → integers (an empty segment
    ``NONE``), the other text columns str arrays, the rest float; ``cycle`` int."""
    cols: dict[str, np.ndarray] = {}
    for c in names:
        if c == "phase":
            cols[c] = np.array([PHASES.index(v) for v in data[c]], dtype=int)
        elif c == "segment":
            cols[c] = np.array([SEGMENTS.index(v) if v else 0 for v in data[c]], dtype=int)
        elif c in text_cols:
            cols[c] = np.array(data[c], dtype=object)
        else:
            cols[c] = np.array(data[c], dtype=float)
    cols["cycle"] = cols["cycle"].astype(int)
    return cols


def pass_log_data(
    columns: Mapping[str, Sequence[Any] | np.ndarray],
    source: str,
    meta: Mapping[str, Any] | None = None,
    summary: Mapping[str, Any] | None = None,
    *,
    file_precision: bool = True,
) -> PassLog:
    """The :class:`PassLog` that :func:`write_pass_log` of these arguments would read back
    with :func:`read_pass_log`, made in memory (``path`` ``None``): the same header and summary
    (through JSON, as the file holds them), the same column order and types, and with
    ``file_precision`` every number at the file's 9 significant digits, so a summary computed
    on it equals one computed on the file to the bit.

    Raises:
        PassLogError: as :func:`write_pass_log`.
    """
    missing = [c for c in PASS_LOG_COLUMNS if c not in columns]
    if missing:
        raise PassLogError(f"a pass log needs the columns {missing} (PASS_LOG_COLUMNS)")
    names = [*PASS_LOG_COLUMNS, *(c for c in columns if c not in PASS_LOG_COLUMNS)]
    header = json.loads(json.dumps(pass_log_header(names, source, meta), default=str))
    text_cols = set(header["text_columns"])
    cols = {c: np.asarray(columns[c]) for c in names}
    lengths = {len(v) for v in cols.values()}
    if len(lengths) > 1:
        raise PassLogError(f"the columns have unequal lengths {sorted(lengths)}")
    n = lengths.pop() if lengths else 0
    if n and not np.array_equal(cols["cycle"], np.arange(1, n + 1)):
        raise PassLogError(f"the cycle column must count 1..{n}")
    _names_for_text(cols)
    data: dict[str, Sequence[Any]] = {}
    for c in names:
        v = cols[c]
        if c in text_cols:
            data[c] = [_cell(x) for x in v.tolist()]
        elif file_precision:
            data[c] = [math.nan if s == "" else float(s) for s in map(_cell, v.tolist())]
        else:
            data[c] = np.asarray(v, dtype=float)
    out_summary = json.loads(json.dumps({**dict(summary or {}), "rows": n}, default=str))
    return PassLog(
        path=None,
        header=header,
        columns=_typed_columns(names, data, text_cols),
        summary=out_summary,
        truncated=False,
        names=tuple(names),
    )


#: What :func:`simulate_identification_pass` and :func:`read_pass_log` return (one type).
PassLogData = PassLog


def read_pass_log(path: str | os.PathLike[str], *, allow_truncated: bool = False) -> PassLog:
    """Read and check a pass log (module docstring): CSV, or JSON lines for ``.jsonl``.

    Args:
        path: the file.
        allow_truncated: return the whole rows of a log that ends before its summary (a pass
            that died or is still being written), with ``truncated=True``, instead of raising.

    Raises:
        PassLogError: the file cannot be read; no header, an unknown schema, a missing column;
            a corrupt row (the number of cells, a number that does not parse, an unknown phase,
            no cycle/time/phase); a gap or repeat in the cycle count; a truncated log (unless
            ``allow_truncated``). The message names the file and the line.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise PassLogError(f"cannot read the pass log {p}: {exc}") from None
    reader = _read_jsonl if p.suffix.lower() == ".jsonl" else _read_csv
    header, names, rows, summary, truncated_at = reader(p, text)
    text_cols = set(header.get("text_columns") or _DEFAULT_TEXT)
    data: dict[str, list[Any]] = {c: [] for c in names}
    expect = 1
    for line, cells in rows:
        if len(cells) != len(names):
            raise _fail(
                p, line, f"corrupt row: {len(cells)} cells where the header has {len(names)}"
            )
        vals: dict[str, Any] = {}
        for c, v in zip(names, cells, strict=True):
            if c in text_cols:
                s = "" if v is None else str(v)
                if c == "phase" and s not in PHASES:
                    raise _fail(p, line, f"corrupt row: unknown phase {s!r}; phases: {PHASES}")
                if c == "segment" and s and s not in SEGMENTS:
                    raise _fail(
                        p, line, f"corrupt row: unknown segment {s!r}; segments: {SEGMENTS}"
                    )
                vals[c] = s
            else:
                vals[c] = _number(p, line, c, v)
        cyc = vals["cycle"]
        if cyc != expect:
            if cyc == int(cyc) and cyc > expect:
                raise _fail(
                    p,
                    line,
                    f"a gap in the cycle count: cycle {int(cyc)} follows {expect - 1} "
                    f"({int(cyc) - expect} cycle(s) missing); the log is not whole — use the "
                    "pass's original file, or drive the pass again",
                )
            raise _fail(
                p,
                line,
                f"cycle {cyc:g} where {expect} belongs (repeated or out of order): the file "
                "was edited or two logs were joined",
            )
        expect += 1
        for c in names:
            data[c].append(vals[c])
    n = expect - 1
    problem = None
    if truncated_at is not None:
        problem = f"truncated: line {truncated_at} is cut short (no line end)"
    elif summary is None:
        problem = "truncated: no summary line (the pass died, or is still being written)"
    elif not isinstance(summary, dict):
        raise _fail(p, None, "the summary is not a JSON object")
    elif summary.get("rows", n) != n:
        problem = f"truncated or edited: the summary counts {summary['rows']} rows, the file {n}"
    if problem is not None and not allow_truncated:
        raise _fail(
            p,
            None,
            f"{problem}; {n} whole cycle(s) read. Pass allow_truncated=True to use them, or "
            "drive the pass again",
        )
    cols = _typed_columns(names, data, text_cols)
    return PassLog(
        path=p,
        header=header,
        columns=cols,
        summary=summary if problem is None else None,
        truncated=problem is not None,
        names=tuple(names),
    )
