"""The posterior file: what the identification of one cell found (``surftrack-identify``), as a
JSON document every tuning tool reads — the evaluation across its cells, the fine-tuning of a
tuner and the CMA schedule on its draws, the env's domain randomisation.

**The document** (schema :data:`POSTERIOR_SCHEMA`, ``surftrack-posterior/1``)::

    {
      "schema": "surftrack-posterior/1",
      "created": "2026-12-24T05:30:00+00:00",
      "settings": "exp1",
      "unknowns": [
        {"name": "stiffness_scale", "prior": [0.5, 2.0]},
        {"name": "cmd_latency_cycles", "prior": [1, 3]},
        {"name": "cmd_interpolation", "prior": ["hold", "cs8_4ms"]}
      ],
      "samples": [
        {"stiffness_scale": 1.31, "cmd_latency_cycles": 2, "cmd_interpolation": "hold"},
        ...
      ],
      "map": {"stiffness_scale": 1.30, "cmd_latency_cycles": 2, "cmd_interpolation": "hold"},
      "summaries": {...}, "sbi_version": "0.23.2", "go": true, "verdict": "...", "meta": {...}
    }

- ``settings`` (required, ``"exp1"``/``"exp2"``): the settings the pass ran with. A
  ``stiffness_scale`` is × *a* settings' nominal series stiffness (exp1 19, exp2 39 N/mm), the
  one representation of :mod:`surftrack_env.cells`: a cell drawn from the file applies to a
  part run with either settings as the same relative cell (:meth:`CellDraw.options`), so the
  absolute stiffness the pass saw is ``stiffness_scale`` × the nominal of ``settings``.
- ``unknowns`` (required): the unknowns inferred, in the order of
  :data:`~surftrack_env.cells.DRAW_KEYS`, each with the prior it was inferred under (``[low,
  high]``, or the choices of a categorical unknown), which must lie inside the table's plausible
  range (:data:`~surftrack_env.cells.PLAUSIBLE`). An unknown not listed was not inferred: a cell
  drawn from the file leaves it at the settings' own (or the caller's ``cell`` options).
- ``samples`` (required, non-empty): draws of the posterior, each an object with exactly the
  listed unknowns, each value inside its prior — a number (``cmd_latency_cycles`` an integer;
  ``2.0`` is taken as 2), ``cmd_interpolation`` one of its choices, ``noise_at_output`` a JSON
  boolean. A sample is one cell: its values are used together, never mixed with another's.
- ``map`` (required): the maximum-a-posteriori cell, the same keys and checks as a sample.
- ``summaries`` (optional object): the summary statistics of the logged pass.
- ``sbi_version`` (optional text), ``go`` (optional boolean: the identification's go/no-go; a
  tuning tool refuses a file whose ``go`` is false, :meth:`Posterior.require_go`), ``verdict``
  (optional text: why), ``meta`` (optional object: free).

Any other top-level key is an error. :func:`read_posterior_file` checks everything and raises
:class:`PosteriorFileError` naming the file, the key (``samples[3].friction``) and how to fix it;
:func:`write_posterior_file` checks the same before it writes, atomically, so no invalid or
half-written file is left.

**Draws.** :meth:`Posterior.draws` gives ``n`` cells, cell i the sample
``default_rng([seed, i]).integers(len(samples))`` — with replacement, as
:func:`~surftrack_env.cells.draw_cells` draws cell i from ``default_rng([seed, i])``: the first
k of n draws are a k-draw's, and another seed gives other cells (the fair robust choice's).
:meth:`Posterior.randomization` is the env's domain randomisation of the file
(:class:`~surftrack_env.cells.JointCells`: one whole sample per episode, drawn with the env's
``np_random``); ``SurfTrackEnv(randomization="posterior:PATH")`` reads the file itself.

Data only: no simulator, no torch (the identification that writes it lives elsewhere).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from .cells import (
    CELL_DRAW_SEED,
    DRAW_KEYS,
    PLAUSIBLE,
    POSTERIOR_PREFIX,
    UNKNOWNS,
    CellDraw,
    JointCells,
)
from .common.files import atomic_write_text
from .common.jsonio import to_jsonable
from .common.limits import COUNT
from .experiments import EXPERIMENTS

__all__ = [
    "POSTERIOR_SCHEMA",
    "Posterior",
    "PosteriorFileError",
    "check_posterior_document",
    "posterior_path",
    "read_posterior_file",
    "write_posterior_file",
]

log = logging.getLogger(__name__)

#: The schema of a posterior file (the document's ``schema``).
POSTERIOR_SCHEMA = "surftrack-posterior/1"
_REQUIRED = ("schema", "created", "settings", "unknowns", "samples", "map")
_OPTIONAL = ("summaries", "sbi_version", "go", "verdict", "meta")
_BY_NAME = {u.name: u for u in UNKNOWNS}
#: relative slack of a range check (a value written as float text and read back)
_TOL = 1e-9


class PosteriorFileError(ValueError):
    """A posterior file that cannot be used: not readable or not JSON, another schema, a missing
    or unknown key, a value of the wrong type or outside its prior or the plausible range, no
    samples — the message names the file, the key and how to fix it."""


def _where(path: Path | None) -> str:
    return "the posterior document" if path is None else f"the posterior file {path}"


def _fix() -> str:
    return "write it with surftrack_env.posterior_file.write_posterior_file"


@dataclass(frozen=True)
class Posterior:
    """A posterior file read and checked by :func:`read_posterior_file`.

    Attributes:
        path: the file (None for a document not read from a file).
        settings: the settings the identification pass ran with (``exp1``/``exp2``).
        created: when it was written (ISO 8601 text, as in the file).
        unknowns: (name, prior) of each inferred unknown, in :data:`DRAW_KEYS` order; a prior
            is (low, high) or the tuple of choices.
        samples: the posterior's samples, each a dict of exactly the inferred unknowns.
        map: the maximum-a-posteriori cell (same keys).
        summaries, sbi_version, go, verdict, meta: as in the file (module docstring).
        sha256: the checksum of the file's bytes (None for a document not read from a file).
    """

    path: Path | None
    settings: str
    created: str
    unknowns: tuple[tuple[str, tuple[Any, ...]], ...]
    samples: tuple[dict[str, Any], ...]
    map: dict[str, Any]
    summaries: dict[str, Any] | None = None
    sbi_version: str | None = None
    go: bool | None = None
    verdict: str = ""
    meta: dict[str, Any] = field(default_factory=dict)
    sha256: str | None = None

    @property
    def names(self) -> tuple[str, ...]:
        """The inferred unknowns, in :data:`DRAW_KEYS` order."""
        return tuple(n for n, _ in self.unknowns)

    @property
    def prior(self) -> dict[str, tuple[Any, ...]]:
        """name → prior range (or choices) of each inferred unknown."""
        return dict(self.unknowns)

    @property
    def set_name(self) -> str:
        """``posterior:PATH`` (the name a cell set's place takes; ``posterior:<document>``
        when not read from a file)."""
        return f"{POSTERIOR_PREFIX}{self.path if self.path is not None else '<document>'}"

    def cell(self, j: int, index: int | None = None, tag: str = "posterior") -> CellDraw:
        """Sample ``j`` as a :class:`CellDraw` (its index ``index``, default ``j``; its label
        ``<tag>:cell<index>``); the unknowns not inferred are left at the settings' own."""
        return CellDraw(index=j if index is None else int(index), tag=tag, **self.samples[j])

    def draw_indices(self, n: int, seed: int = CELL_DRAW_SEED) -> list[int]:
        """The samples of :meth:`draws`: cell i is sample
        ``default_rng([seed, i]).integers(len(samples))`` (with replacement)."""
        n = COUNT.check("the number of cells", n, PosteriorFileError)
        m = len(self.samples)
        return [int(np.random.default_rng([int(seed), i]).integers(m)) for i in range(int(n))]

    def draws(self, n: int, seed: int = CELL_DRAW_SEED, tag: str = "posterior") -> list[CellDraw]:
        """``n`` cells drawn from the samples (:meth:`draw_indices`: with replacement, cell i
        from ``default_rng([seed, i])``, so the first k of n draws are a k-draw's and another
        seed draws other cells), cell i indexed i and labelled ``<tag>:cell<i>``; each keeps its
        sample's values together.

        Raises:
            PosteriorFileError: ``n`` < 0.
        """
        return [self.cell(j, i, tag) for i, j in enumerate(self.draw_indices(n, seed))]

    def map_cell(self, tag: str = "map") -> CellDraw:
        """The maximum-a-posteriori cell (index 0, label ``map:cell0``)."""
        return CellDraw(index=0, tag=tag, **self.map)

    def randomization(self) -> JointCells:
        """The env's domain randomisation from this posterior: one whole sample per episode
        (:class:`~surftrack_env.cells.JointCells`), the set-point and feed from
        :data:`~surftrack_env.cells.TASK_RANGES`."""
        return JointCells(
            cells=tuple(self.cell(j) for j in range(len(self.samples))),
            keys=self.names,
            name=self.set_name,
            sha256=self.sha256,
        )

    def require_go(self, where: str) -> None:
        """Refuse a no-go posterior for ``where`` (a tuning tool: it must not emit a setting
        the identification could not back); a file without ``go`` passes with a warning.

        Raises:
            PosteriorFileError: ``go`` is false.
        """
        if self.go is False:
            raise PosteriorFileError(
                f"{where}: {_where(self.path)} is a no-go ({self.verdict or 'no verdict given'}): "
                "the identification could not back a setting for this cell; tune on the "
                "plausible set instead (randomization/--cell-set plausible: the safe setting)"
            )
        if self.go is None:
            log.warning("%s: %s records no go/no-go verdict", where, _where(self.path))

    def record(self) -> dict[str, Any]:
        """What a run or report records of the file: path, sha256, settings, unknowns, the
        number of samples, go and verdict."""
        return {
            "path": None if self.path is None else str(self.path),
            "sha256": self.sha256,
            "settings": self.settings,
            "unknowns": list(self.names),
            "n_samples": len(self.samples),
            "go": self.go,
            "verdict": self.verdict,
        }

    def to_document(self) -> dict[str, Any]:
        """The JSON document of this posterior (:data:`POSTERIOR_SCHEMA`)."""
        doc: dict[str, Any] = {
            "schema": POSTERIOR_SCHEMA,
            "created": self.created,
            "settings": self.settings,
            "unknowns": [{"name": n, "prior": list(p)} for n, p in self.unknowns],
            "samples": [to_jsonable(s) for s in self.samples],
            "map": to_jsonable(self.map),
        }
        if self.summaries is not None:
            doc["summaries"] = to_jsonable(self.summaries)
        if self.sbi_version is not None:
            doc["sbi_version"] = self.sbi_version
        if self.go is not None:
            doc["go"] = self.go
        if self.verdict:
            doc["verdict"] = self.verdict
        if self.meta:
            doc["meta"] = to_jsonable(self.meta)
        return doc


