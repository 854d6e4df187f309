"""The joint position servo of the simulated TX90, integrated directly (the servo plant).

One control period of the six joints under the same first-order position servo that PyBullet's
``POSITION_CONTROL`` motor applies (a velocity-level motor constraint solved every physics step),
without the engine:

    v_free = v + a_free · dt                                  (the joint left to gravity)
    v_des  = g_p · (q_target − q) / dt + (1 − g_v) · v          (the motor's target velocity)
    Δv     = clip(v_des − v_free, ±Δv_max)                     (the torque limit, as an impulse)
    v      = v_free + Δv ;  q = q + v · dt                     (semi-implicit Euler, as Bullet)

with g_p the position gain and g_v the velocity gain (target velocity 0). Unsaturated, the motor
reaches v_des exactly, so with g_v = 1 every step removes the fraction g_p of the remaining error:
q ← q + g_p (q_target − q), a first-order lag of τ = dt / g_p. Saturated, the step's impulse is the
joint's torque limit over dt, ``Δv_max = τ_max · dt / M_jj``, with M_jj the joint's inertia with
the other joints held (their motors lock them) and ``a_free = −g_j(q) / M_jj`` the gravity torque's
pull (both from the rigid-body model, refreshed by the caller).

Arrays in, the count of saturated joint-steps out; no Python objects.
"""

from __future__ import annotations

import numpy as np

from . import njit

__all__ = ["cs8_setpoints", "servo_steps"]


@njit
def cs8_setpoints(
    q_older: np.ndarray,
    q_prev: np.ndarray,
    q_new: np.ndarray,
    start_us: int,
    dt_us: int,
    n_steps: int,
    tick_us: int,
) -> np.ndarray:
    """(n_steps, n) servo targets of one control period behind the CS8's interpolator: the command
    reaching the servo at `start_us` is ramped from `q_prev` to `q_new` over one control period
    (n_steps · dt_us), the previous one from `q_older` to `q_prev`, and the servo sees the
    setpoint of the last `tick_us` tick. Times in integer µs since the reset."""
    period = n_steps * dt_us
    out = np.empty((n_steps, q_new.shape[0]))
    for k in range(n_steps):
        tau = ((start_us + k * dt_us) // tick_us) * tick_us
        if tau >= start_us:
            a = (tau - start_us) / period
            for j in range(q_new.shape[0]):
                out[k, j] = q_prev[j] + a * (q_new[j] - q_prev[j])
        else:  # the tick still belongs to the previous command's segment
            a = (tau - start_us + period) / period
            for j in range(q_new.shape[0]):
                out[k, j] = q_older[j] + a * (q_prev[j] - q_older[j])
    return out


@njit
def servo_steps(
    q: np.ndarray,
    v: np.ndarray,
    targets: np.ndarray,
    dt_s: float,
    position_gain: float,
    velocity_gain: float,
    dv_max: np.ndarray,
    a_free: np.ndarray,
) -> int:
    """Advance the joints one physics step of `dt_s` per row of `targets` (in place).

    Args:
        q: (n,) joint angles [rad], updated in place.
        v: (n,) joint velocities [rad/s], updated in place.
        targets: (n_steps, n) the servo's target at each physics step [rad] (a held target:
            the same row n_steps times; the CS8's interpolator: :func:`cs8_setpoints`).
        dt_s: one physics step [s].
        position_gain, velocity_gain: the motor's gains (fraction of the error per step; weight
            of the velocity error toward the target velocity 0).
        dv_max: (n,) the largest velocity change one step's torque limit gives [rad/s].
        a_free: (n,) the joints' acceleration with no motor torque [rad/s²].

    Returns:
        The number of joint-steps whose motor hit its torque limit (0: the ideal lag held).
    """
    saturated = 0
    for k in range(targets.shape[0]):
        for j in range(q.shape[0]):
            v_free = v[j] + a_free[j] * dt_s
            v_des = position_gain * (targets[k, j] - q[j]) / dt_s + (1.0 - velocity_gain) * v[j]
            dv = v_des - v_free
            lim = dv_max[j]
            if dv > lim:
                dv = lim
                saturated += 1
            elif dv < -lim:
                dv = -lim
                saturated += 1
            v[j] = v_free + dv
            q[j] += v[j] * dt_s
    return saturated
