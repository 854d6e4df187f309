"""The episode sequencer: approach → track → retract → done, pure (no simulator, no I/O).

One :class:`EpisodeSequencer` per run. Call :meth:`EpisodeSequencer.update` once per control
cycle, after the cycle's controller step, with the cycle's end time, the measured normal force and
the controller's x_d; it returns the phase that cycle is labelled with. The same call serves the
simulated cell (:class:`~surftrack_env.sim.cell.PolishingCell`) and a 10 ms real-time loop: it does
a few comparisons and allocates nothing.

Rules (times in s since the start of the approach, forces in N, x in mm in {P}):

* ``APPROACH`` (the feed is off, Δx = 0; the guarded approach's gains, ``approach_kp_scale``):
  touchdown is the first cycle with F_n > ½ F_d. The
  feed starts (→ ``TRACK``) once F_n has stayed within ±5 % of F_d for ``settle_s`` after
  touchdown, or at the latest ``settle_timeout_s`` after touchdown. No touchdown within
  ``approach_timeout_s`` raises :class:`ApproachTimeoutError`.
* ``TRACK`` (Δx per cycle): → ``RETRACT`` once x_d ≥ ``contact_end_mm``.
* ``RETRACT`` (lift-off: the tool moves straight up at ``retract_speed_mm_s``,
  :class:`~surftrack_env.episode_runner.EpisodeRunner`): → ``DONE`` ``retract_s`` after the
  retract began.

These rules, their defaults and their ranges are :class:`EpisodeRules`, and only there: the
simulated cell's ``CellConfig.episode`` and the driver's ``DriveConfig.episode`` are one.

Outside these rules a caller may end an episode early: :meth:`EpisodeSequencer.retract` (a stop
request or a force limit in ``APPROACH``/``TRACK``: lift off now) and
:meth:`EpisodeSequencer.finish` (end at once, no lift-off: a dry run that never touched).

Labelling convention (one for every log): a cycle is labelled with the phase **after** its
update, i.e. the value :meth:`~EpisodeSequencer.update` returns. The cycle on which the feed
starts is the first ``TRACK`` cycle; the one on which x_d reaches the contact end is the first
``RETRACT`` cycle.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, ClassVar

from .common.limits import FINITE, OPEN_FRACTION, POSITIVE, Interval, Limit, LimitedConfig

__all__ = [
    "PHASES",
    "ApproachTimeoutError",
    "EpisodeConfig",
    "EpisodeError",
    "EpisodeRules",
    "EpisodeSequencer",
    "Phase",
]


class Phase(IntEnum):
    """The phase of an episode; the integer is the value of a log's ``phase`` column."""

    APPROACH = 0
    TRACK = 1
    RETRACT = 2
    DONE = 3

    @property
    def label(self) -> str:
        """Lower-case name ("approach", "track", …), as in :data:`PHASES`."""
        return self.name.lower()


#: Phase names in integer order (``PHASES[Phase.TRACK] == "track"``), for older callers.
PHASES: tuple[str, ...] = tuple(p.label for p in Phase)


class EpisodeError(ValueError):
    """An episode configuration is invalid, or an episode cannot proceed."""


class ApproachTimeoutError(EpisodeError):
    """No touchdown (F_n > ½ F_d) within ``approach_timeout_s``."""


@dataclass(frozen=True)
class EpisodeRules(LimitedConfig, error=EpisodeError, prefix="EpisodeRules."):
    """The episode's rules, wherever it runs: the simulated cell's (``CellConfig.episode``) and
    the driver's (``DriveConfig.episode``) are this one type, with these defaults and ranges
    (units in the names; see the module docstring).

    Attributes:
        settle_s: in-band time after touchdown before the feed starts [s] (≤ 30).
        settle_timeout_s: the feed starts at the latest this long after touchdown [s] (≤ 60).
        approach_timeout_s: no touchdown within this time → :class:`ApproachTimeoutError` [s].
        retract_s: duration of the lift-off [s] (≤ 10).
        retract_speed_mm_s: speed of the lift-off, straight up [mm/s] (≤ 200; the runner's
            command; the sequencer only times the retract).
        touchdown_fraction: touchdown is F_n > this × F_d (0.5).
        settle_band_fraction: "in band" is |F_n − F_d| ≤ this × F_d (0.05).
        approach_kp_scale: the approach's gains (touchdown and settling): a P loop at K_p × this
            of the run's base gains, ε = 0, K_i = 0, K_d × this
            (:func:`~surftrack_env.episode_runner.approach_gains`). 0.1: K_p·s·k·Δt ≈ 0.037 on
            the calibrated cells; on the stiffest plausible cell (the table of the cell's
            unknowns, ``surftrack_env.cells.PLAUSIBLE``: 2× the nominal series stiffness, a
            3-cycle latency) 0.075, 3.4× inside the stability bound there (0.256) — more than
            the gain margin of 2 that :func:`surftrack_env.guard.approach_kp_scale_bound`
            asks (0.17; checked by tests/test_guard.py against the table). Measured on the
            servo plant (exp1 and exp2 parts): touchdown ≤ 1.03 F_d there (≤ 1.1 F_d even on a
            3× stiffer cell), settled in ≈ 1–2 s.

    The upper bounds keep a run bounded (a settle of minutes is a typo, not a rule); the approach
    timeout has none: a dry run sets it to the run's own limit (``DriveConfig.episode_config``).
    """

    LIMITS: ClassVar[dict[str, Limit]] = {
        "settle_s": Interval(0.0, 30.0),
        "settle_timeout_s": Interval(0.0, 60.0),
        "approach_timeout_s": POSITIVE,
        "retract_s": Interval(0.0, 10.0),
        "retract_speed_mm_s": Interval(0.0, 200.0, lo_open=True),
        "touchdown_fraction": OPEN_FRACTION,
        "settle_band_fraction": OPEN_FRACTION,
        "approach_kp_scale": Interval(0.01, 1.0),
    }

    settle_s: float = 0.5
    settle_timeout_s: float = 5.0
    approach_timeout_s: float = 3.0
    retract_s: float = 0.3
    retract_speed_mm_s: float = 10.0
    touchdown_fraction: float = 0.5
    settle_band_fraction: float = 0.05
    approach_kp_scale: float = 0.1


