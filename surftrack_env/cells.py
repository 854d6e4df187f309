"""The cells a tuner may meet: one table of the cell's unknowns, its named subsets, seeded draws.

Nobody measured the paper's cell, nor will anybody measure a user's: its series stiffness,
damping, friction, command latency, the CS8's interpolator, the sensor's noise and where it
enters, and the printed part's roughness are known only as ranges. :data:`UNKNOWNS` is the one
table of them — each :class:`Unknown` with its range, unit, source (or ``assumption=True`` where a
range, or one end of it, has none) and where it enters the model. Everything that draws a cell
reads it:

- training's domain randomisation (``SurfTrackEnv(randomize=True, randomization=...)``: a set's
  name or ranges; the default :data:`DEFAULT_RANDOMIZATION` is :data:`TRAINING_V1`'s, unchanged,
  so old runs reproduce);
- the evaluation across cells (``train/evaluate.py --cells N --cell-set ...``, :func:`draw_cells`);
- the prior of the cell identification (``agents/identification.py``'s search space).

**The sets.** :data:`PLAUSIBLE` (``"plausible"``) is every range of the table: the cell a user
may have. :data:`TRAINING_V1` (``"training_v1"``) is training's narrow ranges as they were
(series stiffness 14–20 N/mm, latency 1–2 cycles, friction 0.2–0.4, …), kept to the number so
old runs reproduce. The **paper-consistent** cells — the drawn plausible cells on which the
paper's five runs (its gains and ε) finish without a safety stop — are defined by simulation,
so they are not a range: ``agents.evaluation.cells.paper_consistent`` keeps them from a draw.

**The stiffness: one representation for both settings.** A cell's series stiffness is a ratio
to the settings' nominal one (``stiffness_scale``; exp1 19 N/mm, exp2 39 N/mm, the calibrated
values of surftrack_env/experiments.py): one draw means the same cell — the same tool, mount and
fixture, relatively stiffer or softer — on a part run with either settings, so a draw never gives
an exp2 part an exp1 stiffness (an absolute N/mm range would: training_v1's 14–20 N/mm applied
as-is to exp2's part is half its calibrated 39). Only :data:`TRAINING_V1`'s env ranges keep the
absolute ``stiffness_n_mm`` (14–20, which is its ratio 0.74–1.05 on exp1's, the settings every
training part but "exp2" runs with), so old training runs draw bit for bit as before.

**Not on the table** (they are options of the controller and the cell, not unknowns of a cell):
where θ_c comes from (``state_feedback``) and the joint read's poll (``state_refresh_cycles``,
``state_refresh_jitter_cycles``, ``state_latency_cycles``, ``stale_read``). The driver always
uses the commanded θ_c (``state_feedback="commanded"``), and with it the polled joint read does
not reach the loop; they stay :class:`~surftrack_env.sim.robot.RobotConfig` and
:class:`~surftrack_env.controller.ControllerConfig` options (docs/physics.md, "The link"), and
the identification searches them on its own. The set-point and the feed (``force_d_n``,
``dx_mm``) are task settings, not cell unknowns: training draws them beside the cell
(:data:`TASK_RANGES`).

This module is data and draws only: it imports no simulator (the paper-consistent filter, which
simulates, lives in ``agents/evaluation/cells.py``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from .common.limits import COUNT, Span
from .experiments import EXPERIMENTS

__all__ = [
    "CELL_DRAW_SEED",
    "CELL_SETS",
    "DEFAULT_RANDOMIZATION",
    "DRAW_KEYS",
    "NOMINAL_CELL",
    "PAPER_CONSISTENT",
    "PLAUSIBLE",
    "POSTERIOR_PREFIX",
    "TASK_RANGES",
    "TRAINING_V1",
    "UNKNOWNS",
    "CellDraw",
    "CellRangeError",
    "CellSet",
    "GivenCell",
    "JointCells",
    "Unknown",
    "cell_ranges",
    "cell_set",
    "draw_cells",
    "env_randomization",
    "given_cell",
]


class CellRangeError(ValueError):
    """Cell ranges that name an unknown key or are not (low ≤ high) numbers, or a set that does
    not exist."""


@dataclass(frozen=True)
class Unknown:
    """One unknown of the cell: its plausible range and where that comes from.

    Attributes:
        name: the key of a draw (:class:`CellDraw` field, the env's ``cell`` option of the same
            name but for ``stiffness_scale``, which :meth:`CellDraw.options` turns into
            ``stiffness_n_mm``).
        low, high: the plausible range (numbers); None for a choice.
        unit: the unit of low and high (``"1"`` for a ratio or a count of choices).
        source: where the range comes from, and the reasoning that picked its ends.
        assumption: True where the range, or one end of it, has no source.
        enters: where it enters the model (module and mechanism).
        choices: the plausible values of a categorical unknown (empty for a number).
        integer: drawn as an integer in [low, high].
        nominal: the value of the nominal cell (the settings as calibrated).
    """

    name: str
    low: float | None
    high: float | None
    unit: str
    source: str
    assumption: bool
    enters: str
    choices: tuple[Any, ...] = ()
    integer: bool = False
    nominal: Any = None

    @property
    def categorical(self) -> bool:
        """Whether the unknown is a choice (``choices``), not a number."""
        return bool(self.choices)

    @property
    def range(self) -> tuple[Any, ...]:
        """(low, high) of a number, the choices of a categorical unknown."""
        return self.choices if self.categorical else (self.low, self.high)


_STIFF = (
    "the paper's own two cells: exp. II's series stiffness is ≈ 2× exp. I's (calibrated 39 vs 19 "
    "N/mm; the paper: 'in exp. I the overall stiffness of sensor and tool was lower', and it "
    "halved K_p for exp. II) — a 2× spread between two set-ups of one lab, taken on either side "
    "of each setting. Beside it: the HEX-70's lateral stiffness at the ball is "
    "1/(1/118 + L²/229 000) N/mm, ≈ 19 N/mm at a 100 mm tool and ≈ 4 N/mm at 230 mm "
    "(datasheet, as_printed_part.md): another tool moves the lateral stiffness, and k_n on a "
    "slope with it, by up to ×4; the issue's stress cells reached ≈ 1.6×. The 2× is the "
    "paper's spread carried to a user's cell, not a measurement of one. The identification's "
    "old box (8–150 N/mm, ≈ 8×) was a search bracket, not evidence of a cell, and is not taken"
)

#: The table of the cell's unknowns, in the order a cell is drawn (the first five in the order
#: of the earlier draws, so :data:`TRAINING_V1`'s draws are the earlier ones to the bit).
UNKNOWNS: tuple[Unknown, ...] = (
    Unknown(
        "stiffness_scale", 0.5, 2.0, "× the settings' nominal series stiffness",
        _STIFF, assumption=False,
        enters="sim/compliant.py: c_series of C = diag(c_lat + c_tilt·L², c_ax) + c_series·n nᵀ "
        "(ContactConfig.stiffness_n_mm = scale × 19 (exp1) or 39 (exp2) N/mm)",
        nominal=1.0,
    ),
    Unknown(
        "damping_n_s_mm", 0.02, 0.1, "N·s/mm",
        "no source: 'small (PLA + structure)' (docs/physics.md); training's range kept",
        assumption=True,
        enters="sim/compliant.py: the contact's damping along the normal",
        nominal=0.05,
    ),
    Unknown(
        "friction", 0.2, 0.76, "1 (Coulomb μ)",
        "high end: dry PLA μ 0.6–0.76 at 0.2–1 m/s against an unstated counterface (Materials "
        "Science-Poland 2025, medium-low; as_printed_part.md), μ falling with speed; low end: a "
        "steel ball, a lubricated or another counterface is lower, by no sourced figure — "
        "training's 0.2 kept (assumption)",
        assumption=True,
        enters="sim/compliant.py: Coulomb stick/slip of the ball on the envelope; 1/k_n = nᵀC(n + μ t_f)",
        nominal=0.3,
    ),
    Unknown(
        "cmd_latency_cycles", 1, 3, "control cycles (10 ms)",
        "low end: one cycle, the socket write of the paper's 10 ms loop; high end: 3 cycles, "
        "the issue's wide cells. No measured CS8 figure exists: a public CS8 TCP client assumes "
        "≥ 50–80 ms (a chosen buffer, not a measurement; as_printed_part.md), and a driver that "
        "streams 10 ms points does not buffer so. The identification's best fit put 5 cycles, "
        "in the measured-θ_c family the driver does not run (with the commanded θ_c it uses, "
        "the paper's gains diverge there, docs/physics.md); at the nominal stiffness 4–5 cycles "
        "are held within the tuner's limits (benchmarks/gain_limits.py), at 2× not examined",
        assumption=True,
        enters="sim/robot.py RobotLink: cycles from θ_d sent to the servo acting on it",
        integer=True,
        nominal=1,
    ),
    Unknown(
        "sensor_noise_scale", 0.5, 2.0, "× the HEX-70 datasheet noise (Fz 0.15 N 1σ)",
        "no source for a spread: the datasheet gives one figure (1σ over 1 s, no load); "
        "training's ×0.5–2 kept (assumption)",
        assumption=True,
        enters="sensor.py: every noise figure × it, added where noise_at_output says",
        nominal=1.0,
    ),
    Unknown(
        "cmd_interpolation", None, None, "choice",
        "the CS8 interpolates at 250 Hz (4 ms) (Hauser, VAL3 trajectory server, 2010; good); "
        "what it does with a streamed 10 ms point is not measured, so both the held target "
        "(the earlier cell) and the 4 ms ramp are plausible",
        assumption=False,
        enters="sim/robot.py RobotLink / kernels/servo.py: the servo's setpoint within a period",
        choices=("hold", "cs8_4ms"),
        nominal="hold",
    ),
    Unknown(
        "noise_at_output", None, None, "choice",
        "the datasheet does not say whether its 0.15 N is before or after the DAQ's filter "
        "(as_printed_part.md): False = on the raw 100 Hz signal, before the 15 Hz Butterworth "
        "(0.087 N after it; the default), True = at the filter's output",
        assumption=False,
        enters="sensor.py: the noise added before the 15 Hz filter (False) or after it (True)",
        choices=(False, True),
        nominal=False,
    ),
    Unknown(
        "roughness_scale", 0.75, 1.75, "× the as-printed waviness and texture ranges",
        "the texture's Ra of other prints against the modelled 8.5–9.8 µm at 45° (Int. J. Polym. "
        "Sci. 2023): 6.9–7.8 µm on another print (Sci. Rep. 2025) ≈ ×0.8, 12–18 µm across the "
        "lines ≈ ×1.6 (as_printed_part.md); the waviness it scales too is itself a desk "
        "estimate (10–30 µm RMS, assumption)",
        assumption=False,
        enters="sim/part.py PartConfig.with_roughness: waviness and line texture of the printed part",
        nominal=1.0,
    ),
)  # fmt: skip

_BY_NAME: dict[str, Unknown] = {u.name: u for u in UNKNOWNS}
#: What a drawn cell sets, in the order they are drawn.
DRAW_KEYS: tuple[str, ...] = tuple(u.name for u in UNKNOWNS)
#: The unknowns every set draws (the earlier draws'); the others are drawn only where a set has
#: them, else left at the settings' own.
_ALWAYS = DRAW_KEYS[:5]

#: The task's settings training draws beside the cell (not cell unknowns): the set-point and the
#: feed; the paper's two set-points (6, 15 N) and a 0.8–1.6 mm/s feed around its 1.2.
TASK_RANGES: dict[str, tuple[float, float]] = {"force_d_n": (6.0, 15.0), "dx_mm": (0.008, 0.016)}


#: The stream of the evaluation's cell draws: cell i is drawn from ``default_rng([seed, i])``,
#: a different stream from training's episodes (seeded by the training seed through the env's
#: ``np_random``); every value is continuous but the latency and the choices, so no draw
#: repeats a training one but by chance.
CELL_DRAW_SEED = 20261221


@dataclass(frozen=True)
class CellSet:
    """A named set of cells: a range (or choices) per unknown it draws; an unknown it lacks is
    left at the nominal (settings') value, and not drawn.

    Attributes:
        name: the set's name (``--cell-set``, ``SurfTrackEnv(randomization=name)``).
        description: what it is, for reports.
        ranges: unknown → (low, high), or its choices for a categorical unknown.
        env_ranges: the env's randomisation of this set, when it differs from ``ranges`` plus
            :data:`TASK_RANGES` (:data:`TRAINING_V1`: the absolute ``stiffness_n_mm`` of old runs).
    """

    name: str
    description: str
    ranges: Mapping[str, tuple[Any, ...]]
    env_ranges: Mapping[str, tuple[Any, ...]] | None = field(default=None, compare=False)

    def randomization(self) -> dict[str, tuple[Any, ...]]:
        """The env's ``randomization`` of this set: its ranges and :data:`TASK_RANGES`."""
        if self.env_ranges is not None:
            return dict(self.env_ranges)
        return {**dict(self.ranges), **TASK_RANGES}

    def draw(self, n: int, seed: int = CELL_DRAW_SEED) -> list[CellDraw]:
        """``n`` cells of this set (:func:`draw_cells`, cell i from ``default_rng([seed, i])``)."""
        return draw_cells(n, seed, self.ranges)

    def stiffest(self) -> CellDraw:
        """The stiffest cell of the set at its longest latency: the highest stiffness and
        command latency, the lowest damping, every other unknown at the settings' own (the cell
        the loop's stability bound, K_p·k·Δt, is about; index −2, label ``corner``)."""
        vals: dict[str, Any] = {"stiffness_scale": float(self.ranges["stiffness_scale"][1])}
        vals["cmd_latency_cycles"] = int(self.ranges["cmd_latency_cycles"][1])
        vals["damping_n_s_mm"] = float(self.ranges["damping_n_s_mm"][0])
        return CellDraw(index=-2, **vals)

    def hardest(self) -> CellDraw:
        """Every unknown at its hardest end for the force loop: :meth:`stiffest` and the highest
        friction (wedging raises k_n), noise and roughness, the last choice of each categorical
        unknown (the CS8's ramp, a setpoint that lags the held one; the noise at the filter's
        output, the larger raw noise) (index −2)."""
        vals: dict[str, Any] = {}
        for k, r in self.ranges.items():
            u = _BY_NAME[k]
            if u.categorical:
                vals[k] = r[-1]
            elif k == "damping_n_s_mm":
                vals[k] = float(r[0])
            else:
                vals[k] = int(r[1]) if u.integer else float(r[1])
        return CellDraw(index=-2, **vals)


def _v1_ranges() -> dict[str, tuple[float, float]]:
    k1 = EXPERIMENTS["exp1"].series_stiffness_n_mm
    return {
        "stiffness_scale": (14.0 / k1, 20.0 / k1),
        "damping_n_s_mm": (0.02, 0.1),
        "friction": (0.2, 0.4),
        "cmd_latency_cycles": (1, 2),
        "sensor_noise_scale": (0.5, 2.0),
    }


#: Every range of the table: the cells a user may have.
PLAUSIBLE = CellSet(
    "plausible",
    "every range of the table of the cell's unknowns (surftrack_env/cells.py UNKNOWNS)",
    {u.name: u.range for u in UNKNOWNS},
)
#: Training's ranges as they were before the table (old runs reproduce with them): the
#: interpolator, the noise's place and the roughness at the settings' own.
TRAINING_V1 = CellSet(
    "training_v1",
    "training's domain-randomisation ranges before the table (stiffness 14–20 N/mm on exp1, "
    "latency 1–2 cycles, friction 0.2–0.4)",
    _v1_ranges(),
    env_ranges={
        # series stiffness (as-printed: besides the sensor's compliance); exp1 19, exp2 39 N/mm
        "stiffness_n_mm": (14.0, 20.0),
        "damping_n_s_mm": (0.02, 0.1),
        "friction": (0.2, 0.4),
        "cmd_latency_cycles": (1, 2),
        "sensor_noise_scale": (0.5, 2.0),
        **TASK_RANGES,
    },
)
#: The simulated subset's name (``agents.evaluation.cells.paper_consistent`` keeps it from a
#: :data:`PLAUSIBLE` draw).
PAPER_CONSISTENT = "paper_consistent"
#: The sets with ranges, by name.
CELL_SETS: dict[str, CellSet] = {PLAUSIBLE.name: PLAUSIBLE, TRAINING_V1.name: TRAINING_V1}

#: Training's domain-randomisation ranges (``SurfTrackEnv(randomize=True)``), each (low, high):
#: :data:`TRAINING_V1`'s, exactly as before the table. The as-printed cell also draws a new
#: printed part every episode.
DEFAULT_RANDOMIZATION: dict[str, tuple[float, float]] = TRAINING_V1.randomization()


def cell_set(name: str) -> CellSet:
    """The set ``name`` of :data:`CELL_SETS`.

    Raises:
        CellRangeError: no such set (the paper-consistent cells are simulated, not a range).
    """
    if name not in CELL_SETS:
        hint = (
            "; the paper-consistent cells are a simulated subset of a plausible draw "
            "(agents.evaluation.cells.paper_consistent)"
            if name == PAPER_CONSISTENT
            else ""
        )
        raise CellRangeError(f"unknown cell set {name!r}; valid: {sorted(CELL_SETS)}{hint}")
    return CELL_SETS[name]


def _check_range(key: str, value: Any) -> tuple[Any, ...]:
    """One unknown's range: (low ≤ high) numbers, or a non-empty subset of its choices."""
    u = _BY_NAME.get(key)
    if u is None:
        raise CellRangeError(f"unknown cell range {key!r}; valid: {sorted(DRAW_KEYS)}")
    if not u.categorical:
        return Span().check(f"cell range {key!r}", value, CellRangeError)
    vals = tuple(value) if isinstance(value, (list, tuple)) else (value,)
    bad = [
        v
        for v in vals
        if v not in u.choices or isinstance(v, bool) != isinstance(u.choices[0], bool)
    ]
    if not vals or bad:
        raise CellRangeError(
            f"cell range {key!r} must be one or more of {list(u.choices)}, got {value!r}"
        )
    return tuple(dict.fromkeys(vals))


def cell_ranges(
    randomization: Mapping[str, Any] | None = None, base: str | CellSet = PLAUSIBLE
) -> dict[str, tuple[Any, ...]]:
    """The ranges a cell is drawn from, keyed as :data:`DRAW_KEYS`: the set ``base`` (a name
    or a :class:`CellSet`; default :data:`PLAUSIBLE`) with ``randomization`` over it (an
    absolute ``stiffness_n_mm`` is turned into the ratio to exp1's nominal series stiffness).

    Raises:
        CellRangeError: an unknown set or key, or a range that is not a (low ≤ high) pair or a
            subset of the unknown's choices.
    """
    s = cell_set(base) if isinstance(base, str) else base
    out = {k: tuple(v) for k, v in s.ranges.items()}
    for k, v in (randomization or {}).items():
        if k == "stiffness_n_mm":
            lo, hi = Span().check(f"cell range {k!r}", v, CellRangeError)
            k_ref = EXPERIMENTS["exp1"].series_stiffness_n_mm
            out["stiffness_scale"] = (lo / k_ref, hi / k_ref)
        elif k in TASK_RANGES:
            continue  # the task's settings, not the cell's
        else:
            out[k] = _check_range(k, v)
    return out


def env_randomization(spec: str | Mapping[str, Any] | None) -> dict[str, tuple[Any, ...]]:
    """The env's randomisation ranges of ``spec``: a set's name (its ranges and
    :data:`TASK_RANGES`), or ranges over :data:`DEFAULT_RANDOMIZATION` (None: it unchanged);
    a ``stiffness_scale`` given replaces the absolute ``stiffness_n_mm`` and the reverse.

    Raises:
        CellRangeError: an unknown set or key, or a bad range.
    """
    if isinstance(spec, str):
        return cell_set(spec).randomization()
    out: dict[str, tuple[Any, ...]] = dict(DEFAULT_RANDOMIZATION)
    for k, v in (spec or {}).items():
        if k in TASK_RANGES or k == "stiffness_n_mm":
            out[k] = Span().check(f"randomization {k!r}", v, CellRangeError)
        else:
            out[k] = _check_range(k, v)
        if k == "stiffness_scale":
            out.pop("stiffness_n_mm", None)
        elif k == "stiffness_n_mm":
            out.pop("stiffness_scale", None)
    return out


@dataclass(frozen=True)
class CellDraw:
    """One cell: its index in the draw (−1: the nominal cell, nothing drawn) and its values.

    Attributes:
        index: −1 for the nominal cell, −2 for a set's corner (:meth:`CellSet.stiffest`), else
            0, 1, … in the order drawn.
        stiffness_scale: series stiffness / the settings' nominal one (1 for the nominal).
        damping_n_s_mm, friction, cmd_latency_cycles, sensor_noise_scale, cmd_interpolation,
            noise_at_output, roughness_scale: the drawn values (None: the settings' own).
        tag: names a draw apart from another (label ``<tag>:cell<i>``; the fair robust
            choice's cells are drawn with another seed and tagged ``select``).
    """

    index: int
    stiffness_scale: float = 1.0
    damping_n_s_mm: float | None = None
    friction: float | None = None
    cmd_latency_cycles: int | None = None
    sensor_noise_scale: float | None = None
    cmd_interpolation: str | None = None
    noise_at_output: bool | None = None
    roughness_scale: float | None = None
    tag: str = ""

    @property
    def nominal(self) -> bool:
        """Whether this is the nominal cell (nothing drawn)."""
        return self.index == -1

    @property
    def label(self) -> str:
        """``nominal``, ``corner`` or ``cell<i>``."""
        if self.index < 0:
            return "nominal" if self.nominal else "corner"
        return f"{self.tag}{':' if self.tag else ''}cell{self.index}"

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

    def tagged(self, tag: str) -> CellDraw:
        """The same cell under the tag ``tag`` (its label ``<tag>:cell<i>``)."""
        return replace(self, tag=str(tag))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready values (results.json records every draw)."""
        return asdict(self)


#: The nominal cell: the settings as calibrated.
NOMINAL_CELL = CellDraw(index=-1)


@dataclass(frozen=True)
class GivenCell(CellDraw):
    """A cell given by its options (a cell file, ``evaluate.py --cell FILE``), not drawn: the
    table's unknowns as a :class:`CellDraw` (the stiffness as the ratio to the nominal of the
    settings it was given for), any other cell option (``sensor_latency_cycles``, …) kept
    as given in :attr:`extra`.

    Attributes:
        name: its label (e.g. ``file:my_cell``), in place of ``cell<i>``.
        extra: the cell options besides the table's unknowns, as (key, value) pairs.
    """

    name: str = "given"
    extra: tuple[tuple[str, Any], ...] = ()

    @property
    def label(self) -> str:
        """:attr:`name`."""
        return self.name

    def options(self, settings: str) -> dict[str, Any]:
        """:meth:`CellDraw.options` and :attr:`extra`."""
        return {**super().options(settings), **dict(self.extra)}


def given_cell(
    options: Mapping[str, Any], settings: str | None, name: str, index: int = 0
) -> GivenCell:
    """The :class:`GivenCell` of flat cell options (a cell file's, ``stiffness_n_mm`` [N/mm]
    absolute for ``settings``, default exp1): its stiffness becomes the ratio to that settings'
    nominal, so on a part run with the other settings it is the same relative cell, as every
    drawn cell is (the module docstring)."""
    k_nom = EXPERIMENTS[settings or "exp1"].series_stiffness_n_mm
    vals: dict[str, Any] = {}
    extra: dict[str, Any] = {}
    for k, v in options.items():
        if k == "stiffness_n_mm":
            vals["stiffness_scale"] = float(v) / k_nom
        elif k in _BY_NAME:
            vals[k] = v
        else:
            extra[k] = v
    return GivenCell(index=int(index), name=str(name), extra=tuple(sorted(extra.items())), **vals)


#: A posterior file named where a cell set's name goes: ``posterior:PATH`` (the env's
#: ``randomization``, ``evaluate.py --cell-set``, ``optimize_schedule.py --cell-set``;
#: :mod:`surftrack_env.posterior_file`).
POSTERIOR_PREFIX = "posterior:"


@dataclass(frozen=True)
class JointCells:
    """Cells drawn jointly: each episode takes one whole cell of ``cells`` (a posterior's
    samples, :meth:`surftrack_env.posterior_file.Posterior.randomization`), never the unknowns
    one by one from marginal ranges, so the values that belong together (a stiff cell at a short
    latency, say) stay together. The env's domain randomisation takes it as ``randomization``
    (:class:`~surftrack_env.env.SurfTrackEnv`; the set-point and the feed are still drawn from
    :data:`TASK_RANGES`).

    Attributes:
        cells: the cells (index = the sample's place in the file).
        keys: the unknowns they set (the others are left at the settings' own, or the env's
            ``cell`` options).
        name: where they come from (``posterior:PATH``), for logs and run records.
        sha256: the checksum of the file they were read from (None: not from a file).
        task_ranges: the set-point and feed ranges drawn beside the cell.
    """

    cells: tuple[CellDraw, ...]
    keys: tuple[str, ...]
    name: str = "joint"
    sha256: str | None = None
    task_ranges: Mapping[str, tuple[float, float]] = field(
        default_factory=lambda: dict(TASK_RANGES)
    )

    def __post_init__(self) -> None:
        if not self.cells:
            raise CellRangeError(f"{self.name}: no cells to draw from")
        bad = sorted(set(self.keys) - set(DRAW_KEYS))
        if bad:
            raise CellRangeError(f"{self.name}: unknown cell key(s) {bad}; valid: {DRAW_KEYS}")

    def draw(self, rng: np.random.Generator) -> CellDraw:
        """One cell, uniformly among :attr:`cells` (one ``rng.integers`` call)."""
        return self.cells[int(rng.integers(len(self.cells)))]

    def options(self, cell: CellDraw, settings: str) -> dict[str, Any]:
        """The env's ``cell`` options of ``cell`` for a part run with ``settings``: only the
        unknowns of :attr:`keys` (the stiffness ratio as ``stiffness_n_mm`` [N/mm] of those
        settings' nominal, as :meth:`CellDraw.options`)."""
        o = cell.options(settings)
        if "stiffness_scale" not in self.keys:
            o.pop("stiffness_n_mm", None)
        return {k: v for k, v in o.items() if k == "stiffness_n_mm" or k in self.keys}


def draw_cells(
    n: int, seed: int = CELL_DRAW_SEED, ranges: Mapping[str, Sequence[Any]] | None = None
) -> list[CellDraw]:
    """``n`` cells drawn uniformly from ``ranges`` (default :data:`PLAUSIBLE`'s), cell i from
    ``default_rng([seed, i])`` (so the first k of n draws are the k of a smaller draw); the
    latency is drawn as an integer in [low, high], a choice uniformly among the given ones.
    The first five unknowns are always drawn, in the earlier order (a :data:`TRAINING_V1` draw
    is the earlier draw); the rest only where ``ranges`` has them.

    Raises:
        CellRangeError: ``n`` < 0, a range that is not a (low ≤ high) pair or a subset of the
            choices, an unknown key, or one of the first five missing.
    """
    n = COUNT.check("the number of cells", n, CellRangeError)
    r = (
        dict(PLAUSIBLE.ranges)
        if ranges is None
        else {k: _check_range(k, v) for k, v in ranges.items()}
    )
    missing = set(_ALWAYS) - set(r)
    if missing:
        raise CellRangeError(f"cell ranges lack {sorted(missing)}; give all of {list(_ALWAYS)}")
    out = []
    for i in range(int(n)):
        rng = np.random.default_rng([int(seed), i])
        vals: dict[str, Any] = {}
        for k in DRAW_KEYS:
            if k not in r:
                continue
            u = _BY_NAME[k]
            if u.categorical:
                vals[k] = r[k][int(rng.integers(len(r[k])))] if len(r[k]) > 1 else r[k][0]
            elif u.integer:
                lo, hi = r[k]
                vals[k] = int(rng.integers(int(lo), int(hi) + 1))
            else:
                lo, hi = r[k]
                vals[k] = float(rng.uniform(lo, hi))
        out.append(CellDraw(index=i, **vals))
    return out