# ------------------------------------------------------------------ checks


def _fail(where: str, key: str, detail: str) -> PosteriorFileError:
    return PosteriorFileError(f"{where}: {key!s}: {detail}")


def _in(lo: float, hi: float, x: float) -> bool:
    tol = _TOL * max(1.0, abs(lo), abs(hi))
    return lo - tol <= x <= hi + tol


def _check_prior(where: str, key: str, name: str, prior: Any) -> tuple[Any, ...]:
    """One unknown's prior: [low, high] inside the plausible range, or a non-empty subset of its
    choices."""
    u = _BY_NAME[name]
    plaus = PLAUSIBLE.ranges[name]
    if u.categorical:
        vals = prior if isinstance(prior, list) else None
        if (
            not vals
            or any(
                v not in u.choices or isinstance(v, bool) != isinstance(u.choices[0], bool)
                for v in vals
            )
            or len(set(vals)) != len(vals)
        ):
            raise _fail(
                where,
                key,
                f"the prior of {name!r} must be a list of distinct values among "
                f"{list(u.choices)}, got {prior!r}",
            )
        return tuple(vals)
    ok = (
        isinstance(prior, list)
        and len(prior) == 2
        and all(isinstance(v, int | float) and not isinstance(v, bool) for v in prior)
        and all(math.isfinite(float(v)) for v in prior)
        and float(prior[0]) <= float(prior[1])
    )
    if not ok:
        raise _fail(where, key, f"the prior of {name!r} must be [low, high] numbers, got {prior!r}")
    lo, hi = float(prior[0]), float(prior[1])
    if not (_in(plaus[0], plaus[1], lo) and _in(plaus[0], plaus[1], hi)):
        raise _fail(
            where,
            key,
            f"the prior of {name!r}, [{lo:g}, {hi:g}] {u.unit}, reaches outside the plausible "
            f"range [{plaus[0]:g}, {plaus[1]:g}] (surftrack_env/cells.py UNKNOWNS): the "
            "identification's prior is the plausible set or a part of it",
        )
    if u.integer:
        return (round(lo), round(hi))
    return (lo, hi)


