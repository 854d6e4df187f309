"""Building a gain schedule from a roll-out (the export side of
:mod:`surftrack_env.tuners.schedule`).

:func:`schedule_from_samples` reduces the per-cycle gains a tuner applied in the simulator
(x_d [mm], ε, K_p, K_i, K_d) to the regular, bounded and optionally smoothed table of a
:class:`~surftrack_env.tuners.schedule.GainSchedule`: :func:`reduce_to_grid`, then
:func:`smooth` (moving average or Savitzky–Golay, scipy), then a clip to the declared limits ×
the base gains. ``train/export.py`` (:mod:`agents.export`) calls it; the cell only reads the
result (:meth:`GainSchedule.load`).

Units as in :mod:`surftrack_env.tuners.schedule`: x [mm], ε [1], gains in the controller's units.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from surftrack_env.tuners.schedule import (
    GAIN_COLUMNS,
    LIMIT_REL_TOL,
    GainSchedule,
    ScheduleError,
    gain_bounds,
)

log = logging.getLogger(__name__)

__all__ = ["SMOOTHING_METHODS", "reduce_to_grid", "schedule_from_samples", "smooth"]

SMOOTHING_METHODS = ("none", "moving_average", "savgol")


def schedule_from_samples(
    x_mm: np.ndarray,
    values: dict[str, np.ndarray],
    *,
    grid_mm: float = 0.5,
    smoothing: str = "none",
    window_mm: float = 0.0,
    polyorder: int = 2,
    **meta: Any,
) -> GainSchedule:
    """Reduce per-cycle samples (x_d, ε, K_p, K_i, K_d) to a bounded, optionally smoothed table.

    1. :func:`reduce_to_grid` on a regular grid of ``grid_mm`` [mm];
    2. :func:`smooth` each column over ``window_mm`` [mm] (``smoothing`` in
       :data:`SMOOTHING_METHODS`);
    3. clip each column to :meth:`GainSchedule.bounds` (declared limits × base gains; in mode ``"eps"``
       the PID gains are set to the base gains).

    Args:
        x_mm: x_d of each sample [mm], non-decreasing.
        values: ``{"eps", "kp", "ki", "kd"}`` → per-sample values.
        grid_mm: table spacing [mm] (> 0).
        smoothing, window_mm, polyorder: see :func:`smooth`.
        **meta: the remaining :class:`GainSchedule` fields (action_mode, base_gains, limits,
            profile_name, profile_sha256, force_d_n, dx_mm, dt_s, source_model_sha256,
            export_command, …).
    """
    missing = [c for c in ("eps", *GAIN_COLUMNS) if c not in values]
    if missing:
        raise ScheduleError(f"samples.{missing[0]}", "missing column in the samples")
    grid, table = reduce_to_grid(x_mm, values, grid_mm)
    table = {c: smooth(grid, table[c], smoothing, window_mm, polyorder) for c in table}
    bounds = gain_bounds(meta["action_mode"], meta["base_gains"], meta["limits"])
    n_clipped = {}
    for c, (lo, hi) in bounds.items():
        clipped = np.clip(table[c], lo, hi)
        n_clipped[c] = int(
            np.count_nonzero(np.abs(clipped - table[c]) > LIMIT_REL_TOL * max(hi, 1))
        )
        table[c] = clipped
    if any(n_clipped.values()):
        log.info("schedule bounded to the declared limits: clipped points %s", n_clipped)
    processing = dict(meta.pop("processing", {}))
    processing.update(
        {
            "grid_mm": float(grid_mm),
            "reduction": "mean of the samples nearest each grid x (cell average); "
            "empty cells linearly interpolated",
            "smoothing": {"method": smoothing, "window_mm": float(window_mm)}
            | ({"polyorder": int(polyorder)} if smoothing == "savgol" else {}),
            "bounded": True,
            "clipped_points": n_clipped,
            "n_samples": int(np.asarray(x_mm).size),
        }
    )
    return GainSchedule(x_mm=grid, **table, processing=processing, **meta)


def reduce_to_grid(
    x_mm: np.ndarray, values: dict[str, np.ndarray], grid_mm: float
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Average per-cycle samples onto a regular x grid.

    The grid runs from the first sample's x in steps of ``grid_mm`` and ends at the last
    sample's x (the last step may be shorter). Each sample goes to its nearest grid node; a node's
    value is the mean of its samples — the cell average of the piecewise-constant gains, since the
    samples are equally spaced in x at constant Δx. Nodes without samples (grid finer than the
    sample spacing) are linearly interpolated between their neighbours.

    Args:
        x_mm: sample positions [mm], finite, non-decreasing, spanning > 0.
        values: column name → per-sample values (same length as ``x_mm``).
        grid_mm: grid spacing [mm] > 0.

    Returns:
        (grid x [mm], column name → grid values).
    """
    x = np.asarray(x_mm, dtype=np.float64).reshape(-1)
    if not (math.isfinite(grid_mm) and grid_mm > 0):
        raise ScheduleError("grid_mm", f"must be > 0 mm, got {grid_mm}")
    if x.size < 2 or not np.all(np.isfinite(x)) or (np.diff(x) < 0).any():
        raise ScheduleError(
            "samples.x_mm", "need ≥ 2 finite, non-decreasing positions (one tracking pass)"
        )
    x0, x1 = float(x[0]), float(x[-1])
    if x1 - x0 <= 0:
        raise ScheduleError(
            "samples.x_mm", f"the samples do not advance along x (all at {x0} mm); is Δx = 0?"
        )
    n = math.floor((x1 - x0) / grid_mm + 1e-9)
    grid = x0 + grid_mm * np.arange(n + 1)
    if x1 - grid[-1] > 1e-9 * max(1.0, abs(x1)):
        grid = np.append(grid, x1)
    mids = 0.5 * (grid[1:] + grid[:-1])
    idx = np.searchsorted(mids, x, side="right")
    counts = np.bincount(idx, minlength=grid.size)
    have = counts > 0
    out = {}
    for name, v in values.items():
        v = np.asarray(v, dtype=np.float64).reshape(-1)
        if v.shape != x.shape:
            raise ScheduleError(f"samples.{name}", f"has {v.size} samples, x_mm has {x.size}")
        sums = np.bincount(idx, weights=v, minlength=grid.size)
        col = np.empty(grid.size)
        col[have] = sums[have] / counts[have]
        if not have.all():
            col[~have] = np.interp(grid[~have], grid[have], col[have])
        out[name] = col
    return grid, out


