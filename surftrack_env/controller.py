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
from dataclasses import dataclass, field
from typing import Literal, Protocol, runtime_checkable

import numpy as np

__all__ = [
    "ControllerConfig",
    "ControllerError",
    "ControllerGains",
    "CycleResult",
    "PriorVelocityController",
    "rotation_log",
]

_StateFeedback = Literal["commanded", "measured", "mixed"]
_ContactPoint = Literal["ball_normal", "tool_centre"]
_ForceFrame = Literal["tool", "task"]
_IntegralForm = Literal["error_sum", "term_sum"]


class ControllerError(ValueError):
    """Invalid controller parameter or input, or a cycle that cannot be computed safely.

    The real driver treats it as "stop the robot": every message names the offending parameter and
    its allowed range.
    """


@runtime_checkable
class KinematicsLike(Protocol):
    """What the controller needs from ``surftrack_env.kinematics.TX90Kinematics`` (SI units)."""

    q_min_rad: np.ndarray
    q_max_rad: np.ndarray
    v_max_rad_s: np.ndarray

    def tool_pose(self, q_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...

    def joint_increment(
        self, q_rad: np.ndarray, twist_B: np.ndarray, dt_s: float, damping: float | None = None
    ) -> np.ndarray: ...

    def sensor_rotation_in_tool(self) -> np.ndarray: ...

    def limit_increment(
        self, dq_rad: np.ndarray, dt_s: float, speed_fraction: float
    ) -> np.ndarray: ...

    def clamp_to_limits(self, q_rad: np.ndarray, margin_rad: float) -> np.ndarray: ...


@runtime_checkable
class ProfileLike(Protocol):
    """What the controller needs from ``surftrack_env.profiles.Profile`` (mm, rad, {P} z up)."""

    def phi_at(self, x_mm: float) -> float: ...

    def contact_x_for_centre(self, x_centre_mm: float, ball_radius_mm: float) -> float: ...


# --------------------------------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------------------------------


def _finite_float(name: str, value: object, allowed: str) -> float:
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ControllerError(f"{name} must be a real number {allowed}, got {value!r}") from None
    if not math.isfinite(v):
        raise ControllerError(f"{name} must be finite {allowed}, got {v!r}")
    return v


def _nonneg(name: str, value: object, *, allow_inf: bool = False) -> float:
    allowed = "in [0, inf]" if allow_inf else "in [0, inf)"
    if allow_inf and isinstance(value, (int, float)) and value == math.inf:
        return math.inf
    v = _finite_float(name, value, allowed)
    if v < 0.0:
        raise ControllerError(f"{name} must be {allowed}, got {v!r}")
    return v


def _positive(name: str, value: object, *, allow_inf: bool = False) -> float:
    allowed = "in (0, inf]" if allow_inf else "in (0, inf)"
    if allow_inf and isinstance(value, (int, float)) and value == math.inf:
        return math.inf
    v = _finite_float(name, value, allowed)
    if v <= 0.0:
        raise ControllerError(f"{name} must be {allowed}, got {v!r}")
    return v


def _choice(name: str, value: object, options: tuple[str, ...]) -> str:
    if value not in options:
        raise ControllerError(f"{name} must be one of {options}, got {value!r}")
    return value  # type: ignore[return-value]


def _vector(name: str, value: object, n: int) -> np.ndarray:
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ControllerError(f"{name} must be a ({n},) array of finite floats") from None
    if a.shape != (n,):
        raise ControllerError(f"{name} must have shape ({n},), got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ControllerError(f"{name} must contain only finite values, got {a.tolist()}")
    a.flags.writeable = False
    return a


def _rotation(name: str, value: object, tol: float = 1e-6) -> np.ndarray:
    try:
        R = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ControllerError(f"{name} must be a (3, 3) rotation matrix") from None
    if R.shape != (3, 3):
        raise ControllerError(f"{name} must have shape (3, 3), got shape {R.shape}")
    if not np.isfinite(R).all():
        raise ControllerError(f"{name} must contain only finite values")
    if np.abs(R @ R.T - np.eye(3)).max() > tol or np.linalg.det(R) < 0.0:
        raise ControllerError(
            f"{name} must be a proper rotation matrix (R Rᵀ = I within {tol:g}, det R = +1)"
        )
    R.flags.writeable = False
    return R


def _rx_pi() -> np.ndarray:
    return np.diag([1.0, -1.0, -1.0])


# --------------------------------------------------------------------------------------------------
# gains and configuration
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ControllerGains:
    """Gains of eqs. (13) and (19); a learned tuner may hand new ones every cycle.

    Frozen: change them with ``dataclasses.replace`` and
    :meth:`PriorVelocityController.set_gains`, so every value the controller uses is validated.

    Attributes:
        eps: prior-velocity weight ε ∈ [0, 1], eq. (19). 0 = pure force feedback, 1 = pure prior.
        kp: K_p ≥ 0 in (mm/s)/N.
        ki: K_i ≥ 0 in (mm/s)/N per cycle (eq. (13) sums ΔF(i) over cycles, without Δt).
        kd: K_d ≥ 0 in (mm/s)·s/N, multiplies [ΔF(n) − ΔF(n−1)]/Δt.
    """

    eps: float
    kp: float
    ki: float
    kd: float

    def __post_init__(self) -> None:
        eps = _finite_float("ControllerGains.eps", self.eps, "in [0, 1]")
        if not 0.0 <= eps <= 1.0:
            raise ControllerError(f"ControllerGains.eps must be in [0, 1], got {eps!r}")
        object.__setattr__(self, "eps", eps)
        for name in ("kp", "ki", "kd"):
            object.__setattr__(self, name, _nonneg(f"ControllerGains.{name}", getattr(self, name)))

    @classmethod
    def paper_exp1(cls, eps: float = 0.0) -> ControllerGains:
        """Experiment I (smooth, F_d = 15 N): K_p 1.88, K_i 0.06, K_d 0.0022; paper ε 0.12."""
        return cls(eps=eps, kp=1.88, ki=0.06, kd=0.0022)

    @classmethod
    def paper_exp2(cls, eps: float = 0.0) -> ControllerGains:
        """Experiment II (layered, F_d = 6 N): K_p 0.96, K_i 0.015, K_d 0.0022; paper ε 0.15."""
        return cls(eps=eps, kp=0.96, ki=0.015, kd=0.0022)


@dataclass(frozen=True, kw_only=True, eq=False)
class ControllerConfig:
    """Everything the paper fixes per experiment or leaves open (see the module docstring).

    Attributes:
        p_B_workpiece_m: (3,) origin of {P} in {B} [m] (required).
        force_d_n: desired normal force F_d > 0 [N] (exp. I 15 N, exp. II 6 N).
        dx_mm: feed per cycle Δx ≥ 0 [mm], eq. (14) (paper 0.012 mm = 1.2 mm/s).
        dt_s: control period Δt > 0 [s] (paper 0.010 s).
        ball_radius_mm: ball radius r > 0 [mm] (paper Ø14 mm → 7 mm).
        R_B_task: (3, 3) task frame in {B}: x = feed, z into the workpiece. Default Rx(π).
        R_B_tool_desired: (3, 3) R_d held constant by eq. (15); ``None`` (default) = the tool
            orientation at :meth:`PriorVelocityController.reset`.
        state_feedback: ``"commanded"`` | ``"measured"`` | ``"mixed"`` (module docstring).
        contact_point: ``"ball_normal"`` | ``"tool_centre"``.
        force_frame: ``"tool"`` (eq. (4) on ᵀF, as published) | ``"task"``.
        tool_alignment_tol_rad: with ``force_frame="tool"``, the largest angle allowed between R_d
            and ``R_B_task`` (eq. (4) assumes them aligned) [rad].
        integral_form: ``"error_sum"`` (K_i Σ ΔF, as published) | ``"term_sum"`` (Σ K_i ΔF).
        integral_limit_mm_s: anti-windup, |integral term| ≤ this [mm/s]; ``inf`` disables.
        max_tool_speed_mm_s: clamp on |v_d| [mm/s] (scaled, direction kept); ``inf`` disables.
        joint_speed_fraction: Δθ scaled so each joint stays ≤ this × its max velocity, in (0, 1].
        joint_limit_margin_rad: θ_d is kept this far inside the joint limits [rad].
        dphi_deadband_rad: |Δφ| ≤ this counts as Δφ = 0 in sgn(−Δφ), eq. (19) [rad] (≥ 0).
        max_tracking_error_rad: raise :class:`ControllerError` when max |q_meas − θ_d(n−1)| exceeds
            this [rad]; ``inf`` (default) disables the watchdog.
        damping: damping passed to ``joint_increment`` (``None`` = the kinematics' default).

    Defaults of the bounds the paper does not give (safety bounds, inactive in steady tracking
    with the paper's gains; the closed-loop test checks that): ``integral_limit_mm_s`` 5 mm/s, ≈ 4×
    the 1.2 mm/s feed — in contact the integral only absorbs slow biases (contact-point offset,
    sensor drift); ``max_tool_speed_mm_s`` 50 mm/s, above K_p F_d + 5 ≈ 33 mm/s of a free-space
    approach at F_d = 15 N, so only impacts saturate it; ``joint_speed_fraction`` 0.25: the
    orientation term is deadbeat (w_d = α/Δt: 1° → 1.75 rad/s), so a start tilt of more than ~1°
    is removed over several cycles at ≤ 25 % joint speed instead of in one 10 ms jump;
    ``joint_limit_margin_rad`` 0.02 rad (1.1°).
    """

    p_B_workpiece_m: np.ndarray
    force_d_n: float = 15.0
    dx_mm: float = 0.012
    dt_s: float = 0.010
    ball_radius_mm: float = 7.0
    R_B_task: np.ndarray = field(default_factory=_rx_pi)
    R_B_tool_desired: np.ndarray | None = None
    state_feedback: _StateFeedback = "commanded"
    contact_point: _ContactPoint = "ball_normal"
    force_frame: _ForceFrame = "tool"
    tool_alignment_tol_rad: float = 0.1
    integral_form: _IntegralForm = "error_sum"
    integral_limit_mm_s: float = 5.0
    max_tool_speed_mm_s: float = 50.0
    joint_speed_fraction: float = 0.25
    joint_limit_margin_rad: float = 0.02
    dphi_deadband_rad: float = 1e-6
    max_tracking_error_rad: float = math.inf
    damping: float | None = None

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(
            self,
            "p_B_workpiece_m",
            _vector("ControllerConfig.p_B_workpiece_m", self.p_B_workpiece_m, 3),
        )
        s(self, "force_d_n", _positive("ControllerConfig.force_d_n", self.force_d_n))
        s(self, "dx_mm", _nonneg("ControllerConfig.dx_mm", self.dx_mm))
        s(self, "dt_s", _positive("ControllerConfig.dt_s", self.dt_s))
        s(self, "ball_radius_mm", _positive("ControllerConfig.ball_radius_mm", self.ball_radius_mm))
        s(self, "R_B_task", _rotation("ControllerConfig.R_B_task", self.R_B_task))
        if self.R_B_tool_desired is not None:
            s(
                self,
                "R_B_tool_desired",
                _rotation("ControllerConfig.R_B_tool_desired", self.R_B_tool_desired),
            )
        _choice(
            "ControllerConfig.state_feedback",
            self.state_feedback,
            ("commanded", "measured", "mixed"),
        )
        _choice(
            "ControllerConfig.contact_point", self.contact_point, ("ball_normal", "tool_centre")
        )
        _choice("ControllerConfig.force_frame", self.force_frame, ("tool", "task"))
        _choice("ControllerConfig.integral_form", self.integral_form, ("error_sum", "term_sum"))
        tol = _nonneg("ControllerConfig.tool_alignment_tol_rad", self.tool_alignment_tol_rad)
        if tol > math.pi:
            raise ControllerError(
                f"ControllerConfig.tool_alignment_tol_rad must be in [0, pi], got {tol!r}"
            )
        s(self, "tool_alignment_tol_rad", tol)
        s(
            self,
            "integral_limit_mm_s",
            _nonneg(
                "ControllerConfig.integral_limit_mm_s", self.integral_limit_mm_s, allow_inf=True
            ),
        )
        s(
            self,
            "max_tool_speed_mm_s",
            _positive(
                "ControllerConfig.max_tool_speed_mm_s", self.max_tool_speed_mm_s, allow_inf=True
            ),
        )
        frac = _finite_float(
            "ControllerConfig.joint_speed_fraction", self.joint_speed_fraction, "in (0, 1]"
        )
        if not 0.0 < frac <= 1.0:
            raise ControllerError(
                f"ControllerConfig.joint_speed_fraction must be in (0, 1], got {frac!r}"
            )
        s(self, "joint_speed_fraction", frac)
        s(
            self,
            "joint_limit_margin_rad",
            _nonneg("ControllerConfig.joint_limit_margin_rad", self.joint_limit_margin_rad),
        )
        s(
            self,
            "dphi_deadband_rad",
            _nonneg("ControllerConfig.dphi_deadband_rad", self.dphi_deadband_rad),
        )
        s(
            self,
            "max_tracking_error_rad",
            _positive(
                "ControllerConfig.max_tracking_error_rad",
                self.max_tracking_error_rad,
                allow_inf=True,
            ),
        )
        if self.damping is not None:
            s(self, "damping", _nonneg("ControllerConfig.damping", self.damping))


# --------------------------------------------------------------------------------------------------
# per-cycle record
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class CycleResult:
    """One control cycle: the command and every intermediate of eqs. (3)–(28), for logging.

    Positions in {P} [mm] (z up), velocities [mm/s] in the task frame (z into the workpiece) unless
    said otherwise, angles [rad], forces [N].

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

    q_cmd_rad: np.ndarray
    cycle: int
    x_c_mm: float
    z_c_mm: float
    x_d_mm: float
    m_x_mm: float
    phi_rad: float
    dphi_rad: float
    prior_sign: int
    force_n_n: float
    dforce_n: float
    v_pid: float
    v_integral: float
    v_refer: float
    v_feed: float
    v_pri: float
    v_control: float
    v_x: float
    v_z: float
    v_d_B_mm_s: np.ndarray
    w_d: np.ndarray
    alpha_rad: float
    tracking_error_rad: float
    integral_clamped: bool
    speed_clamped: bool
    joint_velocity_scaled: bool
    joint_limit_clamped: bool


# --------------------------------------------------------------------------------------------------
# rotation error, eqs. (22)–(24)
# --------------------------------------------------------------------------------------------------


def _rotation_log_entries(
    a00: float,
    a01: float,
    a02: float,
    a10: float,
    a11: float,
    a12: float,
    a20: float,
    a21: float,
    a22: float,
) -> tuple[float, float, float, float]:
    """Rotation vector (α n) and α of a rotation matrix given by its entries; never NaN."""
    c = 0.5 * (a00 + a11 + a22 - 1.0)
    c = 1.0 if c > 1.0 else (-1.0 if c < -1.0 else c)
    sx = a21 - a12
    sy = a02 - a20
    sz = a10 - a01
    s = 0.5 * math.sqrt(sx * sx + sy * sy + sz * sz)  # sin α ≥ 0
    alpha = math.atan2(s, c)
    if c > -0.99:  # α < 172°: axis from the skew part, n = skew / l with l = 2 sin α
        k = 0.5 * (1.0 + alpha * alpha / 6.0) if s < 1e-8 else alpha / (2.0 * s)
        return k * sx, k * sy, k * sz, alpha
    # Near π the skew part vanishes: n nᵀ = (sym(A) − c I) / (1 − c); sign from the skew part.
    one_c = 1.0 - c
    d = (a00, a11, a22)
    i = max(range(3), key=d.__getitem__)
    ni = math.sqrt(max((d[i] - c) / one_c, 0.0))
    sym = (
        (a00, 0.5 * (a01 + a10), 0.5 * (a02 + a20)),
        (0.5 * (a01 + a10), a11, 0.5 * (a12 + a21)),
        (0.5 * (a02 + a20), 0.5 * (a12 + a21), a22),
    )
    n = [sym[i][j] / (one_c * ni) for j in range(3)]
    n[i] = ni
    if n[0] * sx + n[1] * sy + n[2] * sz < 0.0:
        n = [-v for v in n]
    return alpha * n[0], alpha * n[1], alpha * n[2], alpha


def rotation_log(R: np.ndarray) -> tuple[np.ndarray, float]:
    """Axis–angle of a rotation matrix, eqs. (23)(24): returns (α n (3,), α) with α ∈ [0, π].

    Robust at α → 0 (rotation vector = skew part / 2) and near α = π (axis from the symmetric part).
    """
    a = np.asarray(R, dtype=float).tolist()
    wx, wy, wz, alpha = _rotation_log_entries(*a[0], *a[1], *a[2])
    return np.array([wx, wy, wz]), alpha


# --------------------------------------------------------------------------------------------------
# the controller
# --------------------------------------------------------------------------------------------------


class PriorVelocityController:
    """Prior-velocity-corrected force controller of a position-controlled robot (eqs. (3)–(28)).

    Usage::

        ctrl = PriorVelocityController(kin, profile, ControllerGains.paper_exp1(eps=0.12), cfg)
        ctrl.reset(q0)
        while running:
            res = ctrl.step(q_meas, force_S)   # every Δt
            robot.send(res.q_cmd_rad)

    :meth:`set_gains`, :attr:`force_d_n` and :attr:`dx_mm` may change between cycles (validated;
    they take effect at the next :meth:`step`). Every invalid value raises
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
        self.set_gains(gains)
        self._force_d_n = config.force_d_n
        self._dx_mm = config.dx_mm

        # constants as plain floats (the cycle runs on floats: numpy on 3-vectors costs µs per call)
        self._dt = config.dt_s
        self._inv_dt = 1.0 / config.dt_s
        self._pw = [float(v) for v in config.p_B_workpiece_m]
        self._R_task = [float(v) for v in config.R_B_task.ravel()]
        self._mode = config.state_feedback
        self._ball_normal = config.contact_point == "ball_normal"
        self._task_force = config.force_frame == "task"
        self._term_sum = config.integral_form == "term_sum"
        try:
            tsr = np.asarray(kinematics.sensor_rotation_in_tool(), dtype=float)
        except ValueError as exc:
            raise ControllerError(f"kinematics.sensor_rotation_in_tool() failed: {exc}") from exc
        self._R_tool_sensor = _rotation("kinematics.sensor_rotation_in_tool()", tsr, tol=1e-5)
        self._tsr = [float(v) for v in self._R_tool_sensor.ravel()]
        q_min = np.asarray(kinematics.q_min_rad, dtype=float)
        q_max = np.asarray(kinematics.q_max_rad, dtype=float)
        v_max = np.asarray(kinematics.v_max_rad_s, dtype=float)
        if q_min.shape != (6,) or q_max.shape != (6,) or v_max.shape != (6,):
            raise ControllerError(
                "kinematics.q_min_rad, q_max_rad, v_max_rad_s must have shape (6,)"
            )
        margin = config.joint_limit_margin_rad
        self._q_lo = [float(v) + margin for v in q_min]
        self._q_hi = [float(v) - margin for v in q_max]
        if any(lo >= hi for lo, hi in zip(self._q_lo, self._q_hi, strict=True)):
            raise ControllerError(
                "ControllerConfig.joint_limit_margin_rad leaves no joint range: it must be below"
                " half of the smallest joint range"
            )
        self._dq_max = [config.joint_speed_fraction * float(v) * config.dt_s for v in v_max]
        if any(not (d > 0.0 and math.isfinite(d)) for d in self._dq_max):
            raise ControllerError("kinematics.v_max_rad_s must be positive and finite")

        self._max_track = config.max_tracking_error_rad
        self._r_ball = config.ball_radius_mm
        self._int_lim = config.integral_limit_mm_s
        self._db = config.dphi_deadband_rad
        self._v_max = config.max_tool_speed_mm_s
        self._damping = config.damping
        self._jfrac = config.joint_speed_fraction
        self._margin = config.joint_limit_margin_rad

        self._ready = False
        self._cycle = 0
        self._theta_cmd: np.ndarray | None = None
        self._R_d: list[float] = []
        self._x_d = 0.0
        self._err_sum = 0.0
        self._int_term = 0.0
        self._dF_prev = 0.0
        self._phi_prev = 0.0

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
        self._eps = gains.eps
        self._kp = gains.kp
        self._ki = gains.ki
        self._kd = gains.kd

    @property
    def force_d_n(self) -> float:
        """Desired normal force F_d [N], > 0."""
        return self._force_d_n

    @force_d_n.setter
    def force_d_n(self, value: float) -> None:
        self._force_d_n = _positive("force_d_n", value)

    @property
    def dx_mm(self) -> float:
        """Feed per cycle Δx [mm], ≥ 0 (eq. (14))."""
        return self._dx_mm

    @dx_mm.setter
    def dx_mm(self, value: float) -> None:
        self._dx_mm = _nonneg("dx_mm", value)

    # ---- state --------------------------------------------------------------------------------

    @property
    def cycle(self) -> int:
        """Number of steps since the last reset."""
        return self._cycle

    @property
    def x_d_mm(self) -> float:
        """Current x_d in {P} [mm]."""
        return self._x_d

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
        return np.array(self._R_d).reshape(3, 3)

    @staticmethod
    def _check_q(name: str, q: object) -> tuple[np.ndarray, list[float]]:
        """Validated (6,) float64 joint vector and its entries as floats."""
        if not isinstance(q, np.ndarray) or q.dtype != np.float64:
            try:
                q = np.asarray(q, dtype=float)
            except (TypeError, ValueError):
                raise ControllerError(
                    f"{name} must be a (6,) array of joint angles [rad]"
                ) from None
        if q.shape != (6,):
            raise ControllerError(f"{name} must have shape (6,) [rad], got shape {q.shape}")
        ql = q.tolist()
        if not math.isfinite(ql[0] + ql[1] + ql[2] + ql[3] + ql[4] + ql[5]):
            raise ControllerError(f"{name} must contain only finite joint angles, got {ql}")
        return q, ql

    def _tool_pose(self, q: np.ndarray) -> tuple[list[float], list[float]]:
        try:
            p, R = self._kin.tool_pose(q)
        except ValueError as exc:
            raise ControllerError(f"kinematics.tool_pose failed: {exc}") from exc
        pl = np.asarray(p, dtype=float).tolist()
        if len(pl) != 3:
            raise ControllerError(f"kinematics.tool_pose returned a position of length {len(pl)}")
        return pl, np.asarray(R, dtype=float).ravel().tolist()

    def reset(self, q_rad: np.ndarray, x_start_mm: float | None = None) -> None:
        """Start a new run at joint state ``q_rad`` (6,) [rad].

        x_d(0) = the ball-centre x of ``q_rad`` in {P} (or ``x_start_mm``); the integral,
        ΔF(n−1) and φ_prev are cleared; θ_c = ``q_rad``; R_d = ``config.R_B_tool_desired`` or the
        tool orientation of ``q_rad``. Raises :class:`ControllerError` when ``q_rad`` is not at
        least ``joint_limit_margin_rad`` inside the joint limits (the first clamp would jerk the
        arm) or when eq. (4) in tool axes does not apply to R_d (``force_frame="tool"``).
        """
        q = self._check_q("q_rad", q_rad)[0].copy()
        for i, v in enumerate(q.tolist()):
            if not self._q_lo[i] <= v <= self._q_hi[i]:
                raise ControllerError(
                    f"q_rad[{i}] = {v:.6g} rad must be in"
                    f" [{self._q_lo[i]:.6g}, {self._q_hi[i]:.6g}]"
                    " (the joint limits less joint_limit_margin_rad)"
                )
        p, R = self._tool_pose(q)
        if self._cfg.R_B_tool_desired is not None:
            R_d = self._cfg.R_B_tool_desired.ravel().tolist()
        else:
            R_d = R
        if not self._task_force:
            # angle between R_d and R_B_task (their tool/task axes must coincide for eq. (4))
            Rt = self._R_task
            tr = sum(Rt[3 * k + i] * R_d[3 * k + i] for i in range(3) for k in range(3))
            ang = math.acos(max(-1.0, min(1.0, 0.5 * (tr - 1.0))))
            if ang > self._cfg.tool_alignment_tol_rad:
                raise ControllerError(
                    f"R_d is {math.degrees(ang):.2f}° from R_B_task; with force_frame='tool'"
                    " eq. (4) needs the tool axes aligned with the task frame within"
                    f" tool_alignment_tol_rad = {self._cfg.tool_alignment_tol_rad:g} rad."
                    " Use force_frame='task', or align R_B_tool_desired / the start pose."
                )
        if x_start_mm is None:
            x0 = (p[0] - self._pw[0]) * 1000.0
        else:
            x0 = _finite_float("x_start_mm", x_start_mm, "in mm")
        q.flags.writeable = False
        self._theta_cmd = q
        self._R_d = R_d
        self._x_d = x0
        self._err_sum = 0.0
        self._int_term = 0.0
        self._dF_prev = 0.0
        self._phi_prev = 0.0
        self._cycle = 0
        self._ready = True

    # ---- one cycle ----------------------------------------------------------------------------

    def step(self, q_meas_rad: np.ndarray, force_S_n: np.ndarray) -> CycleResult:
        """One control cycle: joint state and sensor wrench in, joint target θ_d out.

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
        qm, ql = self._check_q("q_meas_rad", q_meas_rad)
        f = force_S_n
        if not isinstance(f, np.ndarray):
            try:
                f = np.asarray(f, dtype=float)
            except (TypeError, ValueError):
                raise ControllerError("force_S_n must be a (3,) or (6,) array [N]") from None
        if f.shape != (3,) and f.shape != (6,):
            raise ControllerError(
                f"force_S_n must have shape (3,) or (6,) [N, N·m], got shape {f.shape}"
            )
        fl = f.tolist()
        try:
            fsx = float(fl[0])
            fsy = float(fl[1])
            fsz = float(fl[2])
        except (TypeError, ValueError):
            raise ControllerError("force_S_n must contain real numbers [N]") from None
        if not (math.isfinite(fsx + fsy + fsz) and (len(fl) == 3 or math.isfinite(sum(fl[3:])))):
            raise ControllerError(f"force_S_n must contain only finite values, got {fl}")

        theta_prev: np.ndarray = self._theta_cmd  # type: ignore[assignment]  (set by reset)
        tl = theta_prev.tolist()
        track = 0.0
        for i in range(6):
            e = abs(ql[i] - tl[i])
            if e > track:
                track = e
        if track > self._max_track:
            raise ControllerError(
                f"max |q_meas_rad - q_cmd(n-1)| = {track:.4g} rad exceeds max_tracking_error_rad ="
                f" {self._max_track:g}: the robot is not following the commands"
            )

        # 1. θ_c
        mode = self._mode
        if mode == "commanded":
            theta_c = theta_prev
            fk_q = theta_prev
        elif mode == "measured":
            theta_c = qm
            fk_q = qm
        else:  # mixed
            theta_c = theta_prev
            fk_q = qm

        # 2. FK → ball centre in {P} [mm], R_c; contact point; φ; Δφ
        p, Rc = self._tool_pose(fk_q)
        pw = self._pw
        x_c = (p[0] - pw[0]) * 1000.0
        z_c = (p[2] - pw[2]) * 1000.0
        try:
            if self._ball_normal:
                m_x = float(self._profile.contact_x_for_centre(x_c, self._r_ball))
            else:
                m_x = x_c
            phi = float(self._profile.phi_at(m_x))
        except ValueError as exc:
            raise ControllerError(
                f"profile lookup failed at tool x = {x_c:.4f} mm in {{P}}: {exc}"
            ) from exc
        if not (math.isfinite(m_x) and math.isfinite(phi)):
            raise ControllerError(f"profile returned non-finite m_x/phi at tool x = {x_c:.4f} mm")
        first = self._cycle == 0
        dphi = 0.0 if first else phi - self._phi_prev
        sphi = math.sin(phi)
        cphi = math.cos(phi)

        # 3. eq. (3) ᵀF = ᵀ_S R ˢF; eq. (4) F_n; ΔF
        t = self._tsr
        ftx = t[0] * fsx + t[1] * fsy + t[2] * fsz
        fty = t[3] * fsx + t[4] * fsy + t[5] * fsz
        ftz = t[6] * fsx + t[7] * fsy + t[8] * fsz
        if self._task_force:  # re-express in task axes: R_B_taskᵀ R_c ᵀF
            fbx = Rc[0] * ftx + Rc[1] * fty + Rc[2] * ftz
            fby = Rc[3] * ftx + Rc[4] * fty + Rc[5] * ftz
            fbz = Rc[6] * ftx + Rc[7] * fty + Rc[8] * ftz
            Rt = self._R_task
            ftx = Rt[0] * fbx + Rt[3] * fby + Rt[6] * fbz
            ftz = Rt[2] * fbx + Rt[5] * fby + Rt[8] * fbz
        f_n = -ftx * sphi - ftz * cphi
        dF = self._force_d_n - f_n

        # 4. eq. (13) with anti-windup; no derivative kick on the first cycle
        dF_prev = dF if first else self._dF_prev
        ki = self._ki
        lim = self._int_lim
        int_clamped = False
        if self._term_sum:
            it = self._int_term + ki * dF
            if it > lim:
                it, int_clamped = lim, True
            elif it < -lim:
                it, int_clamped = -lim, True
            self._int_term = it
            v_int = it
        else:
            es = self._err_sum + dF
            if ki > 0.0:
                bound = lim / ki
                if es > bound:
                    es, int_clamped = bound, True
                elif es < -bound:
                    es, int_clamped = -bound, True
            self._err_sum = es
            v_int = ki * es
        v_pid = self._kp * dF + v_int + self._kd * (dF - dF_prev) * self._inv_dt

        # 5. eqs. (14)–(19)
        x_d = self._x_d + self._dx_mm
        v_refer = (x_d - x_c) * self._inv_dt
        v_feed = v_refer * cphi
        v_pri = v_refer * abs(sphi)
        db = self._db
        sgn = 1 if -dphi > db else (-1 if -dphi < -db else 0)
        eps = self._eps
        v_control = (1.0 - eps) * v_pid + eps * sgn * v_pri

        # 6. eqs. (20)(21), task frame → {B}, speed clamp
        v_x = v_control * sphi + v_feed * cphi
        v_z = v_control * cphi - v_feed * sphi
        Rt = self._R_task
        vbx = Rt[0] * v_x + Rt[2] * v_z
        vby = Rt[3] * v_x + Rt[5] * v_z
        vbz = Rt[6] * v_x + Rt[8] * v_z
        speed = math.sqrt(vbx * vbx + vby * vby + vbz * vbz)
        speed_clamped = speed > self._v_max
        if speed_clamped:
            k = self._v_max / speed
            vbx *= k
            vby *= k
            vbz *= k

        # 7. eqs. (22)–(25): R_error = R_d R_cᵀ (entries a_ij = row_i(R_d) · row_j(R_c))
        d = self._R_d
        r0 = d[0:3]
        r1 = d[3:6]
        r2 = d[6:9]
        c0 = Rc[0:3]
        c1 = Rc[3:6]
        c2 = Rc[6:9]
        wx, wy, wz, alpha = _rotation_log_entries(
            r0[0] * c0[0] + r0[1] * c0[1] + r0[2] * c0[2],
            r0[0] * c1[0] + r0[1] * c1[1] + r0[2] * c1[2],
            r0[0] * c2[0] + r0[1] * c2[1] + r0[2] * c2[2],
            r1[0] * c0[0] + r1[1] * c0[1] + r1[2] * c0[2],
            r1[0] * c1[0] + r1[1] * c1[1] + r1[2] * c1[2],
            r1[0] * c2[0] + r1[1] * c2[1] + r1[2] * c2[2],
            r2[0] * c0[0] + r2[1] * c0[1] + r2[2] * c0[2],
            r2[0] * c1[0] + r2[1] * c1[1] + r2[2] * c1[2],
            r2[0] * c2[0] + r2[1] * c2[1] + r2[2] * c2[2],
        )
        inv_dt = self._inv_dt
        wx *= inv_dt
        wy *= inv_dt
        wz *= inv_dt

        # 8. eqs. (26)–(28)
        twist = np.array((vbx * 1e-3, vby * 1e-3, vbz * 1e-3, wx, wy, wz))
        try:
            dq = self._kin.joint_increment(theta_c, twist, self._dt, self._damping)
        except ValueError as exc:
            raise ControllerError(f"kinematics.joint_increment failed: {exc}") from exc
        dql = dq.tolist()
        dqm = self._dq_max
        ratio = 0.0
        for i in range(6):
            r = abs(dql[i]) / dqm[i]
            if r > ratio:
                ratio = r
        if not math.isfinite(ratio):
            raise ControllerError(f"joint increment is not finite: {dql}")
        jv_scaled = ratio > 1.0
        if jv_scaled:
            dq = self._kin.limit_increment(dq, self._dt, self._jfrac)
        theta_d = theta_c + dq
        tdl = theta_d.tolist()
        lo = self._q_lo
        hi = self._q_hi
        lim_clamped = False
        for i in range(6):
            if tdl[i] < lo[i] or tdl[i] > hi[i]:
                lim_clamped = True
                break
        if lim_clamped:
            theta_d = np.array(self._kin.clamp_to_limits(theta_d, self._margin), dtype=float)
        theta_d.flags.writeable = False

        # state update
        self._theta_cmd = theta_d
        self._x_d = x_d
        self._dF_prev = dF
        self._phi_prev = phi
        self._cycle += 1

        return CycleResult(
            theta_d,
            self._cycle,
            x_c,
            z_c,
            x_d,
            m_x,
            phi,
            dphi,
            sgn,
            f_n,
            dF,
            v_pid,
            v_int,
            v_refer,
            v_feed,
            v_pri,
            v_control,
            v_x,
            v_z,
            np.array((vbx, vby, vbz)),
            np.array((wx, wy, wz)),
            alpha,
            track,
            int_clamped,
            speed_clamped,
            jv_scaled,
            lim_clamped,
        )
