"""The paper's prior-velocity force controller (ZENG et al. 2022, eqs. (3)–(28)).

No PyBullet here: the simulator and the real robot driver both call :class:`PriorVelocityController`
once per control cycle (Δt = 10 ms in the paper) with the joint state and the sensor wrench, and
send the returned joint target θ_d to the robot.

Units and frames (``docs/conventions.md``)
------------------------------------------
* Controller quantities are in **mm, mm/s, N, s, rad**; the kinematics is SI. The twist is converted
  to m/s once, just before :meth:`joint_increment` is called.
* {B} robot base, z up. {P} workpiece frame: origin at the profile's (x = 0, z = 0) point, axes
  parallel to {B}; the profile's φ = atan(dz/dx) in {P} (z up).
* Task frame ``R_B_task`` (default Rx(π)): x along the feed, z *into* the workpiece. Eqs. (16)–(21)
  produce ``[v_x, 0, v_z]`` in the task frame; ``v_B = R_B_task @ [v_x, 0, v_z]``.
* Tool frame: origin at the ball centre, z along the tool axis away from the flange. The sensor
  wrench ˢF is what the environment applies to the tool, in sensor axes.

One cycle (:meth:`PriorVelocityController.step`)
------------------------------------------------
1. θ_c, the controller's joint state (see ``state_feedback`` below).
2. FK(θ_c) → ball centre (x_c, z_c) in {P} [mm] and R_c; contact point m_x; φ = φ(m_x) (eq. 2);
   Δφ = φ − φ_prev (0 on the first cycle after :meth:`reset`).
3. (3) ᵀF = ᵀ_S R · ˢF; (4) F_n = −ᵀF_x sin φ − ᵀF_z cos φ; ΔF = F_d − F_n.
4. (13) v_pid = K_p ΔF + K_i Σ ΔF + K_d (ΔF − ΔF_prev)/Δt, with anti-windup.
5. (14) x_d(n) = x_d(n−1) + Δx; (16) v_refer = (x_d(n) − x_c(n−1))/Δt; (17) v_feed = v_refer cos φ;
   (18) v_pri = v_refer |sin φ|; (19) v_control = (1 − ε) v_pid + ε sgn(−Δφ) v_pri.
6. (20) v_x = v_control sin φ + v_feed cos φ, v_z = v_control cos φ − v_feed sin φ;
   (21) v_d = R_B_task [v_x, 0, v_z], clamped to ``max_tool_speed_mm_s``.
7. (22)–(25) R_error = R_d R_cᵀ → α, n; w_d = α n / Δt (base axes).
8. (26)(27) Δθ = J(θ_c)⁻¹ [v_d; w_d] Δt (damped least squares in the kinematics), scaled uniformly
   to the joint velocity limits; (28) θ_d = θ_c + Δθ, clamped to the joint limits with a margin.

Choices where the paper is silent (all in :class:`ControllerConfig`, each one tested)
---------------------------------------------------------------------------------------
``state_feedback`` — which joint state is θ_c (the paper reads "current joint angles" over SOAP):

* ``"commanded"`` (default): θ_c = θ_d(n−1), the previous command (at the first cycle: q at reset).
  The loop is then independent of the measurement latency of the robot link; eq. (16) becomes an
  exact deadbeat on the commanded x, and the force loop sees the robot's latency only through the
  force.
* ``"measured"``: θ_c = q_meas for everything (FK, Jacobian, and the base of eq. (28)) — the literal
  reading of the paper with a measured θ_c. Let the robot report at cycle n the target of cycle
  n − 1 − d (d = cycles of latency beyond the ideal one). Each command is then built on a state
  that lacks the last d increments, so those are dropped: the x target is still reached (eq. (16)
  aims at the absolute x_d, and at φ = 0 x_cmd = x_d exactly) but motion along the normal per
  cycle — the force loop's authority — is cut (d + 1)-fold.
* ``"mixed"``: FK (x_c, z_c, φ, R_c) from q_meas, but Δθ is added to the previous command. This is
  what "eq. (16) fed with the measured x" means in ``calibration_notes.md`` point 1: the x loop is
  x_cmd(n) = x_cmd(n−1) + x_d(n) − x_cmd(n−1−d), poles z^(d+1) − z^d + 1 = 0: marginal at d = 1,
  **divergent for d ≥ 2** (bounded only by the speed clamps). Provided to reproduce that finding;
  never use it on a robot.

``contact_point`` — where φ is evaluated. ``"ball_normal"`` (default): m_x =
``profile.contact_x_for_centre(x_c, r)``, the foot of the surface normal through the ball centre
(the paper's "contact point m"); ``"tool_centre"``: m_x = x_c (offset r·sin φ, ≈ 3 mm at 25° for r =
7 mm).

``force_frame`` — eq. (4) uses tool-frame components, valid because the paper's tool frame is
aligned with the task frame. ``"tool"`` (default, as published) requires R_d within
``tool_alignment_tol_rad`` of ``R_B_task`` (checked at :meth:`reset`); ``"task"`` first re-expresses
ᵀF in task axes (R_B_taskᵀ R_c ᵀF), which is eq. (4) for any tool mounting.

Eq. (13) details: the derivative term uses ΔF_prev = ΔF on the first cycle after reset (so it is 0,
no derivative kick). Anti-windup: the integral *term* is clamped to ±``integral_limit_mm_s`` by
clamping the stored sum (not resetting it). ``integral_form="error_sum"`` (default, as published:
K_i · Σ ΔF, so a new K_i rescales the whole history at the next step) or ``"term_sum"`` (Σ K_i(i)
ΔF(i): bumpless when a tuner changes K_i; identical for constant K_i).

The identification pass's relay (:meth:`PriorVelocityController.set_relay`, off by default and
after every :meth:`~PriorVelocityController.reset`): eq. (13)'s v_pid is replaced by ±u, switched
on the sign of ΔF with a hysteresis ±h (the kernel keeps the switching state); with the relay off
the cycle is eq. (13) to the bit. :mod:`surftrack_env.ident_pass` says what it is for.

Eq. (19): sgn(−Δφ) with a dead band ``dphi_deadband_rad`` (default 1e-6 rad): |Δφ| ≤ it counts as
Δφ = 0. Without it a straight CAD ramp is not "flat" for eq. (19): the CAD heights are stored to
1 nm, so the eq. (1) node angles of a ramp scatter by ~1.6e-6 rad and the per-cycle Δφ by up to
4e-8 rad (``exp1``/``exp2`` ramps at Δx = 0.012 mm) — a third of the cycles would get sgn = ±1 at
random. A bend changes φ by κ·Δs per cycle: 2.4e-5 rad for R = 0.5 m (the profiles' "curved"
threshold), 2–8e-4 rad on the built-in crests and valleys, so 1e-6 rad sits a decade and more
from both.

Eqs. (23)(24): α = atan2(‖skew‖/2, (tr − 1)/2), equal to the paper's acos((tr − 1)/2) for a rotation
matrix but accurate near 0 and π; the axis comes from the skew part (near α = 0 the rotation vector
is skew/2, never NaN) and from the symmetric part near α = π.

Saturations, each one flagged in :class:`CycleResult`: |v_d| ≤ ``max_tool_speed_mm_s`` (the vector
is scaled, direction kept); Δθ scaled uniformly so that each joint moves at most
``joint_speed_fraction`` × its velocity limit; θ_d clamped to [q_min + margin, q_max − margin].
Optionally a watchdog ``max_tracking_error_rad`` raises when the measured joints stray from the
previous command (default off).
"""

