"""What the paper published, as data, written once (ZENG et al. 2022; ../shared/paper/SUMMARY.md).

- The settings both experiments share: the control period Δt, the feed Δx per cycle and the ball
  tool's radius (:data:`DT_S`, :data:`DX_MM`, :data:`BALL_RADIUS_MM`).
- Per experiment (:data:`PAPER_EXPERIMENTS`): F_d and the PID gains (Tables 1 and 4), the ε it
  proposes, the contact range and the data it excluded at contact and separation, and the normal
  force it measured at each ε (Tables 2 and 5: :data:`TABLE_2`, :data:`TABLE_5`).
- Table 3, its exp. I against three earlier methods (:data:`TABLE_3`).

The controller's defaults and the paper's gains, the built-in profiles, the experiments
(:mod:`surftrack_env.experiments`, which adds what the project calibrated), the report, the
identification and the driver all read these here. Nothing is imported from the project, so every
room may import this module.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "BALL_RADIUS_MM",
    "DT_S",
    "DX_MM",
    "PAPER_EXPERIMENTS",
    "TABLE_2",
    "TABLE_3",
    "TABLE_5",
    "PaperExperiment",
    "PublishedMethod",
    "PublishedRow",
    "published_rows",
]

#: the control period Δt [s] ("control period 10 ms")
DT_S = 0.010
#: the feed per cycle Δx [mm] of both experiments (1.2 mm/s)
DX_MM = 0.012
#: the ball polishing head's radius [mm] (Ø14 mm)
BALL_RADIUS_MM = 7.0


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
class PaperExperiment:
    """One of the paper's experiments as it published it.

    Attributes:
        name: ``"exp1"`` or ``"exp2"``.
        title: what the paper calls the run.
        table: the paper's table of its results.
        published: that table's rows, ε = 0 first.
        force_d_n: desired normal force F_d [N].
        kp, ki, kd: the PID gains (units not stated; with forces in N and velocities in mm/s,
            K_p is (mm/s)/N).
        eps_paper: the ε the paper proposes (its best published run).
        contact_mm: the contact range, from touch-down to separation [mm].
        trim_windows_mm: the data it excluded at contact and at separation [mm].
    """

    name: str
    title: str
    table: str
    published: tuple[PublishedRow, ...]
    force_d_n: float
    kp: float
    ki: float
    kd: float
    eps_paper: float
    contact_mm: tuple[float, float]
    trim_windows_mm: tuple[tuple[float, float], ...]


#: the paper's Table 2: exp. I's normal force at ε 0 and 0.12
TABLE_2: tuple[PublishedRow, ...] = (
    PublishedRow(0.0, 15.0, 14.2, 15.9, 0.0637),
    PublishedRow(0.12, 15.0, 14.4, 15.5, 0.0255, -60.03),
)
#: the paper's Table 5: exp. II's normal force at ε 0, 0.15 and 0.5
TABLE_5: tuple[PublishedRow, ...] = (
    PublishedRow(0.0, 6.0, 1.9, 10.8, 1.2098),
    PublishedRow(0.15, 6.0, 3.6, 9.6, 0.5184, -57.15),
    PublishedRow(0.5, 6.0, 3.0, 9.5, 1.0213),
)
#: the paper's Table 3: its exp. I against three earlier methods
TABLE_3: tuple[PublishedMethod, ...] = (
    PublishedMethod("fuzzy PI (Tian 2016)", 10.0, 1.0, 10.0),
    PublishedMethod("impedance (Yang 2015)", 3.0, 0.5, 16.7),
    PublishedMethod("adaptive impedance (Xu 2019)", 17.0, 1.5, 8.8),
    PublishedMethod("this paper (exp. I, ε = 0.12)", 15.0, 0.5, 3.3),
)

#: the two experiments: F_d and the gains (Tables 1 and 4), ε, the contact range and the data
#: excluded at contact and separation (the text), the results
PAPER_EXPERIMENTS: dict[str, PaperExperiment] = {
    "exp1": PaperExperiment(
        "exp1", "experiment I, continuous smooth surface", "Table 2", TABLE_2,
        force_d_n=15.0, kp=1.88, ki=0.06, kd=0.0022, eps_paper=0.12,
        contact_mm=(2.4, 117.3), trim_windows_mm=((2.4, 3.0), (116.7, 117.3)),
    ),
    "exp2": PaperExperiment(
        "exp2", "experiment II, layered (rough) surface", "Table 5", TABLE_5,
        force_d_n=6.0, kp=0.96, ki=0.015, kd=0.0022, eps_paper=0.15,
        contact_mm=(12.6, 160.4), trim_windows_mm=((12.6, 12.8), (160.0, 160.4)),
    ),
}  # fmt: skip


def published_rows() -> dict[tuple[str, float], PublishedRow]:
    """Every published ε row of both experiments: (experiment, ε) → row (five in all)."""
    return {(e.name, r.eps): r for e in PAPER_EXPERIMENTS.values() for r in e.published}
