"""The HEX-70 model's per-sample arithmetic, compiled (:mod:`surftrack_env.sensor` owns the
configuration, the random generator and the state; docs there).

One output sample: raw = true + bias + noise (the bias walks by the drift noise), the DAQ's
low-pass as one step of a direct-form-II-transposed IIR per channel, tare, saturation, counts.
"""

from __future__ import annotations

import numpy as np

from . import njit

STATUS_OK = 0
STATUS_SATURATED = 0x0001


@njit
def sample(
    wrench_true: np.ndarray,
    noise: np.ndarray,
    k: int,
    bias: np.ndarray,
    b: np.ndarray,
    a: np.ndarray,
    z: np.ndarray,
    zi_unit: np.ndarray,
    settle: bool,
    tare: np.ndarray,
    range_: np.ndarray,
    res: np.ndarray,
    out: np.ndarray,
) -> int:
    """One DAQ sample of `wrench_true` (6,) into `out`; returns the RDT status word.

    ``noise[k]`` = 6 scaled noise values then 3 drift increments; `bias` (6,) and the filter state
    `z` (order, 6) are advanced; ``settle`` starts the filter settled on this sample (``zi_unit`` =
    its steady state for a unit step). ``b.size == 1``: no filter.
    """
    raw = np.empty(6)
    for c in range(3):
        bias[c] += noise[k, 6 + c]
    for c in range(6):
        raw[c] = wrench_true[c] + bias[c] + noise[k, c]
    n = b.shape[0] - 1
    if n == 0:
        filt = raw
    else:
        if settle:
            for i in range(n):
                for c in range(6):
                    z[i, c] = zi_unit[i] * raw[c]
        filt = np.empty(6)
        for c in range(6):
            f = b[0] * raw[c] + z[0, c]
            for i in range(n - 1):
                z[i, c] = b[i + 1] * raw[c] - a[i + 1] * f + z[i + 1, c]
            z[n - 1, c] = b[n] * raw[c] - a[n] * f
            filt[c] = f
    status = STATUS_OK
    for c in range(6):
        v = filt[c] - tare[c]
        if v > range_[c] or v < -range_[c]:
            status = STATUS_SATURATED
            v = min(max(v, -range_[c]), range_[c])
        out[c] = np.rint(v / res[c]) * res[c]
    return status
