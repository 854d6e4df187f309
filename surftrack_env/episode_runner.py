"""The per-phase command of one episode, defined once: the simulated cell and the real driver
both call it (as gym-pybullet-drones' env and examples call the same control function).

:class:`EpisodeRunner` builds the paper's controller, resets it at the start pose with the feed
off (Δx = 0 on the approach), owns the :class:`~surftrack_env.episode.EpisodeSequencer`, and per
cycle gives the phase's joint command:

* ``APPROACH`` and ``TRACK``: the controller's step (eqs. 3–28) on the measured joints and force;
* ``RETRACT``: straight up at ``retract_speed_mm_s`` from the previous command (eq. (27)'s
  damped least squares on the twist);
* ``DONE``: none.

:meth:`EpisodeRunner.update` advances the sequencer with the cycle's measurements and switches
the feed on at the first ``TRACK`` cycle. What differs between the cell and the driver stays
theirs: the plant or the links, the gain source, a dry run's re-anchoring, the logs.

Pure (no simulator, no I/O). Units: joints [rad], force in the sensor frame {S} [N], x [mm] in
{P}, time [s].
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .controller import ControllerConfig, ControllerGains, CycleResult, PriorVelocityController
from .episode import EpisodeConfig, EpisodeSequencer, Phase

__all__ = ["EpisodeRunner"]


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

    Attributes:
        controller: the :class:`~surftrack_env.controller.PriorVelocityController`.
        sequencer: the :class:`~surftrack_env.episode.EpisodeSequencer`.
        feed_mm: the feed per cycle in ``TRACK`` [mm].
    """

    __slots__ = ("_dt_s", "_kin", "_twist_up", "controller", "feed_mm", "sequencer")

    def __init__(
        self,
        kinematics: Any,
        profile: Any,
        gains: ControllerGains,
        controller_config: ControllerConfig,
        episode_config: EpisodeConfig,
        q0_rad: np.ndarray,
        x_start_mm: float,
    ) -> None:
        self._kin = kinematics
        self._dt_s = controller_config.dt_s
        ctrl = PriorVelocityController(kinematics, profile, gains, controller_config)
        ctrl.reset(q0_rad, x_start_mm=x_start_mm)
        ctrl.dx_mm = 0.0  # the approach: the feed is off until the sequencer says track
        self.controller = ctrl
        self.feed_mm = controller_config.dx_mm
        self.sequencer = EpisodeSequencer(episode_config)
        v_up_m_s = episode_config.retract_speed_mm_s * 1e-3
        self._twist_up = np.array([0.0, 0.0, v_up_m_s, 0.0, 0.0, 0.0])

    @property
    def phase(self) -> Phase:
        """The episode's phase (the label of the last updated cycle)."""
        return self.sequencer.phase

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
        if phase is Phase.APPROACH or phase is Phase.TRACK:
            res = self.controller.step(q_meas_rad, force_S_n)
            return res.q_cmd_rad, res
        if phase is Phase.RETRACT:
            return self.retract_command(q_prev_rad), None
        return None, None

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
        `force_n` [N] and x_d `x_d_mm` [mm]; the feed on at the first ``TRACK`` cycle. Returns the
        cycle's label.

        Raises:
            ApproachTimeoutError: no touchdown within the approach timeout.
        """
        was = self.sequencer.phase
        phase = self.sequencer.update(t_s, force_n, x_d_mm)
        if was is Phase.APPROACH and phase is Phase.TRACK:
            self.controller.dx_mm = self.feed_mm
        return phase
