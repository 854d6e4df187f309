"""The controller's gains and configuration, validated (:class:`ControllerGains`,
:class:`ControllerConfig`, :class:`ControllerError`), and what it needs from the kinematics and the
profile (:class:`KinematicsLike`, :class:`ProfileLike`): the data of
:mod:`surftrack_env.controller`, which imports and re-exports every public name here (import them
from there).

Units in the names: mm, mm/s, N, s, rad; positions of {P} in {B} in m (see the controller's module
docstring for the frames and ``state_feedback``'s choices).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar, Literal, Protocol, runtime_checkable

import numpy as np

from .common.limits import (
    NON_NEGATIVE,
    POSITIVE,
    Choice,
    Interval,
    Limit,
    LimitedConfig,
)
from .paper import BALL_RADIUS_MM, DT_S, DX_MM, PAPER_EXPERIMENTS

__all__ = [
    "STATE_FEEDBACK_PRESETS",
    "ControllerConfig",
    "ControllerError",
    "ControllerGains",
    "KinematicsLike",
    "ProfileLike",
    "theta_c_weights",
]

_StateFeedback = Literal["commanded", "measured", "mixed"] | tuple[float, float, float]
#: the named choices of θ_c as its measured weight in each use: (FK and φ, eq. (16)'s x_c,
#: eq. (28)'s base and the Jacobian); 0 = the previous command θ_d(n−1), 1 = q_meas
STATE_FEEDBACK_PRESETS: dict[str, tuple[float, float, float]] = {
    "commanded": (0.0, 0.0, 0.0),
    "measured": (1.0, 1.0, 1.0),
    "mixed": (1.0, 1.0, 0.0),
}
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

    def sensor_rotation_in_tool(self) -> np.ndarray: ...

    def tool_pose_jacobian(self, q_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(p_B_m (3,), R_B_tool (3, 3), J (6, 6))``: J maps Δθ to the tool twist
        ``[v; ω]`` in base axes at the tool origin (eq. (26))."""
        ...