from __future__ import annotations

import math
from dataclasses import FrozenInstanceError
from typing import Any

import numpy as np

from .common.limits import FINITE, NON_NEGATIVE, POSITIVE, Interval
from .controller_config import (
    STATE_FEEDBACK_PRESETS,
    ControllerConfig,
    ControllerError,
    ControllerGains,
    KinematicsLike,
    ProfileLike,
    _rotation,
    theta_c_weights,
)
from .kernels import control as _k

__all__ = [
    "STATE_FEEDBACK_PRESETS",
    "ControllerConfig",
    "ControllerError",
    "ControllerGains",
    "CycleResult",
    "KinematicsLike",
    "PriorVelocityController",
    "ProfileLike",
    "rotation_log",
    "theta_c_weights",
]

_F64 = np.dtype(np.float64)
# --------------------------------------------------------------------------------------------------
# per-cycle record
# --------------------------------------------------------------------------------------------------


def _scalar(i: int, doc: str) -> property:
    return property(lambda self: float(self._o[i]), doc=doc)


def _flag(i: int, doc: str) -> property:
    return property(lambda self: bool(self._o[i] != 0.0), doc=doc)


class CycleResult:
    """One control cycle: the command and every intermediate of eqs. (3)–(28), for logging.

    A read-only view of the kernel's output row (made once per cycle, no copies). Positions in
    {P} [mm] (z up), velocities [mm/s] in the task frame (z into the workpiece) unless said
    otherwise, angles [rad], forces [N].

    Attributes:
        q_cmd_rad: (6,) θ_d, eq. (28) — send this to the robot. Read-only.
        cycle: n, 1 for the first step after reset.
        x_c_mm, z_c_mm: ball centre of θ_c's FK in {P} (x_c(n−1) of eq. (16)).
        x_d_mm: x_d(n), eq. (14).
        m_x_mm: contact point x where φ is evaluated.
        phi_rad, dphi_rad: φ(m_x) (eq. 2) and Δφ = φ − φ_prev.
        prior_sign: sgn(−Δφ) of eq. (19): +1 convex, 0 flat / constant slope, −1 concave.
        force_n_n: F_n, eq. (4). dforce_n: ΔF = F_d − F_n.
        v_pid, v_integral: eq. (13) and its (clamped) integral term.
        v_refer, v_feed, v_pri, v_control: eqs. (16)–(19).
        v_x, v_z: eq. (20), before the speed clamp.
        v_d_B_mm_s: (3,) v_d in {B} after the speed clamp [mm/s].
        w_d: (3,) w_d, eq. (25), in {B} [rad/s].
        alpha_rad: α, eq. (23).
        tracking_error_rad: max |q_meas − θ_d(n−1)| [rad].
        integral_clamped, speed_clamped, joint_velocity_scaled, joint_limit_clamped: saturations.
    """

    __slots__ = ("_o", "q_cmd_rad")

    def __init__(self, q_cmd_rad: np.ndarray, out: np.ndarray) -> None:
        q_cmd_rad.setflags(write=False)
        object.__setattr__(self, "_o", out)  # private: read through the properties only
        object.__setattr__(self, "q_cmd_rad", q_cmd_rad)

    @property
    def v_d_B_mm_s(self) -> np.ndarray:
        """(3,) v_d in {B} after the speed clamp [mm/s] (a copy)."""
        return self._o[_k.O_VD : _k.O_VD + 3].copy()

    @property
    def w_d(self) -> np.ndarray:
        """(3,) w_d, eq. (25), in {B} [rad/s] (a copy)."""
        return self._o[_k.O_WD : _k.O_WD + 3].copy()

    def __setattr__(self, name: str, value: object) -> None:
        raise FrozenInstanceError(f"CycleResult is read-only: cannot set {name!r}")

    cycle = property(lambda self: int(self._o[_k.O_CYCLE]), doc="n, 1 for the first step")
    x_c_mm = _scalar(_k.O_X_C, "ball-centre x of θ_c's FK in {P} [mm]")
    z_c_mm = _scalar(_k.O_Z_C, "ball-centre z of θ_c's FK in {P} [mm]")
    x_d_mm = _scalar(_k.O_X_D, "x_d(n), eq. (14) [mm]")
    m_x_mm = _scalar(_k.O_M_X, "contact point x where φ is evaluated [mm]")
    phi_rad = _scalar(_k.O_PHI, "φ(m_x), eq. (2) [rad]")
    dphi_rad = _scalar(_k.O_DPHI, "Δφ = φ − φ_prev [rad]")
    prior_sign = property(lambda self: int(self._o[_k.O_SIGN]), doc="sgn(−Δφ), eq. (19)")
    force_n_n = _scalar(_k.O_FN, "F_n, eq. (4) [N]")
    dforce_n = _scalar(_k.O_DF, "ΔF = F_d − F_n [N]")
    v_pid = _scalar(_k.O_V_PID, "eq. (13) [mm/s]")
    v_integral = _scalar(_k.O_V_INT, "the (clamped) integral term of eq. (13) [mm/s]")
    v_refer = _scalar(_k.O_V_REFER, "eq. (16) [mm/s]")
    v_feed = _scalar(_k.O_V_FEED, "eq. (17) [mm/s]")
    v_pri = _scalar(_k.O_V_PRI, "eq. (18) [mm/s]")
    v_control = _scalar(_k.O_V_CONTROL, "eq. (19) [mm/s]")
    v_x = _scalar(_k.O_V_X, "eq. (20), before the speed clamp [mm/s]")
    v_z = _scalar(_k.O_V_Z, "eq. (20), before the speed clamp [mm/s]")
    alpha_rad = _scalar(_k.O_ALPHA, "α, eq. (23) [rad]")
    tracking_error_rad = _scalar(_k.O_TRACK, "max |q_meas − θ_d(n−1)| [rad]")
    integral_clamped = _flag(_k.O_INT_CLAMPED, "the anti-windup clamp acted")
    speed_clamped = _flag(_k.O_SPEED_CLAMPED, "|v_d| was clamped")
    joint_velocity_scaled = _flag(_k.O_JV_SCALED, "Δθ was scaled to the joint speeds")
    joint_limit_clamped = _flag(_k.O_LIM_CLAMPED, "θ_d was clamped to the joint limits")

    #: the record's field names, in order
    FIELDS: tuple[str, ...] = (
        "q_cmd_rad", "cycle", "x_c_mm", "z_c_mm", "x_d_mm", "m_x_mm", "phi_rad", "dphi_rad",
        "prior_sign", "force_n_n", "dforce_n", "v_pid", "v_integral", "v_refer", "v_feed",
        "v_pri", "v_control", "v_x", "v_z", "v_d_B_mm_s", "w_d", "alpha_rad",
        "tracking_error_rad", "integral_clamped", "speed_clamped", "joint_velocity_scaled",
        "joint_limit_clamped",
    )  # fmt: skip

    def __repr__(self) -> str:
        return (
            f"CycleResult(cycle={self.cycle}, x_d_mm={self.x_d_mm:.4f}, "
            f"force_n_n={self.force_n_n:.4f}, q_cmd_rad={self.q_cmd_rad.tolist()})"
        )


