"""One factory for every tuner a cell runs: :func:`load_tuner`.

The driver (``surftrack-drive --schedule/--onnx/--rule``), the evaluation
(``agents.evaluation.controllers.build_tuner``) and the CMA searches (``agents.searches.cma_search.build_tuner``) all
build their tuners here, so a tuner kind is dispatched in one place (:data:`TUNER_KINDS`).

What it takes (``spec``):

- a :class:`~surftrack_env.tuners.fixed.GainPoint`, or the text ``eps=<ε>[,kp=<×>][,ki=<×>][,kd=<×>]``
  — fixed gains (multipliers of the experiment's base gains);
- a :class:`~surftrack_env.tuners.backoff.BackoffRule` — fixed gains with gain reduction on
  detected oscillation;
- ``schedule:PATH``, ``onnx:PATH``, ``rule:PATH``, ``backoff:PATH`` — a file of that kind;
- a bare path — the kind read from the file: ``.onnx`` an exported policy, a ``.json`` by its
  ``schema`` (gain schedule, gain rule, or an ONNX policy's sidecar);
- a mapping — a tuner document (a schedule's or a rule's JSON, as the CMA searches pass them to
  their workers), the kind read from its ``schema`` unless ``kind`` names it.

What it gives: a tuner with the env side of the Tuner protocol (docs/interfaces.md: ``name``,
``action_mode``, ``env_kwargs``, ``reset(env)``, ``act(obs)``) and the cell side,
``cell_policy(base)``: an object with ``at(x_mm) -> ControllerGains`` (looked up every cycle) or a
callable ``obs -> (action, ControllerGains)`` with a ``tuning`` (deciding every
``decision_interval`` cycles), which :func:`surftrack_env.driver.gains.gain_source` turns into the
driver's gain source. SB3 models are not among the kinds: they need torch (the ``[train]`` extra)
and are loaded by ``agents.training.sb3_tuner``; export them to ONNX for a cell.

numpy and onnxruntime only (onnxruntime imported when an ONNX policy is loaded).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ..controller import ControllerGains
from ..profiles import Profile
from .backoff import BACKOFF_SCHEMA, BackoffRule, BackoffTuner
from .fixed import FixedGainsTuner, GainPoint, GridError
from .onnx_policy import RECURRENT_SIDECAR_SCHEMA, SIDECAR_SCHEMA, OnnxPolicyTuner
from .rule import RULE_SCHEMA, GainRule, RuleTuner
from .schedule import SCHEDULE_SCHEMA, GainSchedule, ScheduleTuner, csv_table_hint

__all__ = [
    "SPEC_FORMS",
    "TUNER_KINDS",
    "Tuner",
    "TunerError",
    "kind_of_file",
    "load_tuner",
    "parse_fixed",
]

#: The kinds :func:`load_tuner` builds.
TUNER_KINDS: tuple[str, ...] = ("fixed", "schedule", "onnx", "rule", "backoff")
#: The text forms :func:`load_tuner` reads.
SPEC_FORMS: tuple[str, ...] = (
    "eps=<ε>[,kp=<×>][,ki=<×>][,kd=<×>]  (fixed gains, e.g. eps=0.12)",
    "schedule:<exported gain schedule>",
    "onnx:<exported ONNX policy>",
    "rule:<curvature rule, train/optimize_rule.py>",
    "backoff:<gain reduction on detected oscillation, surftrack-backoff-rule/1>",
    "<path>  (a .onnx policy, or a .json schedule, rule or policy sidecar)",
)
_SCHEMA_KINDS = {
    SCHEDULE_SCHEMA: "schedule",
    RULE_SCHEMA: "rule",
    SIDECAR_SCHEMA: "onnx",
    RECURRENT_SIDECAR_SCHEMA: "onnx",
    BACKOFF_SCHEMA: "backoff",
}


class TunerError(ValueError):
    """A tuner specification that names no kind this package builds, or a file of none."""


@runtime_checkable
class Tuner(Protocol):
    """What :func:`load_tuner` returns (docs/interfaces.md, "Tuner")."""

    kind: str
    name: str
    action_mode: str
    env_kwargs: dict[str, Any]

    def reset(self, env: Any) -> None:
        """Check the env (unwrapped ``SurfTrack-v0``, after ``reset()``) it is about to run in."""

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The action in [−1, 1] for one observation."""

    def cell_policy(self, base: ControllerGains) -> Any:
        """What a cell without the env runs, on the experiment's base gains ``base``."""


def parse_fixed(text: str) -> GainPoint:
    """``eps=0.12`` or ``eps=0.1,kp=0.8,ki=1,kd=1`` → a :class:`GainPoint` (multipliers).

    Raises:
        TunerError: a malformed item or value, naming it.
    """
    vals: dict[str, float] = {}
    for part in str(text).strip().split(","):
        k, eq, v = part.partition("=")
        k = k.strip()
        if not eq or k not in ("eps", "kp", "ki", "kd") or k in vals:
            raise TunerError(f"tuner {text!r}: bad item {part!r}; valid: {'; '.join(SPEC_FORMS)}")
        try:
            vals[k] = float(v)
        except ValueError:
            raise TunerError(f"tuner {text!r}: {v!r} is not a number") from None
    if "eps" not in vals:
        raise TunerError(f"tuner {text!r}: fixed gains need eps=<ε>")
    try:
        return GainPoint(vals["eps"], vals.get("kp", 1.0), vals.get("ki", 1.0), vals.get("kd", 1.0))
    except GridError as exc:
        raise TunerError(f"tuner {text!r}: {exc}") from None


