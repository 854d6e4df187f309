"""One control cycle of the driver, in its stages, on one run's state.

:class:`CycleStages` holds what a run carries from cycle to cycle (the controller, the
:class:`~surftrack_env.episode.EpisodeSequencer`, the previous command, the last force record,
the tuner's force window, the track statistics) and runs one cycle's stages in order:

1. :meth:`~CycleStages.read_inputs` — the newest force record (non-blocking drain; if none is
   newer than the last one used, a wait of at most ``sensor_grace_s`` for it), the newest joint
   state (a grace of ``state_grace_s`` when it looks stale), and the safety checks on both;
2. :meth:`~CycleStages.check_end` — requests to end the approach or track: the force limit, a
   stop request, the run's time limit (→ ``EpisodeSequencer.retract``), a dry run's end
   (→ ``finish``);
3. :meth:`~CycleStages.command` — the gains (a schedule's lookup at x_d), the controller step in
   approach and track or the straight-up increment in retract, and the safety check on the
   command;
4. :meth:`~CycleStages.send` — JOINT_TRAJ_PT with ``duration = dt_s``, its reply checked (never
   in a dry run);
5. :meth:`~CycleStages.advance` — in the cycle's slack after the send: the sequencer's update
   (the cycle's label is the phase *after* it, as in the simulated cell), the feed switched on at
   the first track cycle, the tuner's decisions, the track statistics.

:meth:`~CycleStages.run` runs the five and fills the cycle's log row; the loop around it
(:mod:`.loop`) owns the ticks, the timing samples and writing the row. Nothing here allocates per
cycle beyond the row and the controller's own result (the force window and the track samples are
preallocated arrays).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ..controller import ControllerConfig, ControllerError, CycleResult
from ..episode import PHASES, ApproachTimeoutError, Phase
from ..episode_runner import EpisodeRunner
from ..guard import ForceGuard
from ..ident_pass import IdentProgram, Segment
from ..observation import OBS_VERSION, ObservationBuilder
from ..profiles import Profile
from .config import DriveConfig
from .errors import DriverError, SensorTimeout
from .gains import GainSource
from .robot_client import RobotLink
from .safety import CycleFlag, SafetyMonitor, SafetyViolation, StopReason
from .sensor_client import NetFTClient

__all__ = ["CycleStages", "CycleStopped", "RunStop", "stop_reason_for"]

log = logging.getLogger(__name__)


class RunStop(Exception):  # noqa: N818 - control flow: the run ends with this reason
    """The run ends with ``reason`` (``detail`` says why)."""

    def __init__(self, reason: StopReason, detail: str) -> None:
        super().__init__(detail)
        self.reason = reason
        self.detail = detail


class CycleStopped(RunStop):
    """A cycle stopped the run; ``flags`` are that cycle's (``STOP`` set)."""

    def __init__(self, reason: StopReason, detail: str, flags: CycleFlag) -> None:
        super().__init__(reason, detail)
        self.flags = flags


def stop_reason_for(exc: BaseException) -> tuple[StopReason, str]:
    """The stop reason and detail of an exception raised during a run (re-raises any other)."""
    if isinstance(exc, SafetyViolation | RunStop):
        return exc.reason, exc.detail
    if isinstance(exc, DriverError) and exc.stop_reason is not None:
        return StopReason(exc.stop_reason), str(exc)  # a link failure: the reason it names
    if isinstance(exc, ControllerError | ValueError):
        return StopReason.CONTROLLER_ERROR, str(exc)
    raise exc


#: what a cycle's stages may raise; each ends the run with :func:`stop_reason_for`'s reason
_CYCLE_ERRORS = (SafetyViolation, RunStop, DriverError, ControllerError, ValueError)


def controller_flags(res: CycleResult) -> CycleFlag:
    """The log flags of a controller step's clamps."""
    f = CycleFlag.NONE
    if res.integral_clamped:
        f |= CycleFlag.INTEGRAL_CLAMPED
    if res.speed_clamped:
        f |= CycleFlag.SPEED_CLAMPED
    if res.joint_velocity_scaled:
        f |= CycleFlag.JOINT_VELOCITY_SCALED
    if res.joint_limit_clamped:
        f |= CycleFlag.JOINT_LIMIT_CLAMPED
    return f


