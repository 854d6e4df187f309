"""Fixed-gain baselines (the paper's controller with a constant ε and gains) and grid search.

A :class:`FixedGainsTuner` returns the same action every decision: the one that
:class:`~surftrack_env.tuning.TuningSpace` maps to the requested ε and gain multipliers (of the
paper's base gains of the experiment, chosen by the env's ``settings``). It also starts the episode
with that ε (``initial_eps``), so the approach runs with it too, as on the real cell.

Grid search (:func:`best_point`) picks, among fixed points, the one with the lowest mean normal-force
variance — per profile (an *oracle*: selected on the data it is scored on) or over a set of
validation profiles (variance normalised by F_d², so profiles with other set-points weigh alike).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from surftrack_env.tuning import TuningError, TuningLimits

__all__ = [
    "FixedGainsTuner",
    "GainPoint",
    "GridError",
    "best_point",
    "grid_points",
    "parse_values",
]


class GridError(ValueError):
    """A malformed ε or gain grid."""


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
        b = space.base
        from surftrack_env.controller import ControllerGains

        gains = ControllerGains(
            eps=self.point.eps,
            kp=b.kp * self.point.kp_scale,
            ki=b.ki * self.point.ki_scale,
            kd=b.kd * self.point.kd_scale,
        )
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


def parse_values(text: str, what: str = "value") -> list[float]:
    """Parse ``"0,0.12,0.5"`` or an inclusive range ``"START:STOP:STEP"`` into sorted floats.

    Raises:
        GridError: malformed text, a non-positive step, or more than 1000 values.
    """
    s = str(text).strip()
    if not s:
        raise GridError(f"empty {what} list")
    if ":" in s:
        parts = s.split(":")
        if len(parts) != 3:
            raise GridError(f"{what} range must be START:STOP:STEP, got {text!r}")
        try:
            a, b, step = (float(p) for p in parts)
        except ValueError:
            raise GridError(f"{what} range must hold three numbers, got {text!r}") from None
        if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(step)) or step <= 0:
            raise GridError(f"{what} range needs finite bounds and a step > 0, got {text!r}")
        if b < a:
            raise GridError(f"{what} range STOP < START in {text!r}")
        n = math.floor((b - a) / step + 1e-9)
        if n + 1 > 1000:
            raise GridError(f"{what} range {text!r} gives {n + 1} values (at most 1000)")
        vals = [round(a + i * step, 6) for i in range(n + 1)]
    else:
        try:
            vals = [round(float(p), 6) for p in s.split(",") if p.strip()]
        except ValueError:
            raise GridError(f"{what} list must be comma-separated numbers, got {text!r}") from None
        if not vals or not all(math.isfinite(v) for v in vals):
            raise GridError(f"{what} list must hold finite numbers, got {text!r}")
    return sorted(set(vals))


def grid_points(
    eps: Iterable[float],
    kp_scales: Iterable[float] = (1.0,),
    ki_scales: Iterable[float] = (1.0,),
    kd_scales: Iterable[float] = (1.0,),
) -> list[GainPoint]:
    """Cartesian product ε × K_p× × K_i× × K_d× as :class:`GainPoint` (sorted, unique)."""
    pts = {
        GainPoint(e, p, i, d)
        for e, p, i, d in itertools.product(eps, kp_scales, ki_scales, kd_scales)
    }
    return sorted(pts)


def best_point(
    rows: Sequence[Any],
    candidates: Iterable[GainPoint],
    normalise: bool = False,
) -> tuple[GainPoint, float] | None:
    """The candidate with the lowest mean variance over `rows`.

    Args:
        rows: result rows (:class:`~agents.rows.ResultRow`: ``point``, ``var_n2``,
            ``force_d_n``, ``terminated``), e.g. all seeds of one profile, or all validation
            profiles × seeds.
        candidates: points to choose among.
        normalise: score var/F_d² (dimensionless) instead of var [N²].

    A terminated episode (safety stop) scores +inf, so a point that trips the safety limits on
    any row is never selected while a safe one exists. Ties go to the smallest point (lowest ε,
    then gains). Returns (point, score) or None when no candidate has rows.
    """
    by_point: dict[GainPoint, list[float]] = {}
    for r in rows:
        p = r.point
        if p is None:
            continue
        v = r.var_n2
        if r.terminated or v is None:
            score = math.inf
        else:
            score = v / float(r.force_d_n) ** 2 if normalise else v
        by_point.setdefault(p, []).append(score)
    best: tuple[GainPoint, float] | None = None
    for p in sorted(set(candidates)):
        scores = by_point.get(p)
        if not scores:
            continue
        s = float(np.mean(scores))
        if best is None or s < best[1]:
            best = (p, s)
    return best
