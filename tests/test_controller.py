"""Tests of surftrack_env.controller: the paper's eqs. (3)–(28), hand-computed per equation.

The real TX90 kinematics and real CAD profiles are used throughout, except for the toy delayed robot
(a planar Cartesian stub that exposes the latency consequence of ``state_feedback``) and the
joint-limit test (a stub with tight limits).
"""

from __future__ import annotations

import collections
import dataclasses
import math
import time

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from surftrack_env.controller import (
    ControllerConfig,
    ControllerError,
    ControllerGains,
    CycleResult,
    PriorVelocityController,
    rotation_log,
)
from surftrack_env.kinematics import TX90Kinematics
from surftrack_env.profiles import Profile, SegmentBuilder, get_profile

R_DOWN = np.diag([1.0, -1.0, -1.0])  # Rx(π): tool x = base x, tool z = −base z (= task frame)
Q_SEED = np.array([0.0, 0.4, 1.8, 0.0, 1.0, math.pi])
P_TOOL_M = np.array([0.60, 0.05, 0.30])  # ball centre of the start pose in {B}
X_TOOL_P_MM = 50.0  # ball centre x in {P} at the start pose
P_W = P_TOOL_M - np.array([X_TOOL_P_MM * 1e-3, 0.0, 0.007])  # {P} origin in {B}
DT = 0.01
ZERO_GAINS = ControllerGains(eps=0.0, kp=0.0, ki=0.0, kd=0.0)


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def line_profile(phi_rad: float) -> Profile:
    x = np.arange(-100.0, 300.5, 0.5)
    return Profile("line", x, math.tan(phi_rad) * x, -100.0, 300.0, (), ())


def crest_profile() -> Profile:
    """Flat to 40 mm, convex arc 0° → −20° (R 60 mm, 40–60.5 mm), then a −20° ramp."""
    b = SegmentBuilder(x0_mm=-100.0).flat(140.0).convex_arc(math.radians(-20), radius_mm=60.0)
    return b.ramp(100.0).build(
        "crest", contact_start_mm=-99.0, contact_end_mm=150.0, trim_windows_mm=()
    )


def valley_profile() -> Profile:
    """Flat to 40 mm, concave arc 0° → +20° (R 60 mm), then a +20° ramp."""
    b = SegmentBuilder(x0_mm=-100.0).flat(140.0).concave_arc(math.radians(20), radius_mm=60.0)
    return b.ramp(100.0).build(
        "valley", contact_start_mm=-99.0, contact_end_mm=150.0, trim_windows_mm=()
    )


def tool_force(f_n: float, phi: float, f_t: float = 0.0) -> np.ndarray:
    """Force on the tool in tool axes (= task axes: x feed, z into the workpiece) for a normal force
    f_n along the outward normal (−sin φ, cos φ) ({P}, z up) and friction f_t along the tangent."""
    return np.array(
        [
            -f_n * math.sin(phi) + f_t * math.cos(phi),
            0.0,
            -f_n * math.cos(phi) - f_t * math.sin(phi),
        ]
    )


@pytest.fixture(scope="module")
def kin() -> TX90Kinematics:
    return TX90Kinematics()


@pytest.fixture(scope="module")
def q0(kin: TX90Kinematics) -> np.ndarray:
    q = kin.inverse_kinematics(P_TOOL_M, R_DOWN, Q_SEED, tol=1e-14)
    q.setflags(write=False)
    return q


def make(kin, profile, gains=ZERO_GAINS, **cfg) -> PriorVelocityController:
    cfg.setdefault("p_B_workpiece_m", P_W)
    return PriorVelocityController(kin, profile, gains, ControllerConfig(**cfg))


# ------------------------------------------------------------------------------------- eqs. (3)(4)
@pytest.mark.parametrize(
    ("phi_deg", "force_t", "f_n"),
    [
        (0.0, (2.0, 1.0, -12.0), 12.0),  # F_n = −ᵀF_z
        (30.0, (-3.0, 1.0, -12.0), 1.5 + 12.0 * math.cos(math.radians(30.0))),  # 11.892 N
    ],
)
def test_eq4_normal_force(kin, q0, phi_deg, force_t, f_n) -> None:
    ctrl = make(kin, line_profile(math.radians(phi_deg)))
    ctrl.reset(q0)
    res = ctrl.step(q0, np.array(force_t))
    assert res.phi_rad == pytest.approx(math.radians(phi_deg), abs=1e-12)
    assert res.force_n_n == pytest.approx(f_n, abs=1e-12)
    assert res.dforce_n == pytest.approx(15.0 - f_n, abs=1e-12)


def test_eq4_sign_and_friction_rejection(kin, q0) -> None:
    """The environment's push along the outward normal gives +F_n; friction does not leak in."""
    phi = math.radians(25.0)
    ctrl = make(kin, line_profile(phi))
    ctrl.reset(q0)
    res = ctrl.step(q0, tool_force(14.0, phi, f_t=3.0))
    assert res.force_n_n == pytest.approx(14.0, abs=1e-12)


