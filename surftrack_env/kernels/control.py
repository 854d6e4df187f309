"""One cycle of the paper's prior-velocity force controller, eqs. (3)–(28), compiled.

:class:`~surftrack_env.controller.PriorVelocityController` validates, owns the state and calls
:func:`cycle` once per 10 ms; the module docstring of ``controller.py`` says what each step means
and where the paper is silent. Units: mm, mm/s, N, s, rad; the kinematics is SI.

Array layouts (indices are the ``S_*``, ``P_*`` and ``O_*`` constants below):

* ``state`` (in/out): x_d, Σ ΔF, the integral term, ΔF(n−1), φ(n−1), n, the relay's output
  sign (0 while the relay is off or has not switched yet);
* ``par``: the gains and the configuration's numbers (modes as 0/1 flags), the relay's
  amplitude u [mm/s] (0: off, eq. (13) as published) and hysteresis h [N];
* ``out``: every intermediate of the cycle, in :class:`~surftrack_env.controller.CycleResult`'s
  order, then v_d (3) and w_d (3);
* ``consts``: the fixed arrays (:data:`Consts`), among them the profile as two piecewise-linear
  tables: φ at the eq. (1) nodes, and the ball-centre x → contact x map of the ball's offset curve
  (each: knots, values, slopes; clamped at the ends).
"""

from __future__ import annotations

import math

import numpy as np

from . import njit
from .chain import Chain, dls_increment, mm, mv, pose_jacobian_into

#: the cycle's fixed arrays: ᵀ_S R, R_B_task, R_d, joint limits less the margin (lo, hi), the
#: largest joint step per cycle, then the φ table and the contact-x table (knots, values, slopes)
Consts = tuple
# state
S_XD, S_ERRSUM, S_INT, S_DF_PREV, S_PHI_PREV, S_CYCLE, S_RELAY = range(7)
N_STATE = 7
# parameters
(
    P_KP,
    P_KI,
    P_KD,
    P_EPS,
    P_FD,
    P_DX,
    P_DT,
    P_R,
    P_INT_LIM,
    P_V_MAX,
    P_DEADBAND,
    P_MAX_TRACK,
    P_W_FK,
    P_BALL_NORMAL,
    P_TASK_FORCE,
    P_TERM_SUM,
    P_DAMPING,
    P_SIGMA,
    P_LAMBDA,
    P_PW_X,
    P_PW_Z,
    P_W_X16,
    P_W_BASE,
    P_RELAY_U,
    P_RELAY_H,
) = range(25)
N_PAR = 25
# θ_c in each of its uses is θ_d(n−1) + w (q_meas − θ_d(n−1)): w = 0 the previous command, 1 the
# measured joints (ControllerConfig.state_feedback); P_W_FK: FK, R_c and φ; P_W_X16: eq. (16)'s
# x_c; P_W_BASE: eq. (27)'s Jacobian and eq. (28)'s base
# P_RELAY_U > 0: the identification pass's relay (surftrack_env/ident_pass.py) replaces eq. (13)'s
# v_pid by ±P_RELAY_U [mm/s], switched on the sign of ΔF with a hysteresis of ±P_RELAY_H [N]
# outputs (CycleResult's scalar fields in order, then v_d_B (3), w_d (3))
(
    O_CYCLE,
    O_X_C,
    O_Z_C,
    O_X_D,
    O_M_X,
    O_PHI,
    O_DPHI,
    O_SIGN,
    O_FN,
    O_DF,
    O_V_PID,
    O_V_INT,
    O_V_REFER,
    O_V_FEED,
    O_V_PRI,
    O_V_CONTROL,
    O_V_X,
    O_V_Z,
    O_ALPHA,
    O_TRACK,
    O_INT_CLAMPED,
    O_SPEED_CLAMPED,
    O_JV_SCALED,
    O_LIM_CLAMPED,
    O_VD,
) = range(25)
O_WD = O_VD + 3
N_OUT = O_WD + 3
# status codes
OK, ERR_TRACKING, ERR_INCREMENT, ERR_INPUT = 0, 1, 2, 3


