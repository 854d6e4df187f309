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
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from .controller import ControllerGains

ActionMode = Literal["eps", "eps_gains"]
ACTION_MODES: tuple[str, ...] = ("eps", "eps_gains")


class TuningError(ValueError):
    """An action or a limit is invalid."""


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
