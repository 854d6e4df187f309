"""The force guard under every tuner, and the gain of the guarded approach.

Both answer one physical risk: the force loop rings up until the force limit trips (a safety
stop; on a real cell a marked part). The loop is a PI(D) on the normal velocity over a
position-integrating plant of stiffness k; its loop gain per cycle is ≈ K_p·k·Δt (docs/physics.md:
0.36 at the paper's gains on the calibrated cells, unstable above ≈ 0.38 at a 1-cycle command
latency). A stiffer cell (a stiffer tool or part) raises k, a slower link lowers the bound; both
leave a gain set tuned on the nominal cell past its gain margin.

**The guard** (:class:`ForceGuard`) works cycle by cycle, between the tuner's decisions: each
track cycle it reads the measured normal force F_n and returns a factor f ∈ [floor, 1] that
multiplies the tuner's K_p, K_i and K_d (ε and its geometric correction are feed-forward from the
CAD and stay as the tuner set them). A loop past its gain margin rings at its resonance (≈ 5 Hz)
with an amplitude that grows ×2–3 per half-cycle: from a 2 % ripple to the 2.5 F_d stop in
under a second (measured on a cell 1.4× stiffer at a 3-cycle latency: +0.02, −0.05, +0.12,
−0.29, +0.70 F_d, contact lost, +1.6 F_d: stop). A peak level alone (1.9 F_d) sees that only
on the last half-cycle, too late for a cut to act through the link's latency; so the guard
trips on either of

* a **growing oscillation**: the error e = F_n − F_d in half-cycles of one sign (with a
  hysteresis, so noise makes none), the extreme of the current one ≥ ``ring_fraction``·F_d and
  ≥ ``growth`` × the previous one, itself ≥ ``growth`` × the one before (two growths in a row);
* a **peak** above ``(1 + trip_fraction)·F_d``, the backstop.

The paper's calibrated cells never trip it (their ε = 0 bursts on exp2 reach 1.78 F_d but do not
grow twice in a row by ×1.4 from above a quarter of F_d). A trip multiplies f by ``cut`` at once
(at most one trip per half-cycle) and lowers the ceiling f may recover to (``ceiling`` × the
factor that rang: the margin lies below it). After ``hold_cycles`` calm cycles f recovers by ×
``recover`` every ``recover_cycles`` cycles, slowly, so a recovered gain does not re-excite the
ringing at once. The guard never raises a gain above the tuner's, and where nothing rings it
never acts (f = 1 exactly: the tuner's gains untouched, the run bit for bit the unguarded one).

One implementation for the simulator and the driver: :class:`~surftrack_env.episode_runner.
EpisodeRunner` (shared by :class:`~surftrack_env.sim.cell.PolishingCell` and the driver's
``CycleStages``) calls :meth:`ForceGuard.update` once per track cycle and applies the factor to
the tuner's gains. The per-cycle call is a few float comparisons (no numpy, no allocation).

**The guarded approach** (:func:`approach_kp_scale_bound`): the approach runs a P loop (the
plant integrates, so no integral is needed to settle at F_d: no wind-up in free space) at
K_p × ``EpisodeRules.approach_kp_scale``; its touchdown overshoot grows with the loop gain times
the loop's delay, so the scale is chosen to keep K_p·s·k_max·Δt a gain margin inside the
stability bound at the longest plausible latency.

Units: force [N], time in control cycles (10 ms), factors dimensionless.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from .common.limits import Interval, Limit, LimitedConfig

__all__ = [
    "APPROACH_GAIN_MARGIN",
    "LOOP_GAIN_BOUND_1_CYCLE",
    "NOMINAL_LOOP_GAIN",
    "ForceGuard",
    "GuardConfig",
    "GuardError",
    "approach_kp_scale_bound",
    "loop_gain_bound",
]


class GuardError(ValueError):
    """An invalid guard configuration (naming the field) or use."""


@dataclass(frozen=True)
class GuardConfig(LimitedConfig, error=GuardError, prefix="GuardConfig."):
    """The guard's thresholds (module docstring); chosen on validation parts × drawn cells with
    ``benchmarks/guard_thresholds.py`` (docs/training.md, "The force guard").

    Attributes:
        trip_fraction: a peak of F_n above (1 + this)·F_d cuts the gains (0.9: 1.9 F_d; the
            paper's calibrated cells peak at ≤ 1.82 F_d, exp2 at ε = 0; the stop is 2.5 F_d).
            The defaults of the detector (0.9, 0.25, 1.4) were chosen among four candidates by
            ``benchmarks/guard_thresholds.py`` (12 validation parts × 6 plausible cells × 4
            fixed settings; docs/training.md, "The force guard"): the fewest stops with no
            trip on the paper's table.
        ring_fraction, growth, hysteresis_fraction: the ringing detector: the error e = F_n − F_d
            is split into half-cycles of one sign (a sign changes once |e| passes
            ``hysteresis_fraction``·F_d the other way, so noise makes none); a half-cycle whose
            extreme reaches ``ring_fraction``·F_d and ``growth`` × the previous one, itself
            ``growth`` × the one before, is a growing oscillation: a trip, before any peak
            nears the limit (0.25, 1.4, 0.1: a loop past its gain margin grows by ×2–3 per
            half-cycle; a calm loop's bursts, excited by the part, do not grow twice in a row by
            ×1.4 from a quarter of F_d).
        cut: the factor is multiplied by this on a trip, (0, 1) (0.5: the loop gain halved, 6 dB).
        floor: the lowest factor, (0, 1] (0.1: the stiffest plausible cell at the longest
            latency needs K_p·k·Δt × ≈ 0.25 to be stable again).
        ceiling: after a trip the factor recovers to at most this × the factor that rang
            ((0, 1]; 0.8: the loop rang there, so its margin lies below it).
        hold_cycles: calm cycles after a trip before the factor recovers (≥ 0; 50 = 0.5 s, two
            decision intervals).
        recover: the factor's growth per ``recover_cycles`` calm cycles after the hold, ≥ 1
            (1.05: ≈ 14 steps, 3.5 s, from 0.5 back to 1).
        recover_cycles: cycles per recovery step (≥ 1; 25 = one decision interval).
    """

    LIMITS: ClassVar[dict[str, Limit]] = {
        "trip_fraction": Interval(0.05, 1.5),
        "ring_fraction": Interval(0.05, 5.0),
        "growth": Interval(1.0, 10.0, lo_open=True),
        "hysteresis_fraction": Interval(0.0, 0.5),
        "cut": Interval(0.0, 1.0, lo_open=True, hi_open=True),
        "floor": Interval(0.0, 1.0, lo_open=True),
        "ceiling": Interval(0.0, 1.0, lo_open=True),
        "hold_cycles": Interval(0, 100_000, integer=True),
        "recover": Interval(1.0, 2.0),
        "recover_cycles": Interval(1, 100_000, integer=True),
    }

    trip_fraction: float = 0.9
    ring_fraction: float = 0.25
    growth: float = 1.4
    hysteresis_fraction: float = 0.1
    cut: float = 0.5
    floor: float = 0.1
    ceiling: float = 0.8
    hold_cycles: int = 50
    recover: float = 1.05
    recover_cycles: int = 25


class ForceGuard:
    """The guard of one run (module docstring): :meth:`update` once per track cycle.

    Args:
        config: the thresholds.
        force_d_n: the run's set-point F_d [N] (> 0).

    Attributes:
        factor: the factor on the tuner's K_p, K_i, K_d now (1: no cut).
        interventions: trips since the last :meth:`reset`.
        min_factor: the lowest factor since the last :meth:`reset`.
    """

    __slots__ = (
        "_armed",
        "_calm",
        "_ceiling",
        "_ceiling_frac",
        "_cur",
        "_cut",
        "_floor",
        "_force_d_n",
        "_growth",
        "_hold",
        "_hyst",
        "_prev1",
        "_prev2",
        "_recover",
        "_recover_cycles",
        "_ring",
        "_sign",
        "_trip_n",
        "config",
        "factor",
        "interventions",
        "min_factor",
    )

    def __init__(self, config: GuardConfig, force_d_n: float) -> None:
        if not isinstance(config, GuardConfig):
            raise GuardError(f"config must be a GuardConfig, got {type(config).__name__}")
        fd = Interval(0.0, math.inf, lo_open=True, hi_open=True).check(
            "force_d_n", force_d_n, GuardError
        )
        self.config = config
        self._force_d_n = float(fd)
        self._trip_n = (1.0 + config.trip_fraction) * self._force_d_n
        self._ring = config.ring_fraction * self._force_d_n
        self._growth = float(config.growth)
        self._hyst = config.hysteresis_fraction * self._force_d_n
        self._cut = float(config.cut)
        self._floor = float(config.floor)
        self._ceiling_frac = float(config.ceiling)
        self._hold = int(config.hold_cycles)
        self._recover = float(config.recover)
        self._recover_cycles = int(config.recover_cycles)
        self.reset()

    @property
    def trip_n(self) -> float:
        """The trip level (1 + trip_fraction)·F_d [N]."""
        return self._trip_n

    def reset(self) -> None:
        """A new run: factor 1, armed, no interventions."""
        self.factor = 1.0
        self.min_factor = 1.0
        self.interventions = 0
        self._armed = True
        self._calm = 0
        self._ceiling = 1.0
        self._sign = 0
        self._cur = 0.0
        self._prev1 = 0.0
        self._prev2 = 0.0

    def _trip(self) -> None:
        f = self.factor
        c = f * self._ceiling_frac
        self._ceiling = c if c < self._ceiling else self._ceiling
        f *= self._cut
        self.factor = f if f > self._floor else self._floor
        if self.factor < self.min_factor:
            self.min_factor = self.factor
        self.interventions += 1
        self._calm = 0
        self._armed = False

    def update(self, force_n: float) -> float:
        """One track cycle with measured normal force ``force_n`` [N]; returns the factor for the
        next cycle's K_p, K_i, K_d (a float; a non-finite force leaves the factor as it is: the
        sensor's checks own that case)."""
        e = force_n - self._force_d_n
        # the half-cycles of the error (sign with hysteresis) and their extremes
        if (self._sign >= 0 and e < -self._hyst) or (self._sign <= 0 and e > self._hyst):
            self._sign = 1 if e > 0.0 else -1
            self._prev2 = self._prev1
            self._prev1 = self._cur
            self._cur = 0.0
            self._armed = True  # one trip per half-cycle at most
        a = e if e > 0.0 else -e
        if a > self._cur:
            self._cur = a
        if a < self._hyst:
            self._armed = True  # back at F_d: the next excursion may trip again
        if self._armed and (
            force_n > self._trip_n
            or (
                a >= self._ring
                and a >= self._growth * self._prev1
                and self._prev1 >= self._growth * self._prev2
                and self._prev2 > 0.0
            )
        ):
            self._trip()
            return self.factor
        if self.factor < self._ceiling and a < self._ring:  # calm: no large excursion
            self._calm += 1
            c = self._calm - self._hold
            if c > 0 and c % self._recover_cycles == 0:
                f = self.factor * self._recover
                self.factor = self._ceiling if f > self._ceiling else f
        return self.factor


# ---------------------------------------------------------------------- the guarded approach

#: The loop gain K_p·k·Δt at the paper's gains on the calibrated cells (exp1 1.88 × 19 × 0.01 =
#: 0.357, exp2 0.96 × 39 × 0.01 = 0.374; surftrack_env/experiments.py): the larger.
NOMINAL_LOOP_GAIN = 0.374
#: The loop's stability bound on K_p·k·Δt at a 1-cycle command latency (docs/physics.md,
#: "Calibration of the ideal cell": unstable just above 0.38).
LOOP_GAIN_BOUND_1_CYCLE = 0.38
#: The gain margin the approach keeps on the stiffest plausible cell at the longest plausible
#: latency (×2 = 6 dB, a textbook margin: the approach then has no overshoot to speak of).
APPROACH_GAIN_MARGIN = 2.0


def loop_gain_bound(latency_cycles: int) -> float:
    """The stability bound on K_p·k·Δt at a command latency of ``latency_cycles`` cycles.

    The loop is an integrator (the arm's position) with a delay: for a gain g per cycle and a
    delay of τ cycles it is stable for g·τ < π/2. The 1-cycle bound (0.38) gives the cell's
    delay at that latency, τ₁ = π/(2 × 0.38) ≈ 4.1 cycles (the link, the 15 Hz filter, the
    servo); each further cycle of latency adds one: τ(L) = τ₁ + L − 1.
    """
    if latency_cycles < 1:
        raise GuardError(f"latency_cycles must be ≥ 1, got {latency_cycles!r}")
    tau1 = math.pi / (2.0 * LOOP_GAIN_BOUND_1_CYCLE)
    return math.pi / (2.0 * (tau1 + latency_cycles - 1))


def approach_kp_scale_bound(stiffness_scale: float, latency_cycles: int) -> float:
    """The largest approach scale s of K_p for which K_p·s·k·Δt stays
    :data:`APPROACH_GAIN_MARGIN` inside :func:`loop_gain_bound` on a cell ``stiffness_scale``
    × the nominal series stiffness with a ``latency_cycles`` command latency (≤ 1)."""
    if not stiffness_scale > 0:
        raise GuardError(f"stiffness_scale must be > 0, got {stiffness_scale!r}")
    g = loop_gain_bound(latency_cycles) / APPROACH_GAIN_MARGIN
    return min(1.0, g / (NOMINAL_LOOP_GAIN * stiffness_scale))