def test_eq3_sensor_rotation_and_wrench(q0) -> None:
    """ᵀF = ᵀ_S R ˢF with a non-trivial sensor mounting; a 6-vector wrench gives the same F_n."""
    R_ts = rot_z(math.radians(90.0)) @ rot_y(math.radians(10.0))

    class RotatedSensor(TX90Kinematics):
        def sensor_rotation_in_tool(self) -> np.ndarray:
            return R_ts

    kin_rs = RotatedSensor()
    phi = math.radians(-15.0)
    f_sensor = R_ts.T @ tool_force(9.0, phi)
    for wrench in (f_sensor, np.concatenate([f_sensor, [0.1, -0.2, 0.05]])):
        ctrl = make(kin_rs, line_profile(phi))
        ctrl.reset(q0)
        assert ctrl.step(q0, wrench).force_n_n == pytest.approx(9.0, abs=1e-12)


@settings(max_examples=25, deadline=None)
@given(
    phi_deg=st.floats(-45.0, 45.0),
    f_n=st.floats(0.0, 100.0),
    f_t=st.floats(-20.0, 20.0),
)
def test_eq4_recovers_normal_force(kin, q0, phi_deg: float, f_n: float, f_t: float) -> None:
    """Any normal force is recovered; friction along the tangent never leaks into F_n."""
    phi = math.radians(phi_deg)
    ctrl = make(kin, line_profile(phi))
    ctrl.reset(q0)
    assert ctrl.step(q0, tool_force(f_n, phi, f_t)).force_n_n == pytest.approx(f_n, abs=1e-9)


# ---------------------------------------------------------------------------------------- eq. (13)
def test_eq13_pid_over_three_cycles(kin, q0) -> None:
    gains = ControllerGains.paper_exp1()  # kp 1.88, ki 0.06, kd 0.0022
    ctrl = make(kin, line_profile(0.0), gains)
    ctrl.reset(q0)
    out = [ctrl.step(q0, tool_force(f, 0.0)) for f in (10.0, 12.0, 16.0)]  # ΔF = 5, 3, −1
    # n=1: 1.88·5 + 0.06·5 + 0 (no derivative kick)          = 9.70
    # n=2: 1.88·3 + 0.06·8 + 0.0022·(3 − 5)/0.01             = 5.64 + 0.48 − 0.44 = 5.68
    # n=3: 1.88·(−1) + 0.06·7 + 0.0022·(−1 − 3)/0.01         = −1.88 + 0.42 − 0.88 = −2.34
    assert [r.dforce_n for r in out] == pytest.approx([5.0, 3.0, -1.0], abs=1e-12)
    assert [r.v_integral for r in out] == pytest.approx([0.30, 0.48, 0.42], abs=1e-12)
    assert [r.v_pid for r in out] == pytest.approx([9.70, 5.68, -2.34], abs=1e-12)
    assert not any(r.integral_clamped for r in out)


def test_anti_windup_clamps_the_sum_without_reset(kin, q0) -> None:
    gains = ControllerGains(eps=0.0, kp=0.0, ki=0.06, kd=0.0)
    ctrl = make(kin, line_profile(0.0), gains, integral_limit_mm_s=1.0)
    ctrl.reset(q0)
    r = [ctrl.step(q0, tool_force(0.0, 0.0)) for _ in range(30)]  # ΔF = 15: +0.9 mm/s per cycle
    assert r[0].v_integral == pytest.approx(0.9) and not r[0].integral_clamped
    assert r[1].v_integral == pytest.approx(1.0) and r[1].integral_clamped
    assert all(x.v_integral == pytest.approx(1.0) for x in r[1:])
    # ΔF = −15: unwinds from the clamp at once (sum clamped, not reset, no hidden windup)
    back = ctrl.step(q0, tool_force(30.0, 0.0))
    assert back.v_integral == pytest.approx(0.1) and not back.integral_clamped


@pytest.mark.parametrize("form", ["error_sum", "term_sum"])
def test_integral_form_on_gain_change(kin, q0, form) -> None:
    """error_sum (as published) rescales the history when K_i changes; term_sum is bumpless."""
    ctrl = make(kin, line_profile(0.0), ControllerGains(0.0, 0.0, 0.06, 0.0), integral_form=form)
    ctrl.reset(q0)
    for _ in range(3):
        ctrl.step(q0, tool_force(14.0, 0.0))  # ΔF = 1 → integral term 0.18 mm/s
    ctrl.set_gains(ControllerGains(0.0, 0.0, 0.12, 0.0))
    r = ctrl.step(q0, tool_force(15.0, 0.0))  # ΔF = 0
    assert r.v_integral == pytest.approx(0.36 if form == "error_sum" else 0.18, abs=1e-12)


