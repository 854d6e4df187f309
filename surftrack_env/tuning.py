"""What a tuner may change, and within which limits (gains are data, robosuite-style).

A tuner's action is a vector in [−1, 1] (SB3 convention); :class:`TuningSpace` maps it to ε and to
multipliers of the base PID gains within declared limits, and back. The environment, the exported
schedules and the real driver all use this one mapping.

Modes:
- ``"eps"``: action = [a_ε]; the PID gains stay at their base values.
- ``"eps_gains"``: action = [a_ε, a_Kp, a_Ki, a_Kd].

Default limits and why:
- ε ∈ [0, 0.6]: the paper explored 0–0.5 and found 0.5 already too large on exp. II.
- K_p × [0.4, 1.2]: the paper's gains sit near the stability edge of the calibrated cell (K_p·k·Δt ≈
  0.36; the loop is unstable above ≈ 0.38), so only a little headroom upwards.
- K_i × [0, 2], K_d × [0, 2].

**They hold the plausible set: kept, neither widened nor the set shrunk** (issue 32, "gain limits
the physics needs"). By the bound above, K_p × 0.4 at ε 0 stays stable to ≈ 2.6× the nominal
stiffness at a 1-cycle latency, and less at a longer one; the plausible set
(:data:`surftrack_env.cells.PLAUSIBLE`) reaches 2× at up to 3 cycles. Measured on its stiffest cell
(:meth:`~surftrack_env.cells.CellSet.stiffest`: stiffness × 2, 3 cycles, damping 0.02 N·s/mm, the
rest the settings' own), servo plant, seed 0, the guarded approach, no force guard under the
tuner (``python benchmarks/gain_limits.py --kp 0.15,0.2,0.25,0.3,0.4,0.6,0.8,1.0,1.2 --eps
0,0.15,0.3,0.45,0.6``; track variance in N², "stop" a safety stop):

- exp1: ε 0 finishes only at K_p × 0.15–0.2, ringing (87–97 N²), and stops above; ε 0.15 stops
  from × 0.4 and rings below (17–80); ε 0.3 is best at × 0.3 (0.58); ε 0.45 at × 0.4 (0.108);
  ε 0.6 at × 0.4 (0.083) and × 0.6 (0.085), stopping from × 1.0;
- exp2: ε 0 stops from K_p × 0.4 and is best at × 0.25 (0.57); ε 0.3 is best at × 0.3 (0.53);
  ε 0.45 at × 0.4 (0.47); ε 0.6 at × 0.6 (0.41), finishing at × 0.15–1.0.

So the best setting of each part lies inside the limits (ε 0.6 with K_p × 0.4 and × 0.6), and at
K_p × 0.4 both parts have a stop-free ε (exp1 ε ≥ 0.3, exp2 ε ≥ 0.15). A K_p below × 0.4 is what
a low ε needs, and the best such run is 7× (exp1: 0.58 at ε 0.3) and 1.3× (exp2: 0.53) the best
one inside; at ε ≥ 0.45 nothing below × 0.4 beats × 0.4. Widening would coarsen every action's
resolution for no better setting on the stiffest cell. Where no setting holds a plausible cell it
is not the limits:
on the set's hardest corner (:meth:`~surftrack_env.cells.CellSet.hardest`: × 2, 3 cycles and
μ 0.76 among others) exp1 stays at 57–129 N² at every K_p × 0.15–0.4 and stops above; such cells
are counted apart (the evaluation across cells reports the cells with no surviving grid setting).

What an action means is fixed by the limits it was made with: a model records them
(``env_kwargs.tuning_limits``), as do an ONNX sidecar (``tuning.limits``), a schedule
(``controller.tuning_limits``) and a rule (``tuning_limits``). A record without them, or with only
some, is read with :data:`LEGACY_LIMITS` (these limits as of the first models, versioned here), not
with whatever the default is then (:func:`recorded_limits`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from .controller import ControllerGains

ActionMode = Literal["eps", "eps_gains"]
ACTION_MODES: tuple[str, ...] = ("eps", "eps_gains")


class TuningError(ValueError):
    """An action or a limit is invalid."""


#: The limits' names, as records write them.
_LIMIT_KEYS = ("eps", "kp_scale", "ki_scale", "kd_scale")


@dataclass(frozen=True)
class TuningLimits:
    """Declared limits of what a tuner may set (ε absolute, gains as multipliers of the base)."""

    eps: tuple[float, float] = (0.0, 0.6)
    kp_scale: tuple[float, float] = (0.4, 1.2)
    ki_scale: tuple[float, float] = (0.0, 2.0)
    kd_scale: tuple[float, float] = (0.0, 2.0)

    def __post_init__(self) -> None:
        for name, (lo, hi) in asdict(self).items():
            if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo < hi):
                raise TuningError(f"limit {name} must satisfy 0 <= low < high, got ({lo}, {hi})")
        if self.eps[1] > 1.0:
            raise TuningError(f"limit eps must lie within [0, 1], got {self.eps}")

    @classmethod
    def from_json(cls, path: str | Path) -> TuningLimits:
        """Load limits from a JSON file ``{"eps": [lo, hi], "kp_scale": [lo, hi], ...}``."""
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise TuningError(f"cannot read tuning limits {path}: {exc}") from exc
        unknown = set(data) - {"eps", "kp_scale", "ki_scale", "kd_scale"}
        if unknown:
            raise TuningError(
                f"{path}: unknown keys {sorted(unknown)}; valid: eps, kp_scale, ki_scale, kd_scale"
            )
        return cls(**{k: tuple(float(x) for x in v) for k, v in data.items()})


#: The limits of every model, schedule and rule made before limits were recorded in full: what a
#: record without (some of) them was made with, whatever :class:`TuningLimits`' defaults become.
LEGACY_LIMITS = TuningLimits(
    eps=(0.0, 0.6), kp_scale=(0.4, 1.2), ki_scale=(0.0, 2.0), kd_scale=(0.0, 2.0)
)


def recorded_limits(doc: Mapping[str, Any] | None) -> TuningLimits:
    """The limits a record holds (``{"eps": [lo, hi], ...}``; a missing key, or no record at
    all, takes :data:`LEGACY_LIMITS`' value, never the current default's).

    Raises:
        TuningError: an unknown key, or a limit that is not a (low < high) pair.
    """
    if doc is None:
        return LEGACY_LIMITS
    if isinstance(doc, TuningLimits):
        return doc
    unknown = set(doc) - set(_LIMIT_KEYS)
    if unknown:
        raise TuningError(f"unknown tuning limit(s) {sorted(unknown)}; valid: {list(_LIMIT_KEYS)}")
    try:
        given = {k: tuple(float(x) for x in v) for k, v in doc.items()}
    except (TypeError, ValueError) as exc:
        raise TuningError(f"tuning limits must be {{name: [low, high]}}, got {doc!r}") from exc
    return replace(LEGACY_LIMITS, **given)


class TuningSpace:
    """Maps actions in [−1, 1]^n to controller gains and back.

    Args:
        mode: ``"eps"`` or ``"eps_gains"``.
        base: the base gains (the paper's) that multipliers scale; its ε is ignored.
        limits: declared limits.
    """

    def __init__(
        self, mode: ActionMode, base: ControllerGains, limits: TuningLimits | None = None
    ) -> None:
        if mode not in ACTION_MODES:
            raise TuningError(f"action mode must be one of {ACTION_MODES}, got {mode!r}")
        self.mode = mode
        self.base = base
        self.limits = limits or TuningLimits()
        lim = self.limits
        rows = [lim.eps] + (
            [lim.kp_scale, lim.ki_scale, lim.kd_scale] if mode == "eps_gains" else []
        )
        self._lo = np.array([r[0] for r in rows])
        self._hi = np.array([r[1] for r in rows])
        self._lo_l, self._hi_l = self._lo.tolist(), self._hi.tolist()

    @property
    def dim(self) -> int:
        """Action dimension."""
        return len(self._lo)

    def values(self, action: np.ndarray) -> np.ndarray:
        """Action in [−1, 1]^dim → [ε, (K_p×, K_i×, K_d×)] (validated, no silent clipping)."""
        return np.array(self._values(action))

    def _values(self, action: np.ndarray) -> list[float]:
        # plain floats: numpy's per-call overhead on 1–4 numbers costs more than the arithmetic
        a = np.asarray(action, dtype=float).reshape(-1)
        if a.shape != (self.dim,):
            raise TuningError(
                f"action must have shape ({self.dim},) in mode {self.mode!r}, "
                f"got {np.asarray(action).shape}"
            )
        al = a.tolist()
        if not all(math.isfinite(v) for v in al):
            raise TuningError(f"action contains NaN or inf: {al}")
        if any(abs(v) > 1.0 + 1e-6 for v in al):
            raise TuningError(f"action must lie in [-1, 1], got {al}")
        return [
            lo + (min(max(v, -1.0), 1.0) + 1.0) * 0.5 * (hi - lo)
            for v, lo, hi in zip(al, self._lo_l, self._hi_l, strict=True)
        ]

    def gains(self, action: np.ndarray) -> ControllerGains:
        """Action → absolute controller gains."""
        v = self._values(action)
        b = self.base
        if self.mode == "eps":
            return ControllerGains(eps=v[0], kp=b.kp, ki=b.ki, kd=b.kd)
        return ControllerGains(eps=v[0], kp=b.kp * v[1], ki=b.ki * v[2], kd=b.kd * v[3])

    def action_for(self, gains: ControllerGains) -> np.ndarray:
        """Absolute gains → the action that gives them (TuningError if outside the limits)."""
        b = self.base
        v = [gains.eps]
        if self.mode == "eps_gains":
            v += [
                gains.kp / b.kp if b.kp else 1.0,
                gains.ki / b.ki if b.ki else 1.0,
                gains.kd / b.kd if b.kd else 1.0,
            ]
        elif not (
            math.isclose(gains.kp, b.kp)
            and math.isclose(gains.ki, b.ki)
            and math.isclose(gains.kd, b.kd)
        ):
            raise TuningError("mode 'eps' keeps the base PID gains; these gains differ from them")
        v = np.asarray(v, dtype=float)
        if np.any(v < self._lo - 1e-9) or np.any(v > self._hi + 1e-9):
            raise TuningError(
                f"gains {gains} are outside the declared limits {self.limits} (mode {self.mode!r})"
            )
        return 2.0 * (v - self._lo) / (self._hi - self._lo) - 1.0