@runtime_checkable
class ProfileLike(Protocol):
    """What the controller needs from ``surftrack_env.profiles.Profile`` (mm, rad, {P} z up)."""

    def phi_at(self, x_mm: float) -> float: ...

    def contact_x_for_centre(self, x_centre_mm: float, ball_radius_mm: float) -> float: ...

    def phi_table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...

    def contact_table(self, ball_radius_mm: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


# --------------------------------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------------------------------


def _state_feedback(value: object) -> str | tuple[float, float, float]:
    """A preset name of :data:`STATE_FEEDBACK_PRESETS`, or three measured weights in [0, 1]."""
    if isinstance(value, str):
        return Choice(tuple(STATE_FEEDBACK_PRESETS)).check(
            "ControllerConfig.state_feedback", value, ControllerError
        )
    try:
        w = tuple(float(x) for x in value)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        w = ()
    if len(w) != 3 or not all(0.0 <= x <= 1.0 for x in w):
        raise ControllerError(
            "ControllerConfig.state_feedback must be one of "
            f"{tuple(STATE_FEEDBACK_PRESETS)} or three weights in [0, 1] (the measured share of "
            f"θ_c in FK and φ, eq. (16)'s x_c and eq. (28)'s base), got {value!r}"
        )
    return w  # type: ignore[return-value]


def theta_c_weights(state_feedback: str | tuple[float, float, float]) -> tuple[float, ...]:
    """The measured weight of θ_c in (FK and φ, eq. (16)'s x_c, eq. (28)'s base) of a
    ``state_feedback`` setting (a preset or the weights themselves)."""
    if isinstance(state_feedback, str):
        return STATE_FEEDBACK_PRESETS[state_feedback]
    return tuple(float(x) for x in state_feedback)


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
class ControllerGains(LimitedConfig, error=ControllerError, prefix="ControllerGains.", coerce=True):
    """Gains of eqs. (13) and (19); a learned tuner may hand new ones every cycle.

    Frozen: change them with ``dataclasses.replace`` and
    :meth:`PriorVelocityController.set_gains`, so every value the controller uses is validated.

    Attributes:
        eps: prior-velocity weight ε ∈ [0, 1], eq. (19). 0 = pure force feedback, 1 = pure prior.
        kp: K_p ≥ 0 in (mm/s)/N.
        ki: K_i ≥ 0 in (mm/s)/N per cycle (eq. (13) sums ΔF(i) over cycles, without Δt).
        kd: K_d ≥ 0 in (mm/s)·s/N, multiplies [ΔF(n) − ΔF(n−1)]/Δt.
    """

    LIMITS: ClassVar[dict[str, Limit]] = {
        "eps": Interval(0.0, 1.0),
        "kp": NON_NEGATIVE,
        "ki": NON_NEGATIVE,
        "kd": NON_NEGATIVE,
    }

    eps: float
    kp: float
    ki: float
    kd: float

    @classmethod
    def paper(cls, experiment: str, eps: float = 0.0) -> ControllerGains:
        """The paper's gains of ``experiment`` (``"exp1"``: Table 1, ``"exp2"``: Table 4;
        :data:`surftrack_env.paper.PAPER_EXPERIMENTS`) with ``eps``."""
        try:
            e = PAPER_EXPERIMENTS[experiment]
        except KeyError:
            raise ControllerError(
                f"the paper has experiments {sorted(PAPER_EXPERIMENTS)}, not {experiment!r}"
            ) from None
        return cls(eps=eps, kp=e.kp, ki=e.ki, kd=e.kd)

    @classmethod
    def paper_exp1(cls, eps: float = 0.0) -> ControllerGains:
        """Experiment I (smooth, F_d = 15 N): K_p 1.88, K_i 0.06, K_d 0.0022; paper ε 0.12."""
        return cls.paper("exp1", eps)

    @classmethod
    def paper_exp2(cls, eps: float = 0.0) -> ControllerGains:
        """Experiment II (layered, F_d = 6 N): K_p 0.96, K_i 0.015, K_d 0.0022; paper ε 0.15."""
        return cls.paper("exp2", eps)


@dataclass(frozen=True, kw_only=True, eq=False)
class ControllerConfig(
    LimitedConfig, error=ControllerError, prefix="ControllerConfig.", coerce=True
):
    """Everything the paper fixes per experiment or leaves open (see :mod:`surftrack_env.controller`).

    Attributes:
        p_B_workpiece_m: (3,) origin of {P} in {B} [m] (required).
        force_d_n: desired normal force F_d > 0 [N] (exp. I 15 N, exp. II 6 N).
        dx_mm: feed per cycle Δx ≥ 0 [mm], eq. (14) (paper 0.012 mm = 1.2 mm/s).
        dt_s: control period Δt > 0 [s] (paper 0.010 s).
        ball_radius_mm: ball radius r > 0 [mm] (paper Ø14 mm → 7 mm).
        R_B_task: (3, 3) task frame in {B}: x = feed, z into the workpiece. Default Rx(π).
        R_B_tool_desired: (3, 3) R_d held constant by eq. (15); ``None`` (default) = the tool
            orientation at :meth:`PriorVelocityController.reset`.
        state_feedback: ``"commanded"`` | ``"measured"`` | ``"mixed"`` (:mod:`surftrack_env.controller`), or
            three weights (w_fk, w_x16, w_base) in [0, 1]: θ_c in each use is θ_d(n−1) +
            w (q_meas − θ_d(n−1)) — FK and φ, eq. (16)'s x_c, eq. (28)'s base and the Jacobian
            (:data:`STATE_FEEDBACK_PRESETS` names three of them).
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

    LIMITS: ClassVar[dict[str, Limit]] = {
        "force_d_n": POSITIVE,
        "dx_mm": NON_NEGATIVE,
        "dt_s": POSITIVE,
        "ball_radius_mm": POSITIVE,
        "contact_point": Choice(("ball_normal", "tool_centre")),
        "force_frame": Choice(("tool", "task")),
        "integral_form": Choice(("error_sum", "term_sum")),
        "tool_alignment_tol_rad": Interval(0.0, math.pi),
        "integral_limit_mm_s": Interval(0.0, math.inf),
        "max_tool_speed_mm_s": Interval(0.0, math.inf, lo_open=True),
        "joint_speed_fraction": Interval(0.0, 1.0, lo_open=True),
        "joint_limit_margin_rad": NON_NEGATIVE,
        "dphi_deadband_rad": NON_NEGATIVE,
        "max_tracking_error_rad": Interval(0.0, math.inf, lo_open=True),
        "damping": Interval(0.0, math.inf, hi_open=True, optional=True),
    }

    p_B_workpiece_m: np.ndarray
    force_d_n: float = 15.0
    dx_mm: float = DX_MM
    dt_s: float = DT_S
    ball_radius_mm: float = BALL_RADIUS_MM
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
        super().__post_init__()
        s(self, "R_B_task", _rotation("ControllerConfig.R_B_task", self.R_B_task))
        if self.R_B_tool_desired is not None:
            s(
                self,
                "R_B_tool_desired",
                _rotation("ControllerConfig.R_B_tool_desired", self.R_B_tool_desired),
            )
        s(self, "state_feedback", _state_feedback(self.state_feedback))