def kind_of_file(path: str | os.PathLike[str]) -> str:
    """The tuner kind of a file: ``.onnx`` → ``"onnx"``, a ``.json`` by its ``schema``.

    Raises:
        TunerError: an unreadable file, or one of no tuner kind.
    """
    p = Path(path)
    if p.suffix.lower() == ".onnx":
        return "onnx"
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise TunerError(f"tuner file {p}: cannot read it ({exc})") from None
    except json.JSONDecodeError as exc:
        raise TunerError(
            f"tuner file {p}: not a .onnx graph nor valid JSON ({exc}){csv_table_hint(p)}"
        ) from None
    schema = doc.get("schema") if isinstance(doc, Mapping) else None
    kind = _kind_of_schema(schema)
    if kind is None:
        raise TunerError(
            f"tuner file {p}: schema {schema!r} is none of {sorted(_SCHEMA_KINDS)}; name the "
            "kind (schedule:PATH, onnx:PATH, rule:PATH)"
        )
    return kind


def _kind_of_schema(schema: Any) -> str | None:
    """The tuner kind a document's ``schema`` names, or None (not a string, or no kind's)."""
    return _SCHEMA_KINDS.get(schema) if isinstance(schema, str) else None


def _from_document(doc: Mapping[str, Any], kind: str | None) -> Tuner:
    if kind is None:
        schema = doc.get("schema")
        kind = _kind_of_schema(schema)
        if kind is None:
            raise TunerError(
                f"tuner document with schema {schema!r}: none of {sorted(_SCHEMA_KINDS)}"
            )
    if kind == "schedule":
        return ScheduleTuner(GainSchedule.from_dict(dict(doc)))
    if kind == "rule":
        return RuleTuner(GainRule.from_dict(dict(doc)))
    if kind == "backoff":
        return BackoffTuner(BackoffRule.from_dict(dict(doc)))
    raise TunerError(
        f"a {kind!r} tuner cannot be built from a document (valid: schedule, rule, backoff); "
        + ("an ONNX policy needs its graph file: pass its path" if kind == "onnx" else "")
    )


_FILE_LOADERS: dict[str, Callable[..., Tuner]] = {
    "schedule": ScheduleTuner.load,
    "onnx": OnnxPolicyTuner.load,
    "rule": RuleTuner.load,
    "backoff": BackoffTuner.load,
}


def _from_file(path: str, kind: str, profile: Profile | str | None) -> Tuner:
    if kind == "fixed":
        raise TunerError(f"fixed gains are written eps=<ε>[,kp=<×>]..., not a file ({path})")
    if kind == "schedule":
        return ScheduleTuner.load(path, profile=profile)
    if kind == "onnx" and Path(path).suffix.lower() == ".json":  # the sidecar named
        return OnnxPolicyTuner.load(Path(path).with_suffix(".onnx"), sidecar=path)
    return _FILE_LOADERS[kind](path)


def load_tuner(
    spec: str | os.PathLike[str] | Mapping[str, Any] | GainPoint | BackoffRule,
    *,
    kind: str | None = None,
    profile: Profile | str | None = None,
    name: str | None = None,
) -> Tuner:
    """Build the tuner ``spec`` names (module docstring for the forms).

    Args:
        spec: a :class:`GainPoint`, spec text, a path, or a tuner document.
        kind: the kind expected (one of :data:`TUNER_KINDS`); ``None`` reads it from ``spec``.
        profile: the profile the tuner will run on; a gain schedule made for another profile
            (another checksum) is refused. ``None``: checked when the env is reset.
        name: the report name (default: the tuner's, e.g. ``schedule:<path>``).

    Raises:
        TunerError: an unknown kind or a file of none; ScheduleError, OnnxPolicyError, RuleError
            (all ``ValueError``): a malformed file or document, naming the field.
    """
    if kind is not None and kind not in TUNER_KINDS:
        raise TunerError(f"unknown tuner kind {kind!r}; valid: {', '.join(TUNER_KINDS)}")
    tuner: Tuner
    if isinstance(spec, GainPoint):
        tuner = FixedGainsTuner(spec.eps, spec.kp_scale, spec.ki_scale, spec.kd_scale, name=name)
        return tuner
    if isinstance(spec, BackoffRule):
        return BackoffTuner(spec, name=name)
    if isinstance(spec, Mapping):
        tuner = _from_document(spec, kind)
    elif isinstance(spec, os.PathLike):  # a path: never spec text
        path = os.fspath(spec)
        tuner = _from_file(path, kind or kind_of_file(path), profile)
    else:
        text = str(spec)
        head, sep, rest = text.partition(":")
        if kind in (None, "fixed") and text.strip().startswith("eps="):
            p = parse_fixed(text)
            return FixedGainsTuner(p.eps, p.kp_scale, p.ki_scale, p.kd_scale, name=name)
        if sep and head in _FILE_LOADERS:
            if kind is not None and kind != head:
                raise TunerError(f"tuner {text!r} is a {head}, not a {kind}")
            if not rest:
                raise TunerError(f"tuner {text!r} needs a path after ':'")
            kind, path = head, rest
        else:
            path = text
            kind = kind or kind_of_file(path)
        tuner = _from_file(path, kind, profile)
    if name:
        tuner.name = name
    return tuner
