"""The guarded identification pass: a designed excitation of the cell, standing at one point of
the part, that makes the cell's unknowns visible in the pass log (issue 33, item 2).

Pure (no simulator, no I/O): :class:`IdentPassConfig` (what the pass runs, its ranges and its
time bound) and :class:`IdentProgram` (the state machine that
:class:`~surftrack_env.episode_runner.EpisodeRunner` consults once per cycle in ``TRACK``). The
simulated pass (``surftrack_env.sim.ident.simulate_identification_pass``) and the driver's
``surftrack-drive --identify`` run the same runner and the same program.

**The pass** (after the episode's guarded approach, the same on every cell: touchdown and
settling on the approach's P loop, :func:`~surftrack_env.episode_runner.approach_gains`, safe on
the stiffest plausible cell), with the feed off (Δx = 0) until the last segment, so it fits any
part's length. Each segment is a :class:`Segment`, logged per cycle:

1. ``settle`` (``settle_s``): F_d held on the approach's P loop, standing still — the force's
   standstill spread is the sensor's noise (and the loop's answer to it);
2. ``step_up``, ``step_down`` (``step_hold_s`` each), ``step_back`` (``step_back_s``): F_d
   stepped to (1 + ``step_fraction``) F_d, to (1 − ``step_fraction``) F_d and back, on the same
   P loop — the dead time before the force moves is the loop delay; the rate at which it then
   closes the step, with the loop's known gain, is the series stiffness (dF/dt = k·K_p·s·ΔF);
3. ``relay`` (``relay_n_levels`` × ``relay_level_s``): eq. (13)'s v_pid replaced by ±u
   [mm/s] switched on the sign of ΔF with a hysteresis of ±``relay_hysteresis_n`` N
   (:meth:`~surftrack_env.controller.PriorVelocityController.set_relay`), u ramped in levels
   ``relay_u0_mm_s`` × ``relay_growth``^i. The force then cycles in a triangle wave whose
   half-period is 2 D + 2 h/(k u) and whose swing is ±(h + k u D) (an integrating plant of
   stiffness k behind a delay D): from two or more levels both k·D and D follow. Once
   |F_n − F_d| exceeds ``relay_band_fraction`` F_d the relay ends at that level (no higher
   amplitude; on a stiff cell it stops low), and so does a level whose swing predicts that the
   next one would leave the band (h + (A − h)·growth from its peak error A: the swing grows
   with u as k·u·D); the force limit (2.5 F_d, the run's) retracts;
4. ``recover`` (``recover_s``): F_d again on the P loop, the relay off;
5. ``track`` (``track_s``): the feed on at the caller's gains (the tracking stretch: the force
   guard on, as in any run) — friction and the part's roughness show here.

When the program ends the runner asks the sequencer to retract; the phases stay APPROACH →
TRACK → RETRACT → DONE (every program cycle is labelled ``track``, its segment says which,
but the last: as the sequencer labels a cycle with the phase after its update, the cycle on
which the program ends is the first ``retract`` one).

**Time bound**: :meth:`IdentPassConfig.bound_s` = the approach's timeout + the settle timeout +
the program + the retract; a pass over :data:`MAX_PASS_S` (60 s of robot time) is refused
(:meth:`IdentPassConfig.check_bound`).

**One cell, every part**: the pass stands at one point of one part with that part's settings
(F_d, the base gains). The unknowns it identifies are the cell's (tool, mount, fixture, link,
sensor), the same under every part, except the series stiffness, which the cell's table
(:mod:`surftrack_env.cells`) holds as a ratio to the settings' nominal one: ``stiffness_n_mm``
= ``stiffness_scale`` × 19 N/mm (exp1 settings) or × 39 N/mm (exp2), so a stiffness identified
with one part's settings is carried to the other's through its scale. The printed part's
roughness is a property of the part, seen only in the short tracking stretch.

Units: force [N], velocity [mm/s] along the contact normal in the task frame (+ into the part),
time [s].
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, ClassVar, NamedTuple

from .cells import PLAUSIBLE
from .common.limits import Interval, Limit, LimitedConfig
from .controller_config import ControllerGains
from .experiments import experiment
from .guard import NOMINAL_LOOP_GAIN, loop_gain_bound

__all__ = [
    "MAX_PASS_S",
    "SEGMENTS",
    "TRACK_GAIN_MARGIN",
    "IdentPassConfig",
    "IdentPassError",
    "IdentProgram",
    "ProgramCommand",
    "Segment",
    "default_track_gains",
]

#: The longest identification pass [s of robot time], approach, settle and retract included.
MAX_PASS_S = 60.0
#: The gain margin of the default tracking stretch on the stiffest plausible cell at the
#: longest plausible latency (:func:`default_track_gains`).
TRACK_GAIN_MARGIN = 1.5
#: The filtered Fz noise of the HEX-70 [N, 1σ]: 0.15 N raw (datasheet) after the DAQ's 15 Hz
#: filter at 100 Hz (surftrack_env/sensor.py); the default hysteresis is 3σ at 2× this
#: (the plausible noise scale's top).
FILTERED_NOISE_N = 0.087


class IdentPassError(ValueError):
    """An identification pass that cannot run as configured (the message names the field or
    the bound)."""


class Segment(IntEnum):
    """The segment of the identification pass a cycle ran in; the integer is the pass log's
    ``segment`` value (read back), the name (lower case) what the file holds."""

    NONE = 0  #: outside the program: the approach, the retract (and every cycle of a normal run)
    SETTLE = 1
    STEP_UP = 2
    STEP_DOWN = 3
    STEP_BACK = 4
    RELAY = 5
    RECOVER = 6
    TRACK = 7

    @property
    def label(self) -> str:
        """Lower-case name ("settle", "relay", …), as in :data:`SEGMENTS`."""
        return self.name.lower()


#: Segment names in integer order (``SEGMENTS[Segment.RELAY] == "relay"``).
SEGMENTS: tuple[str, ...] = tuple(s.label for s in Segment)


def default_track_gains(settings: str) -> ControllerGains:
    """The tracking stretch's default gains for a part run with ``settings`` (exp1/exp2): the
    paper's gains and ε, K_p, K_i, K_d scaled so that the loop gain K_p·k·Δt stays
    :data:`TRACK_GAIN_MARGIN` inside the stability bound on the stiffest plausible cell at its
    longest latency (:meth:`surftrack_env.cells.CellSet.stiffest`,
    :func:`surftrack_env.guard.loop_gain_bound`): a setting safe on every plausible cell
    (≈ 0.23× the paper's PID gains), for a pass that must not stop on the cell it does not yet
    know. A caller with a better safe point (the fair robust choice of the evaluation across
    cells) passes it instead."""
    exp = experiment(settings)
    corner = PLAUSIBLE.stiffest()
    bound = loop_gain_bound(int(corner.cmd_latency_cycles or 1))
    scale = min(1.0, bound / (TRACK_GAIN_MARGIN * NOMINAL_LOOP_GAIN * corner.stiffness_scale))
    g = exp.gains
    return ControllerGains(eps=exp.eps_paper, kp=g.kp * scale, ki=g.ki * scale, kd=g.kd * scale)


_SECONDS = Interval(0.0, 30.0)


@dataclass(frozen=True)
class IdentPassConfig(LimitedConfig, error=IdentPassError, prefix="IdentPassConfig."):
    """What the identification pass runs (module docstring); defaults total 23 s of program.

    Attributes:
        settle_s: standstill at F_d before the steps [s] (the noise's segment).
        step_fraction: the F_d steps' size, ± this × F_d (0.2).
        step_hold_s: how long each of the up and down steps is held [s] (≥ 5 time constants of
            the approach's P loop on the softest plausible cell: 0.54 s there at exp1's gains).
        step_back_s: F_d again after the down step [s].
        relay_u0_mm_s: the relay's first amplitude u [mm/s].
        relay_growth: each further level's u is this × the previous (≥ 1).
        relay_n_levels: the number of amplitude levels (u0 … u0·growth^(n−1)).
        relay_level_s: how long each level runs [s] (≈ 2 limit cycles at the first level on the
            nominal exp1 cell, whose period there is ≈ 0.6 s; more at every higher level).
        relay_hysteresis_n: the relay's hysteresis h [N]: 0.52 = 3σ of the filtered noise
            (:data:`FILTERED_NOISE_N`) at the plausible noise scale's top (2×), so noise alone
            never switches it.
        relay_band_fraction: the relay ends (no higher level) once |F_n − F_d| > this × F_d
            (0.4: well inside the 2.5 F_d force limit, and above the guard's ring detector's
            0.25 F_d); the force limit itself retracts.
        recover_s: F_d on the P loop after the relay, before the feed starts [s].
        track_s: the tracking stretch at the caller's gains, the feed on [s] (0: none).
    """

    LIMITS: ClassVar[dict[str, Limit]] = {
        "settle_s": Interval(0.2, 10.0),
        "step_fraction": Interval(0.0, 0.5, lo_open=True),
        "step_hold_s": Interval(0.2, 10.0),
        "step_back_s": Interval(0.0, 10.0),
        "relay_u0_mm_s": Interval(0.0, 10.0, lo_open=True),
        "relay_growth": Interval(1.0, 4.0),
        "relay_n_levels": Interval(1, 10, integer=True),
        "relay_level_s": Interval(0.2, 10.0),
        "relay_hysteresis_n": Interval(0.0, 5.0),
        "relay_band_fraction": Interval(0.0, 1.5, lo_open=True),
        "recover_s": Interval(0.0, 10.0),
        "track_s": _SECONDS,
    }

    settle_s: float = 1.5
    step_fraction: float = 0.2
    step_hold_s: float = 2.5
    step_back_s: float = 1.5
    relay_u0_mm_s: float = 0.25
    relay_growth: float = 2.0
    relay_n_levels: int = 5
    relay_level_s: float = 1.2
    relay_hysteresis_n: float = 0.52
    relay_band_fraction: float = 0.4
    recover_s: float = 1.0
    track_s: float = 8.0

    def __post_init__(self) -> None:
        super().__post_init__()
        top = self.relay_amplitudes_mm_s[-1]
        if top > 20.0:
            raise IdentPassError(
                f"IdentPassConfig: the relay's last level u0·growth^(n−1) = {top:.3g} mm/s is "
                "above 20 mm/s; lower relay_u0_mm_s, relay_growth or relay_n_levels"
            )
        if self.program_s > MAX_PASS_S:
            raise IdentPassError(
                f"IdentPassConfig: the program alone takes {self.program_s:.1f} s, more than "
                f"the pass's {MAX_PASS_S:g} s; shorten its segments"
            )

    @property
    def relay_amplitudes_mm_s(self) -> tuple[float, ...]:
        """The relay's amplitude levels u [mm/s], in the order run."""
        return tuple(
            self.relay_u0_mm_s * self.relay_growth**i for i in range(int(self.relay_n_levels))
        )

    def plan(self) -> tuple[tuple[Segment, float], ...]:
        """The program's segments and their planned durations [s], in order (the relay may end
        early, ``recover`` and ``track`` then start earlier)."""
        return (
            (Segment.SETTLE, self.settle_s),
            (Segment.STEP_UP, self.step_hold_s),
            (Segment.STEP_DOWN, self.step_hold_s),
            (Segment.STEP_BACK, self.step_back_s),
            (Segment.RELAY, self.relay_n_levels * self.relay_level_s),
            (Segment.RECOVER, self.recover_s),
            (Segment.TRACK, self.track_s),
        )

    @property
    def program_s(self) -> float:
        """The program's planned duration [s] (after the approach, before the retract)."""
        return math.fsum(d for _, d in self.plan())

    def bound_s(
        self, approach_timeout_s: float, settle_timeout_s: float, retract_s: float
    ) -> float:
        """The pass's bound on robot time [s]: the approach's timeout (no touchdown later) +
        the settle timeout (the feed starts at the latest then) + :attr:`program_s` + the
        retract."""
        return approach_timeout_s + settle_timeout_s + self.program_s + retract_s

    def check_bound(self, episode: Any) -> float:
        """:meth:`bound_s` of a run with the episode's rules ``episode`` (an
        :class:`~surftrack_env.episode.EpisodeRules`/``EpisodeConfig``: its
        ``approach_timeout_s``, ``settle_timeout_s``, ``retract_s``); returns it.

        Raises:
            IdentPassError: the bound exceeds :data:`MAX_PASS_S`.
        """
        parts = (episode.approach_timeout_s, episode.settle_timeout_s, episode.retract_s)
        b = self.bound_s(*parts)
        if b > MAX_PASS_S + 1e-9:
            raise IdentPassError(
                f"the identification pass could take {b:.1f} s of robot time (approach timeout "
                f"{parts[0]:.1f} s + settle timeout {parts[1]:.1f} s + program "
                f"{self.program_s:.1f} s + retract {parts[2]:.1f} s), more than {MAX_PASS_S:g} "
                "s: start closer to the part (a smaller start gap shortens the approach's "
                "timeout), or shorten the program (track_s, relay_level_s, step_hold_s)"
            )
        return b

    def to_dict(self) -> dict[str, Any]:
        """JSON-able copy (the pass log's header), with the planned segments and amplitudes."""
        d: dict[str, Any] = dataclasses.asdict(self)
        d["relay_amplitudes_mm_s"] = list(self.relay_amplitudes_mm_s)
        d["program_s"] = self.program_s
        d["segments"] = list(SEGMENTS)
        return d


class ProgramCommand(NamedTuple):
    """What the program asks of the next cycle.

    Attributes:
        segment: the segment the cycle runs in.
        force_d_n: the set-point F_d [N].
        feed_on: whether x_d advances (Δx per cycle; only in ``track``).
        relay_mm_s: the relay's amplitude u [mm/s], 0 where the relay is off.
        hysteresis_n: the relay's hysteresis h [N].
        closed_loop: which gains run: ``"approach"`` (the guarded approach's P loop, every
            standstill segment) or ``"track"`` (the caller's, in ``track``).
    """

    segment: Segment
    force_d_n: float
    feed_on: bool
    relay_mm_s: float
    hysteresis_n: float
    closed_loop: str


class IdentProgram:
    """The identification pass's state machine (module docstring), one per run.

    :meth:`begin` at the first ``TRACK`` cycle (the end of the approach's settling), then per
    cycle :meth:`command` (what the next cycle runs) and :meth:`update` (after the cycle, with
    its end time and measured normal force) until :attr:`done`. Time is the run's [s]; a
    segment of duration D runs the cycles that end within D of its start.

    Args:
        config: the pass.
        force_d_n: the run's nominal F_d [N] (> 0).

    Attributes:
        config: the :class:`IdentPassConfig`.
        force_d_n: the nominal F_d [N].
        relay_stopped_level: the level index at which the relay ended early (``None``: it ran
            every level).
        relay_stop: why it ended early: ``"band"`` (|F_n − F_d| left the band) or
            ``"predicted"`` (the next level's swing, h + (A − h)·growth from this level's peak
            error A, would leave it); ``None``: it ran every level.
        peak_error_n: the largest |F_n − F_d| seen in the relay [N].
        transitions: (time [s], segment) of each segment's start.
    """

    __slots__ = (
        "_cmd",
        "_i",
        "_level",
        "_level_peak",
        "_plan",
        "_t_seg",
        "config",
        "force_d_n",
        "peak_error_n",
        "relay_stop",
        "relay_stopped_level",
        "transitions",
    )

    _EPS_S = 1e-6

    def __init__(self, config: IdentPassConfig, force_d_n: float) -> None:
        if not isinstance(config, IdentPassConfig):
            raise IdentPassError(f"config must be an IdentPassConfig, got {config!r}")
        fd = float(force_d_n)
        if not (math.isfinite(fd) and fd > 0.0):
            raise IdentPassError(f"force_d_n must be finite and > 0 [N], got {force_d_n!r}")
        self.config = config
        self.force_d_n = fd
        self._plan = tuple((s, d) for s, d in config.plan() if d > 0.0)
        self.reset()

    def reset(self) -> None:
        """Before the run: not begun."""
        self._i = -1
        self._t_seg = math.nan
        self.relay_stopped_level: int | None = None
        self.relay_stop: str | None = None
        self.peak_error_n = 0.0
        self._level = 0
        self._level_peak = 0.0
        self.transitions: list[tuple[float, Segment]] = []
        self._cmd = self._command_for(Segment.NONE, 0.0)

    @property
    def started(self) -> bool:
        """Whether :meth:`begin` was called."""
        return self._i >= 0

    @property
    def done(self) -> bool:
        """Whether every segment has run (the runner then retracts)."""
        return self._i >= len(self._plan)

    @property
    def segment(self) -> Segment:
        """The segment of the next cycle (``NONE`` before :meth:`begin` and once done)."""
        return self._cmd.segment

    def _command_for(self, seg: Segment, elapsed_s: float) -> ProgramCommand:
        cfg = self.config
        fd = self.force_d_n
        u = 0.0
        if seg is Segment.STEP_UP:
            fd = fd * (1.0 + cfg.step_fraction)
        elif seg is Segment.STEP_DOWN:
            fd = fd * (1.0 - cfg.step_fraction)
        elif seg is Segment.RELAY:
            levels = cfg.relay_amplitudes_mm_s
            k = min(int((elapsed_s + self._EPS_S) // cfg.relay_level_s), len(levels) - 1)
            u = levels[k]
        loop = "track" if seg is Segment.TRACK else "approach"
        return ProgramCommand(
            seg, fd, seg is Segment.TRACK, u, cfg.relay_hysteresis_n if u else 0.0, loop
        )

    def relay_level(self, elapsed_s: float) -> int:
        """The relay's level index at ``elapsed_s`` [s] into the relay."""
        n = int(self.config.relay_n_levels)
        return min(int((elapsed_s + self._EPS_S) // self.config.relay_level_s), n - 1)

    def begin(self, t_s: float) -> ProgramCommand:
        """Start the program at `t_s` [s] (the end of the cycle on which the approach settled);
        returns the first cycle's command."""
        self.reset()
        self._enter(0, float(t_s))
        return self._cmd

    def _enter(self, i: int, t_s: float) -> None:
        self._i = i
        self._t_seg = t_s
        if i < len(self._plan):
            seg = self._plan[i][0]
            self.transitions.append((t_s, seg))
            self._cmd = self._command_for(seg, 0.0)
        else:
            self._cmd = self._command_for(Segment.NONE, 0.0)

    def command(self) -> ProgramCommand:
        """What the next cycle runs."""
        return self._cmd

    def update(self, t_s: float, force_n: float) -> Segment:
        """Advance after a program cycle that ended at `t_s` [s] with measured normal force
        `force_n` [N]; returns the next cycle's segment (``NONE`` once done).

        In the relay, |F_n − F_d| above ``relay_band_fraction`` F_d ends it at once (the level
        is kept in :attr:`relay_stopped_level`); a non-finite force counts as outside the band.
        """
        if not self.started or self.done:
            return Segment.NONE
        seg, dur = self._plan[self._i]
        elapsed = t_s - self._t_seg
        if seg is Segment.RELAY:
            cfg = self.config
            band = cfg.relay_band_fraction * self.force_d_n
            err = abs(force_n - self.force_d_n) if math.isfinite(force_n) else math.inf
            self.peak_error_n = max(self.peak_error_n, err)
            self._level_peak = max(self._level_peak, err)
            if err > band:  # the swing left the band: no higher amplitude
                return self._end_relay(t_s, "band")
            if elapsed + self._EPS_S < dur:
                k = self.relay_level(elapsed)
                if k != self._level:
                    # the next level's swing, predicted from this one's: h + (A − h)·growth
                    h = cfg.relay_hysteresis_n
                    predicted = h + max(self._level_peak - h, 0.0) * cfg.relay_growth
                    if predicted > band:
                        return self._end_relay(t_s, "predicted")
                    self._level = k
                    self._level_peak = 0.0
                    self._cmd = self._command_for(seg, elapsed)
                return self._cmd.segment
        if elapsed + self._EPS_S >= dur:
            self._enter(self._i + 1, t_s)
        return self._cmd.segment

    def _end_relay(self, t_s: float, why: str) -> Segment:
        self.relay_stopped_level = self._level
        self.relay_stop = why
        self._enter(self._i + 1, t_s)
        return self._cmd.segment

    def summary(self) -> dict[str, Any]:
        """What the pass log's summary records of the program: whether it finished, where the
        relay stopped, its peak error, the segments' start times."""
        return {
            "program_done": self.done,
            "relay_stopped_level": self.relay_stopped_level,
            "relay_stop": self.relay_stop,
            "relay_peak_error_n": self.peak_error_n,
            "segment_starts_s": [[round(t, 6), s.label] for t, s in self.transitions],
        }