@njit
def interp_clamped(xs: np.ndarray, ys: np.ndarray, slopes: np.ndarray, x: float) -> float:
    """Piecewise-linear y(x) on increasing knots, clamped outside them."""
    n = xs.shape[0]
    if x <= xs[0]:
        return ys[0]
    if x >= xs[n - 1]:
        return ys[n - 1]
    k = np.searchsorted(xs, x, side="right") - 1
    return ys[k] + slopes[k] * (x - xs[k])


@njit
def rotation_log(A: np.ndarray) -> tuple[float, float, float, float]:
    """Eqs. (23)(24): rotation vector α n and α ∈ [0, π] of a rotation matrix; never NaN.

    α = atan2(‖skew‖/2, (tr − 1)/2); the axis from the skew part, or from the symmetric part
    near α = π, where the skew part vanishes.
    """
    c = 0.5 * (A[0, 0] + A[1, 1] + A[2, 2] - 1.0)
    c = min(max(c, -1.0), 1.0)
    sx = A[2, 1] - A[1, 2]
    sy = A[0, 2] - A[2, 0]
    sz = A[1, 0] - A[0, 1]
    s = 0.5 * math.sqrt(sx * sx + sy * sy + sz * sz)  # sin α ≥ 0
    alpha = math.atan2(s, c)
    if c > -0.99:  # α < 172°: n = skew / (2 sin α)
        k = 0.5 * (1.0 + alpha * alpha / 6.0) if s < 1e-8 else alpha / (2.0 * s)
        return k * sx, k * sy, k * sz, alpha
    one_c = 1.0 - c  # n nᵀ = (sym(A) − c I) / (1 − c); the sign from the skew part
    i = 0
    for j in range(1, 3):
        if A[j, j] > A[i, i]:
            i = j
    ni = math.sqrt(max((A[i, i] - c) / one_c, 0.0))
    n = np.empty(3)
    for j in range(3):
        n[j] = 0.5 * (A[i, j] + A[j, i]) / (one_c * ni)
    n[i] = ni
    if n[0] * sx + n[1] * sy + n[2] * sz < 0.0:
        n = -n
    return alpha * n[0], alpha * n[1], alpha * n[2], alpha


@njit
def theta_c(theta_prev: np.ndarray, q_meas: np.ndarray, w: float) -> np.ndarray:
    """θ_c = θ_d(n−1) + w (q_meas − θ_d(n−1)) (exactly θ_d(n−1) at w = 0, q_meas at w = 1)."""
    if w == 0.0:
        return theta_prev
    if w == 1.0:
        return q_meas
    return theta_prev + w * (q_meas - theta_prev)


