"""The as-printed contact, compiled: the ball on the part's envelope behind a compliant sensor.

The mechanism and its values are documented in :mod:`surftrack_env.sim.compliant` (the shell that
owns the state) and docs/physics.md. In the tracking plane ({P}, mm, N):

    F = K u,   K = C⁻¹,   C = diag(c_lat, c_ax) + c_series · n nᵀ,   u = p_b − p_v,

p_v the undeflected ball centre (FK of the true joints), p_b the ball centre on the envelope E(x).
Coulomb friction with a stick state: the ball stays at x_b while |F_t| ≤ μN, otherwise it slides
along the envelope until |F_t| = μN (bisection, at most ``max_slip`` per update).

Arrays: ``env`` the envelope's centre heights on a uniform grid (x0, h), ``fric`` μ(x)/μ₀ on the
same grid; ``st`` (in/out) = [x_b (NaN: off the part), δ_n(n−1)]; ``par`` the ``C_*`` constants.
``out`` = the ``R_*`` fields of :class:`~surftrack_env.sim.compliant.ContactState`.
"""

from __future__ import annotations

import math

import numpy as np

from . import njit
from .chain import frame_pose, mm, mv

# parameters
C_LAT, C_AX, C_SER, C_MU0, C_DAMP, C_DT, C_RADIUS, C_MAX_SLIP, C_X0, C_H = range(10)
N_PAR = 10
# outputs
R_FX, R_FZ, R_NORMAL, R_PX, R_PZ, R_NX, R_NZ, R_XB, R_KN, R_SLIDING = range(10)
N_OUT = 10
# state
ST_XB, ST_DN_PREV = range(2)
_EYE3 = np.eye(3)
_ZERO3 = np.zeros(3)


@njit
def centre_height(env: np.ndarray, x0: float, h: float, x: float) -> tuple[float, float]:
    """(E, dE/dx) at ball-centre x [mm]: linear interpolation, clamped at the ends."""
    n = env.shape[0]
    u = (x - x0) / h
    i = int(u)
    if i < 0:
        i, u = 0, 0.0
    elif i >= n - 1:
        i, u = n - 2, float(n - 1)
    w = u - i
    e0 = env[i]
    e1 = env[i + 1]
    return e0 + w * (e1 - e0), (e1 - e0) / h


@njit
def friction_scale(fric: np.ndarray, x0: float, h: float, x: float) -> float:
    """μ(x)/μ₀ at contact x [mm] (nearest grid point, clamped)."""
    i = int(np.rint((x - x0) / h))
    return fric[min(max(i, 0), fric.shape[0] - 1)]


@njit
def force_at(env: np.ndarray, par: np.ndarray, xb: float, vx: float, vz: float) -> tuple:
    """K u for the ball at x_b on the envelope and the undeflected centre (vx, vz).

    Returns (F_x, F_z, N, F_t, n_x, n_z, z_b, c_xx, c_xz, c_zz); t = (n_z, −n_x).
    """
    zb, de = centre_height(env, par[C_X0], par[C_H], xb)
    inv = 1.0 / math.sqrt(1.0 + de * de)
    nx, nz = -de * inv, inv
    ux, uz = xb - vx, zb - vz
    cs = par[C_SER]
    cxx = par[C_LAT] + cs * nx * nx
    cxz = cs * nx * nz
    czz = par[C_AX] + cs * nz * nz
    det = cxx * czz - cxz * cxz
    fx = (czz * ux - cxz * uz) / det
    fz = (cxx * uz - cxz * ux) / det
    normal = fx * nx + fz * nz
    tang = fx * nz - fz * nx
    return fx, fz, normal, tang, nx, nz, zb, cxx, cxz, czz


@njit
def _off(st: np.ndarray, out: np.ndarray) -> None:
    st[ST_XB] = np.nan
    st[ST_DN_PREV] = 0.0
    out[:] = 0.0
    out[R_PX] = np.nan
    out[R_PZ] = np.nan
    out[R_NZ] = 1.0
    out[R_XB] = np.nan