def smooth(
    x_mm: np.ndarray,
    y: np.ndarray,
    method: str = "none",
    window_mm: float = 0.0,
    polyorder: int = 2,
) -> np.ndarray:
    """Smooth a column over x with a window of ``window_mm`` [mm] on a regular grid ``x_mm``.

    The window covers n = the odd number of grid points nearest ``window_mm / spacing + 1``
    (so a 2 mm window on a 0.5 mm grid is 5 points: ±1 mm around each x), capped at the table
    length.

    - ``"moving_average"``: centred mean of the n points; the ends are padded with the end values.
    - ``"savgol"``: Savitzky–Golay fit of degree ``polyorder`` over the n points
      (``scipy.signal.savgol_filter``, ``mode="interp"``); keeps peaks better than the mean.
    - ``"none"``: returned unchanged.

    Constant columns are returned unchanged (bit-exact), whatever the method.
    """
    y = np.asarray(y, dtype=np.float64)
    if method not in SMOOTHING_METHODS:
        raise ScheduleError("smoothing", f"must be one of {SMOOTHING_METHODS}, got {method!r}")
    if method == "none" or y.size < 3 or np.all(y == y[0]):
        return y.copy()
    if not (math.isfinite(window_mm) and window_mm >= 0):
        raise ScheduleError("window_mm", f"must be ≥ 0 mm, got {window_mm}")
    x = np.asarray(x_mm, dtype=np.float64)
    spacing = float(np.median(np.diff(x)))
    n = round(window_mm / spacing) + 1
    n = min(n if n % 2 else n + 1, y.size if y.size % 2 else y.size - 1)
    if n < 3:
        log.warning("smoothing window %.3g mm covers < 3 grid points; not smoothed", window_mm)
        return y.copy()
    if method == "moving_average":
        pad = n // 2
        yp = np.pad(y, pad, mode="edge")
        return np.convolve(yp, np.full(n, 1.0 / n), mode="valid")
    if not 0 <= polyorder < n:
        raise ScheduleError("polyorder", f"must be in [0, {n - 1}] for a {n}-point window")
    from scipy.signal import savgol_filter

    return savgol_filter(y, n, polyorder, mode="interp")
