"""The typed records of an evaluation: one episode's statistics and one result row.

:class:`EpisodeMetrics` is what :func:`agents.evaluation.metrics.episode_metrics` computes from a log;
:class:`ResultRow` is one controller × profile × seed of ``results.json`` / ``results.csv``
(:mod:`agents.evaluation.pipeline` builds them, :mod:`agents.evaluation.report` and the tests read them). The key lists
:data:`METRIC_KEYS` and :data:`ROW_KEYS` are derived from these classes, so each field is spelt
once.

:data:`TRACK_PHASE` is the value of the log's ``phase`` column during tracking
(:attr:`surftrack_env.episode.Phase.TRACK`); every statistic counts only those samples.
:func:`tuned_track_mask` selects the track cycles that ran under a tuner's gains (what a gain
schedule tabulates).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from surftrack_env.episode import Phase

from .baselines import GainPoint

__all__ = [
    "METRIC_KEYS",
    "ROW_KEYS",
    "TRACK_PHASE",
    "EpisodeMetrics",
    "ResultRow",
    "tuned_track_mask",
]

#: ``log["phase"]`` of the track phase (approach 0, track 1, retract 2, done 3).
TRACK_PHASE: Phase = Phase.TRACK


def tuned_track_mask(phase: np.ndarray) -> np.ndarray:
    """Boolean mask of the track cycles that ran with the feed on, under the tuner's gains:
    every cycle labelled ``TRACK`` but the first.

    By the one labelling convention (:mod:`surftrack_env.episode`: a cycle is labelled with the
    phase after its update, in the simulated cell's log and the driver's alike) the first
    ``TRACK`` cycle is the one on which the approach settled and the feed starts: it ran as the
    approach did (Δx = 0, the approach's gains), before the tuner's first decision.
    """
    track = np.asarray(phase) == TRACK_PHASE
    if track.any():
        track[np.argmax(track)] = False
    return track


@dataclass(frozen=True)
class _RowKey:
    """What one result row is of: the profile, the controller and the episode (see
    :class:`ResultRow`); the first columns of ``results.csv``."""

    profile: str
    controller: str = ""
    role: str = ""
    kind: str = ""
    eps: float | None = None
    kp_scale: float | None = None
    ki_scale: float | None = None
    kd_scale: float | None = None
    seed: int = 0
    force_d_n: float | None = None


@dataclass(frozen=True)
class EpisodeMetrics:
    """Normal-force statistics of one episode (see :func:`agents.evaluation.metrics.episode_metrics`).

    Force statistics are None when no sample counts; units are in the names (N, N², s, %).
    """

    mean_n: float | None = None
    min_n: float | None = None
    max_n: float | None = None
    var_n2: float | None = None
    std_n: float | None = None
    fluct_pct: float | None = None
    band_n: float | None = None
    rms_err_n: float | None = None
    var_convex_n2: float | None = None
    var_concave_n2: float | None = None
    contact_loss_s: float | None = None
    peak_force_n: float | None = None
    peak_true_force_n: float | None = None
    eps_mean: float | None = None
    kp_mean: float | None = None
    ki_mean: float | None = None
    kd_mean: float | None = None
    eps_change_per_s: float | None = None
    coverage: float | None = None
    n_samples: int = 0
    track_s: float = 0.0


#: Per-episode numeric metrics that :func:`agents.evaluation.metrics.aggregate` summarises over seeds.
METRIC_KEYS: tuple[str, ...] = tuple(
    f.name for f in dataclasses.fields(EpisodeMetrics) if f.name not in ("n_samples", "track_s")
)


@dataclass(frozen=True)
class ResultRow(EpisodeMetrics, _RowKey):
    """One episode of one controller on one profile, on the paper's terms: what it is of (the
    first columns), its :class:`EpisodeMetrics` (a failed episode's are None, 0 samples), then
    the comparisons and the run's outcome.

    Attributes:
        profile, profile_sha256: the profile's name and checksum.
        controller, role, kind: the report's controller label, its role (``baseline``,
            ``reference``, ``grid``, ``best_eps``, ``best_gains``, ``learned``) and kind
            (``fixed``, ``sb3``, ``schedule``, ``onnx``).
        eps, kp_scale, ki_scale, kd_scale: the fixed setting (None for learned controllers).
        seed: the episode seed; force_d_n: its set-point F_d [N]; dx_mm: its path step [mm].
        var_change_vs_eps0_pct, var_change_vs_best_pct: paired (same seed) variance change vs
            ε = 0 and vs the best fixed ε [%].
        terminated, termination_reason: a safety stop and its reason.
        n_decisions, reward, wall_s: decisions taken, the return and the episode's wall time [s].
        selected_from: for a selected best point, the grid point it is.
        cell: the cell the episode ran on in an evaluation across cells (``nominal``,
            ``cell0`` …; :class:`surftrack_env.cells.CellDraw`), None otherwise.
        error: why the episode failed (the other statistics are then None).
        The other fields are :class:`EpisodeMetrics`'.
    """

    var_change_vs_eps0_pct: float | None = None
    var_change_vs_best_pct: float | None = None
    terminated: bool | None = None
    termination_reason: str | None = None
    n_decisions: int | None = None
    reward: float | None = None
    wall_s: float | None = None
    selected_from: str | None = None
    profile_sha256: str = ""
    error: str | None = None
    dx_mm: float | None = None
    cell: str | None = None

    @property
    def point(self) -> GainPoint | None:
        """The fixed setting as a :class:`GainPoint` (None for learned controllers)."""
        if self.kind != "fixed" or self.eps is None:
            return None
        return GainPoint(
            self.eps,
            1.0 if self.kp_scale is None else self.kp_scale,
            1.0 if self.ki_scale is None else self.ki_scale,
            1.0 if self.kd_scale is None else self.kd_scale,
        )

    def replace(self, **changes: Any) -> ResultRow:
        """A copy with `changes` (field names of this class)."""
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        """The row as a plain dict in :data:`ROW_KEYS` order."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


#: Keys of every row, in the results.json / results.csv column order.
ROW_KEYS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(ResultRow))
