"""The cell file: one cell's values as a small JSON document, for every tool that serves or
simulates a cell (``surftrack-virtual-cell --cell FILE``; later the evaluation on one given
cell, an identified cell's MAP).

**The document** (schema :data:`CELL_FILE_SCHEMA`, ``surftrack-cell/1``)::

    {
      "schema": "surftrack-cell/1",
      "cell": {"stiffness_n_mm": 38.0, "cmd_latency_cycles": 2, "friction": 0.5, ...},
      "settings": "exp1",
      "draw": {"index": 3, "stiffness_scale": 2.0, ...},
      "description": "a stiff cell at a 2-cycle link"
    }

- ``cell`` (required): the **flat cell options**, exactly what the env's ``cell={...}`` takes
  and what :meth:`~surftrack_env.cells.CellDraw.options` produces — every unknown of the table
  (:data:`surftrack_env.cells.UNKNOWNS`: the series stiffness, damping, friction, command
  latency, the interpolator, the sensor's noise scale and where it enters, the roughness) and the
  cell's other options (:data:`surftrack_env.sim.plant.CELL_OPTIONS`). The series stiffness is
  absolute, ``stiffness_n_mm`` [N/mm], as the env takes it; the table's ratio
  ``stiffness_scale`` (× the settings' nominal, 19 N/mm exp1, 39 N/mm exp2) is accepted instead,
  and turned into N/mm with ``settings`` when read (one of the two, not both).
- ``settings`` (optional, ``"exp1"``/``"exp2"``): the settings whose calibrated cell the options
  apply to (the virtual cell's ``--settings`` when that is ``auto``); needed for a
  ``stiffness_scale``.
- ``draw`` (optional): the :class:`~surftrack_env.cells.CellDraw` it came from (provenance).
- ``description`` (optional): free text.

Any other key, in the document or in ``cell``, is an error naming the key and the file. The
values are checked by the one validation the cell's options have — each option applied alone to
the settings' cell by :meth:`~surftrack_env.sim.plant.CellConfig.with_overrides` (the cell's own
checks, :mod:`surftrack_env.common.limits` intervals and choices), so a value out of its range
is an error naming the key, its range and the file — and a cell outside the plausible set of
the table (:data:`~surftrack_env.cells.PLAUSIBLE`: a cell no prior covers) is logged as a
warning, not refused (a hidden cell of a test may lie outside it on purpose).

:func:`write_cell_file` checks first and writes atomically, so no invalid or half-written file is
left; :func:`write_cell_file_for_draw` writes a drawn cell. The simulator is imported only by the
value check (lazily); the document itself is plain JSON.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .cells import PLAUSIBLE, UNKNOWNS, CellDraw
from .common.files import atomic_write_text
from .common.jsonio import read_json, to_jsonable
from .common.limits import Choice
from .experiments import EXPERIMENTS

__all__ = [
    "CELL_FILE_SCHEMA",
    "CellFile",
    "CellFileError",
    "check_cell_document",
    "read_cell_file",
    "write_cell_file",
    "write_cell_file_for_draw",
]

log = logging.getLogger(__name__)

#: The schema of a cell file (the document's ``schema``).
CELL_FILE_SCHEMA = "surftrack-cell/1"
_KEYS = ("schema", "cell", "settings", "draw", "description")
_SETTINGS = Choice(tuple(EXPERIMENTS), optional=True)
_BY_NAME = {u.name: u for u in UNKNOWNS}


class CellFileError(ValueError):
    """A cell file that cannot be used: not readable or not JSON, another schema, an unknown
    key, a value out of range (the message names the key and the file)."""


@dataclass(frozen=True)
class CellFile:
    """A cell file read and checked by :func:`read_cell_file`.

    Attributes:
        path: the file (``None`` for a document not read from a file).
        options: the flat cell options (``stiffness_scale`` already turned into
            ``stiffness_n_mm`` [N/mm]), as the env's ``cell={...}`` takes them.
        settings: the settings the options apply to (``None``: the caller's).
        draw: the draw it came from (provenance), or ``None``.
        description: free text.
    """

    path: Path | None
    options: dict[str, Any]
    settings: str | None = None
    draw: dict[str, Any] | None = None
    description: str = ""
    outside_plausible: tuple[str, ...] = field(default=())

    def to_document(self) -> dict[str, Any]:
        """The JSON document of this cell (:data:`CELL_FILE_SCHEMA`)."""
        doc: dict[str, Any] = {"schema": CELL_FILE_SCHEMA, "cell": to_jsonable(self.options)}
        if self.settings is not None:
            doc["settings"] = self.settings
        if self.draw is not None:
            doc["draw"] = to_jsonable(self.draw)
        if self.description:
            doc["description"] = self.description
        return doc


def _where(path: Path | None) -> str:
    return "the cell document" if path is None else f"the cell file {path}"


def _outside_plausible(options: Mapping[str, Any], settings: str) -> list[str]:
    """The table's unknowns of ``options`` outside :data:`~surftrack_env.cells.PLAUSIBLE`."""
    out = []
    ranges = PLAUSIBLE.ranges
    for k, v in options.items():
        key, val = k, v
        if k == "stiffness_n_mm":
            key, val = "stiffness_scale", float(v) / EXPERIMENTS[settings].series_stiffness_n_mm
        u = _BY_NAME.get(key)
        if u is None:
            continue
        if u.categorical:
            if val not in ranges[key]:
                out.append(k)
        else:
            lo, hi = ranges[key]
            if not lo - 1e-9 <= float(val) <= hi + 1e-9:
                out.append(k)
    return out


def check_cell_document(doc: Any, path: Path | None = None) -> CellFile:
    """The :class:`CellFile` of a cell document (module docstring), checked.

    Raises:
        CellFileError: not an object, another schema, an unknown key, a ``stiffness_scale``
            without ``settings`` (or beside ``stiffness_n_mm``), an unknown cell option or a
            value its option refuses — each naming the key and ``path``.
    """
    where = _where(path)
    if not isinstance(doc, Mapping):
        raise CellFileError(f"{where} must hold a JSON object, got {type(doc).__name__}")
    schema = doc.get("schema")
    if schema != CELL_FILE_SCHEMA:
        raise CellFileError(
            f"{where}: schema must be {CELL_FILE_SCHEMA!r}, got {schema!r} (write it with "
            "surftrack_env.cell_file.write_cell_file)"
        )
    unknown = sorted(set(doc) - set(_KEYS))
    if unknown:
        raise CellFileError(f"{where}: unknown key(s) {unknown}; a cell file has {list(_KEYS)}")
    settings = _SETTINGS.check(f"{where}: 'settings'", doc.get("settings"), CellFileError)
    cell = doc.get("cell")
    if not isinstance(cell, Mapping):
        raise CellFileError(
            f"{where}: 'cell' must be an object of flat cell options "
            f'(e.g. {{"stiffness_n_mm": 30}}), got {cell!r}'
        )
    draw = doc.get("draw")
    if draw is not None and not isinstance(draw, Mapping):
        raise CellFileError(f"{where}: 'draw' must be an object (a CellDraw), got {draw!r}")
    desc = doc.get("description", "")
    if not isinstance(desc, str):
        raise CellFileError(f"{where}: 'description' must be text, got {desc!r}")
    options = {str(k): v for k, v in cell.items()}
    if "stiffness_scale" in options:
        if "stiffness_n_mm" in options:
            raise CellFileError(
                f"{where}: cell gives both 'stiffness_scale' and 'stiffness_n_mm'; give one"
            )
        if settings is None:
            raise CellFileError(
                f"{where}: cell option 'stiffness_scale' is a ratio to a settings' nominal "
                "stiffness: give 'settings' (exp1, exp2), or 'stiffness_n_mm' [N/mm] instead"
            )
        scale = _BY_NAME["stiffness_scale"]
        s = options.pop("stiffness_scale")
        if isinstance(s, bool) or not isinstance(s, int | float) or not s > 0:
            raise CellFileError(
                f"{where}: cell option 'stiffness_scale' must be a number > 0 "
                f"(plausible {scale.low}–{scale.high}), got {s!r}"
            )
        options = {
            "stiffness_n_mm": float(s) * EXPERIMENTS[settings].series_stiffness_n_mm,
            **options,
        }
    _check_options(options, settings or "exp1", where)
    outside = _outside_plausible(options, settings or "exp1")
    if outside:
        log.warning(
            "%s: %s outside the plausible cells (surftrack_env.cells.PLAUSIBLE): a cell no "
            "prior covers",
            where,
            ", ".join(f"{k}={options[k]!r}" for k in outside),
        )
    return CellFile(
        path=path,
        options=options,
        settings=settings,
        draw=None if draw is None else dict(draw),
        description=desc,
        outside_plausible=tuple(outside),
    )


def _check_options(options: Mapping[str, Any], settings: str, where: str) -> None:
    """Each option alone, then all together, through the cell's own checks
    (:meth:`~surftrack_env.sim.plant.CellConfig.with_overrides`)."""
    from .sim.plant import CELL_OPTIONS, CellConfig

    unknown = sorted(set(options) - CELL_OPTIONS)
    if unknown:
        valid = sorted(CELL_OPTIONS | {"stiffness_scale"})
        raise CellFileError(f"{where}: unknown cell option(s) {unknown}; valid: {valid}")
    base = CellConfig.for_experiment(settings)
    cell = {k: v for k, v in options.items() if k not in ("state_feedback", "contact_point")}
    for k, v in cell.items():
        try:
            base.with_overrides(**{k: v})
        except ValueError as exc:  # SimConfigError and the sub-configurations' errors
            raise CellFileError(f"{where}: cell option {k!r}: {exc}") from None
    try:
        base.with_overrides(**cell)
    except ValueError as exc:
        raise CellFileError(f"{where}: the cell options together: {exc}") from None


def read_cell_file(path: str | os.PathLike[str]) -> CellFile:
    """Read and check a cell file (module docstring).

    Raises:
        CellFileError: the file cannot be read or is not JSON, or :func:`check_cell_document`
            refuses it (naming the key and the file).
    """
    p = Path(path)
    doc = read_json(p, CellFileError)
    return check_cell_document(doc, p)


def write_cell_file(
    path: str | os.PathLike[str],
    options: Mapping[str, Any],
    *,
    settings: str | None = None,
    draw: Mapping[str, Any] | CellDraw | None = None,
    description: str = "",
) -> Path:
    """Check a cell and write it as a cell file, atomically (nothing is written if it is
    refused).

    Args:
        path: the JSON file (its folder is created).
        options: the flat cell options (``stiffness_n_mm`` [N/mm], or ``stiffness_scale`` with
            ``settings``).
        settings: the settings the options apply to (``exp1``, ``exp2``) or ``None``.
        draw: the draw it came from (a :class:`~surftrack_env.cells.CellDraw` or its dict).
        description: free text.

    Returns:
        The path written.

    Raises:
        CellFileError: as :func:`check_cell_document`.
    """
    p = Path(path)
    doc: dict[str, Any] = {"schema": CELL_FILE_SCHEMA, "cell": to_jsonable(dict(options))}
    if settings is not None:
        doc["settings"] = settings
    if draw is not None:
        doc["draw"] = to_jsonable(draw.to_dict() if isinstance(draw, CellDraw) else dict(draw))
    if description:
        doc["description"] = description
    check_cell_document(doc, p)
    atomic_write_text(p, json.dumps(doc, indent=2) + "\n")
    return p


def write_cell_file_for_draw(
    path: str | os.PathLike[str], draw: CellDraw, settings: str, description: str = ""
) -> Path:
    """Write the drawn cell ``draw`` for parts run with ``settings`` (its
    :meth:`~surftrack_env.cells.CellDraw.options`: the stiffness in N/mm) with the draw as
    provenance; returns the path."""
    return write_cell_file(
        path,
        draw.options(settings),
        settings=settings,
        draw=draw,
        description=description or f"cell {draw.label} ({settings})",
    )
