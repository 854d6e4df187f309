"""Serial-chain kinematics of the TX90 (SI units), compiled.

A chain is one tuple of arrays (:data:`Chain`), read once from the Pinocchio model that
``kinematics.py`` builds from the URDF (:meth:`~surftrack_env.kinematics.TX90Kinematics.chain`):

* ``R_j (6, 3, 3)``, ``p_j (6, 3)``: the placement of joint i in its parent's frame;
* ``axis (6, 3)``: joint i's unit rotation axis in its own frame;
* ``R_f (3, 3)``, ``p_f (3,)``: a frame fixed to the last link (the tool ball, the sensor).

Forward kinematics (:func:`forward_into`): ⁰M_i = ⁰M_{i−1} · M_j(i) · Rot(axis_i, q_i). The tool Jacobian is the
LOCAL_WORLD_ALIGNED one (base axes, reference point at the tool origin), rows
``[linear; angular]``: column i = [z_i × (p_tool − p_i); z_i] with z_i = ⁰R_i axis_i.
"""

from __future__ import annotations

import numpy as np

from . import njit

#: (R_j (n, 3, 3), p_j (n, 3), axis (n, 3), R_f (3, 3), p_f (3,)): joint placements in their
#: parents, joint axes, and one frame fixed to the last link
Chain = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