@dataclass(frozen=True, kw_only=True)
class EpisodeConfig(EpisodeRules, prefix="EpisodeConfig."):
    """The sequencer's rules for one run: :class:`EpisodeRules` and the run's set-point and end.

    Attributes:
        force_d_n: desired normal force F_d > 0 [N] (keyword only).
        contact_end_mm: x_d at which tracking ends [mm in {P}] (keyword only).
    """

    LIMITS: ClassVar[dict[str, Limit]] = {
        **EpisodeRules.LIMITS,
        "force_d_n": POSITIVE,
        "contact_end_mm": FINITE,
    }

    force_d_n: float
    contact_end_mm: float

    @classmethod
    def for_run(cls, rules: EpisodeRules, **given: Any) -> EpisodeConfig:
        """`rules` for a run: F_d and the contact end (and any rule a caller sets otherwise, such
        as a dry run's approach timeout) from `given`."""
        if not isinstance(rules, EpisodeRules):
            raise EpisodeError(f"the episode's rules must be an EpisodeRules, got {rules!r}")
        names = (f.name for f in dataclasses.fields(EpisodeRules))
        return cls(**{n: getattr(rules, n) for n in names if n not in given}, **given)


class EpisodeSequencer:
    """Phases of one episode from per-cycle measurements (see the module docstring).

    Args:
        config: the rules.
    """

    __slots__ = ("_phase", "_t_contact", "_t_in_band", "_t_retract", "config")

    def __init__(self, config: EpisodeConfig) -> None:
        self.config = config
        self.reset()

    def reset(self) -> None:
        """Start a new episode in ``APPROACH``."""
        self._phase = Phase.APPROACH
        self._t_contact: float | None = None
        self._t_in_band: float | None = None
        self._t_retract = 0.0

    @property
    def phase(self) -> Phase:
        """The current phase (the label of the last updated cycle)."""
        return self._phase

    @property
    def done(self) -> bool:
        """The episode has finished."""
        return self._phase is Phase.DONE

    @property
    def feed_on(self) -> bool:
        """Whether x_d advances on the next cycle (only in ``TRACK``)."""
        return self._phase is Phase.TRACK

    @property
    def t_contact_s(self) -> float | None:
        """Time of touchdown [s], None before it."""
        return self._t_contact

    def update(self, t_s: float, force_n: float, x_d_mm: float) -> Phase:
        """Advance by one cycle that ended at `t_s` [s] with measured normal force `force_n` [N]
        and the controller's x_d `x_d_mm` [mm]; returns the cycle's label (the new phase).

        Raises:
            RuntimeError: the episode is done (call :meth:`reset`).
            ApproachTimeoutError: no touchdown within ``approach_timeout_s``.
        """
        cfg = self.config
        phase = self._phase
        if phase is Phase.APPROACH:
            fd = cfg.force_d_n
            if self._t_contact is None and force_n > cfg.touchdown_fraction * fd:
                self._t_contact = t_s
            if abs(force_n - fd) > cfg.settle_band_fraction * fd:
                self._t_in_band = None
            elif self._t_in_band is None:
                self._t_in_band = t_s
            settled = self._t_in_band is not None and t_s - self._t_in_band >= cfg.settle_s
            if self._t_contact is not None and (
                settled or t_s - self._t_contact >= cfg.settle_timeout_s
            ):
                self._phase = Phase.TRACK
            elif self._t_contact is None and t_s > cfg.approach_timeout_s:
                raise ApproachTimeoutError(
                    f"no contact within approach_timeout_s = {cfg.approach_timeout_s} s"
                )
        elif phase is Phase.TRACK:
            if x_d_mm >= cfg.contact_end_mm:
                self._phase = Phase.RETRACT
                self._t_retract = t_s
        elif phase is Phase.RETRACT:
            if t_s - self._t_retract >= cfg.retract_s:
                self._phase = Phase.DONE
        else:
            raise RuntimeError("episode finished: call reset()")
        return self._phase

    def retract(self, t_s: float) -> Phase:
        """End the approach or the track now, at `t_s` [s]: → ``RETRACT`` (the lift-off runs its
        ``retract_s``); a no-op in ``RETRACT`` or ``DONE``. Returns the phase."""
        if self._phase is Phase.APPROACH or self._phase is Phase.TRACK:
            self._phase = Phase.RETRACT
            self._t_retract = t_s
        return self._phase

    def finish(self) -> Phase:
        """End the episode at once (→ ``DONE``, no lift-off). Returns the phase."""
        self._phase = Phase.DONE
        return self._phase
