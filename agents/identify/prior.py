"""The prior of the cell identification: the plausible set of the cells' table, as sbi sees it.

Every unknown of :data:`surftrack_env.cells.UNKNOWNS` is inferred, with :data:`~surftrack_env.
cells.PLAUSIBLE` as the prior, uniform and independent as :func:`~surftrack_env.cells.draw_cells`
draws it:

- the five numbers (``stiffness_scale``, ``damping_n_s_mm``, ``friction``,
  ``sensor_noise_scale``, ``roughness_scale``): uniform over the table's range;
- the three choices — the command latency (1, 2 or 3 cycles: an integer, but a handful of
  values whose effects are not ordered smoothly — the relay's period grows by a cycle's worth
  per cycle of delay — so a category), the CS8's interpolation (``hold``/``cs8_4ms``) and where
  the noise enters (before/after the filter) — uniform over their values.

**The parameter vector θ** (sbi's MNPE wants the continuous values first, the discrete ones
after them as category indices 0, 1, …): :data:`CONTINUOUS` then :data:`DISCRETE`, the latency
as ``cycles − 1``, a choice as its index in the table's ``choices``. :func:`theta_of_cell` and
:func:`cell_of_theta` convert between θ and a :class:`~surftrack_env.cells.CellDraw`, and
:func:`values_of_theta` gives the table's values (the posterior file's samples).

The simulations' cells are the project's seeded draws (:func:`~surftrack_env.cells.draw_cells`,
cell i from ``default_rng([seed, i])``), so a store of simulations is a prefix of one stream and
a larger budget extends it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from surftrack_env.cells import PLAUSIBLE, UNKNOWNS, CellDraw, draw_cells

__all__ = [
    "CONTINUOUS",
    "DISCRETE",
    "NAMES",
    "cell_of_theta",
    "choices_of",
    "draw_theta",
    "prior_ranges",
    "prior_spec",
    "sbi_prior",
    "theta_of_cell",
    "values_of_theta",
]

_BY_NAME = {u.name: u for u in UNKNOWNS}
#: The continuous unknowns, in θ's order (first, as MNPE wants them).
CONTINUOUS: tuple[str, ...] = tuple(u.name for u in UNKNOWNS if not u.categorical and not u.integer)
#: The discrete unknowns (categories), in θ's order after :data:`CONTINUOUS`.
DISCRETE: tuple[str, ...] = tuple(u.name for u in UNKNOWNS if u.categorical or u.integer)
#: Every unknown in θ's order.
NAMES: tuple[str, ...] = CONTINUOUS + DISCRETE


def prior_ranges() -> dict[str, tuple[Any, ...]]:
    """The prior's range of each unknown (the plausible set's, table order)."""
    return {k: tuple(v) for k, v in PLAUSIBLE.ranges.items()}


def choices_of(name: str) -> tuple[Any, ...]:
    """The values of a discrete unknown, in category order (the latency's 1, 2, 3)."""
    u = _BY_NAME[name]
    if u.categorical:
        return tuple(PLAUSIBLE.ranges[name])
    lo, hi = PLAUSIBLE.ranges[name]
    return tuple(range(int(lo), int(hi) + 1))


def prior_spec() -> dict[str, Any]:
    """The prior as JSON (the store's key and posterior.json's record): each unknown's range or
    choices, its kind and θ's layout."""
    return {
        "set": PLAUSIBLE.name,
        "continuous": {k: [float(x) for x in PLAUSIBLE.ranges[k]] for k in CONTINUOUS},
        "discrete": {k: list(choices_of(k)) for k in DISCRETE},
        "distribution": "independent uniform (numbers) and uniform categories (choices)",
    }


def theta_of_cell(cell: CellDraw) -> np.ndarray:
    """θ of a drawn cell (every unknown set; a None is the nominal value)."""
    out = []
    for k in CONTINUOUS:
        v = getattr(cell, k)
        out.append(float(_BY_NAME[k].nominal if v is None else v))
    for k in DISCRETE:
        v = getattr(cell, k)
        v = _BY_NAME[k].nominal if v is None else v
        out.append(float(choices_of(k).index(v)))
    return np.asarray(out, dtype=float)


def values_of_theta(theta: Sequence[float]) -> dict[str, Any]:
    """The table's values of θ (numbers as float, the latency as int, choices as the table's),
    keyed in the table's order."""
    th = np.asarray(theta, dtype=float)
    vals: dict[str, Any] = {}
    for i, k in enumerate(CONTINUOUS):
        lo, hi = PLAUSIBLE.ranges[k]
        vals[k] = float(np.clip(th[i], lo, hi))
    for j, k in enumerate(DISCRETE):
        ch = choices_of(k)
        vals[k] = ch[int(np.clip(round(float(th[len(CONTINUOUS) + j])), 0, len(ch) - 1))]
    return {u.name: vals[u.name] for u in UNKNOWNS}


def cell_of_theta(theta: Sequence[float], index: int = 0, tag: str = "") -> CellDraw:
    """The :class:`CellDraw` of θ."""
    return CellDraw(index=int(index), tag=tag, **values_of_theta(theta))


def draw_theta(indices: Sequence[int], seed: int) -> np.ndarray:
    """θ of the plausible cells ``indices`` of the draw ``seed`` (cell i from
    ``default_rng([seed, i])``, :func:`~surftrack_env.cells.draw_cells`), shape (n, len(NAMES))."""
    out = np.empty((len(indices), len(NAMES)))
    for row, i in enumerate(indices):
        # draw_cells draws 0..n-1 each from its own stream: cell i alone is the last of i + 1
        rng = np.random.default_rng([int(seed), int(i)])
        out[row] = theta_of_cell(_one_cell(rng, int(i)))
    return out


def _one_cell(rng: np.random.Generator, index: int) -> CellDraw:
    """Cell ``index`` of a plausible draw from its stream ``rng`` (as :func:`draw_cells`)."""
    vals: dict[str, Any] = {}
    for u in UNKNOWNS:
        r = PLAUSIBLE.ranges[u.name]
        if u.categorical:
            vals[u.name] = r[int(rng.integers(len(r)))] if len(r) > 1 else r[0]
        elif u.integer:
            vals[u.name] = int(rng.integers(int(r[0]), int(r[1]) + 1))
        else:
            vals[u.name] = float(rng.uniform(r[0], r[1]))
    return CellDraw(index=index, **vals)


def _check_same_as_draw_cells() -> bool:
    """Whether :func:`_one_cell` draws what :func:`draw_cells` does (tests)."""
    ref = draw_cells(3, 7)
    mine = [_one_cell(np.random.default_rng([7, i]), i) for i in range(3)]
    return ref == mine


def sbi_prior(device: str = "cpu") -> Any:
    """The prior as a torch distribution over θ (sbi's ``MultipleIndependent``: a box uniform
    over :data:`CONTINUOUS`, then one uniform categorical per :data:`DISCRETE` unknown)."""
    import torch
    from sbi.utils import BoxUniform, MultipleIndependent
    from torch.distributions import Categorical

    lo = torch.tensor([float(PLAUSIBLE.ranges[k][0]) for k in CONTINUOUS])
    hi = torch.tensor([float(PLAUSIBLE.ranges[k][1]) for k in CONTINUOUS])
    dists: list[Any] = [BoxUniform(lo, hi, device=device)]
    for k in DISCRETE:
        n = len(choices_of(k))
        dists.append(Categorical(probs=torch.ones(1, n) / n))
    return MultipleIndependent(dists, validate_args=False)


def in_prior(values: Mapping[str, Any]) -> list[str]:
    """The unknowns whose value in ``values`` lies outside the prior (empty: inside)."""
    bad = []
    for k in CONTINUOUS:
        lo, hi = PLAUSIBLE.ranges[k]
        if k in values and not (lo <= float(values[k]) <= hi):
            bad.append(k)
    for k in DISCRETE:
        if k in values and values[k] not in choices_of(k):
            bad.append(k)
    return bad
