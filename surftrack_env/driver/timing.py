"""The driver's cycle timing: what is sampled per cycle and the :class:`TimingReport` of a run.

Per cycle (:data:`TIMING_NAMES`, the log's ``*_ms`` columns :data:`TIMING_COLUMNS`): ``period``
(wake-to-wake), ``lateness`` (wake-up after the tick), ``sensor_wait`` (wake-up to inputs read),
``compute`` (inputs ready to command ready), ``send`` (the JOINT_TRAJ_PT round trip), ``busy``
(wake-up to log row written). The samples sit in a preallocated
:class:`~.realtime.TimingRecorder` during the run; the report is built once at its end. Units ms.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["TIMING_COLUMNS", "TIMING_NAMES", "TimingReport"]

TIMING_NAMES = ("period", "lateness", "sensor_wait", "compute", "send", "busy")
"""The quantities sampled each cycle."""
TIMING_COLUMNS = tuple(f"{k}_ms" for k in TIMING_NAMES)
"""Their drive-log columns [ms]."""


def _pct(values: Sequence[float], q: float) -> float:
    a = np.asarray(values, dtype=float)
    a = a[np.isfinite(a)]
    return float(np.percentile(a, q)) if a.size else math.nan


@dataclass(frozen=True)
class TimingReport:
    """Cycle timing of a run (all in ms; p50/p99/max over the cycles).

    Attributes:
        cycles: cycles run.
        dt_ms: the nominal period.
        stats: per quantity (``period``, ``jitter`` = |period − dt|, ``lateness``,
            ``sensor_wait``, ``compute``, ``send``, ``busy``) → {"p50", "p99", "p99.9", "max"}.
        missed_deadlines: cycles that ended after the next tick.
        skipped_ticks: ticks dropped because a cycle ran more than a period late.
    """

    cycles: int
    dt_ms: float
    stats: dict[str, dict[str, float]]
    missed_deadlines: int
    skipped_ticks: int

    @classmethod
    def from_samples(
        cls,
        dt_s: float,
        samples: dict[str, Sequence[float]],
        missed_deadlines: int,
        skipped_ticks: int,
    ) -> TimingReport:
        """Build from per-cycle samples [ms] (``period`` gives ``jitter`` too)."""
        dt_ms = dt_s * 1e3
        data = dict(samples)
        data["jitter"] = np.abs(np.asarray(samples.get("period", []), dtype=float) - dt_ms)
        stats = {}
        for name in ("period", "jitter", "lateness", "sensor_wait", "compute", "send", "busy"):
            v = np.asarray(data.get(name, []), dtype=float)
            stats[name] = {
                "p50": _pct(v, 50),
                "p99": _pct(v, 99),
                "p99.9": _pct(v, 99.9),
                "max": float(np.nanmax(v)) if v.size and np.isfinite(v).any() else math.nan,
            }
        n = int(np.isfinite(np.asarray(samples.get("busy", []), dtype=float)).sum())
        return cls(n, dt_ms, stats, missed_deadlines, skipped_ticks)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able copy."""
        return dataclasses.asdict(self)

    def format(self) -> str:
        """A small text table."""
        lines = [
            f"cycle timing over {self.cycles} cycles (dt = {self.dt_ms:g} ms): "
            f"{self.missed_deadlines} missed deadlines, {self.skipped_ticks} skipped ticks",
            f"  {'[ms]':<12}{'p50':>9}{'p99':>9}{'p99.9':>9}{'max':>9}",
        ]
        for name, s in self.stats.items():
            p999 = s.get("p99.9", math.nan)
            lines.append(
                f"  {name:<12}{s['p50']:>9.3f}{s['p99']:>9.3f}{p999:>9.3f}{s['max']:>9.3f}"
            )
        return "\n".join(lines)