# ---------------------------------------------------------------------------------- eqs. (14)–(21)
def test_eqs16_to_21_at_given_phi(kin, q0) -> None:
    phi = math.radians(20.0)
    gains = ControllerGains(eps=0.3, kp=1.0, ki=0.0, kd=0.0)
    ctrl = make(kin, line_profile(phi), gains)
    x0 = X_TOOL_P_MM
    ctrl.reset(q0, x_start_mm=x0 + 0.1)
    r = ctrl.step(q0, tool_force(12.0, phi))  # ΔF = 3 → v_pid = 3 mm/s
    s, c = math.sin(phi), math.cos(phi)
    assert r.x_c_mm == pytest.approx(x0, abs=1e-6)  # IK tolerance
    v_refer = (x0 + 0.1 + 0.012 - r.x_c_mm) / DT  # (16): 11.2 mm/s
    v_feed, v_pri = v_refer * c, v_refer * s  # (17)(18)
    v_control = 0.7 * 3.0  # (19), Δφ = 0 on the first cycle → sgn = 0
    v_x = v_control * s + v_feed * c  # (20)
    v_z = v_control * c - v_feed * s
    assert r.x_d_mm == pytest.approx(x0 + 0.112, abs=1e-12)  # (14)
    assert r.m_x_mm == pytest.approx(r.x_c_mm + 7.0 * s, abs=1e-9)  # ball_normal contact on a ramp
    assert r.prior_sign == 0 and r.dphi_rad == 0.0
    assert r.v_pid == pytest.approx(3.0, abs=1e-12)
    assert r.v_refer == pytest.approx(v_refer, rel=1e-9)
    assert r.v_feed == pytest.approx(v_feed, rel=1e-9)
    assert r.v_pri == pytest.approx(v_pri, rel=1e-9)
    assert r.v_control == pytest.approx(v_control, rel=1e-12)
    assert r.v_x == pytest.approx(v_x, rel=1e-9)
    assert r.v_z == pytest.approx(v_z, rel=1e-9)
    np.testing.assert_allclose(r.v_d_B_mm_s, [v_x, 0.0, -v_z], rtol=1e-9, atol=1e-9)  # (21)
    assert not r.speed_clamped


def test_feed_along_tangent_keeps_contact_on_a_ramp(kin, q0) -> None:
    """ΔF = 0: v_d is tangent to the ramp (the normal component is v_control = 0)."""
    phi = math.radians(-20.0)
    ctrl = make(kin, line_profile(phi), ControllerGains.paper_exp1())
    ctrl.reset(q0)
    r = ctrl.step(q0, tool_force(15.0, phi))
    tangent_B = np.array([math.cos(phi), 0.0, math.sin(phi)])  # {P} z up = {B} z up
    v = r.v_d_B_mm_s
    assert np.linalg.norm(np.cross(v, tangent_B)) < 1e-9 * np.linalg.norm(v)
    assert v @ tangent_B > 0.0


def test_tool_centre_contact_point(kin, q0) -> None:
    ctrl = make(kin, line_profile(0.3), contact_point="tool_centre")
    ctrl.reset(q0)
    r = ctrl.step(q0, np.zeros(3))
    assert r.m_x_mm == r.x_c_mm


def test_x_d_advances_by_dx_and_x_tracks(kin, q0) -> None:
    ctrl = make(kin, line_profile(0.0))
    ctrl.reset(q0)
    q = q0
    for n in range(1, 51):
        r = ctrl.step(q, tool_force(15.0, 0.0))
        q = r.q_cmd_rad
        assert r.x_d_mm == pytest.approx(X_TOOL_P_MM + 0.012 * n, abs=1e-9)
    x_end = (kin.tool_pose(q)[0][0] - P_W[0]) * 1e3
    assert x_end == pytest.approx(X_TOOL_P_MM + 0.6, abs=1e-6)


# ---------------------------------------------------------------------------------------- eq. (19)
def _two_steps(kin, q0, profile, eps, gains=None):
    g = ControllerGains(eps=eps, kp=0.0, ki=0.0, kd=0.0) if gains is None else gains
    ctrl = make(kin, profile, g)
    ctrl.reset(q0)
    r1 = ctrl.step(q0, tool_force(15.0, 0.0))
    r2 = ctrl.step(r1.q_cmd_rad, tool_force(15.0, 0.0))
    return r1, r2


def test_prior_term_pushes_into_a_convex_surface(kin, q0) -> None:
    prof = crest_profile()
    _, r0 = _two_steps(kin, q0, prof, eps=0.0)
    _, r = _two_steps(kin, q0, prof, eps=0.5)
    assert r.dphi_rad < 0.0 and r.prior_sign == 1  # convex: Δφ < 0
    assert r.v_pri > 0.0
    assert r.v_control == pytest.approx(0.5 * r.v_pri, rel=1e-12)  # v_pid = 0 here
    # the prior term adds ε v_pri cos φ along +z_task (into the surface), i.e. downwards in {B}
    assert r.v_z - r0.v_z == pytest.approx(0.5 * r.v_pri * math.cos(r.phi_rad), rel=1e-9)
    assert r.v_z > r0.v_z
    assert r.v_d_B_mm_s[2] < r0.v_d_B_mm_s[2]


def test_prior_term_pulls_out_of_a_concave_surface(kin, q0) -> None:
    _, r = _two_steps(kin, q0, valley_profile(), eps=0.5)
    assert r.dphi_rad > 0.0 and r.prior_sign == -1
    assert r.v_control == pytest.approx(-0.5 * r.v_pri, rel=1e-12) and r.v_control < 0.0


@pytest.mark.parametrize("phi_deg", [0.0, 20.0, -25.0])
def test_prior_term_vanishes_on_flat_or_constant_slope(kin, q0, phi_deg) -> None:
    ctrl = make(kin, line_profile(math.radians(phi_deg)), ControllerGains(1.0, 0.0, 0.0, 0.0))
    ctrl.reset(q0)
    q = q0
    for _ in range(20):
        r = ctrl.step(q, tool_force(15.0, 0.0))
        q = r.q_cmd_rad
        assert r.prior_sign == 0 and r.v_control == 0.0


