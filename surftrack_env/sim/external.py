"""The simulated cell driven from outside: the :class:`~.plant.Plant` (physics + sensor, no
controller), for a virtual cell that serves the robot and sensor protocols to a real driver.

:class:`ExternallyDrivenCell` is the plant that :class:`~.cell.PolishingCell` also builds on (world,
:class:`~.robot.SimRobot`, :class:`~.workpiece.Workpiece`,
:class:`~surftrack_env.sensor.ForceSensorModel`, the start pose and the true-wrench computation),
stepped by :meth:`ExternallyDrivenCell.step_physics`: apply a joint target, run one control period
of physics (:meth:`~.plant.Plant.advance`), and return the joints and the sensor model's reading of
the true wrench. These are steps 2–4 of ``PolishingCell.step_cycle`` in the same order, so the same
target sequence gives the same physics.

Differences from ``PolishingCell`` (all on purpose):

* No controller runs here and no phases are tracked: whoever sends the targets owns them.
* The sensor model is **not tared** at :meth:`reset`: biasing is the client's job (the DAQ's
  bias command with the tool free), as on the real cell. Until then the reading includes the
  tool's weight and the sensor's offset.
* Latency: :meth:`step_physics` applies its target through the robot's command queue of
  ``robot.cmd_latency_cycles`` periods (0 = at once). A real-time caller that takes the target
  received during one period and applies it at the next period boundary already adds one period;
  see :mod:`surftrack_env.devices.virtual_cell` for how it matches the cell's latencies.

Units: SI at this interface (joints rad, wrench N and N·m in the sensor frame {S}), like
:class:`~.robot.SimRobot`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np

from ..sensor import ForceSensorModel
from .plant import Plant

log = logging.getLogger(__name__)

__all__ = ["ExternallyDrivenCell", "PhysicsSample"]


@dataclass(frozen=True, slots=True)
class PhysicsSample:
    """The cell's state at the end of one control period.

    Attributes:
        t_s: simulated time since :meth:`ExternallyDrivenCell.reset` [s].
        q_rad: (6,) true joint angles [rad].
        wrench_meas_S: (6,) the sensor model's output (Fx, Fy, Fz [N], Tx, Ty, Tz [N·m]) in {S}.
        wrench_true_S: (6,) the true wrench on the tool in {S} (contact + tool weight).
        force_true_n: true normal contact force summed over the contacts [N].
        n_contacts: number of contact points.
        sensor_status: the model's status word (0 OK, ``STATUS_SATURATED`` on saturation).
    """

    t_s: float
    q_rad: np.ndarray
    wrench_meas_S: np.ndarray
    wrench_true_S: np.ndarray
    force_true_n: float
    n_contacts: int
    sensor_status: int


class ExternallyDrivenCell(Plant):
    """The simulated cell's physics, stepped one control period at a time with external targets.

    Constructed as the :class:`~.plant.Plant` (the same :class:`~.plant.CellConfig` as the
    simulator's); of its ``controller`` options (the external controller's), only
    ``ball_radius_mm`` and ``force_d_n`` matter here.
    """

    #: the joint target applied last (None until the first :meth:`reset`)
    _target: np.ndarray | None = None

    def reset(self, seed: int | None = None) -> None:
        """Rebuild the world, put the arm at :attr:`q_start` at rest and draw a new sensor offset.

        The sensor model is left untared (see the module docstring).
        """
        super().reset(seed=seed)
        self._target = self.q_start.copy()

    @property
    def target_rad(self) -> np.ndarray:
        """The joint target applied last [rad] (the start pose after :meth:`reset`)."""
        if self._target is None:
            raise RuntimeError("call reset() first")
        return self._target.copy()

    def step_physics(self, q_target_rad: np.ndarray | None = None) -> PhysicsSample:
        """One control period: send the target (``None`` = keep the last one), re-pose the contact
        planes at the ball's true position, run ``config.substeps`` physics steps, then sample the
        joints and the sensor.

        Args:
            q_target_rad: (6,) joint target [rad] for the servo, or ``None``.
        """
        if self._target is None:
            raise RuntimeError("call reset() before step_physics()")
        cfg = self.config
        if q_target_rad is not None:
            q = np.asarray(q_target_rad, dtype=float)
            if q.shape != (6,) or not np.all(np.isfinite(q)):
                raise ValueError(f"q_target_rad must be 6 finite joint angles [rad], got {q}")
            self._target = q.copy()
        wrench, fn_true, n_c = self.advance(self._target)
        meas = self.sensor.sample(wrench)
        self.t_s += cfg.dt_s
        return PhysicsSample(
            t_s=self.t_s,
            q_rad=self.q_true_rad,
            wrench_meas_S=np.array(meas, dtype=float),
            wrench_true_S=wrench,
            force_true_n=float(fn_true),
            n_contacts=int(n_c),
            sensor_status=int(self.sensor.status),
        )

    def set_sensor_filter(self, cutoff_hz: float | None) -> None:
        """Change the sensor model's low-pass cut-off [Hz] (``None`` = no filter), as the DAQ's
        filter command does. Cut-offs at or above half the output rate cannot be represented at
        that rate and are served unfiltered. The model restarts (new offset, filter settled at
        the next sample): change the filter before biasing, as a client does.
        """
        rate = self.config.sensor.rate_hz
        if cutoff_hz is not None and cutoff_hz >= rate / 2:
            log.info(
                "sensor filter %.1f Hz is at or above the %.0f Hz output's Nyquist limit: "
                "served unfiltered",
                cutoff_hz,
                rate,
            )
            cutoff_hz = None
        if cutoff_hz == self.sensor.config.filter_cutoff_hz:
            return
        cfg = replace(self.sensor.config, filter_cutoff_hz=cutoff_hz)
        self.sensor = ForceSensorModel(cfg, rng=self._sensor_rng)
