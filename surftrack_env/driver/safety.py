"""Safety rules of the real-robot driver, checked every 10 ms cycle independently of the controller.

The controller (:mod:`surftrack_env.controller`) already scales its joint increments and clamps
its targets; the :class:`SafetyMonitor` re-checks what the driver reads and what it is about to
send with its own limits and **refuses** anything outside them (it never repairs a command). A
violation raises :class:`SafetyViolation` (a :class:`~.errors.SafetyStop`) whose
:class:`StopReason` says what happened; the driver then retracts (force limit) or stops
(everything else), sends the stop (sequence −4) where the robot link is still up, and closes.

Rules (defaults in :class:`SafetyLimits`):

* **Force**: |F| (magnitude of the measured force in the sensor frame) above ``max_force_n``
  → retract straight up, then stop (:attr:`StopReason.FORCE_LIMIT`).
* **Sensor**: no new record for ``sensor_stale_cycles`` cycles in a row (``SENSOR_STALE``);
  more than ``sensor_loss_fraction`` of the last ``sensor_loss_window`` cycles without a new
  record (``SENSOR_LOSS``); a non-finite value (``SENSOR_INVALID``); a nonzero status word
  (``SENSOR_STATUS``); the socket unreachable (``SENSOR_LOST``, raised by the driver).
* **Robot**: joint state older than ``max_state_age_s`` (``ROBOT_STATE_STALE``); a lost socket,
  a reply timeout, a FAILURE reply, a status that forbids motion (raised by the driver from the
  link's exceptions: ``ROBOT_LOST``, ``ROBOT_TIMEOUT``, ``ROBOT_FAILURE``, ``ROBOT_STATUS``).
* **Command**: every joint target finite and inside [q_min + margin, q_max − margin]
  (``JOINT_LIMIT``); every joint speed |Δq|/Δt ≤ ``max_joint_speed_fraction`` × v_max
  (``JOINT_VELOCITY``); the tool ball centre of the target (forward kinematics) inside the
  :class:`WorkspaceBox` (``WORKSPACE``).
* **Tracking**: the measured tool position within ``max_tracking_error_mm`` of the previous
  command's, and every joint within ``max_tracking_error_rad`` (``TRACKING_ERROR``); off in a
  dry run (the arm does not move there).
* **Timing**: more than ``max_overrun_fraction`` of the last ``overrun_window`` cycles overran
  their deadline (``OVERRUN``): the PC cannot hold the control rate. One stall of this process
  makes the few cycles after it late too (each starts late); it is not counted as a failure of
  the rate, and what it may do to the inputs is bounded by the sensor and state age rules.

Units: forces N, positions mm in the workpiece frame {P} (docs/conventions.md), joints rad,
joint speeds rad/s, times s.
"""

from __future__ import annotations

import collections
import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import numpy as np

from ..common.limits import Interval, Limit, LimitedConfig, positive_number
from ..paper import BALL_RADIUS_MM, DT_S
from ..setpoint import FORCE_STOP_N
from .errors import DriverConfigError, SafetyStop

__all__ = [
    "CycleFlag",
    "SafetyLimits",
    "SafetyMonitor",
    "SafetyViolation",
    "StopReason",
    "WorkspaceBox",
]


class StopReason(str, enum.Enum):
    """Why a run ended. ``COMPLETED`` is the only normal end."""

    COMPLETED = "completed"
    FORCE_LIMIT = "force_limit"
    SENSOR_STALE = "sensor_stale"
    SENSOR_LOSS = "sensor_loss"
    SENSOR_INVALID = "sensor_invalid"
    SENSOR_STATUS = "sensor_status"
    SENSOR_LOST = "sensor_lost"
    ROBOT_LOST = "robot_lost"
    ROBOT_TIMEOUT = "robot_timeout"
    ROBOT_FAILURE = "robot_failure"
    ROBOT_STATUS = "robot_status"
    ROBOT_STATE_STALE = "robot_state_stale"
    JOINT_LIMIT = "joint_limit"
    JOINT_VELOCITY = "joint_velocity"
    WORKSPACE = "workspace"
    TRACKING_ERROR = "tracking_error"
    CONTROLLER_ERROR = "controller_error"
    START_POSE = "start_pose"
    APPROACH_TIMEOUT = "approach_timeout"
    OVERRUN = "overrun"
    MAX_DURATION = "max_duration"
    INTERRUPTED = "interrupted"