def test_dphi_deadband_absorbs_cad_rounding_on_a_real_ramp(kin, q0) -> None:
    """exp1's −25° ramp (12–65 mm) is stored to 1 nm: its φ jitters by ~1e-8 rad per cycle."""
    prof = get_profile("exp1")
    p_w = P_TOOL_M - np.array([0.030, 0.0, 0.0])  # tool x = 30 mm in {P}: on the ramp
    signs = {}
    for db in (1e-6, 0.0):
        ctrl = make(
            kin,
            prof,
            ControllerGains(0.5, 0.0, 0.0, 0.0),
            p_B_workpiece_m=p_w,
            dphi_deadband_rad=db,
        )
        ctrl.reset(q0)
        q, s = q0, []
        for _ in range(60):
            r = ctrl.step(q, tool_force(15.0, 0.0))
            q = r.q_cmd_rad
            s.append(r.prior_sign)
        signs[db] = s
    assert set(signs[1e-6]) == {0}
    assert set(signs[0.0]) != {0}  # without the dead band the rounding noise flips sgn(−Δφ)


def test_eps0_is_pure_pid_and_eps1_drops_the_pid(kin, q0) -> None:
    prof = crest_profile()
    forces = [tool_force(f, -0.15) for f in (10.0, 17.0, 13.0, 15.5, 11.0)]

    def run(eps: float, scale: float) -> list[CycleResult]:
        ctrl = make(kin, prof, ControllerGains.paper_exp1(eps=eps))
        ctrl.reset(q0)
        return [ctrl.step(q0, scale * f) for f in forces]  # same θ_c every cycle: commanded

    for r in run(0.0, 1.0):
        assert r.v_control == r.v_pid
    a, b = run(1.0, 1.0), run(1.0, 2.0)  # ε = 1: the force no longer matters
    assert any(x.v_pid != y.v_pid for x, y in zip(a, b, strict=True))
    for x, y in zip(a, b, strict=True):
        assert x.v_control == y.v_control == x.prior_sign * x.v_pri
        np.testing.assert_array_equal(x.q_cmd_rad, y.q_cmd_rad)


# ---------------------------------------------------------------------------------- eqs. (22)–(28)
def test_joint_increment_reproduces_the_commanded_twist(kin, q0) -> None:
    tilt = rot_y(math.radians(0.2)) @ R_DOWN
    q_t = kin.inverse_kinematics(P_TOOL_M, tilt, q0)
    ctrl = make(kin, crest_profile(), ControllerGains.paper_exp1(eps=0.2), R_B_tool_desired=R_DOWN)
    ctrl.reset(q_t)
    r = ctrl.step(q_t, tool_force(11.0, -0.15))
    assert not (r.speed_clamped or r.joint_velocity_scaled or r.joint_limit_clamped)
    assert np.linalg.norm(r.w_d) > 0.1 and np.linalg.norm(r.v_d_B_mm_s) > 5.0
    twist = kin.jacobian(q_t) @ (r.q_cmd_rad - q_t) / DT
    np.testing.assert_allclose(twist[:3] * 1e3, r.v_d_B_mm_s, atol=1e-9)
    np.testing.assert_allclose(twist[3:], r.w_d, atol=1e-9)


def test_orientation_error_corrects_a_small_tilt(kin, q0) -> None:
    delta = math.radians(0.3)
    q_t = kin.inverse_kinematics(P_TOOL_M, rot_y(delta) @ R_DOWN, q0)  # R_c = Ry(δ) R_d
    ctrl = make(kin, line_profile(0.0), R_B_tool_desired=R_DOWN, dx_mm=0.0)
    ctrl.reset(q_t)
    r = ctrl.step(q_t, tool_force(15.0, 0.0))
    # R_error = R_d R_cᵀ = Ry(−δ) → α = δ, n = −y, w_d = α n / Δt
    assert r.alpha_rad == pytest.approx(delta, rel=1e-9)
    np.testing.assert_allclose(r.w_d, [0.0, -delta / DT, 0.0], atol=1e-9)
    R_new = kin.tool_pose(r.q_cmd_rad)[1]
    residual = rotation_log(R_DOWN @ R_new.T)[1]
    assert residual < 1e-3 * delta  # one cycle removes the tilt up to second-order terms
    r2 = ctrl.step(r.q_cmd_rad, tool_force(15.0, 0.0))
    assert r2.alpha_rad == pytest.approx(residual, abs=1e-12)


def test_no_orientation_error_gives_zero_rate(kin, q0) -> None:
    ctrl = make(kin, line_profile(0.0))
    ctrl.reset(q0)  # R_d = R_c(q0)
    r = ctrl.step(q0, np.zeros(3))
    assert r.alpha_rad == 0.0
    np.testing.assert_array_equal(r.w_d, np.zeros(3))


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-7, 0.3, 2.0, 3.1, math.pi - 1e-6, math.pi])
def test_rotation_log_matches_pinocchio(angle: float) -> None:
    rng = np.random.default_rng(7)
    for _ in range(5):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        R = pin.exp3(angle * axis)
        rv, alpha = rotation_log(R)
        assert np.isfinite(rv).all()
        assert alpha == pytest.approx(angle, abs=1e-9)
        np.testing.assert_allclose(pin.exp3(rv), R, atol=1e-9)
        if angle < 3.0:
            np.testing.assert_allclose(rv, pin.log3(R), atol=1e-9)


