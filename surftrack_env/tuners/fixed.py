"""Fixed gains: the paper's controller with a constant ε and gain multipliers.

A :class:`GainPoint` is one fixed setting (ε and multipliers of the base gains, checked); a
:class:`FixedGainsTuner` returns the same action every decision: the one that
:class:`~surftrack_env.tuning.TuningSpace` maps to the requested ε and gain multipliers (of the
paper's base gains of the experiment, chosen by the env's ``settings``). It also starts the episode
with that ε (``initial_eps``), so the approach runs with it too, as on the real cell.

Grids of points and the choice of the best one are the evaluation's (:mod:`agents.evaluation.baselines`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..controller import ControllerGains
from ..tuning import TuningError, TuningLimits

__all__ = ["FixedGainsTuner", "GainPoint", "GridError"]


class GridError(ValueError):
    """A malformed fixed setting (ε, gain multiplier) or grid of them."""


@dataclass(frozen=True, order=True)
class GainPoint:
    """A fixed controller setting: ε and multipliers of the base gains (dimensionless)."""

    eps: float
    kp_scale: float = 1.0
    ki_scale: float = 1.0
    kd_scale: float = 1.0

    def __post_init__(self) -> None:
        for name in ("eps", "kp_scale", "ki_scale", "kd_scale"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0.0):
                raise GridError(f"{name} must be a finite number ≥ 0, got {v}")
            object.__setattr__(self, name, round(v, 6))
        if self.eps > 1.0:
            raise GridError(f"ε must lie in [0, 1] (eq. 19), got {self.eps}")

    @property
    def unit_gains(self) -> bool:
        """True when the PID gains are the paper's (all multipliers 1)."""
        return self.kp_scale == 1.0 and self.ki_scale == 1.0 and self.kd_scale == 1.0

    def gains_on(self, base: ControllerGains) -> ControllerGains:
        """The absolute gains of this setting on ``base`` (ε absolute, K_p, K_i, K_d scaled)."""
        return ControllerGains(
            eps=self.eps,
            kp=base.kp * self.kp_scale,
            ki=base.ki * self.ki_scale,
            kd=base.kd * self.kd_scale,
        )

    @property
    def label(self) -> str:
        """Short name, e.g. ``eps=0.12`` or ``eps=0.1,kp×0.8``."""
        s = f"eps={self.eps:g}"
        for k, v in (("kp", self.kp_scale), ("ki", self.ki_scale), ("kd", self.kd_scale)):
            if v != 1.0:
                s += f",{k}×{v:g}"
        return s


class FixedGainsTuner:
    """Constant ε and gain multipliers (implements the ``Tuner`` protocol of docs/interfaces.md).

    Args:
        eps: prior-velocity weight ε ∈ [0, 1].
        kp_scale, ki_scale, kd_scale: multipliers of the paper's K_p, K_i, K_d.
        name: report name (default :attr:`GainPoint.label`).

    The env runs in mode ``"eps"`` when all multipliers are 1, ``"eps_gains"`` otherwise; when the
    setting lies outside the default :class:`TuningLimits` the tuner widens the limits it asks the
    env for (``env_kwargs["tuning_limits"]``) just enough to contain it.
    """

    kind = "fixed"

    def __init__(
        self,
        eps: float,
        kp_scale: float = 1.0,
        ki_scale: float = 1.0,
        kd_scale: float = 1.0,
        name: str | None = None,
    ) -> None:
        self.point = GainPoint(eps, kp_scale, ki_scale, kd_scale)
        self.name = name or self.point.label
        self.action_mode = "eps" if self.point.unit_gains else "eps_gains"
        self.env_kwargs: dict[str, Any] = {"initial_eps": self.point.eps}
        limits = self._limits_containing(self.point)
        if limits is not None:
            self.env_kwargs["tuning_limits"] = limits
        self._action: np.ndarray | None = None

    @staticmethod
    def _limits_containing(p: GainPoint) -> dict[str, tuple[float, float]] | None:
        d = TuningLimits()
        out: dict[str, tuple[float, float]] = {}
        changed = False
        for name, v in (
            ("eps", p.eps),
            ("kp_scale", p.kp_scale),
            ("ki_scale", p.ki_scale),
            ("kd_scale", p.kd_scale),
        ):
            lo, hi = getattr(d, name)
            if v < lo or v > hi:
                changed = True
            out[name] = (min(lo, v), max(hi, v))
        return out if changed else None

    def reset(self, env: Any) -> None:
        """Compute the action for this setting in the env's tuning space (after ``reset()``)."""
        space = env.tuning
        gains = self.gains(space.base)
        try:
            self._action = np.asarray(space.action_for(gains), dtype=np.float32)
        except TuningError as exc:
            raise TuningError(
                f"{self.name}: {exc}; widen the limits with "
                "--env-kwargs 'tuning_limits:{eps: [0, 1], kp_scale: [0.2, 2], ...}'"
            ) from exc

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The constant action in [−1, 1] (obs is ignored)."""
        if self._action is None:
            raise RuntimeError(f"{self.name}: call reset(env) before act()")
        return self._action.copy()

    def gains(self, base: ControllerGains) -> ControllerGains:
        """The absolute gains of this setting on ``base`` (ε absolute, K_p, K_i, K_d scaled)."""
        return self.point.gains_on(base)

    def cell_policy(self, base: ControllerGains) -> ConstantGains:
        """What a cell without the env runs (``surftrack-drive``): these gains on ``base`` at
        every x."""
        return ConstantGains(self.gains(base))


@dataclass(frozen=True)
class ConstantGains:
    """The same gains at every path position: a schedule with one row (``at(x_mm)``)."""

    gains: ControllerGains

    def at(self, x_mm: float) -> ControllerGains:
        """The gains (``x_mm`` [mm] is ignored)."""
        return self.gains
