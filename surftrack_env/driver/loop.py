"""The real-robot control loop: the paper's 10 ms cycle on a force sensor and a robot link.

:class:`Driver` runs the **same** :class:`~surftrack_env.controller.PriorVelocityController` as the
simulator, with ``state_feedback="commanded"`` (θ_c = the previous command, so the loop does not
depend on the robot link's measurement latency; see controller.py), on a
:class:`~.sensor_client.NetFTClient` and a :class:`~.robot_client.RobotLink`.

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
4. Loop, one cycle per ``dt_s`` (see "Cycle" below), through the phases of the simulated cell
   (:mod:`surftrack_env.sim.cell`): **approach** (Δx = 0 until the normal force has been within
   ±``settle_band`` of F_d for ``settle_s`` after touchdown, F_n > ``contact_fraction`` F_d; at
   the latest ``settle_timeout_s`` after touchdown; no touchdown within ``approach_timeout_s`` is
   a stop) → **track** (Δx per cycle until x_d reaches the contact end) → **retract** (straight up
   at ``retract_speed_mm_s`` for ``retract_s``) → done.
5. Stop: JOINT_TRAJ_PT sequence −4 where the link is up (never in a dry run), stop streaming,
   close both links; the timing report and a summary end the log.

Cycle
-----
Sleep until the tick (``time.perf_counter`` deadlines; ``time.sleep`` until ``spin_s`` before it,
then a GIL-releasing spin), then: newest force record (non-blocking drain; if none is newer than
the last one used, wait at most ``sensor_grace_s`` for it — two free-running 100 Hz clocks would
otherwise flip between fresh and repeated samples on jitter; a grace longer than the compute
time makes the sensor-to-command delay independent of the clocks' phase) → newest joint state
(never waits while fresh) → safety checks on the inputs → gains (schedule lookup at x_d) →
controller step (or the retract increment) → safety checks on the command → JOINT_TRAJ_PT with
``duration = dt_s``, reply code checked → phase logic and tuner decision (after the send, in the
cycle's slack) → log row, flushed. A cycle that ends after the next tick runs the next one at
once; more than a whole period late drops the missed ticks (counted). ``max_missed_deadlines``
overruns in a row stop the run.

Link timing (docs/driver.md, "Link-timing policy"): one budget, :data:`LINK_BUDGET_CYCLES` (5)
cycles = 50 ms. A JOINT_TRAJ_PT reply may take up to ``reply_timeout_s`` (default the budget);
meanwhile nothing else is sent (one point in flight at most), so the arm finishes that 10 ms point
and holds. The late cycle's missed ticks are dropped (no burst) and the next cycle reads fresh
inputs. No reply within the budget closes the link (the controller stops the arm on a lost
socket). A joint state older than ``SafetyLimits.max_state_age_s`` (70 ms: one 20 ms stream period
plus the budget) or no new force record for ``sensor_stale_cycles`` (5) stops the run before a
point is built on it; ``max_missed_deadlines`` (5) late cycles in a row stop it too.

Real time: the per-cycle timing samples are preallocated arrays and, once set-up is done, the
heap is frozen for the garbage collector (:func:`~.realtime.freeze_gc`), so no full collection
pauses the loop.

Dry run (``dry_run=True``): everything above except that no motion command is sent (not even the
stop): the links are only read. As the arm does not move, the controller is re-anchored at the
measured joints every cycle (the logged θ_d is the command it would send from the current pose),
the tracking check is off, the approach never times out, and the run ends after
``max_duration_s`` (default 5 s) as completed.

Log (:class:`DriveLog`): one row per cycle, flushed as written (a crash leaves every finished
cycle on disk); CSV (``.csv``, header and summary as ``#`` comment lines) or JSON lines
(``.jsonl``). Columns: :data:`LOG_COLUMNS`.

Units: controller quantities mm, mm/s, N, s, rad (docs/conventions.md); timing columns ms.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import json
import logging
import math
import os
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from ..controller import (
    ControllerConfig,
    ControllerError,
    CycleResult,
    PriorVelocityController,
)
from ..observation import build_observation
from ..profiles import Profile
from .errors import (
    DriverConfigError,
    DriverError,
    RobotConnectionLost,
    RobotReplyError,
    RobotTimeout,
    SafetyStop,
    SensorTimeout,
    SensorUnreachable,
)
from .gains import GainSource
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
    "sleep_until",
]

log = logging.getLogger(__name__)

PHASES = ("approach", "track", "retract", "done")
LINK_BUDGET_CYCLES = 5
"""The link budget in control cycles (50 ms at 10 ms): how late a reply may be, how many late
cycles in a row are absorbed (the CS9 UDP driver's anchor: it stops when the PC lags more than 5
cycles). See docs/driver.md, "Link-timing policy"."""
DEFAULT_P_B_WORKPIECE_M = (0.46, 0.05, 0.30)
"""Workpiece origin {P} in the base frame [m]: the simulated cell's default placement
(``CellConfig.p_B_workpiece_m``, checked equal by a test; the driver does not import the sim)."""
_R_DOWN = np.diag([1.0, -1.0, -1.0])  # tool z down, tool x = base x (the cell's R_d)

LOG_COLUMNS: tuple[str, ...] = (
    "cycle",
    "t_s",
    "phase",
    "x_d_mm",
    "x_c_mm",
    "z_c_mm",
    "force_n",
    "fx_n",
    "fy_n",
    "fz_n",
    "eps",
    "kp",
    "ki",
    "kd",
    *(f"q_meas_{i}" for i in range(1, 7)),
    *(f"q_cmd_{i}" for i in range(1, 7)),
    "tool_x_mm",
    "tool_y_mm",
    "tool_z_mm",
    "tracking_mm",
    "sensor_seq",
    "sensor_age_ms",
    "state_age_ms",
    "lateness_ms",
    "period_ms",
    "sensor_wait_ms",
    "compute_ms",
    "send_ms",
    "busy_ms",
    "flags",
    "event",
)
"""Drive-log columns. x_d/x_c/z_c/force_n are the controller's (x_c, z_c: ball centre of θ_c in
{P}; force_n: F_n of eq. (4)); fx..fz the sensor force in {S} [N]; q_* [rad]; tool_*: FK of the
command in {P} [mm]; tracking_mm: measured vs previous command [mm]; timing in ms (lateness:
wake-up after the tick; period: wake-to-wake; compute: inputs-ready to command-ready; send: the
JOINT_TRAJ_PT round trip; busy: wake-up to log write); flags: :class:`~.safety.CycleFlag` bits;
event: the stop reason in the cycle that stopped."""


# =============================================================================================
# configuration and results


@dataclass(frozen=True)
class DriveConfig:
    """What the driver runs (defaults: the paper's setting and the simulated cell's sequence).

    Attributes:
        force_d_n: desired normal force F_d [N] (> 0).
        dx_mm: feed per cycle Δx [mm] (> 0; paper 0.012 = 1.2 mm/s).
        dt_s: control period Δt [s] (paper 0.010).
        p_B_workpiece_m: origin of {P} in the base frame [m].
        ball_radius_mm: tool ball radius [mm].
        controller_overrides: further :class:`~surftrack_env.controller.ControllerConfig` fields
            (``state_feedback`` is always ``"commanded"``).
        settle_s, settle_band, settle_timeout_s, approach_timeout_s, contact_fraction: the
            approach rules (see the module docstring) [s, fraction of F_d].
        retract_speed_mm_s, retract_s: lift-off speed [mm/s] and duration [s].
        sensor_period_ms, sensor_filter_code: DAQ speed [ms] and filter code (4 = 15 Hz).
        filter_settle_s: wait after setting the filter, before the bias [s].
        bias_check_s, max_bias_residual_n: after the bias, |F| averaged over this long must be
            below this [s, N].
        sensor_grace_s: longest wait for a force record newer than the last one used [s].
        state_grace_s: when the joint state looks older than ``max_state_age_s``, the longest
            wait for a newer one before the stop [s] (the loop's own process may have been
            descheduled while the link's reader thread held fresher states).
        reply_timeout_s: robot link timeout during the loop [s]: how late a reply may be
            (default: the link budget, :data:`LINK_BUDGET_CYCLES` cycles).
        connect_timeout_s: timeout while connecting and reading the first state [s].
        velocity_fraction: JOINT_TRAJ_PT velocity field (fraction of the joints' max speed the
            controller may use; the safety monitor's limit by default).
        start_tolerance_x_mm, max_start_gap_mm, tool_vertical_tol_rad: start-pose checks.
        spin_s: busy-wait before each tick [s].
        max_duration_s: hard limit on the loop [s]; ``None`` = from the profile (approach and
            settle timeouts + track time + retract + 5 s), 5 s in a dry run.
        dry_run: compute and log, send no motion command (module docstring).
    """

    force_d_n: float = 15.0
    dx_mm: float = 0.012
    dt_s: float = 0.010
    p_B_workpiece_m: tuple[float, float, float] = DEFAULT_P_B_WORKPIECE_M
    ball_radius_mm: float = 7.0
    controller_overrides: dict[str, Any] = field(default_factory=dict)
    settle_s: float = 0.5
    settle_band: float = 0.05
    settle_timeout_s: float = 5.0
    approach_timeout_s: float = 3.0
    contact_fraction: float = 0.5
    retract_speed_mm_s: float = 10.0
    retract_s: float = 0.3
    sensor_period_ms: int = 10
    sensor_filter_code: int = 4
    filter_settle_s: float = 0.1
    bias_check_s: float = 0.1
    max_bias_residual_n: float = 1.0
    sensor_grace_s: float = 0.002
    state_grace_s: float = 0.01
    reply_timeout_s: float | None = None
    connect_timeout_s: float = 1.0
    velocity_fraction: float = 0.3
    start_tolerance_x_mm: float = 1.0
    max_start_gap_mm: float = 10.0
    tool_vertical_tol_rad: float = 0.035
    spin_s: float = 0.0005
    max_duration_s: float | None = None
    dry_run: bool = False

    def __post_init__(self) -> None:
        def pos(name: str, allow_zero: bool = False) -> None:
            v = getattr(self, name)
            ok = (
                isinstance(v, int | float)
                and math.isfinite(v)
                and (v >= 0 if allow_zero else v > 0)
            )
            if not ok:
                raise DriverConfigError(
                    f"DriveConfig.{name} must be a finite number {'≥' if allow_zero else '>'} 0, "
                    f"got {v!r}"
                )

        for name in (
            "force_d_n",
            "dx_mm",
            "dt_s",
            "ball_radius_mm",
            "settle_timeout_s",
            "approach_timeout_s",
            "retract_speed_mm_s",
            "max_bias_residual_n",
            "connect_timeout_s",
            "start_tolerance_x_mm",
            "max_start_gap_mm",
            "tool_vertical_tol_rad",
        ):
            pos(name)
        for name in (
            "settle_s",
            "retract_s",
            "filter_settle_s",
            "bias_check_s",
            "sensor_grace_s",
            "state_grace_s",
            "spin_s",
        ):
            pos(name, allow_zero=True)
        if not 0 < self.settle_band < 1 or not 0 < self.contact_fraction < 1:
            raise DriverConfigError("settle_band and contact_fraction must be in (0, 1)")
        if not 0 < self.velocity_fraction <= 1:
            raise DriverConfigError(
                f"velocity_fraction must be in (0, 1], got {self.velocity_fraction!r}"
            )
        if self.reply_timeout_s is not None:
            pos("reply_timeout_s")
        if self.max_duration_s is not None:
            pos("max_duration_s")
        if self.sensor_grace_s >= self.dt_s:
            raise DriverConfigError("sensor_grace_s must be shorter than the cycle dt_s")
        pw = tuple(float(v) for v in self.p_B_workpiece_m)
        if len(pw) != 3 or not all(math.isfinite(v) for v in pw):
            raise DriverConfigError(f"p_B_workpiece_m must be 3 finite values [m], got {pw}")
        object.__setattr__(self, "p_B_workpiece_m", pw)
        if "state_feedback" in self.controller_overrides:
            raise DriverConfigError(
                "the driver always uses state_feedback='commanded' (see controller.py); "
                "remove it from controller_overrides"
            )
        for owned in ("p_B_workpiece_m", "dt_s", "force_d_n", "dx_mm", "ball_radius_mm"):
            if owned in self.controller_overrides:
                raise DriverConfigError(
                    f"controller option {owned!r} is a DriveConfig field; set it there"
                )

    @property
    def reply_budget_s(self) -> float:
        """How late a motion reply may be [s]: ``reply_timeout_s``, else the link budget."""
        return self.reply_timeout_s or LINK_BUDGET_CYCLES * self.dt_s

    def to_dict(self) -> dict[str, Any]:
        """JSON-able copy (for the log header)."""
        return dataclasses.asdict(self)


_TIMING_NAMES = ("period", "lateness", "sensor_wait", "compute", "send", "busy")
_TIMING_COLUMNS = tuple(f"{k}_ms" for k in _TIMING_NAMES)


def _pct(values: Sequence[float], q: float) -> float:
    a = np.asarray(values, dtype=float)
    a = a[np.isfinite(a)]
    return float(np.percentile(a, q)) if a.size else math.nan


@dataclass(frozen=True)
class TimingReport:
    """Cycle timing of a run (all in ms; p50/p99/max over the cycles).

    Attributes:
        cycles: cycles run.
        dt_ms: the nominal period.
        stats: per quantity (``period``, ``jitter`` = |period − dt|, ``lateness``,
            ``sensor_wait``, ``compute``, ``send``, ``busy``) → {"p50", "p99", "p99.9", "max"}.
        missed_deadlines: cycles that ended after the next tick.
        skipped_ticks: ticks dropped because a cycle ran more than a period late.
    """

    cycles: int
    dt_ms: float
    stats: dict[str, dict[str, float]]
    missed_deadlines: int
    skipped_ticks: int

    @classmethod
    def from_samples(
        cls,
        dt_s: float,
        samples: dict[str, Sequence[float]],
        missed_deadlines: int,
        skipped_ticks: int,
    ) -> TimingReport:
        """Build from per-cycle samples [ms] (``period`` gives ``jitter`` too)."""
        dt_ms = dt_s * 1e3
        data = dict(samples)
        data["jitter"] = np.abs(np.asarray(samples.get("period", []), dtype=float) - dt_ms)
        stats = {}
        for name in ("period", "jitter", "lateness", "sensor_wait", "compute", "send", "busy"):
            v = np.asarray(data.get(name, []), dtype=float)
            stats[name] = {
                "p50": _pct(v, 50),
                "p99": _pct(v, 99),
                "p99.9": _pct(v, 99.9),
                "max": float(np.nanmax(v)) if v.size and np.isfinite(v).any() else math.nan,
            }
        n = int(np.isfinite(np.asarray(samples.get("busy", []), dtype=float)).sum())
        return cls(n, dt_ms, stats, missed_deadlines, skipped_ticks)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able copy."""
        return dataclasses.asdict(self)

    def format(self) -> str:
        """A small text table."""
        lines = [
            f"cycle timing over {self.cycles} cycles (dt = {self.dt_ms:g} ms): "
            f"{self.missed_deadlines} missed deadlines, {self.skipped_ticks} skipped ticks",
            f"  {'[ms]':<12}{'p50':>9}{'p99':>9}{'p99.9':>9}{'max':>9}",
        ]
        for name, s in self.stats.items():
            p999 = s.get("p99.9", math.nan)
            lines.append(
                f"  {name:<12}{s['p50']:>9.3f}{s['p99']:>9.3f}{p999:>9.3f}{s['max']:>9.3f}"
            )
        return "\n".join(lines)


@dataclass(frozen=True)
class DriveResult:
    """The outcome of :meth:`Driver.run`.

    Attributes:
        reason: why it ended (:attr:`StopReason.COMPLETED` for a normal end).
        detail: the human-readable cause.
        cycles: control cycles run.
        stop_sent: whether the stop (sequence −4) was sent and acknowledged.
        timing: the :class:`TimingReport`.
        track: force statistics over the track cycles outside the profile's trim windows:
            {"n", "mean_n", "std_n", "var_n2", "max_n", "min_n"} (F_n [N]).
        sensor: the sensor client's counters; robot: the link's counters.
        log_path: the drive log.
        dry_run: whether it was a dry run.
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


# =============================================================================================
# log file


class DriveLog:
    """Per-cycle log, one line per cycle, flushed as written.

    ``.jsonl`` → JSON lines (``{"type": "header"|"cycle"|"summary", ...}``); anything else → CSV
    with ``# header {json}`` and ``# summary {json}`` comment lines around the table
    (``pandas.read_csv(path, comment="#")`` reads it).

    Args:
        path: the file (its folder is created).
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.jsonl = self.path.suffix.lower() == ".jsonl"
        self._fh: IO[str] | None = open(  # noqa: SIM115 - closed by close()
            self.path, "w", encoding="utf-8", newline=""
        )
        self._csv = csv.writer(self._fh, lineterminator="\n")
        self._cells: list[str] = [""] * len(LOG_COLUMNS)  # reused by every row
        self.rows = 0

    def _write(self, line: str) -> None:
        if self._fh is None:
            raise DriverConfigError(f"drive log {self.path} is closed")
        self._fh.write(line + "\n")
        self._fh.flush()

    def header(self, meta: dict[str, Any]) -> None:
        """Write the run's configuration (first line) and, for CSV, the column names."""
        if self.jsonl:
            self._write(json.dumps({"type": "header", **meta}, default=str))
        else:
            self._write("# header " + json.dumps(meta, default=str))
            self._write_cells(LOG_COLUMNS)

    def row(self, values: dict[str, Any]) -> None:
        """Write one cycle (missing columns are empty / null)."""
        if self.jsonl:
            rec = {"type": "cycle"}
            for c in LOG_COLUMNS:
                v = values.get(c)
                rec[c] = None if isinstance(v, float) and not math.isfinite(v) else v
            self._write(json.dumps(rec))
        else:
            cells = self._cells
            for i, c in enumerate(LOG_COLUMNS):
                cells[i] = _csv_cell(values.get(c))
            self._write_cells(cells)
        self.rows += 1

    def _write_cells(self, cells: Sequence[str]) -> None:
        if self._fh is None:
            raise DriverConfigError(f"drive log {self.path} is closed")
        self._csv.writerow(cells)
        self._fh.flush()

    def summary(self, summary: dict[str, Any]) -> None:
        """Write the end-of-run summary (last line)."""
        if self.jsonl:
            self._write(json.dumps({"type": "summary", **summary}, default=str))
        else:
            self._write("# summary " + json.dumps(summary, default=str))

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


def _csv_cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.9g}"
    return str(v)


def read_drive_log(path: str | os.PathLike[str]) -> tuple[dict, list[dict[str, Any]], dict | None]:
    """Read a drive log back: (header, cycle rows, summary or ``None`` if the run died first).

    CSV cells come back as float (or '' → ``None``; ``phase``/``event`` as str, ``cycle``/
    ``flags`` as int).
    """
    p = Path(path)
    header: dict = {}
    summary: dict | None = None
    rows: list[dict[str, Any]] = []
    lines = p.read_text(encoding="utf-8").splitlines()
    if p.suffix.lower() == ".jsonl":
        for ln in lines:
            if not ln.strip():
                continue
            rec = json.loads(ln)
            kind = rec.pop("type")
            if kind == "header":
                header = rec
            elif kind == "summary":
                summary = rec
            else:
                rows.append(rec)
        return header, rows, summary
    table: list[str] = []
    for ln in lines:
        if ln.startswith("# header "):
            header = json.loads(ln[len("# header ") :])
        elif ln.startswith("# summary "):
            summary = json.loads(ln[len("# summary ") :])
        elif ln:
            table.append(ln)
    reader = csv.reader(table)
    cols = next(reader, None)
    if cols is not None:
        for cells in reader:
            rec: dict[str, Any] = {}
            for c, v in zip(cols, cells, strict=True):
                if c in ("phase", "event"):
                    rec[c] = v
                elif c in ("cycle", "flags", "sensor_seq"):
                    rec[c] = int(v) if v else None
                else:
                    rec[c] = float(v) if v else None
            rows.append(rec)
    return header, rows, summary


# =============================================================================================
# the driver


class _Stop(Exception):  # noqa: N818 - internal control flow: the run ends with this reason
    def __init__(self, reason: StopReason, detail: str) -> None:
        super().__init__(detail)
        self.reason = reason
        self.detail = detail


def _reason_for(exc: BaseException) -> tuple[StopReason, str]:
    """Map an exception raised in the loop to a stop reason."""
    if isinstance(exc, SafetyViolation):
        return exc.reason, exc.detail
    if isinstance(exc, _Stop):
        return exc.reason, exc.detail
    if isinstance(exc, SafetyStop):  # the robot's status forbids motion (e-stop, error)
        return StopReason.ROBOT_STATUS, str(exc)
    if isinstance(exc, RobotReplyError):
        return StopReason.ROBOT_FAILURE, str(exc)
    if isinstance(exc, RobotTimeout):
        return StopReason.ROBOT_TIMEOUT, str(exc)
    if isinstance(exc, RobotConnectionLost):
        return StopReason.ROBOT_LOST, str(exc)
    if isinstance(exc, SensorUnreachable):
        return StopReason.SENSOR_LOST, str(exc)
    if isinstance(exc, ControllerError | ValueError):
        return StopReason.CONTROLLER_ERROR, str(exc)
    raise exc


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
                max_force_n=2.5 * cfg.force_d_n,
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
            R_B_tool_desired=_R_DOWN,
            state_feedback="commanded",
            **cfg.controller_overrides,
        )
        self.log_path = None if log_path is None else Path(log_path)
        self._stop_request = threading.Event()
        self._stop_request_reason = StopReason.INTERRUPTED
        self._lock = threading.Lock()
        self._progress: dict[str, Any] = {"cycle": 0, "phase": "idle"}
        self.controller: PriorVelocityController | None = None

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
        dlog = DriveLog(self.log_path) if self.log_path is not None else None
        self._dlog = dlog
        # preallocated for the whole run (no per-cycle allocation; the newest are kept beyond)
        self._timing = TimingRecorder(
            _TIMING_NAMES, capacity=int(self._max_duration() / cfg.dt_s) + 1000
        )
        self._missed = 0
        self._skipped = 0
        self._track_forces: list[float] = []
        self._cycles = 0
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
        except (SafetyViolation, _Stop) as exc:
            reason, detail = _reason_for(exc)
        except DriverConfigError as exc:
            config_error = exc
            reason, detail = StopReason.CONTROLLER_ERROR, str(exc)
        except DriverError as exc:
            reason, detail = _reason_for(exc)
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
                {k: self._timing.values(k) for k in _TIMING_NAMES},
                self._missed,
                self._skipped,
            ),
            track=self._track_stats(),
            sensor=dataclasses.asdict(self.sensor.stats),
            robot=_link_stats(self.robot),
            log_path=self.log_path,
            dry_run=cfg.dry_run,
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
            "schema": "surftrack-drive-log/1",
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "profile": {
                "name": prof.name,
                "sha256": prof.sha256,
                "contact_start_mm": prof.contact_start_mm,
                "contact_end_mm": prof.contact_end_mm,
                "trim_windows_mm": [list(w) for w in prof.trim_windows_mm],
            },
            "config": self.config.to_dict(),
            "limits": {
                **{k: v for k, v in dataclasses.asdict(self.limits).items() if k != "workspace"},
                "workspace": None
                if self.limits.workspace is None
                else dataclasses.asdict(self.limits.workspace),
            },
            "gains": self.gains.describe(),
            "flags": {f.name: int(f.value) for f in CycleFlag if f.value},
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
            raise _Stop(StopReason.SENSOR_STALE, f"no force record after start: {exc}") from exc
        forces = [first.force_n]
        end = time.monotonic() + cfg.bias_check_s
        while time.monotonic() < end:
            with contextlib.suppress(SensorTimeout):
                forces.append(ft.read(timeout_s=max(cfg.dt_s * 5, 0.02)).force_n)
        mean = np.mean(np.asarray(forces, dtype=float), axis=0)
        residual = float(np.linalg.norm(mean))
        log.info("sensor biased: residual |F| = %.3f N over %d records", residual, len(forces))
        if not math.isfinite(residual) or residual > cfg.max_bias_residual_n:
            raise _Stop(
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
        cos = 0.5 * (float(np.trace(_R_DOWN.T @ np.asarray(R))) - 1.0)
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

    def _max_duration(self) -> float:
        cfg = self.config
        if cfg.max_duration_s is not None:
            return cfg.max_duration_s
        if cfg.dry_run:
            return 5.0
        prof = self.profile
        track_s = (prof.contact_end_mm - prof.contact_start_mm + cfg.start_tolerance_x_mm) / (
            cfg.dx_mm / cfg.dt_s
        )
        return cfg.approach_timeout_s + cfg.settle_timeout_s + track_s + cfg.retract_s + 5.0

    def _loop(self, q0: np.ndarray) -> tuple[StopReason, str]:
        cfg = self.config
        kin = self.kin
        mon = self.monitor
        ft = self.sensor
        robot = self.robot
        dt = cfg.dt_s
        fd = cfg.force_d_n
        prof = self.profile
        trims = [tuple(w) for w in prof.trim_windows_mm]
        x0 = mon.tool_position_mm(q0)[0]
        ctrl = PriorVelocityController(kin, prof, self.gains.initial(x0), self.controller_config)
        ctrl.reset(q0, x_start_mm=x0)
        ctrl.dx_mm = 0.0
        self.controller = ctrl
        mon.reset()
        src = self.gains
        interval = src.decision_interval
        window: list[float] = []
        twist_up = np.array([0.0, 0.0, cfg.retract_speed_mm_s * 1e-3, 0.0, 0.0, 0.0])
        dry = cfg.dry_run
        vf = cfg.velocity_fraction
        max_dur = self._max_duration()
        state_limit = self.limits.max_state_age_s
        refresh = getattr(robot, "wait_joint_state_newer", None)

        phase = "approach"
        end_reason, end_detail = StopReason.COMPLETED, "profile finished"
        t_contact: float | None = None
        t_in_band: float | None = None
        t_retract = 0.0
        q_prev = q0.copy()
        last_seq: int | None = None
        rec = ft.latest
        res: CycleResult | None = None
        track_cycles = 0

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
            row: dict[str, Any] = {"cycle": n, "t_s": t_s, "phase": phase}
            flags = CycleFlag.DEADLINE_MISSED if missed_prev else CycleFlag.NONE
            if dry:
                flags |= CycleFlag.DRY_RUN
            row["lateness_ms"] = (t_wake - deadline) * 1e3
            row["period_ms"] = (t_wake - prev_wake) * 1e3
            prev_wake = t_wake
            sent = False
            try:
                # ---- inputs
                new = ft.read_latest()
                fresh = new is not None and new.rdt_sequence != last_seq
                if not fresh and cfg.sensor_grace_s > 0:
                    try:
                        new = ft.read(timeout_s=cfg.sensor_grace_s)
                        fresh = new.rdt_sequence != last_seq
                    except SensorTimeout:
                        pass
                if new is not None:
                    rec = new
                t_in = time.perf_counter()
                row["sensor_wait_ms"] = (t_in - t_wake) * 1e3
                if rec is None:
                    raise _Stop(StopReason.SENSOR_STALE, "no force record at all")
                last_seq = rec.rdt_sequence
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
                js = robot.read_joint_state()
                age = time.monotonic() - js.stamp_s
                if age > state_limit and refresh is not None:
                    # this process may have been descheduled itself: let the link's reader hand
                    # over what arrived meanwhile before the state is judged stale
                    js = refresh(js.stamp_s, cfg.state_grace_s)
                    age = time.monotonic() - js.stamp_s
                q_meas = np.asarray(js.q_rad, dtype=float)
                row["state_age_ms"] = age * 1e3
                row.update({f"q_meas_{i + 1}": float(v) for i, v in enumerate(q_meas)})
                mon.check_state_age(age, n)
                row["tracking_mm"] = mon.check_tracking(q_meas, q_prev, n)
                mon.check_deadline(missed_prev, n)

                # ---- requests to end: force limit (retract), stop request, time limit
                mag = mon.force_exceeded(f_S)
                if mag is not None:
                    flags |= CycleFlag.FORCE_LIMIT
                if phase in ("approach", "track"):
                    cause = None
                    if mag is not None:
                        cause = (
                            StopReason.FORCE_LIMIT,
                            f"|F| = {mag:.1f} N above the limit {self.limits.max_force_n:.1f} N",
                        )
                    elif self._stop_request.is_set():
                        cause = (self._stop_request_reason, "stop requested")
                    elif t_s > max_dur and not dry:
                        cause = (StopReason.MAX_DURATION, f"run longer than {max_dur:.1f} s")
                    if cause is not None:
                        log.warning("%s: %s; retracting", cause[0].value, cause[1])
                        end_reason, end_detail = cause
                        phase = "retract"
                        t_retract = t_s
                        row["event"] = f"retract:{cause[0].value}"
                if dry and (t_s > max_dur or self._stop_request.is_set()):
                    if self._stop_request.is_set():
                        end_reason, end_detail = self._stop_request_reason, "stop requested"
                    else:
                        end_detail = f"dry run of {max_dur:.1f} s finished"
                    phase = "done"
                row["phase"] = phase  # the phase this cycle's command belongs to

                # ---- command
                if phase in ("approach", "track"):
                    g = src.per_cycle(ctrl.x_d_mm)
                    if g is not None:
                        ctrl.set_gains(g)
                    if dry:
                        ctrl.reset(q_meas, x_start_mm=ctrl.x_d_mm)
                        if phase == "approach":
                            ctrl.dx_mm = 0.0
                    res = ctrl.step(q_meas, f_S)
                    q_cmd = np.array(res.q_cmd_rad, dtype=float)
                    flags |= _controller_flags(res)
                    row.update(
                        x_d_mm=res.x_d_mm,
                        x_c_mm=res.x_c_mm,
                        z_c_mm=res.z_c_mm,
                        force_n=res.force_n_n,
                    )
                elif phase == "retract":
                    base = q_meas if dry else q_prev
                    q_cmd = base + kin.joint_increment(base, twist_up, dt)
                    if res is not None:
                        row["x_d_mm"] = ctrl.x_d_mm
                else:  # done (dry run end)
                    q_cmd = None
                gn = ctrl.gains
                row.update(eps=gn.eps, kp=gn.kp, ki=gn.ki, kd=gn.kd)
                if q_cmd is not None:
                    row.update({f"q_cmd_{i + 1}": float(v) for i, v in enumerate(q_cmd)})
                    p_cmd = mon.check_command(q_cmd, q_meas if dry else q_prev, n)
                    row.update(tool_x_mm=p_cmd[0], tool_y_mm=p_cmd[1], tool_z_mm=p_cmd[2])
                t_ready = time.perf_counter()
                row["compute_ms"] = (t_ready - t_in) * 1e3

                # ---- send
                if q_cmd is not None and not dry:
                    robot.send_joint_target(q_cmd, vf, dt)
                    sent = True
                    q_prev = q_cmd
                t_sent = time.perf_counter()
                row["send_ms"] = (t_sent - t_ready) * 1e3 if sent else math.nan
                if not sent:
                    flags |= CycleFlag.NOT_SENT

                # ---- phases, tuner decisions (in the cycle's slack)
                if phase == "approach" and res is not None:
                    f_n = res.force_n_n
                    if t_contact is None and f_n > cfg.contact_fraction * fd:
                        t_contact = t_s
                        log.info("touchdown at %.3f s (F_n = %.2f N)", t_s, f_n)
                    if abs(f_n - fd) > cfg.settle_band * fd:
                        t_in_band = None
                    elif t_in_band is None:
                        t_in_band = t_s
                    settled = t_in_band is not None and t_s - t_in_band >= cfg.settle_s
                    if t_contact is not None and (
                        settled or t_s - t_contact >= cfg.settle_timeout_s
                    ):
                        phase = "track"
                        ctrl.dx_mm = cfg.dx_mm
                        row["event"] = "track"
                        log.info("settled at %.3f s: tracking", t_s)
                        if interval is not None:
                            flags |= CycleFlag.DECISION
                            ctrl.set_gains(
                                src.decide(self._observation(q_meas, [f_n] * interval, src))
                            )
                    elif t_contact is None and t_s > cfg.approach_timeout_s and not dry:
                        raise _Stop(
                            StopReason.APPROACH_TIMEOUT,
                            f"no contact (F_n > {cfg.contact_fraction * fd:.1f} N) within "
                            f"{cfg.approach_timeout_s} s",
                        )
                elif phase == "track" and res is not None:
                    track_cycles += 1
                    x = res.x_d_mm
                    if not any(lo <= x <= hi for lo, hi in trims):
                        self._track_forces.append(res.force_n_n)
                    if interval is not None:
                        window.append(res.force_n_n)
                        if track_cycles % interval == 0:
                            flags |= CycleFlag.DECISION
                            ctrl.set_gains(src.decide(self._observation(q_meas, window, src)))
                            window = []
                    if ctrl.x_d_mm >= prof.contact_end_mm:
                        phase = "retract"
                        t_retract = t_s
                        row["event"] = "retract"
                elif phase == "retract" and t_s - t_retract >= cfg.retract_s - 1e-9:
                    phase = "done"
            except (SafetyViolation, _Stop, DriverError, ControllerError, ValueError) as exc:
                reason, detail = _reason_for(exc)
                flags |= CycleFlag.STOP
                if not sent:
                    flags |= CycleFlag.NOT_SENT
                row["event"] = reason.value
                self._finish_row(row, flags, t_wake, missed=False)
                raise _Stop(reason, detail) from exc

            done = phase == "done"
            if done:
                flags |= CycleFlag.STOP
                row["event"] = row.get("event") or end_reason.value
            missed_prev = self._finish_row(
                row, flags, t_wake, missed=None, next_deadline=t0 + (tick + 1) * dt
            )
            self._set_progress(n, phase)
            if done:
                return end_reason, end_detail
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
        self._timing.record(*(row.get(k, math.nan) for k in _TIMING_COLUMNS))
        if self._dlog is not None:
            self._dlog.row(row)
        return missed

    def _observation(
        self, q_meas: np.ndarray, forces: Sequence[float], src: GainSource
    ) -> np.ndarray:
        cfg = self.config
        x, _, z = self.monitor.tool_position_mm(q_meas)
        return build_observation(
            np.asarray(forces, dtype=float),
            x,
            z,
            self.profile,
            src.action,
            cfg.force_d_n,
            cfg.dx_mm,
            cfg.ball_radius_mm,
        )

    def _track_stats(self) -> dict[str, float]:
        f = np.asarray(self._track_forces, dtype=float)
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


def _controller_flags(res: CycleResult) -> CycleFlag:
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


def _link_stats(robot: RobotLink) -> dict[str, int]:
    stats = getattr(robot, "stats", None)
    if stats is None:
        return {}
    with contextlib.suppress(TypeError):
        return dataclasses.asdict(stats)
    return {}