class CycleStages:
    """The stages of one cycle on one run's state (see the module docstring).

    Args:
        config: the run's :class:`~.config.DriveConfig`.
        profile: the CAD profile.
        kinematics: ``TX90Kinematics``.
        monitor: the :class:`~.safety.SafetyMonitor` (reset here).
        sensor: the streaming force sensor.
        robot: the connected robot link.
        gains: the gain source.
        controller_config: the controller's configuration.
        q0: the start pose's joints [rad]; the controller is reset there (x_d(0) = the measured
            x: no lateral jump).
        stop_request: set from outside to end the run (after a retract in contact).
        stop_request_reason: the reason given with it (called once it is set).
    """

    def __init__(
        self,
        config: DriveConfig,
        profile: Profile,
        kinematics: Any,
        monitor: SafetyMonitor,
        sensor: NetFTClient,
        robot: RobotLink,
        gains: GainSource,
        controller_config: ControllerConfig,
        q0: np.ndarray,
        stop_request: threading.Event,
        stop_request_reason: Callable[[], StopReason],
    ) -> None:
        cfg = self.config = config
        self.profile = profile
        self.kin = kinematics
        self.monitor = monitor
        self.sensor = sensor
        self.robot = robot
        self.gains = gains
        self._stop_request = stop_request
        self._stop_request_reason = stop_request_reason
        x0 = monitor.tool_position_mm(q0)[0]
        # the guarded approach on the run's base gains (the simulator's), then the tuner's
        # gains under the force guard
        self._base = getattr(gains, "base", None) or gains.initial(x0)
        episode_config = cfg.episode_config(profile, self._base.kp)
        guard = None if cfg.guard is None else ForceGuard(cfg.guard, cfg.force_d_n)
        # the identification pass (--identify): the program the runner runs in TRACK
        self.program = None if cfg.identify is None else IdentProgram(cfg.identify, cfg.force_d_n)
        self._segment = Segment.NONE
        self.runner = EpisodeRunner(
            kinematics,
            profile,
            gains.initial(x0),
            controller_config,
            episode_config,
            q0,
            x0,
            base=self._base,
            guard=guard,
            program=self.program,
        )
        self.controller = self.runner.controller
        monitor.reset()
        self.episode = self.runner.sequencer
        self.run_limit_s = cfg.run_limit_s(profile, self._base.kp)
        done = "profile finished" if self.program is None else "identification pass finished"
        self.end_reason, self.end_detail = StopReason.COMPLETED, done
        self._trims = tuple((float(lo), float(hi)) for lo, hi in profile.trim_windows_mm)
        self._state_limit_s = monitor.limits.max_state_age_s
        self._refresh = getattr(robot, "wait_joint_state_newer", None)
        self._q_prev = np.array(q0, dtype=float)
        self._last_seq: int | None = None
        self._rec = sensor.latest
        self._res: CycleResult | None = None
        self._t_in = 0.0
        interval = gains.decision_interval
        self._window = np.empty(interval or 0)  # the tuner's force window (track cycles)
        # the observation of the version the gain source's policy was trained with
        self._obs = ObservationBuilder(
            getattr(gains, "observation_version", OBS_VERSION), cfg.ball_radius_mm
        )
        self._n_window = 0
        self._track_cycles = 0
        # F_n of the cycles labelled TRACK outside the trim windows (the run's statistics)
        self._track_f = np.empty(int(self.run_limit_s / cfg.dt_s) + 1000)
        self._n_track = 0
        self._warm_up(q0, x0, controller_config, episode_config)

    def _warm_up(
        self,
        q0: np.ndarray,
        x0_mm: float,
        controller_config: ControllerConfig,
        episode_config: Any,
    ) -> None:
        """Run each computation of a cycle once before the loop, on a throwaway runner: the
        first call of a compiled kernel loads it (40–130 ms measured on the soak's host), which
        would otherwise land in the first cycle and in the first retract cycle."""
        spare = EpisodeRunner(
            self.kin,
            self.profile,
            self.gains.initial(x0_mm),
            controller_config,
            episode_config,
            q0,
            x0_mm,
            base=self._base,
        )
        spare.command(q0, np.zeros(3), q0)
        spare.retract_command(q0)

    # ------------------------------------------------------------------ the cycle

    def run(
        self, row: dict[str, Any], n: int, t_s: float, t_wake: float, missed_prev: bool
    ) -> CycleFlag:
        """One cycle: the five stages; fills ``row`` and returns the cycle's flags.

        Args:
            row: the cycle's log row (``cycle``, ``t_s`` and the wake-up timing already set).
            n: the cycle number (from 1).
            t_s: time since the loop started [s] (the cycle's wake-up).
            t_wake: the wake-up on ``time.perf_counter`` [s].
            missed_prev: whether the previous cycle overran its deadline.

        Raises:
            CycleStopped: a stage ended the run (``row`` is complete for the log).
        """
        flags = CycleFlag.DEADLINE_MISSED if missed_prev else CycleFlag.NONE
        if self.config.dry_run:
            flags |= CycleFlag.DRY_RUN
        sent = False
        row["force_d_n"] = self.controller.force_d_n  # the cycle's set-point (the pass log's F_d)
        try:
            f_S, q_meas, flags = self.read_inputs(row, n, t_wake, missed_prev, flags)
            flags = self.check_end(row, t_s, f_S, flags)
            q_cmd, flags = self.command(row, n, f_S, q_meas, flags)
            sent = self.send(row, q_cmd)
            if not sent:
                flags |= CycleFlag.NOT_SENT
            flags = self.advance(row, t_s, q_meas, flags)
        except _CYCLE_ERRORS as exc:
            reason, detail = stop_reason_for(exc)
            flags |= CycleFlag.STOP
            if not sent:
                flags |= CycleFlag.NOT_SENT
            row["event"] = reason.value
            row["phase"] = PHASES[self.episode.phase]
            raise CycleStopped(reason, detail, flags) from exc
        row["phase"] = PHASES[self.episode.phase]
        if self.episode.done:
            flags |= CycleFlag.STOP
            row["event"] = row.get("event") or self.end_reason.value
        return flags

    # ------------------------------------------------------------------ 1. inputs

    def read_inputs(
        self, row: dict[str, Any], n: int, t_wake: float, missed_prev: bool, flags: CycleFlag
    ) -> tuple[np.ndarray, np.ndarray, CycleFlag]:
        """The newest force record and joint state, checked; returns (F in {S} [N], θ_meas
        [rad], flags)."""
        cfg = self.config
        ft = self.sensor
        mon = self.monitor
        new = ft.read_latest()
        fresh = new is not None and new.rdt_sequence != self._last_seq
        if not fresh and cfg.sensor_grace_s > 0:
            try:
                new = ft.read(timeout_s=cfg.sensor_grace_s)
                fresh = new.rdt_sequence != self._last_seq
            except SensorTimeout:
                pass
        if new is not None:
            self._rec = new
        rec = self._rec
        self._t_in = t_in = time.perf_counter()
        row["sensor_wait_ms"] = (t_in - t_wake) * 1e3
        if rec is None:
            raise RunStop(StopReason.SENSOR_STALE, "no force record at all")
        self._last_seq = rec.rdt_sequence
        f_S = np.array(rec.force_n, dtype=float)
        row.update(
            fx_n=float(f_S[0]),
            fy_n=float(f_S[1]),
            fz_n=float(f_S[2]),
            sensor_seq=rec.rdt_sequence,
            sensor_age_ms=(time.monotonic() - rec.received_s) * 1e3
            if rec.received_s is not None
            else math.nan,
        )
        flags |= mon.check_sensor(fresh, f_S, rec.status, n)
        js = self.robot.read_joint_state()
        age = time.monotonic() - js.stamp_s
        if age > self._state_limit_s and self._refresh is not None:
            # this process may have been descheduled itself: let the link's reader hand over
            # what arrived meanwhile before the state is judged stale
            js = self._refresh(js.stamp_s, cfg.state_grace_s)
            age = time.monotonic() - js.stamp_s
        q_meas = np.asarray(js.q_rad, dtype=float)
        row["state_age_ms"] = age * 1e3
        row.update({f"q_meas_{i + 1}": float(v) for i, v in enumerate(q_meas)})
        mon.check_state_age(age, n)
        row["tracking_mm"] = mon.check_tracking(q_meas, self._q_prev, n)
        mon.check_deadline(missed_prev, n)
        return f_S, q_meas, flags

    # ------------------------------------------------------------------ 2. requests to end

    def check_end(
        self, row: dict[str, Any], t_s: float, f_S: np.ndarray, flags: CycleFlag
    ) -> CycleFlag:
        """The force limit (flagged every cycle), a stop request or the time limit in approach
        or track → retract from this cycle on; a dry run's end → done."""
        ep = self.episode
        dry = self.config.dry_run
        mag = self.monitor.force_exceeded(f_S)
        if mag is not None:
            flags |= CycleFlag.FORCE_LIMIT
        requested = self._stop_request.is_set()
        if ep.phase is Phase.APPROACH or ep.phase is Phase.TRACK:
            cause = None
            if mag is not None:
                limit = self.monitor.limits.max_force_n
                cause = (
                    StopReason.FORCE_LIMIT,
                    f"|F| = {mag:.1f} N above the limit {limit:.1f} N",
                )
            elif requested:
                cause = (self._stop_request_reason(), "stop requested")
            elif t_s > self.run_limit_s and not dry:
                cause = (StopReason.MAX_DURATION, f"run longer than {self.run_limit_s:.1f} s")
            if cause is not None:
                log.warning("%s: %s; retracting", cause[0].value, cause[1])
                self.end_reason, self.end_detail = cause
                ep.retract(t_s)
                row["event"] = f"retract:{cause[0].value}"
        if dry and (t_s > self.run_limit_s or requested):
            if requested:
                self.end_reason, self.end_detail = self._stop_request_reason(), "stop requested"
            else:
                self.end_detail = f"dry run of {self.run_limit_s:.1f} s finished"
            ep.finish()
        return flags

    # ------------------------------------------------------------------ 3. command

    def command(
        self,
        row: dict[str, Any],
        n: int,
        f_S: np.ndarray,
        q_meas: np.ndarray,
        flags: CycleFlag,
    ) -> tuple[np.ndarray | None, CycleFlag]:
        """This cycle's joint target (``None`` once done), checked by the monitor."""
        ctrl = self.controller
        runner = self.runner
        phase = runner.phase
        dry = self.config.dry_run
        if phase is Phase.APPROACH or phase is Phase.TRACK:
            g = self.gains.per_cycle(ctrl.x_d_mm)
            if g is not None:  # the tuner's: from the first track cycle, under the guard
                runner.set_gains(g)
            if dry:  # the arm does not move: re-anchor at the measured joints
                runner.reanchor(q_meas)
        q_cmd, res = runner.command(q_meas, f_S, q_meas if dry else self._q_prev)
        row["force_d_n"] = ctrl.force_d_n  # the set-point this cycle ran with
        if self.program is not None:
            seg = runner.segment
            row["segment"] = seg.label
            row["relay_mm_s"] = runner.relay_output_mm_s
            if seg is not self._segment:
                if seg is not Segment.NONE:
                    row["event"] = row.get("event") or f"segment:{seg.label}"
                    log.info("identification: %s", seg.label)
                self._segment = seg
        if res is not None:  # approach and track: the controller's step
            self._res = res
            q_cmd = np.array(res.q_cmd_rad, dtype=float)
            flags |= controller_flags(res)
            row.update(
                x_d_mm=res.x_d_mm,
                x_c_mm=res.x_c_mm,
                z_c_mm=res.z_c_mm,
                force_n=res.force_n_n,
            )
        elif phase is Phase.RETRACT and self._res is not None:
            row["x_d_mm"] = ctrl.x_d_mm
        gn = ctrl.gains
        row.update(eps=gn.eps, kp=gn.kp, ki=gn.ki, kd=gn.kd, guard_kp_factor=runner.guard_factor)
        if q_cmd is not None:
            row.update({f"q_cmd_{i + 1}": float(v) for i, v in enumerate(q_cmd)})
            p_cmd = self.monitor.check_command(q_cmd, q_meas if dry else self._q_prev, n)
            row.update(tool_x_mm=p_cmd[0], tool_y_mm=p_cmd[1], tool_z_mm=p_cmd[2])
        row["compute_ms"] = (time.perf_counter() - self._t_in) * 1e3
        return q_cmd, flags

    # ------------------------------------------------------------------ 4. send

    def send(self, row: dict[str, Any], q_cmd: np.ndarray | None) -> bool:
        """Send ``q_cmd`` (not in a dry run, not once done); returns whether it was sent.

        The previous point's reply is collected first (within the link's reply timeout from
        when that point was sent), and this point's reply is left to the next cycle, so the
        link's round trip overlaps the wait for the next tick; one point is in flight at most.
        """
        t_ready = time.perf_counter()
        sent = False
        if q_cmd is not None and not self.config.dry_run:
            self.robot.send_joint_target_nowait(
                q_cmd, self.config.velocity_fraction, self.config.dt_s
            )
            sent = True
            self._q_prev = q_cmd
        row["send_ms"] = (time.perf_counter() - t_ready) * 1e3 if sent else math.nan
        return sent

    # ------------------------------------------------------------------ 5. phase and tuner

    def advance(
        self, row: dict[str, Any], t_s: float, q_meas: np.ndarray, flags: CycleFlag
    ) -> CycleFlag:
        """The sequencer's update for this cycle, then what follows from it: the feed on at the
        first track cycle, the tuner's decisions (the first on the settled approach force, then
        one per ``decision_interval`` cycles that ran with the feed on), the track samples."""
        ep = self.episode
        was = ep.phase
        if was is Phase.DONE:
            return flags
        ctrl = self.controller
        res = self._res
        f_n = res.force_n_n if res is not None else math.nan
        touched = ep.t_contact_s is not None
        try:
            phase = self.runner.update(t_s, f_n, ctrl.x_d_mm)
        except ApproachTimeoutError as exc:
            rules = ep.config  # this run's (a dry run's approach timeout is its limit)
            raise RunStop(
                StopReason.APPROACH_TIMEOUT,
                f"no contact (F_n > {rules.touchdown_fraction * rules.force_d_n:.1f} N) within "
                f"{rules.approach_timeout_s} s",
            ) from exc
        src = self.gains
        interval = src.decision_interval
        if was is Phase.APPROACH:
            if not touched and ep.t_contact_s is not None:
                log.info("touchdown at %.3f s (F_n = %.2f N)", t_s, f_n)
            if phase is Phase.TRACK:  # the runner switched the feed on
                row["event"] = "track"
                log.info("settled at %.3f s: tracking", t_s)
                if interval is not None:
                    flags |= CycleFlag.DECISION
                    self._window[:] = f_n
                    self.runner.set_gains(src.decide(self._observation(q_meas, self._window)))
        elif was is Phase.TRACK:
            self._track_cycles += 1
            if interval is not None:
                self._window[self._n_window] = f_n
                self._n_window += 1
                if self._track_cycles % interval == 0:
                    flags |= CycleFlag.DECISION
                    self.runner.set_gains(src.decide(self._observation(q_meas, self._window)))
                    self._n_window = 0
            if phase is Phase.RETRACT:
                row["event"] = "retract"
        if phase is Phase.TRACK and (self.program is None or self._segment is Segment.TRACK):
            self._record_track(res.x_d_mm, f_n)  # a pass's statistics: its tracking stretch
        return flags

    def _record_track(self, x_d_mm: float, f_n: float) -> None:
        for lo, hi in self._trims:
            if lo <= x_d_mm <= hi:
                return
        if self._n_track == self._track_f.size:  # beyond the run limit's estimate
            self._track_f = np.concatenate([self._track_f, np.empty(self._track_f.size)])
        self._track_f[self._n_track] = f_n
        self._n_track += 1

    def _observation(self, q_meas: np.ndarray, forces: np.ndarray) -> np.ndarray:
        cfg = self.config
        x, _, z = self.monitor.tool_position_mm(q_meas)
        return self._obs(forces, x, z, self.profile, self.gains.action, cfg.force_d_n, cfg.dx_mm)

    # ------------------------------------------------------------------ results

    def track_stats(self) -> dict[str, float]:
        """F_n statistics over the cycles labelled track outside the profile's trim windows
        (the samples ``agents.evaluation.metrics`` counts): {"n", "mean_n", "std_n", "var_n2", "max_n",
        "min_n"} [N, N²]."""
        f = self._track_f[: self._n_track]
        if f.size == 0:
            return {"n": 0}
        return {
            "n": int(f.size),
            "mean_n": float(f.mean()),
            "std_n": float(f.std()),
            "var_n2": float(f.var()),
            "max_n": float(f.max()),
            "min_n": float(f.min()),
        }