def test_speed_clamp(kin, q0) -> None:
    ctrl = make(kin, line_profile(0.0), ControllerGains(0.0, 100.0, 0.0, 0.0))
    ctrl.reset(q0)
    r = ctrl.step(q0, np.zeros(3))  # ΔF = 15 N → v_pid = 1500 mm/s
    assert r.speed_clamped
    assert np.linalg.norm(r.v_d_B_mm_s) == pytest.approx(50.0, rel=1e-12)
    assert r.v_d_B_mm_s[2] < 0.0  # direction kept: down, into the workpiece


def test_joint_velocity_scaling(kin, q0) -> None:
    frac = 0.002
    ctrl = make(
        kin, line_profile(0.0), ControllerGains(0.0, 3.0, 0.0, 0.0), joint_speed_fraction=frac
    )
    ctrl.reset(q0)
    r = ctrl.step(q0, np.zeros(3))
    dq = r.q_cmd_rad - q0
    assert r.joint_velocity_scaled and not r.speed_clamped
    assert np.all(np.abs(dq) <= frac * kin.v_max_rad_s * DT * (1 + 1e-12))
    assert np.max(np.abs(dq) / (frac * kin.v_max_rad_s * DT)) == pytest.approx(1.0)
    twist = kin.jacobian(q0) @ dq / DT  # uniform scaling keeps the direction
    v = r.v_d_B_mm_s / np.linalg.norm(r.v_d_B_mm_s)
    np.testing.assert_allclose(twist[:3] / np.linalg.norm(twist[:3]), v, atol=1e-9)


# ------------------------------------------------------------------------------------- stub robots
class ToyCartesianKinematics:
    """Planar-ish Cartesian robot: q = (x, y, z) [m] of the ball centre + 3 wrist angles that do
    not move it; the tool orientation is fixed (R_DOWN). joint_increment is exact."""

    def __init__(self, q_min=None, q_max=None, v_max=10.0) -> None:
        self.q_min_rad = np.full(6, -10.0) if q_min is None else np.asarray(q_min, float)
        self.q_max_rad = np.full(6, 10.0) if q_max is None else np.asarray(q_max, float)
        self.v_max_rad_s = np.full(6, v_max)

    def tool_pose(self, q):
        return np.array(q[:3], dtype=float), R_DOWN.copy()

    def joint_increment(self, q, twist_B, dt_s, damping=None):
        return np.asarray(twist_B, dtype=float) * dt_s

    def tool_pose_jacobian(self, q):
        return np.array(q[:3], dtype=float), R_DOWN.copy(), np.eye(6)

    def sensor_rotation_in_tool(self):
        return np.eye(3)

    def limit_increment(self, dq, dt_s, speed_fraction=1.0):
        ratio = np.max(np.abs(dq) / (dt_s * speed_fraction * self.v_max_rad_s))
        return dq / ratio if ratio > 1.0 else dq.copy()

    def clamp_to_limits(self, q, margin_rad=0.0):
        return np.clip(q, self.q_min_rad + margin_rad, self.q_max_rad - margin_rad)


def run_delayed_robot(
    mode: str, d: int, n: int = 300, v_max: float = 10.0, **cfg
) -> tuple[np.ndarray, np.ndarray]:
    """Toy delayed robot: q_meas(n) = θ_d(n − 1 − d), i.e. d cycles of latency on top of the
    ideal "the state read at cycle n is the target of cycle n − 1" (d = 0). d is the latency of
    calibration_notes.md point 1. No contact (F = 0), flat profile.

    Returns (x_cmd − x_d [mm], z_cmd [mm]) per cycle."""
    toy = ToyCartesianKinematics(v_max=v_max)
    q_start = np.array([0.05, 0.0, 0.3, 0.0, 0.0, 0.0])
    ctrl = PriorVelocityController(
        toy,
        line_profile(0.0),
        ControllerGains.paper_exp1(),
        ControllerConfig(p_B_workpiece_m=np.zeros(3), state_feedback=mode, **cfg),
    )
    ctrl.reset(q_start)
    sent = collections.deque([q_start] * (d + 1), maxlen=d + 1)
    err, z = [], []
    for _ in range(n):
        r = ctrl.step(sent[0], np.zeros(3))  # sent[0] = the command of d cycles ago
        sent.append(r.q_cmd_rad)
        err.append(r.q_cmd_rad[0] * 1e3 - r.x_d_mm)
        z.append(r.q_cmd_rad[2] * 1e3)
    return np.array(err), np.array(z)


