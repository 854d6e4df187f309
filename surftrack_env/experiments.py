"""The paper's two experiments: what it says differed between them, in one place.

The paper gives F_d and the gains of each experiment (Tables 1 and 4), the ε it ran and the normal
force it measured at each (Tables 2 and 5, :attr:`Experiment.published`), and Table 3's comparison
with earlier methods (:data:`PUBLISHED_METHODS`); these are the one copy of the paper's numbers that
the report, the identification, the calibration and the driver read. Of the cell it says only that
exp. II's part was rougher, with printing layer sections, and that "in exp. I the overall stiffness
of sensor and tool was lower". The as-printed cell's one calibrated unknown per experiment is the
series stiffness that remains besides the sensor's datasheet compliance (tool mount, printed part,
fixture); its values come from ``python benchmarks/calibration.py`` (docs/physics.md). exp. II's is
twice exp. I's, as its K_p is half of exp. I's: the paper kept the loop gain K_p·k about equal.
No simulator import: the controller, the env and the real driver read it.
"""

from __future__ import annotations

from dataclasses import dataclass

from .controller import ControllerGains

__all__ = [
    "EXPERIMENTS",
    "PUBLISHED_METHODS",
    "Experiment",
    "PublishedMethod",
    "PublishedRow",
    "experiment",
    "published_rows",
]


@dataclass(frozen=True)
class PublishedRow:
    """One ε row of the paper's Table 2 or 5: the normal force it measured over the track.

    Attributes:
        eps: ε of the run.
        mean_n, min_n, max_n: mean, lowest and highest normal force [N].
        var_n2: variance of the normal force [N²].
        change_pct: the variance change against ε = 0 as printed [%] (``None`` where the paper
            prints none).
    """

    eps: float
    mean_n: float
    min_n: float
    max_n: float
    var_n2: float
    change_pct: float | None = None


@dataclass(frozen=True)
class PublishedMethod:
    """One row of the paper's Table 3: a force-control method, its F_d, force band and
    fluctuation rate (band / F_d).

    Attributes:
        method: the method and its source, as the paper cites it.
        force_d_n: desired force [N]. band_n: the band ± [N]. rate_pct: ± band / F_d [%].
    """

    method: str
    force_d_n: float
    band_n: float
    rate_pct: float


@dataclass(frozen=True)
class Experiment:
    """One of the paper's experiments.

    Attributes:
        name: ``"exp1"`` or ``"exp2"``.
        force_d_n: desired normal force F_d [N].
        gains: the paper's gains (ε = 0; the paper varied ε).
        series_stiffness_n_mm: as-printed cell: stiffness in series with the sensor's compliance
            along the contact normal [N/mm] (calibrated).
        eps_paper: the ε the paper proposes for the experiment (its best published run).
        table, title: the paper's table of the experiment's results and its name for the run.
        published: that table's rows, ε = 0 first.
    """

    name: str
    force_d_n: float
    gains: ControllerGains
    series_stiffness_n_mm: float
    eps_paper: float
    table: str
    title: str
    published: tuple[PublishedRow, ...]


EXPERIMENTS: dict[str, Experiment] = {
    "exp1": Experiment(
        "exp1", 15.0, ControllerGains.paper_exp1(), 19.0, 0.12,
        "Table 2", "experiment I, continuous smooth surface",
        (
            PublishedRow(0.0, 15.0, 14.2, 15.9, 0.0637),
            PublishedRow(0.12, 15.0, 14.4, 15.5, 0.0255, -60.03),
        ),
    ),
    "exp2": Experiment(
        "exp2", 6.0, ControllerGains.paper_exp2(), 39.0, 0.15,
        "Table 5", "experiment II, layered (rough) surface",
        (
            PublishedRow(0.0, 6.0, 1.9, 10.8, 1.2098),
            PublishedRow(0.15, 6.0, 3.6, 9.6, 0.5184, -57.15),
            PublishedRow(0.5, 6.0, 3.0, 9.5, 1.0213),
        ),
    ),
}  # fmt: skip

#: the paper's Table 3 (ZENG et al. 2022): its exp. I against three earlier methods
PUBLISHED_METHODS: tuple[PublishedMethod, ...] = (
    PublishedMethod("fuzzy PI (Tian 2016)", 10.0, 1.0, 10.0),
    PublishedMethod("impedance (Yang 2015)", 3.0, 0.5, 16.7),
    PublishedMethod("adaptive impedance (Xu 2019)", 17.0, 1.5, 8.8),
    PublishedMethod("this paper (exp. I, ε = 0.12)", 15.0, 0.5, 3.3),
)


def experiment(name: str) -> Experiment:
    """The experiment called `name` (``"exp1"`` or ``"exp2"``); ValueError otherwise."""
    try:
        return EXPERIMENTS[name]
    except KeyError:
        raise ValueError(f"experiment must be one of {sorted(EXPERIMENTS)}, got {name!r}") from None


def settings_for(settings: str, profile_name: str) -> str:
    """The paper's settings a part runs with: ``settings`` itself, or for ``"auto"`` exp2's on
    the profile named "exp2" and exp1's on every other (the env, the evaluation and the driver
    all decide it here)."""
    if settings != "auto":
        return settings
    return "exp2" if profile_name == "exp2" else "exp1"


def published_rows() -> dict[tuple[str, float], PublishedRow]:
    """Every published ε row of both experiments: (experiment, ε) → row (five in all)."""
    return {(e.name, r.eps): r for e in EXPERIMENTS.values() for r in e.published}
