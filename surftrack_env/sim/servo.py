"""The servo plant's TX90: the joint position servo integrated directly, without the engine.

On the as-printed cell PyBullet computes little that matters for the force: the contact is solved
outside it (:mod:`.compliant`) and the arm, held by its position servo, deviates from the servo's
first-order lag by micro-radians (docs/physics.md, "The servo plant"). :class:`ServoRobot` is the
same robot — the link's latency queues of :class:`~.robot.RobotLink`, the servo of
:class:`~.robot.RobotConfig` at the world's physics rate and the TX90's joint torque limits — with
the servo integrated by :func:`~surftrack_env.kernels.servo.servo_steps` instead of the engine's
constraint solver.

What the engine has and this plant does not (``CellConfig(plant="servo")`` is for the as-printed
cell only, where none of it acts on the force):

* engine contacts (the ideal cell's contact planes) and collisions;
* the arm's joint-space coupling under saturation: at the torque limit each joint is limited
  through its own inertia M_jj with the others held, and gravity's pull through g_j(q), both
  refreshed every :data:`DYNAMICS_REFRESH_CYCLES`; the engine solves the coupled motors
  iteratively. In tracking the motors never saturate (the largest torque of an exp1 episode is
  33 % of joint 2's limit), and :attr:`ServoRobot.saturated_steps` counts the joint-steps that do;
* the engine's own residual: its iterative solver leaves the arm 1–2.5 µrad off the ideal lag in
  tracking and sags ≈ 0.3 mrad in the first control period after a reset (a cold start, no warm
  impulses), recovered within 3 periods, before touchdown.

The contact force does not move the arm in either plant while the motors hold it (the motor
constraint absorbs it), so nothing of it enters here.
"""

from __future__ import annotations

import logging

import numpy as np

from ..kernels.servo import servo_steps
from ..kinematics import TX90Kinematics
from .robot import RobotConfig, RobotLink

log = logging.getLogger(__name__)

__all__ = ["DYNAMICS_REFRESH_CYCLES", "ServoRobot"]

#: control periods between refreshes of the joint inertias and gravity torques of the torque
#: limit (0.5 s: the arm moves < 1 mm at the feed; they enter only a saturated step)
DYNAMICS_REFRESH_CYCLES = 50


class ServoRobot(RobotLink):
    """The TX90's joints under the position servo, integrated without a physics engine.

    Args:
        config: servo and link settings (the same as the PyBullet plant's).
        kinematics: the TX90 model (joint torque limits, inertias, gravity torques).
        physics_dt_s: one physics step [s] (the world's 1/physics_hz).
        substeps: physics steps per control period.
        gravity_m_s2: gravity along −z of {B}.
    """

    def __init__(
        self,
        config: RobotConfig,
        kinematics: TX90Kinematics,
        physics_dt_s: float,
        substeps: int,
        gravity_m_s2: float = 9.81,
    ) -> None:
        self.config = config
        self.kin = kinematics
        self.physics_dt_s = float(physics_dt_s)
        self.substeps = int(substeps)
        self.gravity_m_s2 = float(gravity_m_s2)
        self.efforts = np.array(kinematics.effort_nm, dtype=float)
        self._tau_max = self.efforts * config.effort_scale
        self._q = np.zeros(6)
        self._v = np.zeros(6)
        self._target = np.zeros(6)
        #: the held target's setpoints over one period (servo_steps's input without interpolation)
        self._held = np.empty((0, 6))
        self._dv_max = np.zeros(6)
        self._a_free = np.zeros(6)
        self._since_refresh = 0
        #: joint-steps whose motor hit its torque limit since the reset
        self.saturated_steps = 0
        self._reset_link(self._q)

    def reset(self, q_rad: np.ndarray, seed: int | list[int] | None = None) -> None:
        """Put the arm at `q_rad` at rest, servo holding it, latency queues filled with it;
        `seed` draws the poll's jitter (``state_refresh_jitter_cycles``)."""
        self._q = np.array(q_rad, dtype=float)
        self._v = np.zeros(6)
        self._target = self._q.copy()
        self.saturated_steps = 0
        self._refresh_dynamics()
        self._reset_link(self._q, seed)

    def _refresh_dynamics(self) -> None:
        m_jj, g = self.kin.joint_inertia_and_gravity(self._q, self.gravity_m_s2)
        self._dv_max = self._tau_max * self.physics_dt_s / m_jj
        self._a_free = -g / m_jj
        self._since_refresh = 0

    def _apply_target(self, q: np.ndarray) -> None:
        self._target = q

    def true_q(self) -> np.ndarray:
        return self._q.copy()

    @property
    def true_v(self) -> np.ndarray:
        """Joint velocities now [rad/s] (simulator truth)."""
        return self._v.copy()

    def step_period(self) -> None:
        """Run one control period of the servo toward the target that reached it."""
        if self._since_refresh >= DYNAMICS_REFRESH_CYCLES:
            self._refresh_dynamics()
        self._since_refresh += 1
        c = self.config
        # a setpoint per physics step: the CS8's interpolator's (RobotLink.servo_targets), or the
        # target that reached the servo, held over the period
        targets = self.servo_targets(self.substeps, self.physics_dt_s)
        if targets is None:
            if self._held.shape[0] != self.substeps:
                self._held = np.empty((self.substeps, 6))
            targets = self._held
            targets[:] = self._target
        n = servo_steps(
            self._q,
            self._v,
            targets,
            self.physics_dt_s,
            c.position_gain,
            c.velocity_gain,
            self._dv_max,
            self._a_free,
        )
        if n:
            # expected in the approach's first periods (a command step demands more than the
            # motor gives); logged once an episode, counted always
            if not self.saturated_steps:
                log.debug("servo plant: a motor at its torque limit (%d joint-steps)", n)
            self.saturated_steps += n