class CycleFlag(enum.IntFlag):
    """Per-cycle bits written to the drive log (``flags`` column)."""

    NONE = 0
    SENSOR_STALE = 1 << 0  # no new force record this cycle (the previous one was used)
    SENSOR_STATUS = 1 << 1  # the record's status word is nonzero
    FORCE_LIMIT = 1 << 2  # |F| above the limit this cycle
    INTEGRAL_CLAMPED = 1 << 3  # controller saturations (CycleResult)
    SPEED_CLAMPED = 1 << 4
    JOINT_VELOCITY_SCALED = 1 << 5
    JOINT_LIMIT_CLAMPED = 1 << 6
    DEADLINE_MISSED = 1 << 7  # the previous cycle ended after this cycle's deadline
    DRY_RUN = 1 << 8  # the command was computed, not sent
    NOT_SENT = 1 << 9  # no command sent this cycle (refused or link down)
    STOP = 1 << 10  # the run stopped in this cycle (see the event column)
    DECISION = 1 << 11  # the tuner made a decision this cycle (ONNX policy)


class SafetyViolation(SafetyStop):
    """A safety rule was broken; the driver stops (after a retract for ``FORCE_LIMIT``).

    Attributes:
        reason: the :class:`StopReason`.
        detail: what was measured against which limit.
        cycle: the control cycle it happened in (``None`` before the loop).
        status: the robot status when the reason is ``ROBOT_STATUS``, else ``None``.
    """

    def __init__(
        self, reason: StopReason, detail: str, *, cycle: int | None = None, status: Any = None
    ) -> None:
        super().__init__(f"{reason.value}: {detail}", status=status)
        self.reason = reason
        self.detail = detail
        self.cycle = cycle


def _finite_positive(name: str, value: float, *, allow_zero: bool = False) -> float:
    """``value`` as a float if finite and > 0 (≥ 0 with ``allow_zero``), else
    :class:`~.errors.DriverConfigError` naming ``name``."""
    return positive_number(name, value, allow_zero=allow_zero, error=DriverConfigError)


@dataclass(frozen=True, slots=True)
class WorkspaceBox:
    """Axis-aligned box the tool ball centre must stay in, in the workpiece frame {P} [mm].

    Attributes:
        x_mm, y_mm, z_mm: (low, high) along each axis of {P} (x feed, z up).
    """

    x_mm: tuple[float, float]
    y_mm: tuple[float, float]
    z_mm: tuple[float, float]

    def __post_init__(self) -> None:
        for name in ("x_mm", "y_mm", "z_mm"):
            lo, hi = (float(v) for v in getattr(self, name))
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise DriverConfigError(
                    f"workspace {name} must be (low, high) finite with low < high [mm], "
                    f"got {getattr(self, name)!r}"
                )
            object.__setattr__(self, name, (lo, hi))

    @classmethod
    def around_profile(
        cls,
        profile: Any,
        ball_radius_mm: float = BALL_RADIUS_MM,
        *,
        margin_x_mm: float = 5.0,
        margin_y_mm: float = 5.0,
        below_mm: float = 3.0,
        above_mm: float = 25.0,
    ) -> WorkspaceBox:
        """The default box: the contact range ± ``margin_x_mm``, y = 0 ± ``margin_y_mm``, and
        from ``below_mm`` under the lowest ball-centre height on the surface (contact at ~1 mm
        penetration is normal, 3 mm is ~60 N on the calibrated part: the force limit trips
        first) to ``above_mm`` over the highest (room for the start gap and the retract)."""
        x0 = float(profile.contact_start_mm) - margin_x_mm
        x1 = float(profile.contact_end_mm) + margin_x_mm
        xs = np.linspace(x0, x1, 400)
        zc = np.asarray(profile.centre_height_at(xs, ball_radius_mm), dtype=float)
        return cls(
            (x0, x1),
            (-margin_y_mm, margin_y_mm),
            (float(zc.min()) - below_mm, float(zc.max()) + above_mm),
        )

    def violation(self, p_mm: Sequence[float]) -> str | None:
        """``None`` if ``p_mm`` (x, y, z in {P} [mm]) is inside, else a description."""
        for axis, v, (lo, hi) in zip("xyz", p_mm, (self.x_mm, self.y_mm, self.z_mm), strict=True):
            if not (lo <= v <= hi):  # NaN fails too
                return f"tool {axis} = {v:.3f} mm outside [{lo:.3f}, {hi:.3f}] mm in {{P}}"
        return None