@njit
def update(
    env: np.ndarray, fric: np.ndarray, par: np.ndarray, st: np.ndarray, vx: float, vz: float,
    out: np.ndarray,
) -> None:  # fmt: skip
    """Contact for the undeflected ball centre (vx, vz) in {P} [mm]; advances `st`, fills `out`."""
    x0, h = par[C_X0], par[C_H]
    e, _ = centre_height(env, x0, h, vx)
    if vz >= e:  # the undeflected ball is clear of the part: no load, no stored deflection
        _off(st, out)
        return
    xb = vx if math.isnan(st[ST_XB]) else st[ST_XB]
    fx, fz, normal, tang, nx, nz, zb, cxx, cxz, czz = force_at(env, par, xb, vx, vz)
    if normal <= 0.0:  # stored deflection would pull: the ball re-seats under the tool
        xb = vx
        fx, fz, normal, tang, nx, nz, zb, cxx, cxz, czz = force_at(env, par, xb, vx, vz)
    mu0 = par[C_MU0]
    mu = mu0 * friction_scale(fric, x0, h, xb)
    sliding = abs(tang) > mu * normal
    tfx = 0.0
    tfz = 0.0
    if sliding:
        s = 1.0 if tang > 0.0 else -1.0
        # Slide along the envelope until h(x_b) = F_t − s μ N = 0. The envelope is a graph z(x):
        # moving along −s·t is moving along x by −s, which lowers s·h; the root is bracketed within
        # max_slip (the ball cannot jump) and found by bisection (robust on a rough envelope).
        lo = xb
        hi = xb - s * par[C_MAX_SLIP]
        f_hi = force_at(env, par, hi, vx, vz)
        mu_hi = mu0 * friction_scale(fric, x0, h, hi)
        if s * (f_hi[3] - s * mu_hi * f_hi[2]) > 0.0:
            xb = hi  # still outside the cone at the bracket's end: slide the whole way
        else:
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                fm = force_at(env, par, mid, vx, vz)
                mu_m = mu0 * friction_scale(fric, x0, h, mid)
                if s * (fm[3] - s * mu_m * fm[2]) > 0.0:
                    lo = mid
                else:
                    hi = mid
                if abs(hi - lo) < 1e-7:
                    break
            xb = 0.5 * (lo + hi)
        fx, fz, normal, tang, nx, nz, zb, cxx, cxz, czz = force_at(env, par, xb, vx, vz)
        mu = mu0 * friction_scale(fric, x0, h, xb)
        tfx, tfz = s * nz, -s * nx  # friction on the tool: along s·t
    if normal <= 0.0:
        _off(st, out)
        return
    st[ST_XB] = xb
    # viscous term along the normal from the normal deflection rate
    dn = (xb - vx) * nx + (zb - vz) * nz
    damp = par[C_DAMP] * (dn - st[ST_DN_PREV]) / par[C_DT]
    st[ST_DN_PREV] = dn
    if damp < -normal:
        damp = -normal  # the damper cannot pull the ball onto the part
    fx += damp * nx
    fz += damp * nz
    normal += damp
    # incremental normal stiffness in this friction state: 1 / nᵀ C (n + μ t_f)
    g = nx * (cxx * (nx + mu * tfx) + cxz * (nz + mu * tfz)) + nz * (
        cxz * (nx + mu * tfx) + czz * (nz + mu * tfz)
    )
    r = par[C_RADIUS]
    out[R_FX] = fx
    out[R_FZ] = fz
    out[R_NORMAL] = normal
    out[R_PX] = xb - r * nx
    out[R_PZ] = zb - r * nz
    out[R_NX] = nx
    out[R_NZ] = nz
    out[R_XB] = xb
    out[R_KN] = 1.0 / g if g > 1e-12 else np.inf
    out[R_SLIDING] = 1.0 if sliding else 0.0


@njit
def tool_wrench_S(
    p_S: np.ndarray,
    R_S: np.ndarray,
    p_touch_B: np.ndarray,
    f_B: np.ndarray,
    tool_weight_n: float,
    com_S: np.ndarray,
    wrench: np.ndarray,
) -> None:
    """Wrench on the tool in the sensor frame {S} [N, N·m], the sensor at (p_S [m], R_S) in {B}:
    the contact force `f_B` at the touched point `p_touch_B` [m] (both in {B}) plus the tool's
    weight at its centre of mass `com_S` (in {S})."""
    r = p_touch_B - p_S
    f = f_B.copy()
    t = np.empty(3)
    t[0] = r[1] * f[2] - r[2] * f[1]
    t[1] = r[2] * f[0] - r[0] * f[2]
    t[2] = r[0] * f[1] - r[1] * f[0]
    c = mv(R_S, com_S)
    wz = -tool_weight_n
    f[2] += wz
    t[0] += c[1] * wz
    t[1] -= c[0] * wz
    wrench[:3] = mv(R_S.T, f)
    wrench[3:] = mv(R_S.T, t)


@njit
def step(
    q: np.ndarray,
    joints: tuple,
    p_ft: np.ndarray,
    R_fs: np.ndarray,
    p_fs: np.ndarray,
    p_B_workpiece: np.ndarray,
    env: np.ndarray,
    fric: np.ndarray,
    par: np.ndarray,
    st: np.ndarray,
    tool_weight_n: float,
    com_S: np.ndarray,
    out: np.ndarray,
    wrench: np.ndarray,
    p_ball_B: np.ndarray,
    f_ext_B: np.ndarray,
) -> None:
    """One as-printed contact update from the true joints `q`: FK of the ball, the contact, the
    wrench in {S}. `joints` = the chain's (R_j, p_j, axis) (:mod:`.chain`); the ball centre is at
    `p_ft` and the sensor frame at (R_fs, p_fs) on the last link. Fills `out` (contact, {P}), `wrench` (6,), `p_ball_B` (the FK ball centre) and
    `f_ext_B` (6,): the contact force on the tool and the touched point in {B} [N, m]."""
    # one FK pass to the last link; the ball and the sensor are frames on it
    R_j, p_j, axis = joints
    p6, R6 = frame_pose(q, (R_j, p_j, axis, _EYE3, _ZERO3))
    p_ball = p6 + mv(R6, p_ft)
    p_S = p6 + mv(R6, p_fs)
    R_S = mm(R6, R_fs)
    p_ball_B[:] = p_ball
    o = p_B_workpiece
    update(env, fric, par, st, (p_ball[0] - o[0]) * 1e3, (p_ball[2] - o[2]) * 1e3, out)
    f_B = np.zeros(3)
    p_touch = np.zeros(3)
    if out[R_NORMAL] > 0.0:
        f_B[0] = out[R_FX]
        f_B[2] = out[R_FZ]
        p_touch[0] = o[0] + out[R_PX] * 1e-3
        p_touch[1] = p_ball[1]
        p_touch[2] = o[2] + out[R_PZ] * 1e-3
    f_ext_B[:3] = f_B
    f_ext_B[3:] = p_touch
    tool_wrench_S(p_S, R_S, p_touch, f_B, tool_weight_n, com_S, wrench)