@njit
def cycle(
    theta_prev: np.ndarray,
    q_meas: np.ndarray,
    f_S: np.ndarray,
    p_c: np.ndarray,
    R_c: np.ndarray,
    J: np.ndarray,
    x16_B_m: float,
    state: np.ndarray,
    par: np.ndarray,
    consts: Consts,
    theta_d: np.ndarray,
    out: np.ndarray,
) -> int:
    """One control cycle: θ_d into `theta_d`, the intermediates into `out`.

    The kinematics comes in: (p_c [m], R_c) the tool pose of the FK joints, J the tool Jacobian
    (6, 6) at eq. (28)'s base joints and `x16_B_m` the ball centre's x in {B} [m] that eq. (16)
    reads — each from θ_c as ``state_feedback`` weighs it for that use (:func:`theta_c`).

    `state` is advanced only when the cycle succeeds (status ``OK``); ``ERR_INPUT``: q_meas or
    the wrench `f_S` (3 or 6 values, the force first) is not finite; ``ERR_TRACKING``: the
    measured joints strayed more than ``par[P_MAX_TRACK]`` from θ_d(n−1); ``ERR_INCREMENT``: the
    joint increment is not finite.
    """
    R_tool_sensor, R_task, R_d, q_lo, q_hi, dq_max, phi_x, phi_y, phi_s, m_cx, m_y, m_s = consts
    n_j = theta_prev.shape[0]
    if not (np.all(np.isfinite(q_meas)) and np.all(np.isfinite(f_S))):
        return ERR_INPUT
    track = 0.0
    for i in range(n_j):
        track = max(track, abs(q_meas[i] - theta_prev[i]))
    out[O_TRACK] = track
    if track > par[P_MAX_TRACK]:
        return ERR_TRACKING

    # 1. θ_c of eq. (28)'s base: θ_d(n−1), q_meas or a blend (state_feedback)
    w_base = par[P_W_BASE]

    # 2. FK → ball centre (x_c, z_c) in {P} [mm] and R_c; contact point m_x; φ; Δφ
    x_c = (p_c[0] - par[P_PW_X]) * 1000.0
    z_c = (p_c[2] - par[P_PW_Z]) * 1000.0
    m_x = interp_clamped(m_cx, m_y, m_s, x_c) if par[P_BALL_NORMAL] > 0.0 else x_c
    phi = interp_clamped(phi_x, phi_y, phi_s, m_x)
    first = state[S_CYCLE] == 0.0
    dphi = 0.0 if first else phi - state[S_PHI_PREV]
    sphi = math.sin(phi)
    cphi = math.cos(phi)

    # 3. eq. (3) ᵀF = ᵀ_S R ˢF; eq. (4) F_n = −ᵀF_x sin φ − ᵀF_z cos φ; ΔF = F_d − F_n
    f_T = mv(R_tool_sensor, f_S[:3])
    if par[P_TASK_FORCE] > 0.0:  # eq. (4) in task axes: R_B_taskᵀ R_c ᵀF
        f_T = mv(R_task.T, mv(R_c, f_T))
    f_n = -f_T[0] * sphi - f_T[2] * cphi
    dF = par[P_FD] - f_n

    # 4. eq. (13) v_pid = K_p ΔF + K_i Σ ΔF + K_d (ΔF − ΔF_prev)/Δt, anti-windup on the sum
    dF_prev = dF if first else state[S_DF_PREV]
    ki = par[P_KI]
    lim = par[P_INT_LIM]
    int_clamped = False
    err_sum = state[S_ERRSUM]
    int_term = state[S_INT]
    if par[P_TERM_SUM] > 0.0:  # Σ K_i(i) ΔF(i)
        int_term = int_term + ki * dF
        if abs(int_term) > lim:
            int_term = math.copysign(lim, int_term)
            int_clamped = True
        v_int = int_term
    else:  # K_i Σ ΔF(i), as published
        err_sum = err_sum + dF
        if ki > 0.0 and abs(err_sum) > lim / ki:
            err_sum = math.copysign(lim / ki, err_sum)
            int_clamped = True
        v_int = ki * err_sum
    dt = par[P_DT]
    inv_dt = 1.0 / dt
    v_pid = par[P_KP] * dF + v_int + par[P_KD] * (dF - dF_prev) * inv_dt
    # the relay (identification pass): v_pid := s·u, s = +1 once ΔF > h, −1 once ΔF < −h, held
    # in between; its first cycle takes the sign of ΔF. Off (u = 0): eq. (13) untouched.
    relay = state[S_RELAY]
    u_relay = par[P_RELAY_U]
    if u_relay > 0.0:
        h = par[P_RELAY_H]
        if dF > h:
            relay = 1.0
        elif dF < -h:
            relay = -1.0
        elif relay == 0.0:
            relay = 1.0 if dF >= 0.0 else -1.0
        v_pid = relay * u_relay

    # 5. eqs. (14)–(19)
    x_d = state[S_XD] + par[P_DX]
    x_c16 = (x16_B_m - par[P_PW_X]) * 1000.0
    v_refer = (x_d - x_c16) * inv_dt
    v_feed = v_refer * cphi
    v_pri = v_refer * abs(sphi)
    db = par[P_DEADBAND]
    sgn = 1.0 if -dphi > db else (-1.0 if -dphi < -db else 0.0)
    eps = par[P_EPS]
    v_control = (1.0 - eps) * v_pid + eps * sgn * v_pri

    # 6. eqs. (20)(21): task frame → {B}, speed clamp (direction kept)
    v_x = v_control * sphi + v_feed * cphi
    v_z = v_control * cphi - v_feed * sphi
    v_d = mv(R_task, np.array((v_x, 0.0, v_z)))
    speed = math.sqrt(v_d[0] * v_d[0] + v_d[1] * v_d[1] + v_d[2] * v_d[2])
    speed_clamped = speed > par[P_V_MAX]
    if speed_clamped:
        v_d = v_d * (par[P_V_MAX] / speed)

    # 7. eqs. (22)–(25): R_error = R_d R_cᵀ → α n; w_d = α n / Δt
    wx, wy, wz, alpha = rotation_log(mm(R_d, R_c.T))
    w_d = np.array((wx * inv_dt, wy * inv_dt, wz * inv_dt))

    # 8. eqs. (26)–(28): Δθ = J(θ_c)⁻¹ [v_d; w_d] Δt, scaled to the joint speeds, clamped
    twist = np.empty(6)
    twist[:3] = v_d * 1e-3
    twist[3:] = w_d
    dq = dls_increment(J, twist, dt, par[P_DAMPING], par[P_SIGMA], par[P_LAMBDA])
    ratio = 0.0
    for i in range(n_j):
        ratio = max(ratio, abs(dq[i]) / dq_max[i])
    if not math.isfinite(ratio):
        return ERR_INCREMENT
    jv_scaled = ratio > 1.0
    if jv_scaled:
        dq = dq / ratio
    lim_clamped = False
    base = theta_c(theta_prev, q_meas, w_base)
    for i in range(n_j):
        t = base[i] + dq[i]
        if t < q_lo[i] or t > q_hi[i]:
            lim_clamped = True
            t = min(max(t, q_lo[i]), q_hi[i])
        theta_d[i] = t

    # the cycle succeeded: advance the state, report
    state[S_XD] = x_d
    state[S_ERRSUM] = err_sum
    state[S_INT] = int_term
    state[S_DF_PREV] = dF
    state[S_PHI_PREV] = phi
    state[S_CYCLE] += 1.0
    state[S_RELAY] = relay
    out[O_CYCLE] = state[S_CYCLE]
    out[O_X_C] = x_c
    out[O_Z_C] = z_c
    out[O_X_D] = x_d
    out[O_M_X] = m_x
    out[O_PHI] = phi
    out[O_DPHI] = dphi
    out[O_SIGN] = sgn
    out[O_FN] = f_n
    out[O_DF] = dF
    out[O_V_PID] = v_pid
    out[O_V_INT] = v_int
    out[O_V_REFER] = v_refer
    out[O_V_FEED] = v_feed
    out[O_V_PRI] = v_pri
    out[O_V_CONTROL] = v_control
    out[O_V_X] = v_x
    out[O_V_Z] = v_z
    out[O_ALPHA] = alpha
    out[O_INT_CLAMPED] = 1.0 if int_clamped else 0.0
    out[O_SPEED_CLAMPED] = 1.0 if speed_clamped else 0.0
    out[O_JV_SCALED] = 1.0 if jv_scaled else 0.0
    out[O_LIM_CLAMPED] = 1.0 if lim_clamped else 0.0
    out[O_VD : O_VD + 3] = v_d
    out[O_WD : O_WD + 3] = w_d
    return OK


