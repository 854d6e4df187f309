"""Statistics of one decision interval's forces, compiled (a handful of numpy reductions on 25
samples cost more in call overhead than in arithmetic)."""

from __future__ import annotations

import numpy as np

from . import njit


@njit
def interval_stats(f: np.ndarray, ref: float) -> tuple[float, float, float, float, float, float]:
    """(mean, population variance, max, min, last, mean of (f − ref)²) of `f` (≥ 1 sample)."""
    n = f.shape[0]
    s = 0.0
    hi = -np.inf
    lo = np.inf
    for i in range(n):
        v = f[i]
        s += v
        hi = max(hi, v)
        lo = min(lo, v)
    mean = s / n
    var = 0.0
    msd = 0.0
    for i in range(n):
        d = f[i] - mean
        var += d * d
        e = f[i] - ref
        msd += e * e
    return mean, var / n, hi, lo, f[n - 1], msd / n
