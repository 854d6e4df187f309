"""The curvature rule: ε and the gain multipliers as a small function of the CAD features the
policy observes.

A :class:`GainRule` reads only the CAD part of the tuner's observation
(:mod:`surftrack_env.observation`: obs[7] sin φ and obs[8] κ·r at the contact point, obs[9–11]
sin φ and obs[12–14] κ·r at +2, +5, +10 mm ahead; and, in observation version 2, obs[21] the
part's print layer height) — no force, no path progress, no simulator truth — so it means the
same on a part it has never seen, and runs unchanged on the real cell
(``surftrack-drive --rule``: the driver builds the same observation). Each output is

    value = clip(bias + Σ_j coef_j · feature_j(obs), lo, hi)

with ``value`` ε (absolute) or the K_p, K_i, K_d multiplier and [lo, hi] its declared limit
(:class:`~surftrack_env.tuning.TuningLimits`); the action is 2·(value − lo)/(hi − lo) − 1, which
the env's :class:`~surftrack_env.tuning.TuningSpace` (same limits) maps back to the value. The
features (:data:`FEATURES`) are scaled to be of order 1 on the generator's parts (|κ·r| ≤ 0.5
concave, ≤ 0.7 convex; |sin φ| ≤ 0.5).

File format (``surftrack-gain-rule/1``, :meth:`GainRule.save`; JSON)::

    {
      "schema": "surftrack-gain-rule/1",
      "formula": "value = clip(bias + Σ coef[f]·feature_f(obs), lo, hi); ...",
      "features": {"abs_kappa": "<definition>", ...},      # the rule's features, in order
      "action_mode": "eps_gains",                          # or "eps" (only an "eps" output)
      "tuning_limits": {"eps": [0, 0.6], "kp_scale": [0.4, 1.2], ...},
      "decision_interval": 25,                             # or null: the env's
      "outputs": {"eps": {"bias": 0.3, "coef": {"abs_kappa": 0.2, ...}},
                  "kp_scale": {...}, "ki_scale": {...}, "kd_scale": {...}},
      "source": {...}                                      # provenance, informative
    }

Every output of the mode is required (``eps`` in mode ``"eps"``; all four in ``"eps_gains"``); a
coefficient may be omitted (0). :meth:`GainRule.load` refuses anything else with a
:class:`RuleError` naming the field.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..common.files import atomic_write_text
from ..common.jsonio import read_document
from ..controller import ControllerGains
from ..observation import OBS_DIM, OBS_DIMS, version_of_dim
from ..tuning import ACTION_MODES, TuningLimits, TuningSpace, recorded_limits

__all__ = [
    "FEATURES",
    "OUTPUTS",
    "RULE_SCHEMA",
    "GainRule",
    "OutputLaw",
    "RuleError",
    "RulePolicy",
    "RuleTuner",
]

RULE_SCHEMA = "surftrack-gain-rule/1"
KAPPA_R_SCALE = 0.5  # κ·r of the generator's tightest concave arc (R = 14 mm, r = 7 mm)
SIN_PHI_SCALE = 0.5  # sin 30°, the generator's slope limit
FORMULA = (
    "value = clip(bias + sum_f coef[f] * feature_f(obs), lo, hi) per output (eps absolute, "
    "kp/ki/kd as multipliers of the base gains); action = 2 (value - lo) / (hi - lo) - 1"
)


def _ahead(obs: np.ndarray) -> np.ndarray:
    return obs[12:15]


#: name → (definition, function of the observation); observation indices of
#: surftrack_env/observation.py.
FEATURES: dict[str, tuple[str, Callable[[np.ndarray], float]]] = {
    "abs_kappa": (
        "|κ·r| at the contact point / 0.5 (obs[8])",
        lambda o: abs(float(o[8])) / KAPPA_R_SCALE,
    ),
    "abs_kappa_ahead": (
        "max |κ·r| at +2, +5, +10 mm / 0.5 (obs[12:15])",
        lambda o: float(np.max(np.abs(_ahead(o)))) / KAPPA_R_SCALE,
    ),
    "kappa_ahead": (
        "mean κ·r at +2, +5, +10 mm / 0.5, signed: concave > 0 (obs[12:15])",
        lambda o: float(np.mean(_ahead(o))) / KAPPA_R_SCALE,
    ),
    "abs_sin_phi": (
        "|sin φ| at the contact point / 0.5 (obs[7])",
        lambda o: abs(float(o[7])) / SIN_PHI_SCALE,
    ),
    "slope_change_ahead": (
        "(sin φ at +10 mm − sin φ now) / 0.5, signed (obs[11] − obs[7])",
        lambda o: (float(o[11]) - float(o[7])) / SIN_PHI_SCALE,
    ),
    "layer_height": (
        "the part's print layer height / 0.3 mm (obs[21], observation version 2)",
        lambda o: float(o[21]),
    ),
}
#: Features that need observation version 2 (obs[21]).
V2_FEATURES = frozenset({"layer_height"})
#: Outputs, named as the :class:`TuningLimits` fields that bound them.
OUTPUTS: tuple[str, ...] = ("eps", "kp_scale", "ki_scale", "kd_scale")
_MODE_OUTPUTS = {"eps": ("eps",), "eps_gains": OUTPUTS}


class RuleError(ValueError):
    """A gain rule (file or arguments) is invalid, or does not fit the env it runs in.

    Attributes:
        field: the offending field as a JSON path (``"outputs.eps.coef.abs_kappa"``).
    """

    def __init__(self, field: str, detail: str) -> None:
        super().__init__(f"{field}: {detail}")
        self.field = field
        self.detail = detail


def _number(v: Any, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise RuleError(where, f"must be a finite number, got {v!r}")
    return float(v)


@dataclass(frozen=True)
class OutputLaw:
    """One output: ``clip(bias + coef · features, lo, hi)``.

    Attributes:
        bias: the value with every feature 0 (ε, or a multiplier).
        coef: one coefficient per feature of the rule, in the rule's feature order.
    """

    bias: float
    coef: tuple[float, ...]


@dataclass(frozen=True, eq=False)
class GainRule:
    """ε and the gain multipliers as clipped linear functions of CAD features (module docstring).

    Attributes:
        features: the feature names (keys of :data:`FEATURES`), in order.
        outputs: output name → :class:`OutputLaw` (every output of the mode).
        action_mode: ``"eps"`` or ``"eps_gains"``.
        limits: the declared limits; they bound every output and define the action mapping.
        decision_interval: control cycles per decision the rule was made with (None: the env's).
        source: provenance (command, training profiles, objective), informative.

    Raises:
        RuleError: an unknown feature or output, a missing output, a coefficient count that
            differs from the features, a non-finite number.
    """

    features: tuple[str, ...]
    outputs: dict[str, OutputLaw]
    action_mode: str = "eps_gains"
    limits: TuningLimits = field(default_factory=TuningLimits)
    decision_interval: int | None = None
    source: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        feats = tuple(self.features)
        for f in feats:
            if f not in FEATURES:
                raise RuleError("features", f"unknown feature {f!r}; valid: {', '.join(FEATURES)}")
        if len(set(feats)) != len(feats):
            raise RuleError("features", f"listed twice: {list(feats)}")
        if self.action_mode not in ACTION_MODES:
            raise RuleError(
                "action_mode", f"must be one of {ACTION_MODES}, got {self.action_mode!r}"
            )
        if not isinstance(self.limits, TuningLimits):
            raise RuleError("tuning_limits", "must be a TuningLimits")
        want = _MODE_OUTPUTS[self.action_mode]
        got = tuple(self.outputs)
        if set(got) != set(want):
            raise RuleError(
                "outputs",
                f"mode {self.action_mode!r} needs exactly the outputs {list(want)}, got {list(got)}",
            )
        for name in want:
            law = self.outputs[name]
            _number(law.bias, f"outputs.{name}.bias")
            if len(law.coef) != len(feats):
                raise RuleError(
                    f"outputs.{name}.coef",
                    f"has {len(law.coef)} coefficients for {len(feats)} features",
                )
            for f, c in zip(feats, law.coef, strict=True):
                _number(c, f"outputs.{name}.coef.{f}")
        di = self.decision_interval
        if di is not None and (isinstance(di, bool) or not isinstance(di, int) or di < 1):
            raise RuleError("decision_interval", f"must be a positive integer or null, got {di!r}")
        object.__setattr__(self, "features", feats)
        object.__setattr__(self, "outputs", {n: self.outputs[n] for n in want})
        lo = np.array([getattr(self.limits, n)[0] for n in want])
        hi = np.array([getattr(self.limits, n)[1] for n in want])
        object.__setattr__(self, "_lo", lo)
        object.__setattr__(self, "_hi", hi)
        object.__setattr__(self, "_bias", np.array([self.outputs[n].bias for n in want]))
        object.__setattr__(
            self, "_coef", np.array([self.outputs[n].coef for n in want]).reshape(len(want), -1)
        )
        object.__setattr__(self, "_fns", tuple(FEATURES[f][1] for f in feats))

    # -- evaluation ------------------------------------------------------------------------------

    def feature_values(self, obs: np.ndarray) -> np.ndarray:
        """The rule's features of one observation (dimensionless)."""
        o = np.asarray(obs, dtype=float).reshape(-1)
        version = version_of_dim(o.size)
        if version is None:
            raise RuleError(
                "obs",
                f"needs a SurfTrack observation ({sorted(OBS_DIMS.values())} floats), got "
                f"shape {o.shape}",
            )
        if version < 2 and V2_FEATURES & set(self.features):
            raise RuleError(
                "features",
                f"{sorted(V2_FEATURES & set(self.features))} need observation "
                f"version 2 ({OBS_DIM} floats), got {o.size}",
            )
        return np.array([fn(o) for fn in self._fns], dtype=float)

    def values(self, obs: np.ndarray) -> np.ndarray:
        """[ε, (K_p×, K_i×, K_d×)] for one observation, within the limits."""
        v = self._bias + self._coef @ self.feature_values(obs)
        return np.clip(v, self._lo, self._hi)

    def action(self, obs: np.ndarray) -> np.ndarray:
        """The action in [−1, 1] that a :class:`TuningSpace` with the rule's limits maps to
        :meth:`values`."""
        v = self.values(obs)
        return np.clip(2.0 * (v - self._lo) / (self._hi - self._lo) - 1.0, -1.0, 1.0)

    # -- files -----------------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """The JSON document (module docstring)."""
        return {
            "schema": RULE_SCHEMA,
            "formula": FORMULA,
            "features": {f: FEATURES[f][0] for f in self.features},
            "action_mode": self.action_mode,
            "tuning_limits": {k: list(v) for k, v in asdict(self.limits).items()},
            "decision_interval": self.decision_interval,
            "outputs": {
                n: {
                    "bias": law.bias,
                    "coef": dict(zip(self.features, law.coef, strict=True)),
                }
                for n, law in self.outputs.items()
            },
            "source": self.source,
        }

    def save(self, path: str | Path) -> Path:
        """Write the rule (JSON, atomically) and return the path."""
        path = Path(path)
        if path.suffix.lower() != ".json":
            raise RuleError("path", f"a rule file ends in .json, got {path.name!r}")
        atomic_write_text(path, json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n")
        return path

    @classmethod
    def from_dict(cls, doc: Any) -> GainRule:
        """Validate a JSON document and build the rule (:class:`RuleError` naming the field)."""
        if not isinstance(doc, Mapping):
            raise RuleError("(document)", "must be a JSON object")
        if doc.get("schema") != RULE_SCHEMA:
            raise RuleError(
                "schema",
                f"is {doc.get('schema')!r} but this reader understands {RULE_SCHEMA!r}",
            )
        feats = doc.get("features")
        if not isinstance(feats, Mapping | list):
            raise RuleError("features", "must be an object {name: definition} or a list of names")
        names = tuple(feats)
        lim = doc.get("tuning_limits")
        if not isinstance(lim, Mapping):
            raise RuleError("tuning_limits", "must be {'eps': [lo, hi], 'kp_scale': [lo, hi], ...}")
        try:
            limits = recorded_limits(lim)  # a key missing: the legacy limits
        except (TypeError, ValueError) as exc:
            raise RuleError("tuning_limits", str(exc)) from None
        outs = doc.get("outputs")
        if not isinstance(outs, Mapping):
            raise RuleError("outputs", "must be an object {output: {bias, coef}}")
        laws = {}
        for n, o in outs.items():
            if n not in OUTPUTS:
                raise RuleError(f"outputs.{n}", f"unknown output; valid: {', '.join(OUTPUTS)}")
            if not isinstance(o, Mapping) or "bias" not in o:
                raise RuleError(
                    f"outputs.{n}", "must be {'bias': number, 'coef': {feature: number}}"
                )
            coef = o.get("coef") or {}
            if not isinstance(coef, Mapping):
                raise RuleError(f"outputs.{n}.coef", "must be an object {feature: number}")
            extra = set(coef) - set(names)
            if extra:
                raise RuleError(
                    f"outputs.{n}.coef",
                    f"features {sorted(extra)} are not among the rule's features {list(names)}",
                )
            laws[n] = OutputLaw(
                bias=_number(o["bias"], f"outputs.{n}.bias"),
                coef=tuple(_number(coef.get(f, 0.0), f"outputs.{n}.coef.{f}") for f in names),
            )
        return cls(
            features=names,
            outputs=laws,
            action_mode=doc.get("action_mode", "eps_gains"),
            limits=limits,
            decision_interval=doc.get("decision_interval"),
            source=dict(doc.get("source") or {}),
        )

    @classmethod
    def load(cls, path: str | Path) -> GainRule:
        """Read and validate a rule file.

        Raises:
            RuleError: an unreadable file, invalid JSON, or any check of :meth:`from_dict`.
        """
        return read_document(path, cls.from_dict, RuleError)[0]


class RuleTuner:
    """Runs a :class:`GainRule` in ``SurfTrack-v0`` (the Tuner protocol of docs/interfaces.md).

    Args:
        rule: the rule.
        name: shown in reports (default ``"rule"``).
    """

    kind = "rule"

    def __init__(self, rule: GainRule, name: str | None = None) -> None:
        self.rule = rule
        self.name = name or "rule"
        self.action_mode = rule.action_mode
        self.action_dim = 1 if rule.action_mode == "eps" else 4
        self.observation_shape = (OBS_DIM,)
        kw: dict[str, Any] = {"tuning_limits": {k: list(v) for k, v in asdict(rule.limits).items()}}
        if rule.decision_interval is not None:
            kw["decision_interval"] = rule.decision_interval
        self.env_kwargs: dict[str, Any] = kw
        self._ready = False

    @classmethod
    def load(cls, path: str | Path, **kw: Any) -> RuleTuner:
        """:meth:`GainRule.load` then wrap (``kw`` go to the constructor)."""
        kw.setdefault("name", f"rule:{path}")  # as given, like the models' labels
        return cls(GainRule.load(path), **kw)

    def reset(self, env: Any) -> None:
        """Check that ``env`` (the unwrapped SurfTrackEnv, after reset) maps actions as the rule
        assumes: same action mode and limits."""
        tuning = env.tuning
        if tuning.mode != self.rule.action_mode:
            raise RuleError(
                "action_mode",
                f"the rule is for mode {self.rule.action_mode!r}, the env runs {tuning.mode!r}",
            )
        if tuning.limits != self.rule.limits:
            raise RuleError(
                "tuning_limits",
                f"env limits {tuning.limits} differ from the rule's {self.rule.limits}; pass "
                "tuner.env_kwargs to gym.make",
            )
        self._ready = True

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The rule's action for this observation."""
        if not self._ready:
            raise RuleError("reset", "call reset(env) before act()")
        return self.rule.action(obs).astype(np.float32)

    def cell_policy(self, base: ControllerGains) -> RulePolicy:
        """What a cell without the env runs (``surftrack-drive``): the rule deciding on the
        driver's observation, its multipliers scaling ``base`` (the experiment's gains)."""
        return RulePolicy(self.rule, base)


class RulePolicy:
    """A :class:`GainRule` as the driver's policy: ``policy(obs) -> (action, gains)`` with a
    ``tuning`` (what :class:`surftrack_env.driver.gains.PolicyGains` takes).

    Args:
        rule: the rule.
        base: the base gains the multipliers scale (the paper's of the experiment).
        initial_eps: ε before the first decision (the approach), [0, 1].
    """

    def __init__(self, rule: GainRule, base: ControllerGains, initial_eps: float = 0.0) -> None:
        self.rule = rule
        self.tuning = TuningSpace(rule.action_mode, base, rule.limits)  # type: ignore[arg-type]
        self.tuner_env_kwargs: dict[str, Any] = {
            "decision_interval": rule.decision_interval or 25,
            "initial_eps": float(initial_eps),
        }

    def __call__(self, obs: np.ndarray) -> tuple[np.ndarray, ControllerGains]:
        a = self.rule.action(obs)
        return a, self.tuning.gains(a)