def test_state_feedback_with_a_delayed_robot() -> None:
    """calibration_notes.md point 1: eq. (16) fed with a measured x that is d ≥ 2 cycles late."""
    d = 3
    err_c, z_c = run_delayed_robot("commanded", d)
    err_m, z_m = run_delayed_robot("measured", d)
    err_x, _ = run_delayed_robot("mixed", d)
    # commanded: exact deadbeat on x, latency invisible
    assert np.max(np.abs(err_c)) < 1e-9
    # mixed (FK of the measured joints, increment on the command) = "measured x in eq. (16)":
    # poles of z^4 − z^3 + 1 lie outside the unit circle; the x error grows until the 50 mm/s
    # speed clamp bounds it in a limit cycle of ±1.4 mm (≈ 115 Δx): x no longer tracks x_d
    assert np.max(np.abs(err_x[-100:])) > 1.0
    err_free, _ = run_delayed_robot("mixed", d, 120, v_max=1e12, max_tool_speed_mm_s=math.inf)
    assert np.max(np.abs(err_free[-20:])) > 1e3 * np.max(np.abs(err_free[:20]))  # exponential
    # measured (θ_c = q_meas throughout, the literal paper): x still reaches x_d (eq. (16) aims at
    # the absolute x_d), but each command drops the last d increments: the free-space
    # approach (v_pid ≈ 33 mm/s down) advances d + 1 times slower
    assert np.max(np.abs(err_m)) < 1e-9
    drop_c = z_c[0] - z_c[-1]
    drop_m = z_m[0] - z_m[-1]
    assert drop_c > 50.0
    assert drop_m == pytest.approx(drop_c / (d + 1), rel=0.05)


def test_mixed_mode_is_stable_without_delay() -> None:
    err, _ = run_delayed_robot("mixed", 0)
    assert np.max(np.abs(err)) < 1e-9


def test_measured_mode_uses_the_measured_joints(kin, q0) -> None:
    q_other = kin.inverse_kinematics(P_TOOL_M + np.array([0.001, 0.0, 0.0]), R_DOWN, q0, tol=1e-14)
    for mode, x_expected in (("commanded", X_TOOL_P_MM), ("measured", X_TOOL_P_MM + 1.0)):
        ctrl = make(kin, line_profile(0.0), state_feedback=mode)
        ctrl.reset(q0)
        assert ctrl.step(q_other, np.zeros(3)).x_c_mm == pytest.approx(x_expected, abs=1e-9)


def test_joint_limit_clamp() -> None:
    toy = ToyCartesianKinematics(q_max=[0.0502, 10, 10, 10, 10, 10])
    ctrl = PriorVelocityController(
        toy,
        line_profile(0.0),
        ZERO_GAINS,
        ControllerConfig(p_B_workpiece_m=np.zeros(3), joint_limit_margin_rad=1e-4, dx_mm=0.2),
    )
    ctrl.reset(np.array([0.05, 0, 0.3, 0, 0, 0]))
    r = ctrl.step(np.array([0.05, 0, 0.3, 0, 0, 0]), np.zeros(3))  # wants x = 0.0502 m
    assert r.joint_limit_clamped
    assert r.q_cmd_rad[0] == pytest.approx(0.0502 - 1e-4, abs=1e-15)
    with pytest.raises(ControllerError, match=r"q_rad\[0\]"):
        ctrl.reset(np.array([0.05015, 0, 0.3, 0, 0, 0]))  # inside the margin band


def test_tracking_watchdog(kin, q0) -> None:
    ctrl = make(kin, line_profile(0.0), max_tracking_error_rad=0.01)
    ctrl.reset(q0)
    ctrl.step(q0 + 0.005, np.zeros(3))
    with pytest.raises(ControllerError, match="max_tracking_error_rad"):
        ctrl.step(q0 + 0.02, np.zeros(3))


# ------------------------------------------------------------------------------------- force frame
def test_force_frame_task_for_a_rotated_tool(kin, q0) -> None:
    """Tool turned 90° about its axis: eq. (4) on tool axes would be wrong, so 'tool' refuses it
    and 'task' re-expresses ᵀF in task axes."""
    R_rot = R_DOWN @ rot_z(math.pi / 2)
    q_r = kin.inverse_kinematics(P_TOOL_M, R_rot, q0 - [0, 0, 0, 0, 0, math.pi / 2], tol=1e-13)
    phi = math.radians(20.0)
    f_B = 13.0 * np.array([-math.sin(phi), 0.0, math.cos(phi)])  # outward normal, {B}
    f_tool = R_rot.T @ f_B
    with pytest.raises(ControllerError, match="force_frame"):
        make(kin, line_profile(phi)).reset(q_r)
    ctrl = make(kin, line_profile(phi), force_frame="task")
    ctrl.reset(q_r)
    assert ctrl.step(q_r, f_tool).force_n_n == pytest.approx(13.0, abs=1e-9)
    ctrl_al = make(kin, line_profile(phi), force_frame="task")  # aligned tool: same as 'tool'
    ctrl_al.reset(q0)
    ctrl_tool = make(kin, line_profile(phi))
    ctrl_tool.reset(q0)
    f = tool_force(13.0, phi, 2.0)
    assert ctrl_al.step(q0, f).force_n_n == pytest.approx(ctrl_tool.step(q0, f).force_n_n, abs=1e-9)