@dataclass(frozen=True, slots=True)
class SafetyLimits(LimitedConfig, error=DriverConfigError):
    """The monitor's limits (see the module docstring for each rule).

    Attributes:
        max_force_n: |F| limit [N] (the env's safety termination is 2.5 F_d), inside the
            sensor's rated range (:data:`surftrack_env.setpoint.FORCE_STOP_N`, (0, 200]).
        sensor_stale_cycles: cycles in a row without a new force record before a stop (≥ 1).
        sensor_loss_window: cycles over which the loss fraction is counted (≥ 1).
        sensor_loss_fraction: largest fraction of that window allowed without a new record.
        max_state_age_s: oldest joint state accepted [s]: one 20 ms period of the VAL3's
            ~50 Hz stream plus the 50 ms link budget (docs/driver.md, "Link-timing policy").
        joint_limit_margin_rad: targets must stay this far inside the joint limits [rad]
            (the controller clamps at 0.02 rad; this re-check uses half of it by default).
        max_joint_speed_fraction: joint speed limit as a fraction of v_max (controller: 0.25).
        max_tracking_error_mm: tool-position tracking limit [mm] (measured vs commanded).
        max_tracking_error_rad: joint tracking limit [rad].
        overrun_window: cycles over which overruns are counted (≥ 1).
        max_overrun_fraction: largest fraction of that window allowed to overrun (the 51st
            overrun within 100 cycles stops by default: the loop then runs at under 2/3 of its
            rate; a slow host's bursts of CPU steal made up to 21 of 100 cycles late in runs
            that tracked as well as in-process, docs/driver.md).
        workspace: the tool box in {P}, or ``None`` for none (not recommended).
    """

    LIMITS: ClassVar[dict[str, Limit]] = {
        "max_force_n": FORCE_STOP_N,
        "sensor_stale_cycles": Interval(1, math.inf, hi_open=True, integer=True),
        "sensor_loss_window": Interval(1, math.inf, hi_open=True, integer=True),
        "sensor_loss_fraction": Interval(0.0, 1.0, hi_open=True),
        "max_state_age_s": Interval(0.0, math.inf, lo_open=True, hi_open=True),
        "joint_limit_margin_rad": Interval(0.0, math.inf, hi_open=True),
        "max_joint_speed_fraction": Interval(0.0, 1.0, lo_open=True),
        "max_tracking_error_mm": Interval(0.0, math.inf, lo_open=True, hi_open=True),
        "max_tracking_error_rad": Interval(0.0, math.inf, lo_open=True, hi_open=True),
        "overrun_window": Interval(1, math.inf, hi_open=True, integer=True),
        "max_overrun_fraction": Interval(0.0, 1.0, hi_open=True),
    }

    max_force_n: float
    sensor_stale_cycles: int = 5
    sensor_loss_window: int = 100
    sensor_loss_fraction: float = 0.2
    max_state_age_s: float = 0.07
    joint_limit_margin_rad: float = 0.01
    max_joint_speed_fraction: float = 0.3
    max_tracking_error_mm: float = 3.0
    max_tracking_error_rad: float = 0.05
    overrun_window: int = 100
    max_overrun_fraction: float = 0.5
    workspace: WorkspaceBox | None = None

    def __post_init__(self) -> None:
        LimitedConfig.__post_init__(self)  # not super(): this is a slots dataclass (Python < 3.14)
        if self.workspace is not None and not isinstance(self.workspace, WorkspaceBox):
            raise DriverConfigError("workspace must be a WorkspaceBox or None")


