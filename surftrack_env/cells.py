"""The cells a tuner may meet: the ranges of the cell's unknowns and seeded draws of them.

Nobody measured the paper's cell: its series stiffness, damping, friction, command latency and
sensor noise are known only as ranges (docs/physics.md). Training draws from these ranges every
episode (``SurfTrackEnv(randomize=True)``, :data:`DEFAULT_RANDOMIZATION`); an evaluation across
cells (``train/evaluate.py --cells N``) runs every controller on N cells drawn here, seeded in
their own stream, each recorded with its values.

Which set these are: the issue "Identify the cell from the paper" has not produced a plausible
set of cells (it is blocked on a measurement of the real link, docs/physics.md), so these are
today's domain-randomisation ranges, and every report that uses them says so. A set identified
later replaces :data:`DEFAULT_RANDOMIZATION` (or is passed as ``ranges``).

The stiffness is drawn as a ratio to the settings' nominal series stiffness (exp1 19 N/mm, exp2
39 N/mm; surftrack_env/experiments.py), so one draw means the same cell on a part run with
either settings; the training range 14–20 N/mm is that ratio on exp1's stiffness.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from .common.limits import COUNT, Span
from .experiments import EXPERIMENTS

__all__ = [
    "CELL_DRAW_SEED",
    "DEFAULT_RANDOMIZATION",
    "NOMINAL_CELL",
    "CellDraw",
    "CellRangeError",
    "cell_ranges",
    "draw_cells",
]

#: Domain-randomisation ranges of training (``SurfTrackEnv(randomize=True)``), each (low, high),
#: with where each comes from. The as-printed cell also draws a new printed part every episode.
DEFAULT_RANDOMIZATION: dict[str, tuple[float, float]] = {
    # series stiffness (as-printed: besides the sensor's compliance); exp1 19, exp2 39 N/mm
    "stiffness_n_mm": (14.0, 20.0),
    "damping_n_s_mm": (0.02, 0.1),
    "friction": (0.2, 0.4),  # steel ball on PLA (docs/physics.md)
    "cmd_latency_cycles": (1, 2),  # CS8 Ethernet link: 10–20 ms
    "sensor_noise_scale": (0.5, 2.0),  # × the sensor model's noise
    "force_d_n": (6.0, 15.0),  # the paper's two set-points span this
    "dx_mm": (0.008, 0.016),  # 0.8–1.6 mm/s feed
}

#: The stream of the evaluation's cell draws: cell i is drawn from ``default_rng([seed, i])``,
#: a different stream from training's episodes (seeded by the training seed through the env's
#: ``np_random``); every value is continuous but the latency, so no draw repeats a training one
#: but by chance of the latency alone.
CELL_DRAW_SEED = 20261221

#: What a drawn cell sets, in the order they are drawn.
DRAW_KEYS = (
    "stiffness_scale",
    "damping_n_s_mm",
    "friction",
    "cmd_latency_cycles",
    "sensor_noise_scale",
)


class CellRangeError(ValueError):
    """Cell ranges that name an unknown key or are not (low ≤ high) numbers."""


def cell_ranges(
    randomization: Mapping[str, tuple[float, float]] | None = None,
) -> dict[str, tuple[float, float]]:
    """The ranges a cell is drawn from, keyed as :data:`DRAW_KEYS`: training's
    (``randomization``, default :data:`DEFAULT_RANDOMIZATION`) with the stiffness as a ratio to
    exp1's nominal series stiffness.

    Raises:
        CellRangeError: a key of ``randomization`` that is unknown, or low > high.
    """
    r = dict(DEFAULT_RANDOMIZATION)
    for k, v in (randomization or {}).items():
        if k not in DEFAULT_RANDOMIZATION and k != "stiffness_scale":
            raise CellRangeError(
                f"unknown cell range {k!r}; valid: {sorted([*DEFAULT_RANDOMIZATION, 'stiffness_scale'])}"
            )
        r[k] = Span().check(f"cell range {k!r}", v, CellRangeError)
    k_ref = EXPERIMENTS["exp1"].series_stiffness_n_mm
    lo, hi = r["stiffness_n_mm"]
    out = {"stiffness_scale": r.get("stiffness_scale", (lo / k_ref, hi / k_ref))}
    for k in DRAW_KEYS[1:]:
        out[k] = r[k]
    return out


@dataclass(frozen=True)
class CellDraw:
    """One cell: its index in the draw (−1: the nominal cell, nothing drawn) and its values.

    Attributes:
        index: −1 for the nominal cell, else 0, 1, … in the order drawn.
        stiffness_scale: series stiffness / the settings' nominal one (1 for the nominal).
        damping_n_s_mm, friction, cmd_latency_cycles, sensor_noise_scale: the drawn values
            (None for the nominal cell: the settings' own).
    """

    index: int
    stiffness_scale: float = 1.0
    damping_n_s_mm: float | None = None
    friction: float | None = None
    cmd_latency_cycles: int | None = None
    sensor_noise_scale: float | None = None

    @property
    def nominal(self) -> bool:
        """Whether this is the nominal cell (nothing drawn)."""
        return self.index < 0

    @property
    def label(self) -> str:
        """``nominal`` or ``cell<i>``."""
        return "nominal" if self.nominal else f"cell{self.index}"

    def options(self, settings: str) -> dict[str, Any]:
        """The env's ``cell`` options of this cell for a part run with ``settings``
        (``exp1``/``exp2``): the stiffness in N/mm, the rest as drawn."""
        if self.nominal:
            return {}
        k = self.stiffness_scale * EXPERIMENTS[settings].series_stiffness_n_mm
        o: dict[str, Any] = {"stiffness_n_mm": float(k)}
        for key in DRAW_KEYS[1:]:
            v = getattr(self, key)
            if v is not None:
                o[key] = v
        return o

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready values (results.json records every draw)."""
        return asdict(self)


#: The nominal cell: the settings as calibrated.
NOMINAL_CELL = CellDraw(index=-1)


def draw_cells(
    n: int, seed: int = CELL_DRAW_SEED, ranges: Mapping[str, tuple[float, float]] | None = None
) -> list[CellDraw]:
    """``n`` cells drawn uniformly from ``ranges`` (default :func:`cell_ranges`), cell i from
    ``default_rng([seed, i])`` (so the first k of n draws are the k of a smaller draw); the
    latency is drawn as an integer in [low, high].

    Raises:
        CellRangeError: ``n`` < 0, or a range that is not a (low ≤ high) pair.
    """
    n = COUNT.check("the number of cells", n, CellRangeError)
    r = (
        cell_ranges()
        if ranges is None
        else {k: Span().check(f"cell range {k!r}", v, CellRangeError) for k, v in ranges.items()}
    )
    missing = set(DRAW_KEYS) - set(r)
    if missing:
        raise CellRangeError(f"cell ranges lack {sorted(missing)}; give all of {list(DRAW_KEYS)}")
    out = []
    for i in range(int(n)):
        rng = np.random.default_rng([int(seed), i])
        vals: dict[str, Any] = {}
        for k in DRAW_KEYS:
            lo, hi = r[k]
            if k == "cmd_latency_cycles":
                vals[k] = int(rng.integers(int(lo), int(hi) + 1))
            else:
                vals[k] = float(rng.uniform(lo, hi))
        out.append(CellDraw(index=i, **vals))
    return out