# ---------------------------------------------------------------------------------- state handling
def test_gains_and_setpoints_changed_between_cycles_take_effect_next_step(kin, q0) -> None:
    ctrl = make(kin, line_profile(0.0), ControllerGains(0.0, 1.0, 0.0, 0.0))
    ctrl.reset(q0)
    f = tool_force(12.0, 0.0)
    assert ctrl.step(q0, f).v_pid == pytest.approx(3.0)
    ctrl.set_gains(ControllerGains(0.0, 2.0, 0.0, 0.0))
    assert ctrl.gains.kp == 2.0
    assert ctrl.step(q0, f).v_pid == pytest.approx(6.0)
    ctrl.force_d_n = 20.0
    assert ctrl.step(q0, f).dforce_n == pytest.approx(8.0)
    x_d = ctrl.x_d_mm
    ctrl.dx_mm = 0.05
    assert ctrl.step(q0, f).x_d_mm == pytest.approx(x_d + 0.05, abs=1e-12)
    ctrl.set_gains(dataclasses.replace(ctrl.gains, eps=0.4))
    assert ctrl.gains.eps == 0.4


def _result_values(r: CycleResult) -> list:
    return [np.asarray(getattr(r, name)).tolist() for name in CycleResult.FIELDS]


def test_reset_restores_the_initial_state(kin, q0) -> None:
    ctrl = make(kin, crest_profile(), ControllerGains.paper_exp1(eps=0.3))
    forces = [tool_force(10.0 + 0.5 * i, -0.1) for i in range(15)]

    def run() -> list:
        ctrl.reset(q0)
        out = []
        q = q0
        for f in forces:
            r = ctrl.step(q, f)
            q = r.q_cmd_rad
            out.append(_result_values(r))
        return out

    first = run()
    assert ctrl.cycle == 15 and ctrl.x_d_mm != X_TOOL_P_MM
    assert first == run()


def test_result_is_read_only(kin, q0) -> None:
    ctrl = make(kin, line_profile(0.0))
    ctrl.reset(q0)
    r = ctrl.step(q0, np.zeros(3))
    with pytest.raises(ValueError):
        r.q_cmd_rad[0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.v_pid = 1.0  # type: ignore[misc]


def test_paper_gains() -> None:
    g1, g2 = ControllerGains.paper_exp1(), ControllerGains.paper_exp2(eps=0.15)
    assert (g1.eps, g1.kp, g1.ki, g1.kd) == (0.0, 1.88, 0.06, 0.0022)
    assert (g2.eps, g2.kp, g2.ki, g2.kd) == (0.15, 0.96, 0.015, 0.0022)


# -------------------------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"eps": 1.5}, r"eps must be in \[0, 1\]"),
        ({"eps": -0.01}, r"eps must be in \[0, 1\]"),
        ({"eps": math.nan}, r"eps must be finite"),
        ({"kp": -1.0}, r"kp must be in \[0, inf\)"),
        ({"ki": -0.1}, r"ki must be in \[0, inf\)"),
        ({"kd": -1e-3}, r"kd must be in \[0, inf\)"),
        ({"kp": math.inf}, r"kp must be finite"),
        ({"kd": "x"}, r"kd must be a real number"),
    ],
)
def test_bad_gains(kwargs, match) -> None:
    base = {"eps": 0.1, "kp": 1.0, "ki": 0.1, "kd": 0.0}
    with pytest.raises(ControllerError, match=match):
        ControllerGains(**(base | kwargs))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"dt_s": 0.0}, r"dt_s must be in \(0, inf\)"),
        ({"dt_s": -0.01}, r"dt_s must be in \(0, inf\)"),
        ({"dx_mm": -0.001}, r"dx_mm must be in \[0, inf\)"),
        ({"force_d_n": 0.0}, r"force_d_n must be in \(0, inf\)"),
        ({"force_d_n": -6.0}, r"force_d_n must be in \(0, inf\)"),
        ({"ball_radius_mm": 0.0}, r"ball_radius_mm must be in \(0, inf\)"),
        ({"p_B_workpiece_m": np.zeros(2)}, r"p_B_workpiece_m must have shape \(3,\)"),
        ({"p_B_workpiece_m": [0, 0, math.nan]}, r"p_B_workpiece_m must contain only finite"),
        ({"R_B_task": np.eye(3) * 2}, r"R_B_task must be a proper rotation"),
        ({"R_B_tool_desired": np.diag([1.0, 1.0, -1.0])}, r"R_B_tool_desired must be a proper"),
        ({"state_feedback": "delayed"}, r"state_feedback must be one of"),
        ({"contact_point": "tip"}, r"contact_point must be one of"),
        ({"force_frame": "sensor"}, r"force_frame must be one of"),
        ({"integral_form": "x"}, r"integral_form must be one of"),
        ({"integral_limit_mm_s": -1.0}, r"integral_limit_mm_s must be in \[0, inf\]"),
        ({"max_tool_speed_mm_s": 0.0}, r"max_tool_speed_mm_s must be in \(0, inf\]"),
        ({"joint_speed_fraction": 0.0}, r"joint_speed_fraction must be in \(0, 1\]"),
        ({"joint_speed_fraction": 1.5}, r"joint_speed_fraction must be in \(0, 1\]"),
        ({"joint_limit_margin_rad": -0.1}, r"joint_limit_margin_rad must be in \[0, inf\)"),
        ({"dphi_deadband_rad": -1e-9}, r"dphi_deadband_rad must be in \[0, inf\)"),
    ],
)
def test_bad_config(kwargs, match) -> None:
    kwargs = {"p_B_workpiece_m": P_W} | kwargs
    with pytest.raises(ControllerError, match=match):
        ControllerConfig(**kwargs)