@njit
def cycle_chain(
    theta_prev: np.ndarray,
    q_meas: np.ndarray,
    f_S: np.ndarray,
    state: np.ndarray,
    par: np.ndarray,
    consts: Consts,
    chain: Chain,
    theta_d: np.ndarray,
    out: np.ndarray,
) -> int:
    """:func:`cycle` with the kinematics of a serial chain (:mod:`.chain`) computed here: the
    tool pose at θ_c of the FK use, the Jacobian at θ_c of eq. (28)'s base, eq. (16)'s x_c at its
    own θ_c (one FK per distinct weight)."""
    w_fk, w_x, w_b = par[P_W_FK], par[P_W_X16], par[P_W_BASE]
    n_j = theta_prev.shape[0]
    p_c = np.empty(3)
    R_c = np.empty((3, 3))
    J = np.empty((6, n_j))
    pose_jacobian_into(theta_c(theta_prev, q_meas, w_fk), chain, p_c, R_c, J)
    p_b = p_c
    if w_b != w_fk:
        p_b = np.empty(3)
        pose_jacobian_into(theta_c(theta_prev, q_meas, w_b), chain, p_b, np.empty((3, 3)), J)
    if w_x == w_fk:
        x16 = p_c[0]
    elif w_x == w_b:
        x16 = p_b[0]
    else:
        p_x = np.empty(3)
        pose_jacobian_into(
            theta_c(theta_prev, q_meas, w_x), chain, p_x, np.empty((3, 3)), np.empty((6, n_j))
        )
        x16 = p_x[0]
    return cycle(theta_prev, q_meas, f_S, p_c, R_c, J, x16, state, par, consts, theta_d, out)
