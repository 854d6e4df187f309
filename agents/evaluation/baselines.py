"""Fixed-gain baselines and grid search.

The fixed setting (:class:`~surftrack_env.tuners.fixed.GainPoint`) and its tuner
(:class:`~surftrack_env.tuners.fixed.FixedGainsTuner`) live with the other tuners a cell runs in
:mod:`surftrack_env.tuners`; this module keeps what the evaluation does with them: grids of points
(:func:`parse_values`, :func:`grid_points`) and the choice of the best one.

Grid search (:func:`best_point`) picks, among fixed points, the one with the lowest mean normal-force
variance — per profile (an *oracle*: selected on the data it is scored on) or over a set of
validation profiles (variance normalised by F_d², so profiles with other set-points weigh alike).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from surftrack_env.tuners.fixed import GainPoint, GridError

__all__ = [
    "GainPoint",
    "GridError",
    "best_point",
    "grid_points",
    "parse_values",
]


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
        rows: result rows (:class:`~agents.evaluation.rows.ResultRow`: ``point``, ``var_n2``,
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