# --------------------------------------------------------------------------------------------------
# rotation error, eqs. (22)–(24)
# --------------------------------------------------------------------------------------------------


def rotation_log(R: np.ndarray) -> tuple[np.ndarray, float]:
    """Axis–angle of a rotation matrix, eqs. (23)(24): returns (α n (3,), α) with α ∈ [0, π].

    Robust at α → 0 (rotation vector = skew part / 2) and near α = π (axis from the symmetric part).
    """
    wx, wy, wz, alpha = _k.rotation_log(np.ascontiguousarray(R, dtype=float))
    return np.array([wx, wy, wz]), alpha


# --------------------------------------------------------------------------------------------------
# the controller
# --------------------------------------------------------------------------------------------------


class _SetPoint:
    """A set-point of :class:`PriorVelocityController` the caller may change between cycles
    (F_d, Δx): validated by its interval and mirrored into the kernel's parameter at `index`."""

    def __init__(self, index: int, interval: Interval, doc: str) -> None:
        self.index = index
        self.interval = interval
        self.__doc__ = doc

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name
        self.attr = f"_{name}"

    def __get__(self, obj: Any, objtype: type | None = None) -> Any:
        return self if obj is None else getattr(obj, self.attr)

    def __set__(self, obj: Any, value: float) -> None:
        v = self.interval.check(self.name, value, ControllerError)
        setattr(obj, self.attr, v)
        obj._par[self.index] = v


