"""What the driver runs: :class:`DriveConfig`, the link budget, and the cell's fixed geometry.

:class:`DriveConfig` holds the paper's setting (F_d, Δx, Δt), the episode's rules (handed to
:class:`~surftrack_env.episode.EpisodeSequencer` through :meth:`DriveConfig.episode_config`), the
sensor and robot set-up, the link timing (docs/driver.md, "Link-timing policy") and the
start-pose checks. Units in the names (mm, s, N, rad).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from ..common.limits import NON_NEGATIVE, POSITIVE, Interval, Limit, LimitedConfig
from ..episode import EpisodeConfig, EpisodeRules
from ..guard import GuardConfig
from ..ident_pass import IdentPassConfig, IdentPassError
from ..paper import BALL_RADIUS_MM, DT_S, DX_MM
from ..profiles import Profile
from ..setpoint import FORCE_D_N
from .errors import DriverConfigError

__all__ = [
    "DEFAULT_P_B_WORKPIECE_M",
    "LINK_BUDGET_CYCLES",
    "R_B_TOOL_DOWN",
    "DriveConfig",
]

LINK_BUDGET_CYCLES = 5
"""The link budget in control cycles (50 ms at 10 ms): how late a reply may be, how many late
cycles in a row are absorbed (the CS9 UDP driver's anchor: it stops when the PC lags more than 5
cycles). See docs/driver.md, "Link-timing policy"."""
DEFAULT_P_B_WORKPIECE_M = (0.46, 0.05, 0.30)
"""Workpiece origin {P} in the base frame [m]: the simulated cell's default placement
(``CellConfig.p_B_workpiece_m``, checked equal by a test; the driver does not import the sim)."""
R_B_TOOL_DOWN = np.diag([1.0, -1.0, -1.0])
"""The tool's orientation during a run in {B}: tool z down, tool x = base x (the cell's R_d)."""

_OPTIONAL_POSITIVE = Interval(0.0, math.inf, lo_open=True, hi_open=True, optional=True)
#: the fields that must be finite and > 0, and those that must be finite and ≥ 0
_POSITIVE_FIELDS = [
    "dx_mm",
    "dt_s",
    "ball_radius_mm",
    "max_bias_residual_n",
    "connect_timeout_s",
    "start_tolerance_x_mm",
    "max_start_gap_mm",
    "tool_vertical_tol_rad",
]
_NON_NEGATIVE_FIELDS = [
    "filter_settle_s",
    "bias_check_s",
    "sensor_grace_s",
    "state_grace_s",
    "spin_s",
]


@dataclass(frozen=True)
class DriveConfig(LimitedConfig, error=DriverConfigError, prefix="DriveConfig."):
    """What the driver runs (defaults: the paper's setting and the episode's rules,
    :class:`~surftrack_env.episode.EpisodeRules`, the simulated cell's type).

    Attributes:
        force_d_n: desired normal force F_d [N], in the set-point range of every command
            (:data:`surftrack_env.setpoint.FORCE_D_N`: its 2.5 F_d force stop inside the
            sensor's rated ±200 N).
        dx_mm: feed per cycle Δx [mm] (> 0; paper 0.012 = 1.2 mm/s).
        dt_s: control period Δt [s] (paper 0.010).
        p_B_workpiece_m: origin of {P} in the base frame [m].
        ball_radius_mm: tool ball radius [mm].
        controller_overrides: further :class:`~surftrack_env.controller.ControllerConfig` fields
            (``state_feedback`` is always ``"commanded"``).
        episode: the episode's rules (:class:`~surftrack_env.episode.EpisodeRules`: settle,
            timeouts, retract, touchdown and settle-band fractions), the simulated cell's type.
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
        max_duration_s: hard limit on the loop [s]; ``None`` = from the profile
            (:meth:`run_limit_s`), 5 s in a dry run.
        dry_run: compute and log, send no motion command (see :mod:`.loop`).
        guard: the force guard under the tuner (:class:`~surftrack_env.guard.GuardConfig`, the
            simulator's; ``None``: off, ``surftrack-drive --no-guard``).
        identify: run the identification pass instead of the profile
            (:class:`~surftrack_env.ident_pass.IdentPassConfig`; ``surftrack-drive
            --identify``): after the approach, the pass's program at the contact start, then a
            short tracking stretch; ``None``: the normal drive. Its time limit is the pass's
            bound (:meth:`run_limit_s`), at most 60 s of robot time.
    """

    LIMITS: ClassVar[dict[str, Limit]] = {
        "force_d_n": FORCE_D_N,
        **dict.fromkeys(_POSITIVE_FIELDS, POSITIVE),
        **dict.fromkeys(_NON_NEGATIVE_FIELDS, NON_NEGATIVE),
        "reply_timeout_s": _OPTIONAL_POSITIVE,
        "max_duration_s": _OPTIONAL_POSITIVE,
        "velocity_fraction": Interval(0.0, 1.0, lo_open=True),
    }

    force_d_n: float = 15.0
    dx_mm: float = DX_MM
    dt_s: float = DT_S
    p_B_workpiece_m: tuple[float, float, float] = DEFAULT_P_B_WORKPIECE_M
    ball_radius_mm: float = BALL_RADIUS_MM
    controller_overrides: dict[str, Any] = field(default_factory=dict)
    episode: EpisodeRules = field(default_factory=EpisodeRules)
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
    guard: GuardConfig | None = field(default_factory=GuardConfig)
    identify: IdentPassConfig | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.identify is not None and not isinstance(self.identify, IdentPassConfig):
            raise DriverConfigError(
                "identify must be an IdentPassConfig (surftrack_env.ident_pass) or None, got "
                f"{self.identify!r}"
            )
        if self.guard is not None and not isinstance(self.guard, GuardConfig):
            raise DriverConfigError(
                f"guard must be a GuardConfig (surftrack_env.guard) or None, got {self.guard!r}"
            )
        if not isinstance(self.episode, EpisodeRules):
            raise DriverConfigError(
                f"episode must be an EpisodeRules (surftrack_env.episode), got {self.episode!r}"
            )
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

    def approach_timeout_s(self, base_kp: float | None = None) -> float:
        """The approach's time limit [s]: the rules' ``approach_timeout_s``, or longer where the
        guarded approach needs it to close the largest start gap the start-pose check allows.

        The guarded approach is a P loop at K_p × ``approach_kp_scale`` of the base gains
        (:func:`~surftrack_env.episode_runner.approach_gains`); in free space (F_n = 0) it moves
        at v = K_p·s·F_d [mm/s] (exp2's settings: 0.96 × 0.1 × 6 N = 0.58 mm/s), so a start
        ``max_start_gap_mm`` above the part takes gap / v; the limit is 1.5× that, so a start
        the pose check accepts never times out on the way down.

        Args:
            base_kp: the run's base K_p [(mm/s)/N] (``None``: the rules' timeout alone).
        """
        t = self.episode.approach_timeout_s
        if base_kp is None or base_kp <= 0.0:
            return t
        v_mm_s = base_kp * self.episode.approach_kp_scale * self.force_d_n
        return max(t, 1.5 * self.max_start_gap_mm / v_mm_s)

    def run_limit_s(self, profile: Profile, base_kp: float | None = None) -> float:
        """The loop's hard time limit [s]: ``max_duration_s``; else 5 s in a dry run, else the
        approach timeout (:meth:`approach_timeout_s` for the run's base K_p ``base_kp``) and
        the settle timeout + the track time (contact range and start tolerance at Δx per Δt) +
        the retract + 5 s."""
        if self.max_duration_s is not None:
            return self.max_duration_s
        if self.dry_run:
            return 5.0
        if self.identify is not None:  # the pass's bound less its retract (which follows)
            return self.identification_bound_s(base_kp) - self.episode.retract_s
        track_mm = profile.contact_end_mm - profile.contact_start_mm + self.start_tolerance_x_mm
        track_s = track_mm / (self.dx_mm / self.dt_s)
        rules = self.episode
        approach_s = self.approach_timeout_s(base_kp)
        return approach_s + rules.settle_timeout_s + track_s + rules.retract_s + 5.0

    def identification_bound_s(self, base_kp: float | None = None) -> float:
        """The identification pass's bound on robot time [s] (:meth:`~surftrack_env.
        ident_pass.IdentPassConfig.check_bound`: the approach's timeout of
        :meth:`approach_timeout_s` + the settle timeout + the program + the retract).

        Raises:
            DriverConfigError: no pass configured, or its bound is over 60 s (the message says
                what to shorten).
        """
        if self.identify is None:
            raise DriverConfigError("no identification pass configured (DriveConfig.identify)")
        rules = dataclasses.replace(
            self.episode, approach_timeout_s=self.approach_timeout_s(base_kp)
        )
        try:
            return self.identify.check_bound(rules)
        except IdentPassError as exc:
            raise DriverConfigError(str(exc)) from None

    def episode_config(self, profile: Profile, base_kp: float | None = None) -> EpisodeConfig:
        """The sequencer's rules for a run on ``profile`` with base K_p ``base_kp``: the
        approach timeout of :meth:`approach_timeout_s`. In a dry run the approach timeout is the
        run's limit (:meth:`run_limit_s`): the run ends first, so the approach never times out
        (the arm does not move)."""
        t = self.run_limit_s(profile, base_kp) if self.dry_run else self.approach_timeout_s(base_kp)
        return EpisodeConfig.for_run(
            self.episode,
            force_d_n=self.force_d_n,
            contact_end_mm=profile.contact_end_mm,
            approach_timeout_s=t,
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-able copy (for the log header)."""
        return dataclasses.asdict(self)