class _Kinematics(Protocol):
    q_min_rad: np.ndarray
    q_max_rad: np.ndarray
    v_max_rad_s: np.ndarray

    def tool_pose(self, q_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


class SafetyMonitor:
    """Checks the driver's inputs and commands against :class:`SafetyLimits` every cycle.

    Args:
        limits: the limits.
        kinematics: ``TX90Kinematics`` (joint limits, speeds, forward kinematics; SI).
        p_B_workpiece_m: origin of {P} in the base frame [m] (axes parallel to {B}).
        dt_s: control period [s].
        enforce_tracking: check the tracking error (off in a dry run).
    """

    def __init__(
        self,
        limits: SafetyLimits,
        kinematics: _Kinematics,
        p_B_workpiece_m: Sequence[float],
        dt_s: float = DT_S,
        *,
        enforce_tracking: bool = True,
    ) -> None:
        self.limits = limits
        self.kin = kinematics
        pw = np.asarray(p_B_workpiece_m, dtype=float)
        if pw.shape != (3,) or not np.all(np.isfinite(pw)):
            raise DriverConfigError(f"p_B_workpiece_m must be 3 finite values [m], got {pw}")
        self._pw = [float(v) for v in pw]
        self.dt_s = _finite_positive("dt_s", dt_s)
        self.enforce_tracking = enforce_tracking
        m = limits.joint_limit_margin_rad
        self._q_lo = [float(v) + m for v in kinematics.q_min_rad]
        self._q_hi = [float(v) - m for v in kinematics.q_max_rad]
        self._dq_max = [
            limits.max_joint_speed_fraction * float(v) * self.dt_s for v in kinematics.v_max_rad_s
        ]
        self.reset()

    def reset(self) -> None:
        """Forget the counters (new run)."""
        self._stale_run = 0
        # cycle numbers of the newest overruns: one more than the window allows
        self._overruns: collections.deque[int] = collections.deque(maxlen=self._overrun_limit() + 1)
        self._fresh_window: collections.deque[bool] = collections.deque(
            maxlen=self.limits.sensor_loss_window
        )
        self._stale_in_window = 0

    # ------------------------------------------------------------------ helpers

    def tool_position_mm(self, q_rad: np.ndarray) -> tuple[float, float, float]:
        """Tool ball centre of ``q_rad`` in {P} [mm] (forward kinematics)."""
        p, _ = self.kin.tool_pose(q_rad)
        pw = self._pw
        return (
            (float(p[0]) - pw[0]) * 1e3,
            (float(p[1]) - pw[1]) * 1e3,
            (float(p[2]) - pw[2]) * 1e3,
        )

    # ------------------------------------------------------------------ sensor

    def check_sensor(
        self, fresh: bool, force_S_n: Sequence[float], status: int, cycle: int
    ) -> CycleFlag:
        """One cycle's force reading.

        Args:
            fresh: whether a new record arrived this cycle.
            force_S_n: the force (Fx, Fy, Fz) [N] in {S} used this cycle (the newest record's).
            status: that record's status word.
            cycle: the cycle number (for the message).

        Returns:
            The flags to log (``SENSOR_STALE`` when not fresh).

        Raises:
            SafetyViolation: ``SENSOR_STALE``, ``SENSOR_LOSS``, ``SENSOR_INVALID`` or
                ``SENSOR_STATUS``.
        """
        lim = self.limits
        flags = CycleFlag.NONE
        win = self._fresh_window
        if len(win) == win.maxlen and not win[0]:
            self._stale_in_window -= 1
        win.append(fresh)
        if fresh:
            self._stale_run = 0
        else:
            self._stale_run += 1
            self._stale_in_window += 1
            flags |= CycleFlag.SENSOR_STALE
            if self._stale_run >= lim.sensor_stale_cycles:
                raise SafetyViolation(
                    StopReason.SENSOR_STALE,
                    f"no new force record for {self._stale_run} cycles "
                    f"({self._stale_run * self.dt_s * 1e3:.0f} ms; limit "
                    f"{lim.sensor_stale_cycles}): sensor stalled or cable lost",
                    cycle=cycle,
                )
            if (
                len(win) == win.maxlen
                and self._stale_in_window > lim.sensor_loss_fraction * win.maxlen
            ):
                raise SafetyViolation(
                    StopReason.SENSOR_LOSS,
                    f"{self._stale_in_window} of the last {win.maxlen} cycles had no new force "
                    f"record (limit {lim.sensor_loss_fraction:.0%}): the sensor link is losing "
                    "packets",
                    cycle=cycle,
                )
        fx, fy, fz = (float(v) for v in force_S_n[:3])
        if not math.isfinite(fx + fy + fz):
            raise SafetyViolation(
                StopReason.SENSOR_INVALID,
                f"force reading is not finite: {(fx, fy, fz)}",
                cycle=cycle,
            )
        if status != 0:
            raise SafetyViolation(
                StopReason.SENSOR_STATUS,
                f"force record status 0x{int(status):08X} (nonzero = sensor warning/error, e.g. "
                "overload): check the sensor",
                cycle=cycle,
            )
        return flags

    def force_exceeded(self, force_S_n: Sequence[float]) -> float | None:
        """|F| [N] if it is above ``max_force_n`` (the driver retracts), else ``None``."""
        fx, fy, fz = (float(v) for v in force_S_n[:3])
        mag = math.sqrt(fx * fx + fy * fy + fz * fz)
        return mag if mag > self.limits.max_force_n else None

    # ------------------------------------------------------------------ robot state

    def check_state_age(self, age_s: float, cycle: int) -> None:
        """Raise ``ROBOT_STATE_STALE`` if the joint state is older than ``max_state_age_s``."""
        if not age_s <= self.limits.max_state_age_s:
            raise SafetyViolation(
                StopReason.ROBOT_STATE_STALE,
                f"joint state is {age_s * 1e3:.0f} ms old (limit "
                f"{self.limits.max_state_age_s * 1e3:.0f} ms): the controller stopped streaming",
                cycle=cycle,
            )

    def check_tracking(
        self, q_meas_rad: np.ndarray, q_cmd_prev_rad: np.ndarray, cycle: int
    ) -> float:
        """Tracking error of the measured joints against the previous command.

        Returns:
            The tool-position error [mm].

        Raises:
            SafetyViolation: ``TRACKING_ERROR`` (when ``enforce_tracking``).
        """
        pm = self.tool_position_mm(q_meas_rad)
        pc = self.tool_position_mm(q_cmd_prev_rad)
        err_mm = math.dist(pm, pc)
        err_rad = float(np.max(np.abs(np.asarray(q_meas_rad) - np.asarray(q_cmd_prev_rad))))
        if self.enforce_tracking and not (
            err_mm <= self.limits.max_tracking_error_mm
            and err_rad <= self.limits.max_tracking_error_rad
        ):
            raise SafetyViolation(
                StopReason.TRACKING_ERROR,
                f"measured tool {err_mm:.2f} mm / joints {err_rad:.4f} rad from the command "
                f"(limits {self.limits.max_tracking_error_mm} mm, "
                f"{self.limits.max_tracking_error_rad} rad): the robot does not follow",
                cycle=cycle,
            )
        return err_mm

    # ------------------------------------------------------------------ commands

    def check_command(
        self, q_cmd_rad: np.ndarray, q_prev_rad: np.ndarray, cycle: int
    ) -> tuple[float, float, float]:
        """Refuse a joint target outside the joint limits, the speed limit or the workspace.

        Args:
            q_cmd_rad: (6,) the target about to be sent [rad].
            q_prev_rad: (6,) the previous target (the start pose before the first) [rad].
            cycle: the cycle number.

        Returns:
            The target's tool ball centre in {P} [mm].

        Raises:
            SafetyViolation: ``JOINT_LIMIT``, ``JOINT_VELOCITY`` or ``WORKSPACE``.
        """
        q = [float(v) for v in np.asarray(q_cmd_rad, dtype=float).reshape(-1)]
        qp = [float(v) for v in np.asarray(q_prev_rad, dtype=float).reshape(-1)]
        if len(q) != len(self._q_lo) or len(qp) != len(q):
            raise SafetyViolation(
                StopReason.JOINT_LIMIT, f"joint target has {len(q)} values", cycle=cycle
            )
        for i, v in enumerate(q):
            if not (self._q_lo[i] <= v <= self._q_hi[i]):  # NaN fails too
                raise SafetyViolation(
                    StopReason.JOINT_LIMIT,
                    f"joint {i + 1} target {v:.5f} rad outside [{self._q_lo[i]:.5f}, "
                    f"{self._q_hi[i]:.5f}] rad (limits less "
                    f"{self.limits.joint_limit_margin_rad} rad)",
                    cycle=cycle,
                )
        for i, (v, p) in enumerate(zip(q, qp, strict=True)):
            if not abs(v - p) <= self._dq_max[i]:
                raise SafetyViolation(
                    StopReason.JOINT_VELOCITY,
                    f"joint {i + 1} would move {abs(v - p) / self.dt_s:.4f} rad/s (limit "
                    f"{self._dq_max[i] / self.dt_s:.4f} rad/s = "
                    f"{self.limits.max_joint_speed_fraction:.0%} of its maximum)",
                    cycle=cycle,
                )
        p_mm = self.tool_position_mm(np.asarray(q))
        box = self.limits.workspace
        if box is not None and (why := box.violation(p_mm)) is not None:
            raise SafetyViolation(StopReason.WORKSPACE, f"target {why}", cycle=cycle)
        return p_mm

    # ------------------------------------------------------------------ timing

    def _overrun_limit(self) -> int:
        lim = self.limits
        return int(lim.max_overrun_fraction * lim.overrun_window)

    def check_deadline(self, missed: bool, cycle: int) -> None:
        """Count overrun cycles; raise ``OVERRUN`` when more than ``max_overrun_fraction`` of the
        last ``overrun_window`` cycles (this one included) overran."""
        if not missed:
            return
        ring = self._overruns
        ring.append(cycle)
        window = self.limits.overrun_window
        if len(ring) == ring.maxlen and cycle - ring[0] < window:
            raise SafetyViolation(
                StopReason.OVERRUN,
                f"{len(ring)} of the last {window} cycles overran the {self.dt_s * 1e3:.0f} ms "
                f"deadline (limit {self.limits.max_overrun_fraction:.0%}): the PC cannot hold "
                "the control rate",
                cycle=cycle,
            )