class PriorVelocityController:
    """Prior-velocity-corrected force controller of a position-controlled robot (eqs. (3)–(28)).

    Usage::

        ctrl = PriorVelocityController(kin, profile, ControllerGains.paper_exp1(eps=0.12), cfg)
        ctrl.reset(q0)
        while running:
            res = ctrl.step(q_meas, force_S)   # every Δt
            robot.send(res.q_cmd_rad)

    :meth:`set_gains`, :attr:`force_d_n`, :attr:`dx_mm` and the relay (:meth:`set_relay`,
    :meth:`relay_off`: the identification pass's) may change between cycles (validated; they
    take effect at the next :meth:`step`). Every invalid value raises
    :class:`ControllerError`.

    Args:
        kinematics: a :class:`KinematicsLike` (``TX90Kinematics``), SI units.
        profile: a :class:`ProfileLike` (``Profile``), mm and rad in {P}.
        gains: initial :class:`ControllerGains`.
        config: :class:`ControllerConfig`.
    """

    def __init__(
        self,
        kinematics: KinematicsLike,
        profile: ProfileLike,
        gains: ControllerGains,
        config: ControllerConfig,
    ) -> None:
        if not isinstance(config, ControllerConfig):
            raise ControllerError(f"config must be a ControllerConfig, got {type(config).__name__}")
        self._kin = kinematics
        self._profile = profile
        self._cfg = config
        if not isinstance(gains, ControllerGains):
            raise ControllerError(f"gains must be a ControllerGains, got {type(gains).__name__}")
        self._force_d_n = config.force_d_n
        self._dx_mm = config.dx_mm

        try:
            tsr = np.asarray(kinematics.sensor_rotation_in_tool(), dtype=float)
        except ValueError as exc:
            raise ControllerError(f"kinematics.sensor_rotation_in_tool() failed: {exc}") from exc
        self._R_tool_sensor = _rotation("kinematics.sensor_rotation_in_tool()", tsr, tol=1e-5)
        q_min = np.asarray(kinematics.q_min_rad, dtype=float)
        q_max = np.asarray(kinematics.q_max_rad, dtype=float)
        v_max = np.asarray(kinematics.v_max_rad_s, dtype=float)
        if q_min.shape != (6,) or q_max.shape != (6,) or v_max.shape != (6,):
            raise ControllerError(
                "kinematics.q_min_rad, q_max_rad, v_max_rad_s must have shape (6,)"
            )
        margin = config.joint_limit_margin_rad
        self._q_lo = q_min + margin
        self._q_hi = q_max - margin
        if np.any(self._q_lo >= self._q_hi):
            raise ControllerError(
                "ControllerConfig.joint_limit_margin_rad leaves no joint range: it must be below"
                " half of the smallest joint range"
            )
        self._dq_max = config.joint_speed_fraction * v_max * config.dt_s
        if not np.all(np.isfinite(self._dq_max) & (self._dq_max > 0.0)):
            raise ControllerError("kinematics.v_max_rad_s must be positive and finite")
        try:
            self._phi_table = tuple(
                np.ascontiguousarray(a, dtype=float) for a in profile.phi_table()
            )
            self._contact_table = tuple(
                np.ascontiguousarray(a, dtype=float)
                for a in profile.contact_table(config.ball_radius_mm)
            )
        except (AttributeError, TypeError, ValueError) as exc:
            raise ControllerError(
                f"profile lookup failed: the profile must tabulate φ and the ball's contact map"
                f" (phi_table(), contact_table(r)): {exc}"
            ) from exc
        for name, (x, y, sl) in (("phi", self._phi_table), ("contact", self._contact_table)):
            if not (
                x.ndim == 1
                and x.size >= 2
                and y.shape == x.shape
                and sl.shape == (x.size - 1,)
                and np.all(np.diff(x) > 0)
                and np.all(np.isfinite(y))
                and np.all(np.isfinite(sl))
            ):
                raise ControllerError(
                    f"profile lookup failed: the {name} table needs increasing knots and finite"
                    " values"
                )

        # the kernel's parameter vector (kernels/control.py); gains are written by set_gains
        par = np.zeros(_k.N_PAR)
        par[_k.P_DT] = config.dt_s
        par[_k.P_R] = config.ball_radius_mm
        par[_k.P_INT_LIM] = config.integral_limit_mm_s
        par[_k.P_V_MAX] = config.max_tool_speed_mm_s
        par[_k.P_DEADBAND] = config.dphi_deadband_rad
        par[_k.P_MAX_TRACK] = config.max_tracking_error_rad
        par[_k.P_W_FK], par[_k.P_W_X16], par[_k.P_W_BASE] = theta_c_weights(config.state_feedback)
        par[_k.P_BALL_NORMAL] = config.contact_point == "ball_normal"
        par[_k.P_TASK_FORCE] = config.force_frame == "task"
        par[_k.P_TERM_SUM] = config.integral_form == "term_sum"
        par[_k.P_DAMPING] = -1.0 if config.damping is None else config.damping
        par[_k.P_SIGMA] = float(getattr(kinematics, "sigma_threshold", 0.04))
        par[_k.P_LAMBDA] = float(getattr(kinematics, "lambda_max", 0.04))
        par[_k.P_PW_X] = config.p_B_workpiece_m[0]
        par[_k.P_PW_Z] = config.p_B_workpiece_m[2]
        par[_k.P_FD] = self._force_d_n
        par[_k.P_DX] = self._dx_mm
        self._par = par
        self.set_gains(gains)

        # a serial-chain kinematics (TX90Kinematics) lets the kernel do FK and the Jacobian itself
        chain = getattr(kinematics, "chain", None)
        self._chain = tuple(chain("tool")) if callable(chain) else None
        self._consts: tuple[np.ndarray, ...] = ()

        self._ready = False
        self._state = np.zeros(_k.N_STATE)
        self._theta = np.zeros(6)  # θ_d(n−1), the kernel's input (writable)
        self._theta_cmd: np.ndarray | None = None  # its read-only face
        self._R_d = np.eye(3)

    # ---- parameters that may change between cycles -------------------------------------------

    @property
    def config(self) -> ControllerConfig:
        return self._cfg

    @property
    def gains(self) -> ControllerGains:
        """The gains used by the next :meth:`step`."""
        return self._gains

    def set_gains(self, gains: ControllerGains) -> None:
        """Replace ε, K_p, K_i, K_d from the next :meth:`step` on (validated by ControllerGains)."""
        if not isinstance(gains, ControllerGains):
            raise ControllerError(f"gains must be a ControllerGains, got {type(gains).__name__}")
        self._gains = gains
        par = self._par
        par[_k.P_EPS] = gains.eps
        par[_k.P_KP] = gains.kp
        par[_k.P_KI] = gains.ki
        par[_k.P_KD] = gains.kd

    # ---- the identification pass's relay (surftrack_env/ident_pass.py) ----------------------

    def set_relay(self, amplitude_mm_s: float, hysteresis_n: float) -> None:
        """Replace eq. (13)'s v_pid by a relay on the force error from the next :meth:`step` on:
        v_pid = +u while ΔF = F_d − F_n has last been above +h (push into the part), −u once it
        has fallen below −h (withdraw), held in between; the first relay cycle takes the sign
        of ΔF. ε's term and everything after eq. (13) stay (the identification pass runs it at
        ε = 0, feed off). The switching state lives in the kernel's state array; a new
        amplitude while the relay is on keeps it (an amplitude ramp), :meth:`relay_off` or
        :meth:`reset` clears it.

        Args:
            amplitude_mm_s: u > 0 [mm/s along the normal, task frame], at most
                ``max_tool_speed_mm_s``.
            hysteresis_n: h ≥ 0 [N] (against the sensor's noise: a few σ of the filtered
                force).

        Raises:
            ControllerError: u not in (0, max_tool_speed_mm_s] or h not finite ≥ 0.
        """
        vmax = self._cfg.max_tool_speed_mm_s
        u = Interval(0.0, vmax, lo_open=True).check(
            "relay amplitude_mm_s", amplitude_mm_s, ControllerError
        )
        h = NON_NEGATIVE.check("relay hysteresis_n", hysteresis_n, ControllerError)
        if not math.isfinite(h):
            raise ControllerError(f"relay hysteresis_n must be finite, got {hysteresis_n!r}")
        if self._par[_k.P_RELAY_U] == 0.0:
            self._state[_k.S_RELAY] = 0.0
        self._par[_k.P_RELAY_U] = u
        self._par[_k.P_RELAY_H] = h

    def relay_off(self) -> None:
        """Back to eq. (13) from the next :meth:`step` on (the relay's state cleared)."""
        self._par[_k.P_RELAY_U] = 0.0
        self._par[_k.P_RELAY_H] = 0.0
        self._state[_k.S_RELAY] = 0.0

    @property
    def relay(self) -> tuple[float, float] | None:
        """(u [mm/s], h [N]) of the relay in use, ``None`` when off (eq. (13))."""
        u = float(self._par[_k.P_RELAY_U])
        return None if u == 0.0 else (u, float(self._par[_k.P_RELAY_H]))

    @property
    def relay_sign(self) -> int:
        """The relay's output sign after the last step (+1 push in, −1 withdraw; 0: off or
        not switched yet)."""
        return int(self._state[_k.S_RELAY])

    force_d_n = _SetPoint(_k.P_FD, POSITIVE, "Desired normal force F_d [N], > 0.")
    dx_mm = _SetPoint(_k.P_DX, NON_NEGATIVE, "Feed per cycle Δx [mm], ≥ 0 (eq. (14)).")

    # ---- state --------------------------------------------------------------------------------

    @property
    def cycle(self) -> int:
        """Number of steps since the last reset."""
        return int(self._state[_k.S_CYCLE])

    @property
    def x_d_mm(self) -> float:
        """Current x_d in {P} [mm]."""
        return float(self._state[_k.S_XD])

    @property
    def q_cmd_rad(self) -> np.ndarray:
        """The last command θ_d (θ at reset before the first step). Read-only."""
        if self._theta_cmd is None:
            raise ControllerError("the controller has no state yet: call reset(q_rad) first")
        return self._theta_cmd

    @property
    def R_d(self) -> np.ndarray:
        """Desired tool orientation R_d in {B} (eq. (15)), fixed at reset when not configured."""
        if not self._ready:
            raise ControllerError("the controller has no state yet: call reset(q_rad) first")
        return self._R_d.copy()

    @staticmethod
    def _check_q(name: str, q: object) -> np.ndarray:
        """A (6,) float64 C-contiguous, read-only joint vector (finiteness is the kernel's check).

        Read-only as the robot's own samples are (the simulated robot's, θ_d's), so the kernel
        always sees one array type (numba compiles one specialisation per type)."""
        if not (
            type(q) is np.ndarray
            and q.dtype == _F64
            and q.flags.c_contiguous
            and not q.flags.writeable
        ):
            try:
                q = np.array(q, dtype=float)  # a copy: the caller's array is not touched
            except (TypeError, ValueError):
                raise ControllerError(
                    f"{name} must be a (6,) array of joint angles [rad]"
                ) from None
            q.setflags(write=False)
        if q.shape != (6,):
            raise ControllerError(f"{name} must have shape (6,) [rad], got shape {q.shape}")
        return q

    def reset(self, q_rad: np.ndarray, x_start_mm: float | None = None) -> None:
        """Start a new run at joint state ``q_rad`` (6,) [rad].

        x_d(0) = the ball-centre x of ``q_rad`` in {P} (or ``x_start_mm``); the integral,
        ΔF(n−1) and φ_prev are cleared; θ_c = ``q_rad``; R_d = ``config.R_B_tool_desired`` or the
        tool orientation of ``q_rad``. Raises :class:`ControllerError` when ``q_rad`` is not at
        least ``joint_limit_margin_rad`` inside the joint limits (the first clamp would jerk the
        arm) or when eq. (4) in tool axes does not apply to R_d (``force_frame="tool"``).
        """
        q = np.array(self._check_q("q_rad", q_rad))
        if not np.all(np.isfinite(q)):
            raise ControllerError(f"q_rad must contain only finite joint angles, got {q.tolist()}")
        for i, v in enumerate(q.tolist()):
            if not self._q_lo[i] <= v <= self._q_hi[i]:
                raise ControllerError(
                    f"q_rad[{i}] = {v:.6g} rad must be in"
                    f" [{self._q_lo[i]:.6g}, {self._q_hi[i]:.6g}]"
                    " (the joint limits less joint_limit_margin_rad)"
                )
        try:
            p, R = self._kin.tool_pose(q)
        except ValueError as exc:
            raise ControllerError(f"kinematics.tool_pose failed: {exc}") from exc
        R_d = np.array(
            R if self._cfg.R_B_tool_desired is None else self._cfg.R_B_tool_desired, dtype=float
        )
        if self._cfg.force_frame == "tool":
            # angle between R_d and R_B_task (their tool/task axes must coincide for eq. (4))
            tr = float(np.sum(self._cfg.R_B_task * R_d))
            ang = math.acos(max(-1.0, min(1.0, 0.5 * (tr - 1.0))))
            if ang > self._cfg.tool_alignment_tol_rad:
                raise ControllerError(
                    f"R_d is {math.degrees(ang):.2f}° from R_B_task; with force_frame='tool'"
                    " eq. (4) needs the tool axes aligned with the task frame within"
                    f" tool_alignment_tol_rad = {self._cfg.tool_alignment_tol_rad:g} rad."
                    " Use force_frame='task', or align R_B_tool_desired / the start pose."
                )
        if x_start_mm is None:
            x0 = (float(p[0]) - float(self._cfg.p_B_workpiece_m[0])) * 1000.0
        else:
            x0 = FINITE.check("x_start_mm", x_start_mm, ControllerError)
        q.flags.writeable = False
        self._theta = self._theta_cmd = q
        self._R_d = R_d
        self._consts = (
            self._R_tool_sensor, self._cfg.R_B_task, R_d, self._q_lo, self._q_hi, self._dq_max,
            *self._phi_table, *self._contact_table,
        )  # fmt: skip
        self._state[:] = 0.0
        self._state[_k.S_XD] = x0
        self._par[_k.P_RELAY_U] = 0.0  # a new run starts on eq. (13)
        self._par[_k.P_RELAY_H] = 0.0
        self._par[_k.P_FD] = self._force_d_n
        self._par[_k.P_DX] = self._dx_mm
        self._ready = True

    def clear_integral(self) -> None:
        """Zero the PID's integral (Σ ΔF and the summed term) from the next :meth:`step` on: the
        start of tracking after the approach's P loop (:class:`~surftrack_env.episode_runner.
        EpisodeRunner`), whose Σ ΔF of the free approach must not reach the tracking gains."""
        self._state[_k.S_ERRSUM] = 0.0
        self._state[_k.S_INT] = 0.0

    # ---- one cycle ----------------------------------------------------------------------------

    def step(self, q_meas_rad: np.ndarray, force_S_n: np.ndarray) -> CycleResult:
        """One control cycle: joint state and sensor wrench in, joint target θ_d out.

        The arithmetic of eqs. (3)–(28) is :func:`surftrack_env.kernels.control.cycle`.

        Args:
            q_meas_rad: (6,) measured joint angles [rad] (used for θ_c as ``state_feedback`` says,
                and by the tracking watchdog).
            force_S_n: (3,) force or (6,) wrench [N, N·m] that the environment applies to the tool,
                in sensor axes {S}; torques are ignored.

        Returns:
            :class:`CycleResult` with θ_d in ``q_cmd_rad``.
        """
        if not self._ready:
            raise ControllerError("call reset(q_rad) before step()")
        qm = self._check_q("q_meas_rad", q_meas_rad)
        f = force_S_n
        if not (
            type(f) is np.ndarray and f.dtype == _F64 and f.flags.c_contiguous and f.flags.writeable
        ):
            try:
                f = np.array(f, dtype=float)  # writable, as the sensor model's samples are
            except (TypeError, ValueError):
                raise ControllerError("force_S_n must be a (3,) or (6,) array [N]") from None
        if f.shape != (3,) and f.shape != (6,):
            raise ControllerError(
                f"force_S_n must have shape (3,) or (6,) [N, N·m], got shape {f.shape}"
            )
        theta_prev = self._theta
        theta_d = np.empty(6)
        out = np.empty(_k.N_OUT)
        if self._chain is not None:  # the TX90's chain: FK and Jacobian inside the kernel
            code = _k.cycle_chain(
                theta_prev, qm, f, self._state, self._par, self._consts, self._chain, theta_d, out
            )
        else:
            code = self._cycle_generic(theta_prev, qm, f, theta_d, out)
        if code == _k.ERR_INPUT:
            bad = "q_meas_rad" if not np.all(np.isfinite(qm)) else "force_S_n"
            value = qm if bad == "q_meas_rad" else f
            raise ControllerError(f"{bad} must contain only finite values, got {value.tolist()}")
        if code == _k.ERR_TRACKING:
            raise ControllerError(
                f"max |q_meas_rad - q_cmd(n-1)| = {out[_k.O_TRACK]:.4g} rad exceeds"
                f" max_tracking_error_rad = {self._cfg.max_tracking_error_rad:g}: the robot is not"
                " following the commands"
            )
        if code != _k.OK:
            raise ControllerError(
                "joint increment is not finite (singular Jacobian or a non-finite profile lookup)"
            )
        res = CycleResult(theta_d, out)
        self._theta = self._theta_cmd = res.q_cmd_rad
        return res

    def _cycle_generic(
        self, theta_prev: np.ndarray, qm: np.ndarray, f: np.ndarray, theta_d: np.ndarray,
        out: np.ndarray,
    ) -> int:  # fmt: skip
        """The cycle with any :class:`KinematicsLike` (its ``tool_pose_jacobian``)."""
        kin = self._kin.tool_pose_jacobian
        w_fk, w_x, w_b = theta_c_weights(self._cfg.state_feedback)
        try:
            p_c, R_c, J = kin(_k.theta_c(theta_prev, qm, w_fk))
            p_b = p_c
            if w_b != w_fk:
                p_b, _, J = kin(_k.theta_c(theta_prev, qm, w_b))
            x16 = p_c[0] if w_x == w_fk else (p_b[0] if w_x == w_b else None)
            if x16 is None:
                x16 = kin(_k.theta_c(theta_prev, qm, w_x))[0][0]
        except ValueError as exc:
            raise ControllerError(f"kinematics.tool_pose_jacobian failed: {exc}") from exc
        return _k.cycle(
            theta_prev,
            qm,
            f,
            p_c,
            R_c,
            J,
            float(x16),
            self._state,
            self._par,
            self._consts,
            theta_d,
            out,
        )
