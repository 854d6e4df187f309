"""Model of the OptoForce HEX-70 6-axis force/torque sensor as the paper used it.

The model turns the *true* wrench that the environment applies to the tool (expressed in the sensor
frame {S}, N and N·m) into what the DAQ reports, one sample per call at the sensor's output rate:

1. **Noise** — white Gaussian noise per axis on the raw signal: Fx, Fy `noise_force_n`, Fz
   `noise_force_z_n`, torques `noise_torque_nm`. With ``noise_at_output`` the figures are the
   standard deviations of the DAQ's *output* (after its filter, as a datasheet measures them) and
   the raw noise is scaled up by the filter's noise gain so that the output has exactly them.
2. **Bias** — a constant offset per axis (drawn per episode, up to `bias_force_n`) plus a slow random
   walk (`drift_force_n_per_sqrt_s`); `tare()` stores the current reading as zero, as the DAQ's bias
   command (0x0042) does.
3. **Filter** — the DAQ's digital low-pass at `filter_cutoff_hz` (15 Hz in the paper: filter code 4).
   The filter type is undocumented; we model a Butterworth of order `filter_order` (default 2),
   discretised with the bilinear transform at the output rate (scipy.signal.butter + lfilter state).
4. **Saturation** — ±`range_force_n` (200 N) and ±`range_torque_nm`; a saturated sample sets
   `status` bit `STATUS_SATURATED`, like the RDT status word.
5. **Resolution** — output quantised to `resolution_force_n` and `resolution_torque_nm`: the
   DAQ's counts (10 000 counts/N, 100 000 counts/N·m).

Values and sources — defaults = the HEX-70 as its datasheet (V1.0, 2017) and DAQ describe it:
  rate 100 Hz and 15 Hz filter: the paper's settings (DAQ speed 10 ms, filter code 4), also the
  public `etherdaq_driver` defaults; noise 1σ over 1 s, no load: Fx, Fy 0.035 N, Fz 0.15 N
  (datasheet), taken as the raw 100 Hz signal's (``noise_at_output=False``: the sheet does not say
  which filter setting it was measured with; after the paper's 15 Hz filter the Fz noise is
  0.15 × 0.58 = 0.087 N. Read as the filtered output's, the noise alone, 0.0225 N², would leave
  nothing for the loop of the paper's exp. I at ε = 0.12, 0.0255 N² in all — docs/physics.md);
  torque noise 0.0015 N·m (assumption, no figure found);
  output step 1e-4 N and 1e-5 N·m (the DAQ's counts; `etherdaq_driver` divides raw by 10 000);
  the paper's "0.1 N resolution" is a specification figure, not the output step; range ±200 N:
  the paper; torque range ±4 N·m (approx.); bias up to ±2 N and drift 0.005 N/√s: optical-sensor
  warm-up drift, order of magnitude (assumption).
:meth:`SensorConfig.ideal` is the earlier, cleaner model (0.03 N on every axis before the filter,
0.1 N output step), kept for the ideal cell.

The simulator samples the contact force once per control cycle (100 Hz), so the filter runs at the
output rate; the DAQ's internal 1 kHz sampling and decimation are not modelled (content above 50 Hz
would alias — the cell's contact dynamics put nothing significant there).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from scipy.signal import butter, lfilter, lfilter_zi

from .common.limits import (
    NON_NEGATIVE,
    POSITIVE,
    Choice,
    Limit,
    LimitedConfig,
)
from .kernels import sensor as _ks
from .setpoint import RATED_FORCE_N

_F64 = np.dtype(np.float64)
STATUS_OK = _ks.STATUS_OK
STATUS_SATURATED = _ks.STATUS_SATURATED


class SensorConfigError(ValueError):
    """A sensor parameter is out of its allowed range."""


@dataclass(frozen=True)
class SensorConfig(LimitedConfig, error=SensorConfigError):
    """Parameters of the force-sensor model (units in the names).

    ``filter_cutoff_hz`` must be below the Nyquist rate ``rate_hz / 2``, or None (no filter).
    """

    LIMITS: ClassVar[dict[str, Limit]] = {
        "rate_hz": POSITIVE,
        "filter_order": Choice((1, 2, 3, 4)),
        "noise_force_n": NON_NEGATIVE,
        "noise_force_z_n": NON_NEGATIVE,
        "noise_torque_nm": NON_NEGATIVE,
        "bias_force_n": NON_NEGATIVE,
        "bias_torque_nm": NON_NEGATIVE,
        "drift_force_n_per_sqrt_s": NON_NEGATIVE,
        "range_force_n": POSITIVE,
        "range_torque_nm": POSITIVE,
        "resolution_force_n": NON_NEGATIVE,
        "resolution_torque_nm": NON_NEGATIVE,
    }

    rate_hz: float = 100.0
    filter_cutoff_hz: float | None = 15.0  # None: no filter
    filter_order: int = 2
    noise_force_n: float = 0.035
    noise_force_z_n: float = 0.15
    noise_torque_nm: float = 0.0015
    noise_at_output: bool = False
    bias_force_n: float = 2.0
    bias_torque_nm: float = 0.05
    drift_force_n_per_sqrt_s: float = 0.005
    range_force_n: float = RATED_FORCE_N  # the rated range, every command's limit (setpoint.py)
    range_torque_nm: float = 4.0
    resolution_force_n: float = 1e-4
    resolution_torque_nm: float = 1e-5

    @classmethod
    def ideal(cls, **overrides: float) -> SensorConfig:
        """The ideal cell's sensor: 0.03 N raw noise on every axis, 0.1 N output step."""
        kw: dict = dict(
            noise_force_n=0.03,
            noise_force_z_n=0.03,
            noise_at_output=False,
            resolution_force_n=0.1,
            resolution_torque_nm=0.001,
        )
        kw.update(overrides)
        return cls(**kw)

    def scaled_noise(self, factor: float) -> SensorConfig:
        """The same sensor with every noise figure × `factor`."""
        from dataclasses import replace

        return replace(
            self,
            noise_force_n=self.noise_force_n * factor,
            noise_force_z_n=self.noise_force_z_n * factor,
            noise_torque_nm=self.noise_torque_nm * factor,
        )

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.filter_cutoff_hz is not None and not (0 < self.filter_cutoff_hz < self.rate_hz / 2):
            raise SensorConfigError(
                f"filter_cutoff_hz must be in (0, rate_hz/2 = {self.rate_hz / 2}) or None, "
                f"got {self.filter_cutoff_hz}"
            )


