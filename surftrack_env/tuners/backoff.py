"""Gain reduction on detected oscillation: a fixed setting that backs off when the force rings.

What a controls engineer adds to a fixed gain set carried from simulation to a cell whose
stiffness and latency were never measured: a watchdog that detects a loop oscillation, reduces
the loop gain and recovers slowly (the oscillation detection of control-loop performance
monitors, in the line of Hägglund's). The loop here is the paper's blend
v = (1 − ε)·v_PID + ε·sgn(−Δφ)·v_pri (eq. 19), so its gain
is (1 − ε)·K; near the stability edge the measured force rings at the loop's resonance (≈ 5 Hz on
the calibrated cell) with a growing amplitude that a slow force change along a curved part does
not have.

Per decision (every ``decision_interval`` cycles) the rule reads one number of the observation,
the **force ripple** obs[22] (observation version 3: the standard deviation of the interval's
force about its least-squares line, / F_d; :func:`surftrack_env.observation.force_ripple`), and
updates a multiplier g of the PID gains:

    g ← max(floor, back_off·g)   if ripple > ripple_threshold   (an oscillation: back off)
    g ← min(1, recover·g)        otherwise                      (calm: creep back)

and applies ε = base ε, K_p/K_i/K_d = base multipliers × g (clipped to the declared limits). It
never raises a gain above its base setting, so it is at least as safe as the setting it guards.

File format (``surftrack-backoff-rule/1``, JSON; :meth:`BackoffRule.save`)::

    {"schema": "surftrack-backoff-rule/1",
     "base": {"eps": 0.3, "kp_scale": 1.0, "ki_scale": 1.0, "kd_scale": 1.0},
     "ripple_threshold": 0.08, "back_off": 0.7, "recover": 1.02, "floor": 0.5,
     "decision_interval": 25, "tuning_limits": {...}, "source": {...}}

Defaults. ``ripple_threshold`` 0.08 was chosen on the 12 validation parts (never a test part) ×
4 cells drawn with ``--cell-seed 1`` (not the test draws), seed 0, among 0.03, 0.05, 0.08, 0.12:
the rule's variance over the engineer's choice was 1.107×, 1.012×, 1.000×, 1.000× (command in
docs/training.md, "Tuners across cells"): the most sensitive threshold that costs nothing where
nothing rings. On those parts the calm ripple reaches 1–8 % of F_d (sensor noise, roughness and
exp2's layer steps reach the top of that), while a limit cycle is 50–80 %. ×0.7 halves the loop
gain in two decisions (0.5 s); ×1.02 takes ≈ 18 calm decisions (4.5 s) to undo one back-off,
slow enough not to re-excite the ringing at once; the floor 0.5 keeps K_p within the declared
limits (stated assumptions, not fitted).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..common.files import atomic_write_text
from ..common.jsonio import read_document
from ..controller import ControllerGains
from ..observation import OBS_DIMS, RIPPLE_INDEX
from ..tuning import TuningLimits, TuningSpace, recorded_limits
from .fixed import GainPoint, GridError

__all__ = ["BACKOFF_SCHEMA", "BackoffError", "BackoffPolicy", "BackoffRule", "BackoffTuner"]

BACKOFF_SCHEMA = "surftrack-backoff-rule/1"
#: The observation version the rule reads (obs[22], the force ripple).
BACKOFF_OBS_VERSION = 3


class BackoffError(ValueError):
    """An invalid back-off rule (file or arguments), naming the field."""

    def __init__(self, field: str, detail: str) -> None:
        super().__init__(f"{field}: {detail}")
        self.field = field
        self.detail = detail


@dataclass(frozen=True)
class BackoffRule:
    """The rule's parameters (module docstring).

    Attributes:
        base: the setting it guards (ε absolute, multipliers of the experiment's K_p, K_i, K_d).
        ripple_threshold: force ripple / F_d above which an interval counts as oscillating (0, 1].
        back_off: multiplier of g on an oscillating interval, (0, 1).
        recover: multiplier of g on a calm one, ≥ 1.
        floor: lowest g, (0, 1].
        decision_interval: cycles per decision (None: the env's, 25).
        limits: the declared tuning limits the gains are clipped to.
        source: provenance (informative).
    """

    base: GainPoint
    ripple_threshold: float = 0.08
    back_off: float = 0.7
    recover: float = 1.02
    floor: float = 0.5
    decision_interval: int | None = None
    limits: TuningLimits = field(default_factory=TuningLimits)
    source: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        checks = (
            ("ripple_threshold", 0.0 < self.ripple_threshold <= 1.0, "in (0, 1]"),
            ("back_off", 0.0 < self.back_off < 1.0, "in (0, 1)"),
            ("recover", 1.0 <= self.recover <= 2.0, "in [1, 2]"),
            ("floor", 0.0 < self.floor <= 1.0, "in (0, 1]"),
        )
        for name, ok, rng in checks:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise BackoffError(name, f"must be a number {rng}, got {v!r}")
            if not ok:
                raise BackoffError(name, f"must be {rng}, got {v}")
        di = self.decision_interval
        if di is not None and (isinstance(di, bool) or not isinstance(di, int) or di < 1):
            raise BackoffError("decision_interval", f"must be an integer ≥ 1 or null, got {di!r}")
        lim = self.limits
        for name in ("eps", "kp_scale", "ki_scale", "kd_scale"):
            lo, hi = getattr(lim, name)
            v = getattr(self.base, name)
            if not lo <= v <= hi:
                raise BackoffError(f"base.{name}", f"{v} is outside the tuning limits [{lo}, {hi}]")

    def gains_at(self, g: float) -> GainPoint:
        """The setting applied at PID multiplier ``g``: ε as the base, the multipliers × g
        (clipped to the limits)."""
        lim = self.limits
        b = self.base

        def clip(name: str, v: float) -> float:
            lo, hi = getattr(lim, name)
            return min(max(v, lo), hi)

        return GainPoint(
            b.eps,
            clip("kp_scale", b.kp_scale * g),
            clip("ki_scale", b.ki_scale * g),
            clip("kd_scale", b.kd_scale * g),
        )

    def step(self, g: float, obs: np.ndarray) -> float:
        """The multiplier after a decision on ``obs`` (observation version 3) from ``g``."""
        o = np.asarray(obs, dtype=float).reshape(-1)
        if o.size != OBS_DIMS[BACKOFF_OBS_VERSION]:
            raise BackoffError(
                "obs",
                f"the rule reads observation version {BACKOFF_OBS_VERSION} "
                f"({OBS_DIMS[BACKOFF_OBS_VERSION]} floats, obs[22] the force ripple), got "
                f"{o.size} floats; run the env with observation_version=3",
            )
        if o[RIPPLE_INDEX] > self.ripple_threshold:
            return max(self.floor, self.back_off * g)
        return min(1.0, self.recover * g)

    # ------------------------------------------------------------------ files
    def to_dict(self) -> dict[str, Any]:
        """The ``surftrack-backoff-rule/1`` document."""
        b = self.base
        return {
            "schema": BACKOFF_SCHEMA,
            "base": {
                "eps": b.eps,
                "kp_scale": b.kp_scale,
                "ki_scale": b.ki_scale,
                "kd_scale": b.kd_scale,
            },
            "ripple_threshold": self.ripple_threshold,
            "back_off": self.back_off,
            "recover": self.recover,
            "floor": self.floor,
            "decision_interval": self.decision_interval,
            "tuning_limits": {k: list(v) for k, v in asdict(self.limits).items()},
            "source": dict(self.source),
        }

    def save(self, path: str | Path) -> Path:
        """Write the rule as JSON, atomically."""
        p = Path(path)
        atomic_write_text(p, json.dumps(self.to_dict(), indent=2) + "\n")
        return p

    @classmethod
    def from_dict(cls, doc: Any) -> BackoffRule:
        """Parse a ``surftrack-backoff-rule/1`` document.

        Raises:
            BackoffError: a missing, unknown or out-of-range field, naming it.
        """
        if not isinstance(doc, dict):
            raise BackoffError("(document)", f"must be a JSON object, got {type(doc).__name__}")
        if doc.get("schema") != BACKOFF_SCHEMA:
            raise BackoffError("schema", f"must be {BACKOFF_SCHEMA!r}, got {doc.get('schema')!r}")
        known = {
            "schema",
            "base",
            "ripple_threshold",
            "back_off",
            "recover",
            "floor",
            "decision_interval",
            "tuning_limits",
            "source",
        }
        unknown = set(doc) - known
        if unknown:
            raise BackoffError(sorted(unknown)[0], f"unknown field; valid: {sorted(known)}")
        base = doc.get("base")
        if not isinstance(base, dict) or "eps" not in base:
            raise BackoffError("base", "must be an object with eps (and kp/ki/kd_scale)")
        try:
            point = GainPoint(
                float(base["eps"]),
                float(base.get("kp_scale", 1.0)),
                float(base.get("ki_scale", 1.0)),
                float(base.get("kd_scale", 1.0)),
            )
        except (TypeError, ValueError, GridError) as exc:
            raise BackoffError("base", str(exc)) from None
        try:
            limits = recorded_limits(doc.get("tuning_limits"))  # none recorded: the legacy
        except (TypeError, ValueError) as exc:
            raise BackoffError("tuning_limits", str(exc)) from None
        kw = {
            k: doc[k]
            for k in ("ripple_threshold", "back_off", "recover", "floor", "decision_interval")
            if k in doc
        }
        return cls(base=point, limits=limits, source=dict(doc.get("source") or {}), **kw)

    @classmethod
    def load(cls, path: str | Path) -> BackoffRule:
        """Read a rule file.

        Raises:
            BackoffError: unreadable, not JSON, or invalid (naming the field and the file).
        """
        return read_document(path, cls.from_dict, BackoffError)[0]


class BackoffTuner:
    """Runs a :class:`BackoffRule` in ``SurfTrack-v0`` (the Tuner protocol, docs/interfaces.md).

    Args:
        rule: the rule.
        name: shown in reports (default ``backoff:<base label>``).
    """

    kind = "backoff"
    action_mode = "eps_gains"
    action_dim = 4

    def __init__(self, rule: BackoffRule, name: str | None = None) -> None:
        self.rule = rule
        self.name = name or f"backoff:{rule.base.label}"
        self.observation_shape = (OBS_DIMS[BACKOFF_OBS_VERSION],)
        kw: dict[str, Any] = {
            "observation_version": BACKOFF_OBS_VERSION,
            "initial_eps": rule.base.eps,
            "tuning_limits": {k: list(v) for k, v in asdict(rule.limits).items()},
        }
        if rule.decision_interval is not None:
            kw["decision_interval"] = rule.decision_interval
        self.env_kwargs: dict[str, Any] = kw
        self._space: TuningSpace | None = None
        self.g = 1.0

    @classmethod
    def load(cls, path: str | Path, **kw: Any) -> BackoffTuner:
        """:meth:`BackoffRule.load` then wrap."""
        kw.setdefault("name", f"backoff:{path}")
        return cls(BackoffRule.load(path), **kw)

    def reset(self, env: Any) -> None:
        """Start an episode at g = 1 in the env's tuning space (checked against the rule's)."""
        space = env.tuning
        if space.mode != self.action_mode or space.limits != self.rule.limits:
            raise BackoffError(
                "tuning_limits",
                f"the env runs mode {space.mode!r} with limits {space.limits}; the rule needs "
                f"{self.action_mode!r} with {self.rule.limits}: pass tuner.env_kwargs to gym.make",
            )
        self._space = space
        self.g = 1.0

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The action after updating g on this observation."""
        if self._space is None:
            raise BackoffError("reset", "call reset(env) before act()")
        self.g = self.rule.step(self.g, obs)
        return _action(self._space, self.rule.gains_at(self.g))

    def cell_policy(self, base: ControllerGains) -> BackoffPolicy:
        """What the driver runs: the rule deciding on the driver's observation, on ``base``."""
        return BackoffPolicy(self.rule, base)


def _action(space: TuningSpace, p: GainPoint) -> np.ndarray:
    return np.asarray(space.action_for(p.gains_on(space.base)), dtype=np.float32)


class BackoffPolicy:
    """A :class:`BackoffRule` as the driver's policy: ``policy(obs) -> (action, gains)`` with a
    ``tuning`` and the env kwargs it decides under; its state g starts at 1 for each run."""

    def __init__(self, rule: BackoffRule, base: ControllerGains) -> None:
        self.rule = rule
        self.tuning = TuningSpace("eps_gains", base, rule.limits)
        self.tuner_env_kwargs: dict[str, Any] = {
            "decision_interval": rule.decision_interval or 25,
            "initial_eps": rule.base.eps,
            "observation_version": BACKOFF_OBS_VERSION,
        }
        self.g = 1.0

    def __call__(self, obs: np.ndarray) -> tuple[np.ndarray, ControllerGains]:
        self.g = self.rule.step(self.g, obs)
        a = _action(self.tuning, self.rule.gains_at(self.g))
        return a, self.tuning.gains(a)