def test_bad_step_and_reset_inputs(kin, q0) -> None:
    ctrl = make(kin, line_profile(0.0))
    with pytest.raises(ControllerError, match=r"reset\(q_rad\) before step"):
        ctrl.step(q0, np.zeros(3))
    with pytest.raises(ControllerError, match=r"q_rad must contain only finite"):
        ctrl.reset(np.array([0, 0.4, math.inf, 0, 1, 3]))
    with pytest.raises(ControllerError, match=r"q_rad must have shape \(6,\)"):
        ctrl.reset(np.zeros(7))
    with pytest.raises(ControllerError, match=r"q_rad\[1\] = 3 rad must be in"):
        ctrl.reset(np.array([0, 3.0, 1.8, 0, 1, 3]))
    with pytest.raises(ControllerError, match="x_start_mm must be finite"):
        ctrl.reset(q0, x_start_mm=math.nan)
    ctrl.reset(q0)
    bad = [
        ((q0[:5], np.zeros(3)), r"q_meas_rad must have shape \(6,\)"),
        (
            (q0 + np.array([0, 0, math.nan, 0, 0, 0]), np.zeros(3)),
            r"q_meas_rad must contain only finite",
        ),
        ((q0, np.zeros(4)), r"force_S_n must have shape \(3,\) or \(6,\)"),
        ((q0, np.array([0.0, math.nan, 1.0])), r"force_S_n must contain only finite"),
        ((q0, np.array([0, 0, 1, 0, math.inf, 0])), r"force_S_n must contain only finite"),
        ((q0, "abc"), r"force_S_n must"),
    ]
    for args, match in bad:
        with pytest.raises(ControllerError, match=match):
            ctrl.step(*args)
    assert ctrl.cycle == 0  # a rejected input leaves the state untouched
    with pytest.raises(ControllerError, match="gains must be a ControllerGains"):
        ctrl.set_gains({"kp": 1.0})  # type: ignore[arg-type]
    with pytest.raises(ControllerError, match=r"force_d_n must be in \(0, inf\)"):
        ctrl.force_d_n = 0.0
    with pytest.raises(ControllerError, match=r"dx_mm must be in \[0, inf\)"):
        ctrl.dx_mm = -0.012
    assert issubclass(ControllerError, ValueError)


def test_profile_errors_become_controller_errors(kin, q0) -> None:
    class Broken:
        def phi_table(self):
            raise ValueError("outside the CAD")

        def contact_table(self, r):
            return np.array([0.0, 1.0]), np.array([0.0, 1.0]), np.array([1.0])

    with pytest.raises(ControllerError, match=r"profile lookup failed.*outside the CAD"):
        make(kin, Broken())

    class Unsorted(Broken):
        def phi_table(self):
            return np.array([1.0, 0.0]), np.zeros(2), np.zeros(1)

    with pytest.raises(ControllerError, match="increasing knots"):
        make(kin, Unsorted())


def test_closed_loop_on_a_spring_contact_tracks_the_force(kin, q0) -> None:
    """End-to-end sign check: real kinematics, exp1's crest (5–12 mm), a 10 N/mm spring contact
    along the CAD normal, an ideal robot. The tool touches down and holds F_d over the crest."""
    prof, r_ball = get_profile("exp1"), 7.0
    x0 = 3.0
    z0 = prof.centre_height_at(x0, r_ball) + 0.2  # start 0.2 mm above touching
    p_w = P_TOOL_M - np.array([x0, 0.0, z0]) * 1e-3
    for eps in (0.0, 0.12):
        ctrl = make(kin, prof, ControllerGains.paper_exp1(eps), p_B_workpiece_m=p_w)
        ctrl.reset(q0)
        q, forces = q0, []
        for _ in range(1500):
            p, R_c = kin.tool_pose(q)
            x_c, z_c = (p[0] - p_w[0]) * 1e3, (p[2] - p_w[2]) * 1e3
            phi = prof.phi_at(prof.contact_x_for_centre(x_c, r_ball))
            f_n = max(0.0, 10.0 * (prof.centre_height_at(x_c, r_ball) - z_c))
            q = ctrl.step(q, R_c.T @ R_DOWN @ tool_force(f_n, phi)).q_cmd_rad
            if x_c > 4.0:
                forces.append(f_n)
        assert x_c > 20.0
        assert np.mean(forces) == pytest.approx(15.0, abs=0.05)
        assert np.max(np.abs(np.array(forces) - 15.0)) < 0.5


# ------------------------------------------------------------------------------------- performance
@pytest.mark.slow
def test_step_cost_with_the_real_kinematics(kin, q0) -> None:
    ctrl = make(
        kin,
        get_profile("exp1"),
        ControllerGains.paper_exp1(0.12),
        p_B_workpiece_m=P_TOOL_M - [0.008, 0.0, 0.0],
    )
    best = math.inf
    for _ in range(3):
        ctrl.reset(q0)
        q, f = q0, tool_force(15.0, 0.0)
        t = time.perf_counter()
        for _ in range(1000):
            q = ctrl.step(q, f).q_cmd_rad
        best = min(best, (time.perf_counter() - t) / 1000)
    assert best < 200e-6  # ≈ 40 µs measured on the dev box; loose bound for shared CI cores
