"""The simulated polishing cell: TX90 + workpiece + HEX-70 sensor + the paper's controller at 10 ms.

One control cycle (:meth:`PolishingCell.step_cycle`), in the order a real PC-side loop runs:

1. read the joint angles (``state_latency_cycles`` old) and the newest force sample that has
   arrived (``sensor_latency_cycles`` old);
2. run the controller (the same :class:`~surftrack_env.controller.PriorVelocityController` the real
   driver uses) → θ_d; send it through the robot link (``cmd_latency_cycles``);
3. run ``physics_hz / control_hz`` physics steps — ideal cell: with the contact planes re-posed at
   the ball's true position (PyBullet's contact); as-printed cell: with last cycle's contact force
   applied to the arm;
4. sample the joints and the true tool wrench (contact + tool weight, in the sensor frame) — the
   as-printed cell solves its compliant contact (sim/compliant.py) from the true joints here; the
   sensor model turns the wrench into the DAQ's reading.

``CellConfig.realism`` chooses the cell: ``"as_printed"`` (default; docs/physics.md) or ``"ideal"``
(:meth:`CellConfig.ideal`).

The physics and the sensor are the :class:`~.plant.Plant`'s; this module adds the controller, the
episode (:class:`~surftrack_env.episode.EpisodeSequencer`) and the per-cycle record
(:class:`CycleRecord`, one row of :data:`LOG_FIELDS`).

Episode phases (:class:`~surftrack_env.episode.Phase`): ``APPROACH`` (Δx = 0, the force loop brings
the ball from a small gap onto the part at the profile's contact start and settles there for
``settle_s``) → ``TRACK`` (Δx per cycle until x_d reaches the contact end) → ``RETRACT`` (straight
up at ``retract_speed_mm_s`` for ``retract_s``) → ``DONE``. A cycle is labelled with the phase after
its update (the sequencer's convention). Only ``TRACK`` samples outside the profile's trim windows
enter the statistics.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ..common.jsonio import to_jsonable
from ..controller import ControllerConfig, ControllerGains, PriorVelocityController
from ..episode import PHASES, ApproachTimeoutError, EpisodeSequencer, Phase
from ..episode_runner import EpisodeRunner
from ..guard import ForceGuard
from ..ident_pass import IdentProgram
from ..kernels import chain as _chain
from ..kinematics import TX90Kinematics
from ..pass_log import profile_record, sim_pass_columns, write_pass_log
from ..profiles import Profile
from .plant import _R_DOWN, PLANTS, REALISMS, SENSOR_HALF_HEIGHT_MM, CellConfig, Plant, ReachError
from .world import SimConfigError

log = logging.getLogger(__name__)

__all__ = [
    "LOG_FIELDS",
    "PHASES",
    "PLANTS",
    "REALISMS",
    "SENSOR_HALF_HEIGHT_MM",
    "CellConfig",
    "CycleLog",
    "CycleRecord",
    "Phase",
    "PolishingCell",
    "ReachError",
]


class CycleRecord(NamedTuple):
    """One control cycle of :class:`PolishingCell` (a row of :data:`LOG_FIELDS`, in that order).

    Immutable (a named tuple: made every 10 ms, so it is cheap to make).

    Attributes:
        t_s: time at the end of the cycle since the reset [s].
        phase: the cycle's phase (after its update; :mod:`surftrack_env.episode`).
        x_c_mm, x_d_mm, m_x_mm: contact point from FK, desired x, contact-point x [mm in {P}].
        phi_rad, dphi_rad: prior inclination at the contact and its correction [rad].
        force_meas_n: measured normal force the controller used [N].
        force_true_n: true normal contact force at the end of the cycle [N].
        eps, kp, ki, kd: the controller gains of the cycle.
        dforce_n: force error [N]; v_pid, v_pri, v_feed, v_control, v_x, v_z: the controller's
            velocity terms (see :class:`~surftrack_env.controller.PriorVelocityController`).
        n_contacts: number of contact points.
        contact_k_n_mm: the contact's normal stiffness [N/mm].
        guard_kp_factor: the force guard's factor on the tuner's K_p, K_i, K_d in this cycle
            (1: no cut, or no guard; :mod:`surftrack_env.guard`).
        force_d_n: the set-point F_d of the cycle [N].
        q_meas_1 … q_meas_6: the joint angles the controller read in the cycle (the link's
            delayed read, as a real cell's joint state) [rad].
        q_cmd_1 … q_cmd_6: the joint command sent in the cycle [rad].
    """

    t_s: float
    phase: Phase
    x_c_mm: float
    x_d_mm: float
    m_x_mm: float
    phi_rad: float
    dphi_rad: float
    force_meas_n: float
    force_true_n: float
    eps: float
    kp: float
    ki: float
    kd: float
    dforce_n: float
    v_pid: float
    v_pri: float
    v_feed: float
    v_control: float
    v_x: float
    v_z: float
    n_contacts: int
    contact_k_n_mm: float
    guard_kp_factor: float
    force_d_n: float
    q_meas_1: float
    q_meas_2: float
    q_meas_3: float
    q_meas_4: float
    q_meas_5: float
    q_meas_6: float
    q_cmd_1: float
    q_cmd_2: float
    q_cmd_3: float
    q_cmd_4: float
    q_cmd_5: float
    q_cmd_6: float

    def as_row(self) -> tuple[float, ...]:
        """The record as a plain tuple in :data:`LOG_FIELDS` order (the phase as its integer)."""
        return tuple(self)

    def __getitem__(self, key: Any) -> Any:  # type: ignore[override]
        """``record["force_meas_n"]``: the field by name (for callers of the former dict); an
        integer or a slice indexes the tuple."""
        if isinstance(key, str):
            if key not in LOG_FIELDS:
                raise KeyError(f"unknown cycle field {key!r}; fields: {', '.join(LOG_FIELDS)}")
            return getattr(self, key)
        return tuple.__getitem__(self, key)


#: Column names of the per-cycle log, in :class:`CycleRecord` order.
LOG_FIELDS: tuple[str, ...] = CycleRecord._fields


class CycleLog:
    """Per-cycle record of an episode, kept in preallocated numpy arrays (grown by doubling)."""

    def __init__(self, capacity: int = 16384) -> None:
        self._data = np.zeros((capacity, len(LOG_FIELDS)))
        self.n = 0

    def append(self, row: tuple[float, ...]) -> None:
        if self.n >= len(self._data):
            self._data = np.concatenate([self._data, np.zeros_like(self._data)])
        self._data[self.n] = row
        self.n += 1

    def last(self, name: str) -> float:
        """The newest value of column `name` (no copy of the log)."""
        if self.n == 0:
            raise IndexError("the log is empty")
        return float(self._data[self.n - 1, LOG_FIELDS.index(name)])

    def as_dict(self) -> dict[str, np.ndarray]:
        """Column name → array (copies). `phase` holds :class:`Phase` integers."""
        d = self._data[: self.n]
        return {name: d[:, i].copy() for i, name in enumerate(LOG_FIELDS)}


class PolishingCell(Plant):
    """The simulated cell running the paper's controller on one profile: the :class:`~.plant.Plant`
    plus the controller and the episode.

    Args:
        profile: the workpiece's CAD profile.
        config: cell configuration.
        gains: initial controller gains (ε, K_p, K_i, K_d).
        controller: ControllerConfig fields to override (F_d, Δx, state_feedback, …); Δt,
            the workpiece placement and R_d are the cell's (Δt = 1/control_hz, tool vertical).
        gui: open the PyBullet GUI.
        kinematics: a shared :class:`~surftrack_env.kinematics.TX90Kinematics` (built if None).
    """

    def __init__(
        self,
        profile: Profile,
        config: CellConfig | None = None,
        gains: ControllerGains | None = None,
        controller: dict[str, Any] | None = None,
        gui: bool = False,
        kinematics: TX90Kinematics | None = None,
    ) -> None:
        cfg = config or CellConfig()
        overrides = dict(controller or {})
        for owned in ("dt_s", "p_B_workpiece_m", "R_B_tool_desired"):
            if owned in overrides:
                raise SimConfigError(
                    f"controller option {owned!r} is set by the cell (control_hz, "
                    "p_B_workpiece_m, tool held vertical); set it on CellConfig instead"
                )
        self.controller_config = ControllerConfig(
            p_B_workpiece_m=np.array(cfg.p_B_workpiece_m),
            dt_s=cfg.dt_s,
            R_B_tool_desired=_R_DOWN,
            **overrides,
        )
        self._gains0 = gains or ControllerGains.paper_exp1()
        self.log = CycleLog()
        super().__init__(profile, cfg, gui=gui, kinematics=kinematics, controller=overrides)

    # ------------------------------------------------------------------ episode
    def reset(
        self,
        seed: int | None = None,
        gains: ControllerGains | None = None,
        *,
        base: ControllerGains | None = None,
        guard: ForceGuard | None = None,
        program: IdentProgram | None = None,
    ) -> None:
        """Rebuild the world deterministically and start a new run at the contact start.

        Args:
            seed: the run's seed (sensor noise, part).
            gains: the tuner's gains from the first track cycle on (default the cell's).
            base: the run's base gains, what the guarded approach's are made of
                (:func:`~surftrack_env.episode_runner.approach_gains`; default ``gains``).
            guard: the force guard under the tuner (``None``: none).
            program: the identification pass's program, run by the episode's runner in
                ``TRACK`` (``None``: the normal episode; :mod:`surftrack_env.sim.ident`).
        """
        cfg = self.config
        super().reset(seed)
        # tare with the tool free, as the real DAQ bias command before the approach
        w0 = self.true_wrench_S()[0]
        self.sensor.tare(w0)
        self._sensor_q = [self.sensor.sample(w0)] * (cfg.sensor_latency_cycles + 1)
        self._runner = EpisodeRunner(
            self.kin,
            self.profile,
            gains or self._gains0,
            self.controller_config,
            cfg.episode_config(self.controller_config.force_d_n, self.profile.contact_end_mm),
            self.q_start,
            x_start_mm=self.profile.contact_start_mm,
            base=base,
            guard=guard,
            program=program,
        )
        self.log = CycleLog()
        self.last_result = None
        self._last_record: CycleRecord | None = None
        self._q_cmd = self.q_start.copy()
        self._stale_is_command = cfg.robot.stale_read == "commanded"

    # ------------------------------------------------------------------ the narrow interface
    @property
    def controller(self) -> PriorVelocityController:
        """The paper's controller of the episode (built at :meth:`reset`)."""
        return self._runner.controller

    @property
    def episode(self) -> EpisodeSequencer:
        """The episode's sequencer (built at :meth:`reset`)."""
        return self._runner.sequencer

    @property
    def phase(self) -> Phase:
        """The episode's current phase."""
        return self._runner.phase

    @property
    def done(self) -> bool:
        """The episode has finished (retract completed)."""
        return self._runner.sequencer.done

    @property
    def gains(self) -> ControllerGains:
        """The controller gains in use (the approach's in ``APPROACH``; in ``TRACK`` the tuner's
        × the guard's factor)."""
        return self.controller.gains

    @property
    def runner(self) -> EpisodeRunner:
        """The episode's runner (built at :meth:`reset`): the guard's factor and trips."""
        return self._runner

    def set_gains(self, gains: ControllerGains) -> None:
        """The tuner's ε, K_p, K_i, K_d from the next track cycle on (the approach runs its
        own gains; the guard's factor multiplies these)."""
        self._runner.set_gains(gains)

    @property
    def x_d_mm(self) -> float:
        """The controller's desired x now [mm in {P}]."""
        return self.controller.x_d_mm

    @property
    def dx_mm(self) -> float:
        """The feed per cycle now [mm] (0 outside ``TRACK``)."""
        return self.controller.dx_mm

    @property
    def q_cmd_rad(self) -> np.ndarray:
        """The joint command sent last [rad] (the start pose after :meth:`reset`)."""
        return self._q_cmd.copy()

    @property
    def last_record(self) -> CycleRecord:
        """The newest cycle's record.

        Raises:
            RuntimeError: no cycle has run since the reset.
        """
        if self._last_record is None:
            raise RuntimeError("no cycle has run yet: call step_cycle() after reset()")
        return self._last_record

    @property
    def next_force_S_n(self) -> np.ndarray:
        """The force sample the next cycle reads, in {S} [N] (the sensor model's output that
        has arrived; a copy) — what a driver's force limit would check at that cycle's start."""
        return np.array(self._sensor_q[0], dtype=float)

    @property
    def n_cycles(self) -> int:
        """Cycles logged since the reset."""
        return self.log.n

    def log_columns(self) -> dict[str, np.ndarray]:
        """The episode's log so far: :data:`LOG_FIELDS` name → array (copies)."""
        return self.log.as_dict()

    def pass_log_meta(self) -> dict[str, Any]:
        """What a pass log's header records of this cell's run (as the driver's header): the
        profile, the controller's set-point and feed, the cell's configuration."""
        prof = self.profile
        cc = self.controller_config
        return {
            "profile": profile_record(prof),
            "config": {"force_d_n": cc.force_d_n, "dx_mm": cc.dx_mm, "dt_s": cc.dt_s},
            "cell": to_jsonable(self.config),
        }

    def write_pass_log(
        self, path: str | os.PathLike[str], meta: dict[str, Any] | None = None
    ) -> Path:
        """Write the episode's log so far as a pass log (:mod:`surftrack_env.pass_log`, source
        ``"sim"``; atomically), with :meth:`pass_log_meta` and ``meta`` in its header; returns
        the path."""
        return write_pass_log(
            path,
            sim_pass_columns(self.log_columns()),
            "sim",
            {**self.pass_log_meta(), **(meta or {})},
            {
                "done": bool(self.done),
                "cycles": self.n_cycles,
                "guard_interventions": self.runner.guard_interventions,
            },
        )

    def measured_tool_position_B_m(self) -> np.ndarray:
        """Ball-centre position in {B} [m] from FK of the measured (delayed) joint angles, as a
        real cell knows it."""
        return _chain.frame_pose(self.robot.read_q(), self._tool_chain)[0]

    def render_rgb(self) -> np.ndarray:
        """An RGB image of the cell looking at the tool (see :meth:`~.world.World.render_rgb`)."""
        return self.render_rgb_at(self.measured_tool_position_B_m())

    # ------------------------------------------------------------------ one cycle
    def step_cycle(self) -> CycleRecord:
        """Run one control cycle; returns the cycle's record (also appended to :attr:`log`)."""
        if self._runner.sequencer.done:
            raise RuntimeError("episode finished: call reset()")
        robot = self.robot
        q_meas = robot.read_q()
        if not robot.read_fresh and self._stale_is_command:  # a polled read, used once
            q_meas = self._q_cmd
        runner = self._runner
        q_prev = self.controller.q_cmd_rad if self.last_result is None else self._q_cmd
        q_cmd, res = runner.command(q_meas, self._sensor_q[0], q_prev)
        g = self.controller.gains  # the gains this cycle ran with (update() may change them)
        factor = runner.guard_factor
        if res is None:  # the retract: the log repeats the last controller step's values
            res = self.last_result
        else:
            self.last_result = res
        self._q_cmd = q_cmd
        wrench, fn_true, n_c = self.advance(q_cmd)
        sample = self.sensor.sample(wrench)
        self._sensor_q.append(sample)
        self._sensor_q.pop(0)
        self.t_s += self._dt_s
        try:
            phase = runner.update(self.t_s, res.force_n_n, res.x_d_mm)
        except ApproachTimeoutError as exc:
            raise SimConfigError(
                f"{exc} at the contact start of {self.profile.name!r}; check approach_gap_mm"
            ) from exc
        row = (
            self.t_s,
            phase,
            res.x_c_mm,
            res.x_d_mm,
            res.m_x_mm,
            res.phi_rad,
            res.dphi_rad,
            res.force_n_n,
            fn_true,
            g.eps,
            g.kp,
            g.ki,
            g.kd,
            res.dforce_n,
            res.v_pid,
            res.v_pri,
            res.v_feed,
            res.v_control,
            res.v_x,
            res.v_z,
            n_c,
            self.contact_stiffness_n_mm,
            factor,
            self.controller.force_d_n,
            *q_meas.tolist(),
            *q_cmd.tolist(),
        )
        self.log.append(row)
        rec = self._last_record = CycleRecord(*row)
        return rec

    def run(self, max_cycles: int | None = None) -> dict[str, np.ndarray]:
        """Run the episode to the end (or `max_cycles`); returns the log columns."""
        n = 0
        while not self.done and (max_cycles is None or n < max_cycles):
            self.step_cycle()
            n += 1
        return self.log.as_dict()
