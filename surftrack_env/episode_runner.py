"""The per-phase command of one episode, defined once: the simulated cell and the real driver
both call it (as gym-pybullet-drones' env and examples call the same control function).

:class:`EpisodeRunner` builds the paper's controller, resets it at the start pose with the feed
off (Δx = 0 on the approach), owns the :class:`~surftrack_env.episode.EpisodeSequencer`, and per
cycle gives the phase's joint command:

* ``APPROACH``: the controller's step on the guarded approach's gains (:func:`approach_gains`:
  a P loop at K_p × ``EpisodeRules.approach_kp_scale`` of the run's base gains, ε = 0, no
  integral), the same in the simulator and on the robot, whatever the tuner;
* ``TRACK``: the controller's step (eqs. 3–28) on the measured joints and force with the
  tuner's gains (:meth:`EpisodeRunner.set_gains`), times the force guard's factor when the run
  has a :class:`~surftrack_env.guard.ForceGuard` (updated once per track cycle on the previous
  cycle's measured F_n);
* ``RETRACT``: straight up at ``retract_speed_mm_s`` from the previous command (eq. (27)'s
  damped least squares on the twist);
* ``DONE``: none.

With an identification program (:class:`~surftrack_env.ident_pass.IdentProgram`, the
identification pass) ``TRACK`` is the program's: each cycle the runner applies the program's
command — its segment's F_d, the feed (off but in its ``track`` segment), the relay
(:meth:`~surftrack_env.controller.PriorVelocityController.set_relay`) and its gains (the
approach's P loop in every standstill segment, the tuner's × the guard's factor in its ``track``
segment, the guard updated there only) — and after the cycle advances the program; when it
ends, the runner asks the sequencer to retract (:meth:`~surftrack_env.episode.EpisodeSequencer.
retract`). Without one (``program=None``) every line below is the normal episode, unchanged.

:meth:`EpisodeRunner.update` advances the sequencer with the cycle's measurements and switches
the feed on at the first ``TRACK`` cycle; there the tuner's gains take over from the
approach's and the integral of the approach is cleared. What differs between the cell and the driver stays
theirs: the plant or the links, the gain source, a dry run's re-anchoring, the logs.

Pure (no simulator, no I/O). Units: joints [rad], force in the sensor frame {S} [N], x [mm] in
{P}, time [s].
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from .controller import ControllerConfig, ControllerGains, CycleResult, PriorVelocityController
from .episode import EpisodeConfig, EpisodeRules, EpisodeSequencer, Phase
from .guard import ForceGuard
from .ident_pass import IdentProgram, Segment

__all__ = ["EpisodeRunner", "approach_gains"]


def approach_gains(rules: EpisodeRules, base: ControllerGains) -> ControllerGains:
    """The guarded approach's gains on the run's base gains ``base``: K_p and K_d × the rules'
    ``approach_kp_scale``, K_i = 0, ε = 0 (a P loop: the plant integrates, so it settles at F_d
    without an integral, and nothing winds up in free space)."""
    s = rules.approach_kp_scale
    return ControllerGains(eps=0.0, kp=base.kp * s, ki=0.0, kd=base.kd * s)


class EpisodeRunner:
    """The controller and the sequencer of one episode, and the command of each phase.

    Args:
        kinematics: the TX90's kinematics (``TX90Kinematics`` or alike: ``joint_increment``).
        profile: the CAD profile.
        gains: the controller's gains at the start.
        controller_config: the controller's configuration; its ``dx_mm`` is the feed in
            ``TRACK``.
        episode_config: the sequencer's rules (and the retract's speed).
        q0_rad: the start pose's joints [rad]; the controller is reset there.
        x_start_mm: x_d at the start [mm in {P}].
        base: the run's base gains, what the approach's are made of (:func:`approach_gains`);
            ``None``: ``gains``.
        guard: the force guard under the tuner (``None``: none).
        program: the identification pass's program (``None``: the normal episode).

    Attributes:
        controller: the :class:`~surftrack_env.controller.PriorVelocityController`.
        sequencer: the :class:`~surftrack_env.episode.EpisodeSequencer`.
        feed_mm: the feed per cycle in ``TRACK`` [mm].
        guard: the :class:`~surftrack_env.guard.ForceGuard` or ``None``.
        approach: the approach's gains.
        program: the :class:`~surftrack_env.ident_pass.IdentProgram` or ``None``.
    """

    __slots__ = (
        "_dt_s",
        "_factor",
        "_fn_prev",
        "_kin",
        "_relay_out",
        "_segment",
        "_track_gains",
        "_twist_up",
        "approach",
        "controller",
        "feed_mm",
        "guard",
        "program",
        "sequencer",
    )

    def __init__(
        self,
        kinematics: Any,
        profile: Any,
        gains: ControllerGains,
        controller_config: ControllerConfig,
        episode_config: EpisodeConfig,
        q0_rad: np.ndarray,
        x_start_mm: float,
        *,
        base: ControllerGains | None = None,
        guard: ForceGuard | None = None,
        program: IdentProgram | None = None,
    ) -> None:
        if program is not None and not isinstance(program, IdentProgram):
            raise TypeError(f"program must be an IdentProgram or None, got {program!r}")
        self._kin = kinematics
        self._dt_s = controller_config.dt_s
        self._track_gains = gains
        self.approach = approach_gains(episode_config, gains if base is None else base)
        self.guard = guard
        if guard is not None:
            guard.reset()
        self._factor = 1.0
        self._fn_prev = 0.0
        ctrl = PriorVelocityController(kinematics, profile, self.approach, controller_config)
        ctrl.reset(q0_rad, x_start_mm=x_start_mm)
        ctrl.dx_mm = 0.0  # the approach: the feed is off until the sequencer says track
        self.controller = ctrl
        self.feed_mm = controller_config.dx_mm
        self.sequencer = EpisodeSequencer(episode_config)
        self.program = program
        if program is not None:
            program.reset()
        self._segment = Segment.NONE
        self._relay_out = 0.0
        v_up_m_s = episode_config.retract_speed_mm_s * 1e-3
        self._twist_up = np.array([0.0, 0.0, v_up_m_s, 0.0, 0.0, 0.0])

    @property
    def phase(self) -> Phase:
        """The episode's phase (the label of the last updated cycle)."""
        return self.sequencer.phase

    @property
    def gains(self) -> ControllerGains:
        """The tuner's gains (what :meth:`set_gains` set; the controller runs the approach's in
        ``APPROACH`` and these × the guard's factor in ``TRACK``)."""
        return self._track_gains

    @property
    def guard_factor(self) -> float:
        """The guard's factor on the tuner's K_p, K_i, K_d in the last command (1: none)."""
        return self._factor

    @property
    def segment(self) -> Segment:
        """The identification segment the last command ran in (``NONE`` outside a program,
        in the approach and the retract)."""
        return self._segment

    @property
    def relay_output_mm_s(self) -> float:
        """The relay's signed output v_pid = ±u of the last command [mm/s, + into the part];
        0 where the relay was off."""
        return self._relay_out

    @property
    def guard_interventions(self) -> int:
        """The guard's trips this run (0 without a guard)."""
        return 0 if self.guard is None else self.guard.interventions

    def set_gains(self, gains: ControllerGains) -> None:
        """The tuner's gains from the next track cycle on (kept during the approach, which runs
        its own), times the guard's factor."""
        self._track_gains = gains
        if self.sequencer.phase is not Phase.APPROACH and (
            self.program is None or self._segment is Segment.TRACK
        ):
            self._apply()

    def _apply(self) -> None:
        g = self._track_gains
        f = self._factor
        if f != 1.0:
            g = dataclasses.replace(g, kp=g.kp * f, ki=g.ki * f, kd=g.kd * f)
        self.controller.set_gains(g)

    def command(
        self, q_meas_rad: np.ndarray, force_S_n: np.ndarray, q_prev_rad: np.ndarray
    ) -> tuple[np.ndarray | None, CycleResult | None]:
        """This cycle's joint command in the current phase.

        Args:
            q_meas_rad: the measured joints [rad].
            force_S_n: the measured force (or wrench) in {S} [N].
            q_prev_rad: the previous command [rad] (the retract's base).

        Returns:
            ``(q_cmd_rad, result)``: the controller's command and its :class:`CycleResult` in
            ``APPROACH``/``TRACK``; the retract's command and ``None`` in ``RETRACT``;
            ``(None, None)`` once ``DONE``.
        """
        phase = self.sequencer.phase
        if phase is Phase.TRACK and self.program is not None:
            return self._program_command(self.program, q_meas_rad, force_S_n)
        if phase is Phase.TRACK:
            guard = self.guard
            if guard is not None:
                f = guard.update(self._fn_prev)
                if f != self._factor:
                    self._factor = f
                    self._apply()
            res = self.controller.step(q_meas_rad, force_S_n)
            self._fn_prev = res.force_n_n
            return res.q_cmd_rad, res
        if phase is Phase.APPROACH:
            res = self.controller.step(q_meas_rad, force_S_n)
            self._fn_prev = res.force_n_n
            return res.q_cmd_rad, res
        if phase is Phase.RETRACT:
            self._segment = Segment.NONE
            self._relay_out = 0.0
            return self.retract_command(q_prev_rad), None
        return None, None

    def _program_command(
        self, program: IdentProgram, q_meas_rad: np.ndarray, force_S_n: np.ndarray
    ) -> tuple[np.ndarray, CycleResult]:
        """A ``TRACK`` cycle of the identification program: its command applied, then the
        controller's step."""
        pc = program.command()
        ctrl = self.controller
        seg = pc.segment
        if seg is not self._segment:  # a new segment: its set-point, feed and gains
            if seg is Segment.TRACK:
                ctrl.relay_off()
                ctrl.clear_integral()
                self._apply()
            elif self._segment is Segment.TRACK or self._segment is Segment.NONE:
                ctrl.set_gains(self.approach)
            ctrl.force_d_n = pc.force_d_n
            ctrl.dx_mm = self.feed_mm if pc.feed_on else 0.0
            if pc.relay_mm_s <= 0.0:
                ctrl.relay_off()
            self._segment = seg
        if pc.relay_mm_s > 0.0:
            relay = ctrl.relay
            if relay is None or relay != (pc.relay_mm_s, pc.hysteresis_n):
                ctrl.set_relay(pc.relay_mm_s, pc.hysteresis_n)
        if seg is Segment.TRACK and self.guard is not None:
            f = self.guard.update(self._fn_prev)
            if f != self._factor:
                self._factor = f
                self._apply()
        res = ctrl.step(q_meas_rad, force_S_n)
        self._fn_prev = res.force_n_n
        self._relay_out = res.v_pid if pc.relay_mm_s > 0.0 else 0.0
        return res.q_cmd_rad, res

    def retract_command(self, q_base_rad: np.ndarray) -> np.ndarray:
        """One cycle of the lift-off from `q_base_rad` [rad]: straight up at the retract speed."""
        return q_base_rad + self._kin.joint_increment(q_base_rad, self._twist_up, self._dt_s)

    def reanchor(self, q_meas_rad: np.ndarray) -> None:
        """Reset the controller at the measured joints, x_d kept, the feed as the phase has it
        (a dry run, whose arm does not move)."""
        ctrl = self.controller
        ctrl.reset(q_meas_rad, x_start_mm=ctrl.x_d_mm)
        if self.sequencer.phase is Phase.APPROACH:
            ctrl.dx_mm = 0.0

    def update(self, t_s: float, force_n: float, x_d_mm: float) -> Phase:
        """The sequencer's update for the cycle that ended at `t_s` [s] with measured normal force
        `force_n` [N] and x_d `x_d_mm` [mm]; at the first ``TRACK`` cycle the feed on, the
        approach's integral cleared and the tuner's gains set. Returns the cycle's label.

        Raises:
            ApproachTimeoutError: no touchdown within the approach timeout.
        """
        was = self.sequencer.phase
        phase = self.sequencer.update(t_s, force_n, x_d_mm)
        program = self.program
        if was is Phase.APPROACH and phase is Phase.TRACK:
            if program is not None:  # the program's first segment from the next cycle on
                program.begin(t_s)
                return phase
            ctrl = self.controller
            ctrl.dx_mm = self.feed_mm
            ctrl.clear_integral()
            self._apply()
        elif program is not None and was is Phase.TRACK and phase is Phase.TRACK:
            program.update(t_s, force_n)
            if program.done:
                phase = self.sequencer.retract(t_s)
        return phase