def _check_value(where: str, key: str, name: str, value: Any, prior: tuple[Any, ...]) -> Any:
    """One value of a sample (or of the MAP cell) against its unknown's type and prior."""
    u = _BY_NAME[name]
    if u.categorical:
        if value not in prior or isinstance(value, bool) != isinstance(u.choices[0], bool):
            kind = "a JSON boolean" if isinstance(u.choices[0], bool) else "a choice"
            raise _fail(where, key, f"must be {kind} among the prior {list(prior)}, got {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _fail(where, key, f"must be a number ({u.unit}), got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise _fail(where, key, f"must be a finite number, got {value!r}")
    if u.integer:
        if not x.is_integer():
            raise _fail(where, key, f"must be an integer ({u.unit}), got {value!r}")
        x = int(x)
    lo, hi = prior
    if not _in(float(lo), float(hi), float(x)):
        plaus = PLAUSIBLE.ranges[name]
        raise _fail(
            where,
            key,
            f"{value!r} lies outside its prior [{lo:g}, {hi:g}] {u.unit} (plausible "
            f"[{plaus[0]:g}, {plaus[1]:g}]); a posterior sample lies inside the prior it was "
            "drawn under — check the identification's units and transforms",
        )
    return x


def _check_cell(
    where: str, key: str, doc: Any, unknowns: Mapping[str, tuple[Any, ...]]
) -> dict[str, Any]:
    """A sample or the MAP cell: an object with exactly the inferred unknowns, each checked."""
    if not isinstance(doc, Mapping):
        raise _fail(
            where, key, f"must be an object keyed by the unknowns {list(unknowns)}, got {doc!r}"
        )
    missing = [n for n in unknowns if n not in doc]
    if missing:
        raise _fail(
            where,
            key,
            f"lacks {missing}: every sample (and the map) gives every unknown listed in "
            "'unknowns' (drop an unknown from 'unknowns' if it was not inferred)",
        )
    extra = sorted(set(doc) - set(unknowns))
    if extra:
        hint = [k for k in extra if k in DRAW_KEYS]
        raise _fail(
            where,
            key,
            f"unknown key(s) {extra}; the inferred unknowns are {list(unknowns)}"
            + (f" (list {hint} in 'unknowns' with their prior)" if hint else "")
            + f"; the table's are {list(DRAW_KEYS)}",
        )
    return {n: _check_value(where, f"{key}.{n}", n, doc[n], unknowns[n]) for n in unknowns}


def check_posterior_document(
    doc: Any, path: Path | None = None, sha256: str | None = None
) -> Posterior:
    """The :class:`Posterior` of a posterior document (module docstring), checked.

    Raises:
        PosteriorFileError: not an object, another schema, a missing or unknown key, a wrong
            type, an unknown out of the table's order or with a prior outside the plausible
            range, no samples, a sample or the map with missing, extra or out-of-prior values —
            each naming ``path`` and the key.
    """
    where = _where(path)
    if not isinstance(doc, Mapping):
        raise PosteriorFileError(f"{where} must hold a JSON object, got {type(doc).__name__}")
    schema = doc.get("schema")
    if schema != POSTERIOR_SCHEMA:
        raise PosteriorFileError(
            f"{where}: schema must be {POSTERIOR_SCHEMA!r}, got {schema!r} ({_fix()})"
        )
    missing = [k for k in _REQUIRED if k not in doc]
    if missing:
        raise PosteriorFileError(
            f"{where}: missing required key(s) {missing}; a posterior file has {list(_REQUIRED)} "
            f"and optionally {list(_OPTIONAL)} ({_fix()})"
        )
    unknown = sorted(set(doc) - set(_REQUIRED) - set(_OPTIONAL))
    if unknown:
        raise PosteriorFileError(
            f"{where}: unknown key(s) {unknown}; a posterior file has {list(_REQUIRED)} and "
            f"optionally {list(_OPTIONAL)} (free data goes under 'meta')"
        )
    created = doc["created"]
    if not isinstance(created, str) or not created:
        raise _fail(where, "created", f"must be ISO 8601 text, got {created!r}")
    settings = doc["settings"]
    if settings not in EXPERIMENTS:
        raise _fail(
            where,
            "settings",
            f"must be one of {sorted(EXPERIMENTS)} (the settings the identification pass ran "
            f"with), got {settings!r}",
        )
    raw = doc["unknowns"]
    if not isinstance(raw, list) or not raw:
        raise _fail(
            where,
            "unknowns",
            f'must be a non-empty list of {{"name": ..., "prior": ...}} objects, got {raw!r}',
        )
    unknowns: dict[str, tuple[Any, ...]] = {}
    for i, u in enumerate(raw):
        key = f"unknowns[{i}]"
        if not isinstance(u, Mapping) or set(u) != {"name", "prior"}:
            raise _fail(where, key, f'must be {{"name": ..., "prior": ...}}, got {u!r}')
        name = u["name"]
        if name not in _BY_NAME:
            raise _fail(where, key, f"unknown {name!r}; the table's are {list(DRAW_KEYS)}")
        if name in unknowns:
            raise _fail(where, key, f"{name!r} is listed twice")
        unknowns[name] = _check_prior(where, f"{key}.prior", name, u["prior"])
    order = [n for n in DRAW_KEYS if n in unknowns]
    if list(unknowns) != order:
        raise _fail(
            where,
            "unknowns",
            f"must be in the table's order (surftrack_env.cells.DRAW_KEYS): {order}, got "
            f"{list(unknowns)}",
        )
    samples = doc["samples"]
    if not isinstance(samples, list):
        raise _fail(where, "samples", f"must be a list of objects, got {type(samples).__name__}")
    if not samples:
        raise _fail(
            where,
            "samples",
            "is empty: a posterior needs at least one sample (an identification without a "
            "posterior is a no-go, not a posterior file)",
        )
    checked = tuple(_check_cell(where, f"samples[{i}]", s, unknowns) for i, s in enumerate(samples))
    map_cell = _check_cell(where, "map", doc["map"], unknowns)
    summaries = doc.get("summaries")
    if summaries is not None and not isinstance(summaries, Mapping):
        raise _fail(where, "summaries", f"must be an object, got {summaries!r}")
    sbi = doc.get("sbi_version")
    if sbi is not None and not isinstance(sbi, str):
        raise _fail(where, "sbi_version", f"must be text, got {sbi!r}")
    go = doc.get("go")
    if go is not None and not isinstance(go, bool):
        raise _fail(where, "go", f"must be true or false, got {go!r}")
    verdict = doc.get("verdict", "")
    if verdict is None:
        verdict = ""
    if not isinstance(verdict, str):
        raise _fail(where, "verdict", f"must be text, got {verdict!r}")
    meta = doc.get("meta") or {}
    if not isinstance(meta, Mapping):
        raise _fail(where, "meta", f"must be an object, got {meta!r}")
    return Posterior(
        path=path,
        settings=str(settings),
        created=created,
        unknowns=tuple(unknowns.items()),
        samples=checked,
        map=map_cell,
        summaries=None if summaries is None else dict(summaries),
        sbi_version=sbi,
        go=go,
        verdict=verdict,
        meta=dict(meta),
        sha256=sha256,
    )


def posterior_path(spec: str) -> Path | None:
    """The path of a ``posterior:PATH`` cell-set name, else None."""
    if isinstance(spec, str) and spec.startswith(POSTERIOR_PREFIX):
        rest = spec[len(POSTERIOR_PREFIX) :].strip()
        if not rest:
            raise PosteriorFileError(
                f"{spec!r}: give the posterior file's path, e.g. posterior:runs/identify/"
                "posterior.json"
            )
        return Path(rest)
    return None


def read_posterior_file(path: str | os.PathLike[str]) -> Posterior:
    """Read and check a posterior file (module docstring); its ``sha256`` is the checksum of
    the bytes read.

    Raises:
        PosteriorFileError: the file cannot be read or is not JSON, or
            :func:`check_posterior_document` refuses it.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise PosteriorFileError(f"cannot read the posterior file {p}: {exc}") from None
    try:
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PosteriorFileError(
            f"the posterior file {p} is not valid JSON: {exc} ({_fix()})"
        ) from None
    return check_posterior_document(doc, p, hashlib.sha256(data).hexdigest())


def write_posterior_file(
    path: str | os.PathLike[str],
    samples: Sequence[Mapping[str, Any]],
    map_values: Mapping[str, Any],
    settings: str,
    *,
    unknowns: Sequence[str] | Mapping[str, Sequence[Any]] | None = None,
    summaries: Mapping[str, Any] | None = None,
    sbi_version: str | None = None,
    go: bool | None = None,
    verdict: str = "",
    meta: Mapping[str, Any] | None = None,
    created: str | None = None,
) -> Posterior:
    """Check a posterior and write it as a posterior file, atomically (nothing is written if it
    is refused; the folder is created).

    Args:
        path: the JSON file.
        samples: the posterior's samples, dicts keyed by the table's names (numpy numbers are
            fine: they are written as JSON numbers).
        map_values: the maximum-a-posteriori cell (the document's ``map``; the same keys).
        settings: the settings the identification pass ran with (``exp1``/``exp2``).
        unknowns: the inferred unknowns: names (their prior the plausible range), or name →
            prior; default the keys of the first sample, with the plausible ranges. Written in
            :data:`DRAW_KEYS` order.
        summaries, sbi_version, go, verdict, meta: the optional keys (module docstring).
        created: ISO 8601 text (default now, UTC).

    Returns:
        The :class:`Posterior` as read back from the written file (with its ``sha256``).

    Raises:
        PosteriorFileError: as :func:`check_posterior_document`.
    """
    p = Path(path)
    if unknowns is None:
        first = samples[0] if len(samples) and isinstance(samples[0], Mapping) else {}
        unknowns = list(first)
    if isinstance(unknowns, Mapping):
        priors = {str(k): list(v) for k, v in unknowns.items()}
    else:
        bad = [n for n in unknowns if n not in _BY_NAME]
        if bad:
            raise PosteriorFileError(
                f"{_where(p)}: unknowns: unknown {bad}; the table's are {list(DRAW_KEYS)}"
            )
        priors = {str(n): list(PLAUSIBLE.ranges[n]) for n in unknowns}
    order = [n for n in DRAW_KEYS if n in priors] + [n for n in priors if n not in DRAW_KEYS]
    doc: dict[str, Any] = {
        "schema": POSTERIOR_SCHEMA,
        "created": created or datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "settings": settings,
        "unknowns": [{"name": n, "prior": to_jsonable(priors[n])} for n in order],
        "samples": [to_jsonable(dict(s)) if isinstance(s, Mapping) else s for s in samples],
        "map": to_jsonable(dict(map_values)) if isinstance(map_values, Mapping) else map_values,
    }
    if summaries is not None:
        doc["summaries"] = to_jsonable(dict(summaries))
    if sbi_version is not None:
        doc["sbi_version"] = sbi_version
    if go is not None:
        doc["go"] = go
    if verdict:
        doc["verdict"] = verdict
    if meta:
        doc["meta"] = to_jsonable(dict(meta))
    check_posterior_document(doc, p)
    text = json.dumps(doc, indent=1) + "\n"
    atomic_write_text(p, text)
    return check_posterior_document(
        json.loads(text), p, hashlib.sha256(text.encode("utf-8")).hexdigest()
    )