@njit
def mv(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    """A v for a small matrix (loops: BLAS costs more than the arithmetic at this size)."""
    n, m = A.shape
    r = np.zeros(n)
    for i in range(n):
        acc = 0.0
        for k in range(m):
            acc += A[i, k] * v[k]
        r[i] = acc
    return r


@njit
def mm_into(A: np.ndarray, B: np.ndarray, out: np.ndarray) -> None:
    """out = A B for 3 × 3 matrices (out must not alias A or B)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@njit
def mm(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A B for 3 × 3 matrices."""
    out = np.empty((3, 3))
    mm_into(A, B, out)
    return out


@njit
def axis_rotation_into(a: np.ndarray, q: float, R: np.ndarray) -> None:
    """R = the rotation by `q` [rad] about the unit axis `a` (Rodrigues)."""
    c = np.cos(q)
    s = np.sin(q)
    v = 1.0 - c
    x, y, z = a[0], a[1], a[2]
    R[0, 0] = c + x * x * v
    R[0, 1] = x * y * v - z * s
    R[0, 2] = x * z * v + y * s
    R[1, 0] = y * x * v + z * s
    R[1, 1] = c + y * y * v
    R[1, 2] = y * z * v - x * s
    R[2, 0] = z * x * v - y * s
    R[2, 1] = z * y * v + x * s
    R[2, 2] = c + z * z * v


@njit
def forward_into(
    q: np.ndarray,
    chain: Chain,
    origins: np.ndarray,
    axes_B: np.ndarray,
    p_out: np.ndarray,
    R_out: np.ndarray,
) -> None:
    """Pose (p_out [m], R_out) in {B} of the frame (R_f, p_f) on the last link at joints `q`.

    Also fills ``origins[i]`` (joint i's origin in {B}) and ``axes_B[i]`` (its axis in {B}), the
    columns of the Jacobian: ⁰M_i = ⁰M_{i−1} · M_j(i) · Rot(axis_i, q_i).
    """
    R_j, p_j, axis, R_f, p_f = chain
    R = np.eye(3)
    T = np.empty((3, 3))
    Rq = np.empty((3, 3))
    p = np.zeros(3)
    for i in range(q.shape[0]):
        for r in range(3):  # p += R p_j
            p[r] += R[r, 0] * p_j[i, 0] + R[r, 1] * p_j[i, 1] + R[r, 2] * p_j[i, 2]
        mm_into(R, R_j[i], T)  # R ← R R_j
        for r in range(3):
            origins[i, r] = p[r]
            axes_B[i, r] = T[r, 0] * axis[i, 0] + T[r, 1] * axis[i, 1] + T[r, 2] * axis[i, 2]
        axis_rotation_into(axis[i], q[i], Rq)
        mm_into(T, Rq, R)  # R ← R Rot(axis, q)
    for r in range(3):
        p_out[r] = p[r] + R[r, 0] * p_f[0] + R[r, 1] * p_f[1] + R[r, 2] * p_f[2]
    mm_into(R, R_f, R_out)


@njit
def frame_pose_into(
    q: np.ndarray,
    chain: Chain,
    p_out: np.ndarray,
    R_out: np.ndarray,
) -> None:
    """Pose (p_out [m], R_out) in {B} of a frame on the last link."""
    n = q.shape[0]
    forward_into(q, chain, np.empty((n, 3)), np.empty((n, 3)), p_out, R_out)


@njit
def frame_pose(
    q: np.ndarray,
    chain: Chain,
) -> tuple[np.ndarray, np.ndarray]:
    """Pose ``(p_B [m], R_B)`` of a frame on the last link."""
    p = np.empty(3)
    R = np.empty((3, 3))
    frame_pose_into(q, chain, p, R)
    return p, R


@njit
def jacobian_into(
    p_tool: np.ndarray, origins: np.ndarray, axes_B: np.ndarray, J: np.ndarray
) -> None:
    """Tool Jacobian (6, n), LOCAL_WORLD_ALIGNED, from :func:`forward_into`'s joint origins and
    axes: column i = [z_i × (p_tool − p_i); z_i]."""
    n = origins.shape[0]
    for i in range(n):
        zx, zy, zz = axes_B[i, 0], axes_B[i, 1], axes_B[i, 2]
        rx = p_tool[0] - origins[i, 0]
        ry = p_tool[1] - origins[i, 1]
        rz = p_tool[2] - origins[i, 2]
        J[0, i] = zy * rz - zz * ry
        J[1, i] = zz * rx - zx * rz
        J[2, i] = zx * ry - zy * rx
        J[3, i] = zx
        J[4, i] = zy
        J[5, i] = zz


@njit
def _inverse_lu(A: np.ndarray) -> tuple[np.ndarray, bool]:
    """A⁻¹ by Gauss–Jordan elimination with partial pivoting; (garbage, False) if singular."""
    n = A.shape[0]
    M = A.copy()
    inv = np.eye(n)
    for c in range(n):
        piv = c
        for r in range(c + 1, n):
            if abs(M[r, c]) > abs(M[piv, c]):
                piv = r
        if M[piv, c] == 0.0:
            return inv, False
        if piv != c:
            for k in range(n):
                M[c, k], M[piv, k] = M[piv, k], M[c, k]
                inv[c, k], inv[piv, k] = inv[piv, k], inv[c, k]
        d = 1.0 / M[c, c]
        for k in range(n):
            M[c, k] *= d
            inv[c, k] *= d
        for r in range(n):
            if r != c:
                f = M[r, c]
                if f != 0.0:
                    for k in range(n):
                        M[r, k] -= f * M[c, k]
                        inv[r, k] -= f * inv[c, k]
    return inv, True


@njit
def dls_increment(
    J: np.ndarray,
    twist: np.ndarray,
    dt: float,
    damping: float,
    sigma_threshold: float,
    lambda_max: float,
) -> np.ndarray:
    """Eq. (27): Δθ = J⁻¹ v Δt, a damped least-squares inverse near singularities.

    ``damping < 0`` selects the variable rule (λ² = 0 when σ_min ≥ ε, else
    (1 − (σ_min/ε)²) λ_max²); ``damping ≥ 0`` a constant λ. Far from singularities the exact
    inverse is taken without an SVD: σ_min ≥ 1/‖J⁻¹‖_F proves σ_min ≥ ε, so the rule's λ is 0.
    """
    if damping < 0.0:
        inv, ok = _inverse_lu(J)
        if ok:
            fro = np.sqrt(np.sum(inv * inv))
            if fro > 0.0 and 1.0 / fro >= sigma_threshold:
                return mv(inv, twist) * dt
    U, s, Vt = np.linalg.svd(J)
    n = s.shape[0]
    if damping < 0.0:
        s_min = s[n - 1]
        if s_min >= sigma_threshold:
            lam2 = 0.0
        else:
            lam2 = (1.0 - (s_min / sigma_threshold) ** 2) * lambda_max * lambda_max
    else:
        lam2 = damping * damping
    g = np.zeros(n)
    for i in range(n):
        if lam2 == 0.0:
            g[i] = 1.0 / s[i] if s[i] > 0.0 else 0.0
        else:
            den = s[i] * s[i] + lam2
            g[i] = s[i] / den if den > 0.0 else 0.0
    return (Vt.T @ (g * (U.T @ twist))) * dt


@njit
def pose_jacobian(
    q: np.ndarray,
    chain: Chain,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pose ``(p_B [m], R_B)`` of the frame and its Jacobian (6, n), LOCAL_WORLD_ALIGNED."""
    n = q.shape[0]
    p = np.empty(3)
    R = np.empty((3, 3))
    J = np.empty((6, n))
    pose_jacobian_into(q, chain, p, R, J)
    return p, R, J


@njit
def pose_jacobian_into(
    q: np.ndarray,
    chain: Chain,
    p_out: np.ndarray,
    R_out: np.ndarray,
    J_out: np.ndarray,
) -> None:
    """:func:`pose_jacobian` into preallocated arrays (the per-cycle path)."""
    n = q.shape[0]
    origins = np.empty((n, 3))
    axes_B = np.empty((n, 3))
    forward_into(q, chain, origins, axes_B, p_out, R_out)
    jacobian_into(p_out, origins, axes_B, J_out)


@njit
def joint_increment(
    q: np.ndarray,
    twist: np.ndarray,
    dt: float,
    damping: float,
    sigma_threshold: float,
    lambda_max: float,
    chain: Chain,
) -> np.ndarray:
    """Δθ [rad] that moves the frame (R_f, p_f) with `twist` ``[v (m/s); ω (rad/s)]`` for `dt`."""
    _, _, J = pose_jacobian(q, chain)
    return dls_increment(J, twist, dt, damping, sigma_threshold, lambda_max)