class ForceSensorModel:
    """Stateful sensor: call :meth:`sample` once per output period with the true wrench.

    Args:
        config: sensor parameters.
        rng: random generator for noise, bias and drift (seeded by the caller for determinism).
    """

    def __init__(self, config: SensorConfig | None = None, rng: np.random.Generator | None = None):
        self.config = config or SensorConfig()
        self._rng = rng if rng is not None else np.random.default_rng()
        c = self.config
        if c.filter_cutoff_hz is not None:
            b, a = butter(c.filter_order, c.filter_cutoff_hz, fs=c.rate_hz)
            self._b, self._a = np.ascontiguousarray(b), np.ascontiguousarray(a)
            self._zi_unit = np.ascontiguousarray(lfilter_zi(b, a))  # steady state, unit step
            impulse = lfilter(b, a, np.r_[1.0, np.zeros(511)])
            self.filter_noise_gain = float(np.sqrt(np.sum(impulse**2)))
        else:  # a pass-through "filter" of order 0
            self._b = self._a = np.ones(1)
            self._zi_unit = np.zeros(0)
            self.filter_noise_gain = 1.0
        self._z = np.zeros((self._b.size - 1, 6))
        noise = np.array([c.noise_force_n] * 2 + [c.noise_force_z_n] + [c.noise_torque_nm] * 3)
        if c.noise_at_output:
            noise = noise / self.filter_noise_gain
        self._scale_noise = noise
        self._range = np.array([c.range_force_n] * 3 + [c.range_torque_nm] * 3)
        self._res = np.array([c.resolution_force_n] * 3 + [c.resolution_torque_nm] * 3)
        self._drift_step = c.drift_force_n_per_sqrt_s * math.sqrt(1.0 / c.rate_hz)
        self.reset()

    def reset(self, rng: np.random.Generator | None = None) -> None:
        """New episode: draw a new bias, clear the filter (settled at the first sample) and tare."""
        if rng is not None:
            self._rng = rng
        c = self.config
        self._bias = np.concatenate(
            [
                self._rng.uniform(-c.bias_force_n, c.bias_force_n, 3),
                self._rng.uniform(-c.bias_torque_nm, c.bias_torque_nm, 3),
            ]
        )
        self._settled = False  # the filter starts settled on the first sample
        self._k = self._BLOCK  # force a fresh noise block from the (possibly new) generator
        self._tare = np.zeros(6)
        self.status = STATUS_OK
        self.last = np.zeros(6)

    _BLOCK = 1024  # random numbers are drawn in blocks: per-call draws cost more than the model

    def sample(self, wrench_true_S: np.ndarray) -> np.ndarray:
        """One DAQ output sample.

        Args:
            wrench_true_S: (6,) [Fx, Fy, Fz (N), Tx, Ty, Tz (N·m)] applied by the environment to
                the tool, in the sensor frame {S}.

        Returns:
            (6,) measured wrench in {S} after noise, bias, filter, tare, saturation and resolution
            (:func:`surftrack_env.kernels.sensor.sample`). `self.status` holds the RDT-style
            status word of this sample.
        """
        w = wrench_true_S
        if not (type(w) is np.ndarray and w.dtype == _F64 and w.flags.c_contiguous):
            w = np.ascontiguousarray(w, dtype=float)
        if w.shape != (6,):
            raise ValueError(f"wrench_true_S must have shape (6,), got {w.shape}")
        if self._k >= self._BLOCK:
            self._noise = self._rng.standard_normal((self._BLOCK, 9))
            self._noise[:, :6] *= self._scale_noise
            self._noise[:, 6:] *= self._drift_step
            self._k = 0
        out = np.empty(6)
        self.status = _ks.sample(
            w,
            self._noise,
            self._k,
            self._bias,
            self._b,
            self._a,
            self._z,
            self._zi_unit,
            not self._settled,
            self._tare,
            self._range,
            self._res,
            out,
        )
        self._k += 1
        self._settled = True
        self.last = out
        return out

    def tare(self, wrench_true_S: np.ndarray, n_samples: int = 20) -> None:
        """Bias the sensor: average `n_samples` filtered readings of the current load and zero them.

        Call with the tool free (no contact) so that the tool's weight and the sensor's offset are
        removed, as the real DAQ's bias command does.
        """
        self._tare = np.zeros(6)
        acc = np.zeros(6)
        for _ in range(n_samples):
            acc += self.sample(wrench_true_S) + 0.0
        # `sample` already subtracted a zero tare and quantised; the mean is a good zero.
        self._tare = acc / n_samples
