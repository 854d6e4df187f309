"""The real-robot control loop: the paper's 10 ms cycle on a force sensor and a robot link.

:class:`Driver` runs the **same** :class:`~surftrack_env.controller.PriorVelocityController` as the
simulator, with ``state_feedback="commanded"`` (θ_c = the previous command, so the loop does not
depend on the robot link's measurement latency; see controller.py), on a
:class:`~.sensor_client.NetFTClient` and a :class:`~.robot_client.RobotLink`, through the same
:class:`~surftrack_env.episode.EpisodeSequencer` as the simulated cell.

The rooms of the driver's run:

* :mod:`.config` — :class:`~.config.DriveConfig` (what is run), the link budget;
* this module — :class:`Driver`: connect, check the start pose, the tick loop, stop and close;
* :mod:`.stages` — one cycle's stages (inputs → requests to end → command → send → phase and
  tuner) on one run's state;
* :mod:`.log` — the per-cycle :class:`~.log.DriveLog` and :func:`~.log.read_drive_log`;
* :mod:`.timing` — the :class:`~.timing.TimingReport`.

Sequence (:meth:`Driver.run`)
-----------------------------
1. Sensor: open, speed ``sensor_period_ms`` (10 ms) and filter code ``sensor_filter_code`` (4 =
   15 Hz), wait for the filter to settle, **bias with the tool free**, start streaming, check that
   the biased reading is near zero.
2. Robot: connect (state + motion), read the joint state, check the controller status allows
   motion (not in a dry run).
3. Start pose: the tool ball centre must be within ``start_tolerance_x_mm`` of the profile's
   contact start, above the CAD surface by 0..``max_start_gap_mm``, the tool vertical within
   ``tool_vertical_tol_rad``, and inside the workspace box. The controller is reset there
   (x_d(0) = the measured x: no lateral jump).
4. Loop, one cycle per ``dt_s`` (see "Cycle" below), through the episode's phases
   (:mod:`surftrack_env.episode`, rules from :meth:`~.config.DriveConfig.episode_config`):
   **approach** (Δx = 0 until the normal force has been within ±``settle_band_fraction`` of
   F_d for ``settle_s`` after touchdown, F_n > ``touchdown_fraction`` F_d; at the latest
   ``settle_timeout_s`` after touchdown; no touchdown within ``approach_timeout_s`` is a stop) →
   **track** (Δx per cycle until x_d reaches the contact end) → **retract** (straight up at
   ``retract_speed_mm_s`` for ``retract_s``) → done. Each cycle is logged with the phase *after*
   its update, as the simulated cell logs it: the cycle on which the feed starts is the first
   ``track`` row, the one on which x_d reaches the contact end the first ``retract`` row, the
   last row of a completed run ``done``.
5. Stop: JOINT_TRAJ_PT sequence −4 where the link is up (never in a dry run), stop streaming,
   close both links; the timing report and a summary end the log.

Cycle
-----
Sleep until the tick (``time.perf_counter`` deadlines; ``time.sleep`` until ``spin_s`` before it,
then a GIL-releasing spin), then the stages of :mod:`.stages`: newest force record (non-blocking
drain; if none is newer than the last one used, wait at most ``sensor_grace_s`` for it — two
free-running 100 Hz clocks would otherwise flip between fresh and repeated samples on jitter; a
grace longer than the compute time makes the sensor-to-command delay independent of the clocks'
phase) → newest joint state (never waits while fresh) → safety checks on the inputs → requests
to end (force limit, stop request, time limit: retract) → gains (schedule lookup at x_d) →
controller step (or the retract increment) → safety checks on the command → the previous
point's reply collected and checked, then JOINT_TRAJ_PT with ``duration = dt_s`` sent (its
reply is collected by the next cycle: the round trip overlaps the sleep) → the sequencer's
update and tuner decision (after the send, in the cycle's slack) → log row, flushed. A cycle that ends after the next tick runs the
next one at once; more than a whole period late drops the missed ticks (counted). More than
``max_overrun_fraction`` (50 %) of the last ``overrun_window`` (100) cycles overrun stops the run.
Every computation of a cycle runs once before the loop (:meth:`CycleStages._warm_up`): the first
call of a compiled kernel costs 40–130 ms.

Link timing (docs/driver.md, "Link-timing policy"): one budget, :data:`LINK_BUDGET_CYCLES` (5)
cycles = 50 ms. A JOINT_TRAJ_PT reply may take up to ``reply_timeout_s`` (default the budget)
from its send; meanwhile nothing else is sent (one point in flight at most), so the arm
finishes that 10 ms point and holds. The late cycle's missed ticks are dropped (no burst) and the next cycle reads fresh
inputs. No reply within the budget closes the link (the controller stops the arm on a lost
socket). A joint state older than ``SafetyLimits.max_state_age_s`` (70 ms: one 20 ms stream period
plus the budget) or no new force record for ``sensor_stale_cycles`` (5) stops the run before a
point is built on it; more than 50 of 100 cycles late stops it too (a stall makes the few
cycles after it late as well: that burst is absorbed, the arm holding at its last point).

Real time: the per-cycle timing samples, the tuner's force window and the track samples are
preallocated arrays and, once set-up is done, the heap is frozen for the garbage collector
(:func:`~.realtime.freeze_gc`), so no full collection pauses the loop.

Dry run (``dry_run=True``): everything above except that no motion command is sent (not even the
stop): the links are only read. As the arm does not move, the controller is re-anchored at the
measured joints every cycle (the logged θ_d is the command it would send from the current pose),
the tracking check is off, the approach never times out, and the run ends after
``max_duration_s`` (default 5 s) as completed.

Identification pass (``identify=IdentPassConfig(...)``, ``surftrack-drive --identify``): the
same sequence, safety monitor, limits and watchdogs; in ``TRACK`` the runner runs the pass's
program (:mod:`surftrack_env.ident_pass`: standstill at the contact start, F_d steps, the relay,
a short tracking stretch) and retracts when it ends; the time limit is the pass's bound (≤ 60 s);
the log adds the ``segment`` and ``relay_mm_s`` columns and the header the pass's configuration.

Units: controller quantities mm, mm/s, N, s, rad (docs/conventions.md); timing columns ms.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..controller import ControllerConfig, PriorVelocityController
from ..episode import PHASES
from ..pass_log import IDENT_COLUMNS, PASS_LOG_SCHEMA, profile_record
from ..profiles import Profile
from ..setpoint import force_stop_n
from .config import DEFAULT_P_B_WORKPIECE_M, LINK_BUDGET_CYCLES, R_B_TOOL_DOWN, DriveConfig
from .errors import DriverConfigError, DriverError, RobotTimeout, SensorTimeout
from .gains import GainSource
from .log import LOG_COLUMNS, DriveLog, read_drive_log
from .realtime import TimingRecorder, freeze_gc, sleep_until
from .robot_client import RobotLink
from .safety import (
    CycleFlag,
    SafetyLimits,
    SafetyMonitor,
    SafetyViolation,
    StopReason,
    WorkspaceBox,
)
from .sensor_client import NetFTClient
from .stages import CycleStages, CycleStopped, RunStop, stop_reason_for
from .timing import TIMING_COLUMNS, TIMING_NAMES, TimingReport

__all__ = [
    "DEFAULT_P_B_WORKPIECE_M",
    "LINK_BUDGET_CYCLES",
    "LOG_COLUMNS",
    "PHASES",
    "DriveConfig",
    "DriveLog",
    "DriveResult",
    "Driver",
    "TimingReport",
    "read_drive_log",
    "sleep_until",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DriveResult:
    """The outcome of :meth:`Driver.run`.

    Attributes:
        reason: why it ended (:attr:`StopReason.COMPLETED` for a normal end).
        detail: the human-readable cause.
        cycles: control cycles run.
        stop_sent: whether the stop (sequence −4) was sent and acknowledged.
        timing: the :class:`TimingReport`.
        track: force statistics over the cycles labelled track outside the profile's trim
            windows (the samples ``agents.evaluation.metrics`` counts in a log):
            {"n", "mean_n", "std_n", "var_n2", "max_n", "min_n"} (F_n [N]).
        sensor: the sensor client's counters; robot: the link's counters.
        log_path: the drive log.
        dry_run: whether it was a dry run.
        guard_interventions: the force guard's trips (0 without a guard; the log's
            ``guard_kp_factor`` column has its factor per cycle).
        identification: an identification pass's program summary
            (:meth:`~surftrack_env.ident_pass.IdentProgram.summary`: whether it ran to its
            end, where the relay stopped, the segments' start times); ``None``: a normal drive.
    """

    reason: StopReason
    detail: str
    cycles: int
    stop_sent: bool
    timing: TimingReport
    track: dict[str, float]
    sensor: dict[str, int]
    robot: dict[str, int]
    log_path: Path | None
    dry_run: bool
    guard_interventions: int = 0
    identification: dict[str, Any] | None = None

    @property
    def completed(self) -> bool:
        """Whether the run ended normally."""
        return self.reason is StopReason.COMPLETED

    def to_dict(self) -> dict[str, Any]:
        """JSON-able copy."""
        d = dataclasses.asdict(self)
        d["reason"] = self.reason.value
        d["log_path"] = None if self.log_path is None else str(self.log_path)
        d["completed"] = self.completed
        return d


class Driver:
    """Runs one profile on a real (or virtual) cell. See the module docstring.

    Args:
        profile: the workpiece's CAD profile.
        sensor: a :class:`NetFTClient` (not opened yet: the driver opens, configures and closes).
        robot: a :class:`RobotLink` (not connected yet: the driver connects and closes).
        gains: where the gains come from (:mod:`.gains`).
        config: the :class:`DriveConfig`.
        limits: the :class:`~.safety.SafetyLimits`; default: |F| ≤ 2.5 F_d, the workspace box
            :meth:`~.safety.WorkspaceBox.around_profile`, the other defaults.
        log_path: the drive log (``.csv`` or ``.jsonl``); ``None`` = no file (tests only: a real
            run should always log).
        kinematics: a ``TX90Kinematics`` (default: a new one).
    """

    def __init__(
        self,
        profile: Profile,
        sensor: NetFTClient,
        robot: RobotLink,
        gains: GainSource,
        config: DriveConfig | None = None,
        limits: SafetyLimits | None = None,
        log_path: str | os.PathLike[str] | None = None,
        kinematics: Any = None,
    ) -> None:
        self.profile = profile
        self.sensor = sensor
        self.robot = robot
        self.gains = gains
        self.config = cfg = config or DriveConfig()
        if kinematics is None:
            from ..kinematics import TX90Kinematics

            kinematics = TX90Kinematics()
        self.kin = kinematics
        if limits is None:
            limits = SafetyLimits(
                max_force_n=force_stop_n(cfg.force_d_n),
                workspace=WorkspaceBox.around_profile(profile, cfg.ball_radius_mm),
            )
        self.limits = limits
        self.monitor = SafetyMonitor(
            limits, kinematics, cfg.p_B_workpiece_m, cfg.dt_s, enforce_tracking=not cfg.dry_run
        )
        self.controller_config = ControllerConfig(
            p_B_workpiece_m=np.array(cfg.p_B_workpiece_m),
            force_d_n=cfg.force_d_n,
            dx_mm=cfg.dx_mm,
            dt_s=cfg.dt_s,
            ball_radius_mm=cfg.ball_radius_mm,
            R_B_tool_desired=R_B_TOOL_DOWN,
            state_feedback="commanded",
            **cfg.controller_overrides,
        )
        self.log_path = None if log_path is None else Path(log_path)
        self._stop_request = threading.Event()
        self._stop_request_reason = StopReason.INTERRUPTED
        self._lock = threading.Lock()
        self._progress: dict[str, Any] = {"cycle": 0, "phase": "idle"}
        self.controller: PriorVelocityController | None = None
        self._stages: CycleStages | None = None

    # ------------------------------------------------------------------ outside control

    def request_stop(self, reason: StopReason = StopReason.INTERRUPTED) -> None:
        """Ask the loop to end (thread-safe; e.g. from a SIGINT handler): in contact it retracts
        first, then stops."""
        self._stop_request_reason = reason
        self._stop_request.set()

    @property
    def progress(self) -> dict[str, Any]:
        """{"cycle", "phase"} of the running loop (thread-safe snapshot)."""
        with self._lock:
            return dict(self._progress)

    def _set_progress(self, cycle: int, phase: str) -> None:
        with self._lock:
            self._progress = {"cycle": cycle, "phase": phase}

    # ------------------------------------------------------------------ run

    def run(self) -> DriveResult:
        """Connect, check, run the loop, stop and close; never raises for a safety stop (see
        :attr:`DriveResult.reason`). Configuration errors before any motion raise
        :class:`~.errors.DriverConfigError`."""
        cfg = self.config
        # the start of a run: a policy's initial action, a recurrent policy's zero state
        self.gains.reset()
        columns = LOG_COLUMNS if cfg.identify is None else (*LOG_COLUMNS, *IDENT_COLUMNS)
        dlog = DriveLog(self.log_path, columns) if self.log_path is not None else None
        self._dlog = dlog
        # preallocated for the whole run (no per-cycle allocation; the newest are kept beyond)
        self._timing = TimingRecorder(
            TIMING_NAMES, capacity=int(cfg.run_limit_s(self.profile) / cfg.dt_s) + 1000
        )
        self._missed = 0
        self._skipped = 0
        self._cycles = 0
        self._stages = None
        reason, detail = StopReason.COMPLETED, "profile finished"
        stop_sent = False
        config_error: DriverConfigError | None = None
        try:
            if dlog is not None:
                dlog.header(self._header())
            self._set_progress(0, "connect")
            self._connect_sensor()
            self._connect_robot()
            q0 = self._check_start_pose()
            freeze_gc()  # set-up done: no full garbage collection during the loop
            reason, detail = self._loop(q0)
        except (SafetyViolation, RunStop) as exc:
            reason, detail = stop_reason_for(exc)
        except DriverConfigError as exc:
            config_error = exc
            reason, detail = StopReason.CONTROLLER_ERROR, str(exc)
        except DriverError as exc:
            reason, detail = stop_reason_for(exc)
        finally:
            if reason is not StopReason.COMPLETED:
                log.error("drive stopped: %s: %s", reason.value, detail)
            stop_sent = self._shutdown()
            self._set_progress(self._cycles, "stopped")
        result = DriveResult(
            reason=reason,
            detail=detail,
            cycles=self._cycles,
            stop_sent=stop_sent,
            timing=TimingReport.from_samples(
                cfg.dt_s,
                {k: self._timing.values(k) for k in TIMING_NAMES},
                self._missed,
                self._skipped,
            ),
            track={"n": 0} if self._stages is None else self._stages.track_stats(),
            sensor=dataclasses.asdict(self.sensor.stats),
            robot=_link_stats(self.robot),
            log_path=self.log_path,
            guard_interventions=0
            if self._stages is None
            else self._stages.runner.guard_interventions,
            dry_run=cfg.dry_run,
            identification=None
            if self._stages is None or self._stages.program is None
            else self._stages.program.summary(),
        )
        if dlog is not None:
            dlog.summary(result.to_dict())
            dlog.close()
        if config_error is not None:
            raise config_error
        log.info("drive ended: %s after %d cycles", reason.value, self._cycles)
        return result

    def _header(self) -> dict[str, Any]:
        prof = self.profile
        return {
            "schema": PASS_LOG_SCHEMA,
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "profile": profile_record(prof),
            "config": self.config.to_dict(),
            "limits": {
                **{k: v for k, v in dataclasses.asdict(self.limits).items() if k != "workspace"},
                "workspace": None
                if self.limits.workspace is None
                else dataclasses.asdict(self.limits.workspace),
            },
            "gains": self.gains.describe(),
            "flags": {f.name: int(f.value) for f in CycleFlag if f.value},
            **(
                {}
                if self.config.identify is None
                else {"identification": self.config.identify.to_dict()}
            ),
        }

    # ------------------------------------------------------------------ setup

    def _connect_sensor(self) -> None:
        cfg = self.config
        ft = self.sensor
        ft.open()
        ft.configure(period_ms=cfg.sensor_period_ms, filter_code=cfg.sensor_filter_code)
        time.sleep(cfg.filter_settle_s)
        ft.bias(True)
        ft.start_streaming()
        try:
            first = ft.read(timeout_s=max(cfg.connect_timeout_s, 0.05))
        except SensorTimeout as exc:
            raise RunStop(StopReason.SENSOR_STALE, f"no force record after start: {exc}") from exc
        forces = [first.force_n]
        end = time.monotonic() + cfg.bias_check_s
        while time.monotonic() < end:
            with contextlib.suppress(SensorTimeout):
                forces.append(ft.read(timeout_s=max(cfg.dt_s * 5, 0.02)).force_n)
        mean = np.mean(np.asarray(forces, dtype=float), axis=0)
        residual = float(np.linalg.norm(mean))
        log.info("sensor biased: residual |F| = %.3f N over %d records", residual, len(forces))
        if not math.isfinite(residual) or residual > cfg.max_bias_residual_n:
            raise RunStop(
                StopReason.SENSOR_INVALID,
                f"after the bias the force reads {residual:.2f} N (limit "
                f"{cfg.max_bias_residual_n} N): the bias did not take; check the sensor "
                "(OptoForce bias data 0xFF) and that nothing touches the tool",
            )

    def _connect_robot(self) -> None:
        cfg = self.config
        robot = self.robot
        robot.connect()
        deadline = time.monotonic() + cfg.connect_timeout_s
        while True:
            try:
                self._js0 = robot.read_joint_state()
                break
            except RobotTimeout:
                if time.monotonic() > deadline:
                    raise
        if not cfg.dry_run:
            robot.check_motion_allowed()
        if hasattr(robot, "timeout_s"):  # from now on no call may block beyond the budget
            robot.timeout_s = cfg.reply_budget_s

    def _check_start_pose(self) -> np.ndarray:
        cfg = self.config
        prof = self.profile
        q0 = np.array(self._js0.q_rad, dtype=float)
        x, y, z = self.monitor.tool_position_mm(q0)
        _, R = self.kin.tool_pose(q0)
        problems = []
        if abs(x - prof.contact_start_mm) > cfg.start_tolerance_x_mm:
            problems.append(
                f"tool x = {x:.3f} mm but the contact starts at {prof.contact_start_mm:.3f} mm "
                f"(tolerance {cfg.start_tolerance_x_mm} mm)"
            )
        gap = z - float(prof.centre_height_at(x, cfg.ball_radius_mm))
        if not 0.0 <= gap <= cfg.max_start_gap_mm:
            problems.append(
                f"ball gap above the CAD surface {gap:.3f} mm, must be in [0, "
                f"{cfg.max_start_gap_mm}] mm (the tool must start free, just above the part)"
            )
        cos = 0.5 * (float(np.trace(R_B_TOOL_DOWN.T @ np.asarray(R))) - 1.0)
        tilt = math.acos(max(-1.0, min(1.0, cos)))
        if tilt > cfg.tool_vertical_tol_rad:
            problems.append(
                f"tool tilted {math.degrees(tilt):.2f}° from vertical (limit "
                f"{math.degrees(cfg.tool_vertical_tol_rad):.2f}°)"
            )
        box = self.limits.workspace
        if box is not None and (why := box.violation((x, y, z))) is not None:
            problems.append(f"start pose: {why}")
        if problems:
            raise SafetyViolation(
                StopReason.START_POSE,
                "refusing to start: " + "; ".join(problems) + ". Jog the ball over the contact "
                "start (see the virtual cell's start pose), then run again.",
            )
        log.info(
            "start pose OK: x = %.3f mm, gap = %.3f mm, tilt = %.3f°", x, gap, math.degrees(tilt)
        )
        return q0

    # ------------------------------------------------------------------ loop

    def _loop(self, q0: np.ndarray) -> tuple[StopReason, str]:
        """The ticks: one :meth:`CycleStages.run` per ``dt_s``, its row timed and logged."""
        cfg = self.config
        stages = self._stages = CycleStages(
            cfg,
            self.profile,
            self.kin,
            self.monitor,
            self.sensor,
            self.robot,
            self.gains,
            self.controller_config,
            q0,
            self._stop_request,
            lambda: self._stop_request_reason,
        )
        self.controller = stages.controller
        episode = stages.episode
        dt = cfg.dt_s
        t0 = time.perf_counter() + dt
        tick = 0
        prev_wake = math.nan
        missed_prev = False
        n = 0
        while True:
            n += 1
            deadline = t0 + tick * dt
            sleep_until(deadline, cfg.spin_s)
            t_wake = time.perf_counter()
            t_s = t_wake - t0 + dt  # time since the loop started [s]
            row: dict[str, Any] = {
                "cycle": n,
                "t_s": t_s,
                "lateness_ms": (t_wake - deadline) * 1e3,
                "period_ms": (t_wake - prev_wake) * 1e3,
            }
            prev_wake = t_wake
            try:
                flags = stages.run(row, n, t_s, t_wake, missed_prev)
            except CycleStopped as stop:
                self._finish_row(row, stop.flags, t_wake, missed=False)
                raise
            missed_prev = self._finish_row(
                row, flags, t_wake, missed=None, next_deadline=t0 + (tick + 1) * dt
            )
            self._set_progress(n, PHASES[episode.phase])
            if episode.done:
                return stages.end_reason, stages.end_detail
            tick += 1
            behind = time.perf_counter() - (t0 + tick * dt)
            if behind > dt:  # more than a period late: drop the missed ticks, no burst
                skip = int(behind // dt)
                tick += skip
                self._skipped += skip
                log.warning("cycle %d ran %.1f ms late: %d ticks skipped", n, behind * 1e3, skip)

    def _finish_row(
        self,
        row: dict[str, Any],
        flags: CycleFlag,
        t_wake: float,
        missed: bool | None,
        next_deadline: float | None = None,
    ) -> bool:
        """Timing bookkeeping and the log line of one cycle; returns whether it overran."""
        t_end = time.perf_counter()
        if missed is None:
            missed = next_deadline is not None and t_end > next_deadline
        if missed:
            self._missed += 1
        row["busy_ms"] = (t_end - t_wake) * 1e3
        row["flags"] = int(flags)
        self._cycles = int(row["cycle"])
        self._timing.record(*(row.get(k, math.nan) for k in TIMING_COLUMNS))
        if self._dlog is not None:
            self._dlog.row(row)
        return missed

    # ------------------------------------------------------------------ shutdown

    def _shutdown(self) -> bool:
        """Send the stop where possible, stop streaming, close; returns whether −4 was acked."""
        stop_sent = False
        robot = self.robot
        connected = bool(getattr(robot, "connected", True))
        if not self.config.dry_run and connected:
            try:
                robot.stop()
                stop_sent = True
                log.info("stop (sequence -4) acknowledged")
            except DriverError as exc:
                log.error("stop (sequence -4) failed: %s; closing the link stops the arm", exc)
        with contextlib.suppress(DriverError, OSError):
            robot.close()
        with contextlib.suppress(DriverError, OSError):
            self.sensor.stop_streaming()
        with contextlib.suppress(DriverError, OSError):
            self.sensor.close()
        return stop_sent


def _link_stats(robot: RobotLink) -> dict[str, int]:
    stats = getattr(robot, "stats", None)
    if stats is None:
        return {}
    with contextlib.suppress(TypeError):
        return dataclasses.asdict(stats)
    return {}
