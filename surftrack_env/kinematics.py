"""Kinematics of the TX90 polishing arm (Pinocchio), built from ``assets/urdf/tx90_polish.urdf``.

SI units (m, rad, s). Every pose is ``oMframe`` in the base frame {B} = ``base_link`` (z up).
Twists and Jacobian rows are ordered ``[linear (m/s); angular (rad/s)]`` (Pinocchio's order).

The control law is the paper's eq. (27), ``Δθ = J(θ)⁻¹ v Δt``, evaluated for the tool frame
(the ball centre) with the twist in LOCAL_WORLD_ALIGNED coordinates: base-frame axes, reference
point at the tool origin. Near a singularity the inverse becomes a damped least-squares (DLS)
inverse with the variable damping of Nakamura & Hanafusa (1986) / Chiaverini (1997):

    J = U diag(σ) Vᵀ,    Δθ = V diag(σ_i / (σ_i² + λ²)) Uᵀ v Δt
    λ² = 0                                  if σ_min ≥ ε
    λ² = (1 − (σ_min/ε)²) · λ_max²          if σ_min < ε

With ``λ_max = ε`` (the default) the gain ``σ/(σ² + λ²)`` is continuous at σ_min = ε, equals the
exact ``1/σ`` above it and never exceeds ``1/ε`` anywhere, so ``‖Δθ‖ ≤ ‖v‖ Δt / ε``.
ε = 0.04 corresponds to |q5| ≈ 7° for the 0.23 m tool (σ_min ≈ 0.32·|sin q5| near the wrist
singularity); the working configurations have σ_min > 0.15, where the inverse is exact.

One :class:`TX90Kinematics` owns one ``pin.Data``: it is cheap to call but not thread-safe.
"""

from __future__ import annotations

import logging
import math
import os
from typing import Literal

import numpy as np
import pinocchio as pin

from .kernels import chain as _chain

__all__ = ["KinematicsError", "TX90Kinematics"]

logger = logging.getLogger(__name__)

ReferenceName = Literal["local_world_aligned", "local", "world"]

_REFERENCE_FRAMES: dict[str, pin.ReferenceFrame] = {
    "local_world_aligned": pin.ReferenceFrame.LOCAL_WORLD_ALIGNED,
    "local": pin.ReferenceFrame.LOCAL,
    "world": pin.ReferenceFrame.WORLD,
}

# Joint structure the TX90 reach check relies on (z, y, y, z, y, z revolute axes).
_TX90_JOINT_TYPES = (
    "JointModelRZ",
    "JointModelRY",
    "JointModelRY",
    "JointModelRZ",
    "JointModelRY",
    "JointModelRZ",
)
_TWO_PI = 2.0 * math.pi


class KinematicsError(ValueError):
    """Invalid kinematic input, a violated joint limit or an unsolvable inverse kinematics."""


class TX90Kinematics:
    """Forward/differential/inverse kinematics of the TX90 with its sensor and ball tool.

    Args:
        urdf_path: URDF to load; default the packaged ``tx90_polish.urdf``.
        tool_frame: frame controlled by :meth:`joint_increment` and :meth:`inverse_kinematics`
            (default ``tool_ball``: the Ø14 mm ball centre, z pointing away from the flange).
        sensor_frame: force/torque sensor measuring frame (default ``ft_sensor``).
        flange_frame: robot flange frame (default ``flange`` = ``link_6`` origin).

    Attributes:
        nq: number of joints (6).
        joint_names: URDF joint names, in q order.
        q_min_rad, q_max_rad: joint position limits [rad], shape (6,).
        v_max_rad_s: joint speed limits [rad/s], shape (6,).
        effort_nm: joint torque limits [N·m], shape (6,).
        sigma_threshold: ε of the DLS rule (σ_min below which damping starts).
        lambda_max: λ_max of the DLS rule (damping at σ_min = 0).

    Raises:
        KinematicsError: the URDF cannot be parsed, has not 6 joints, or lacks a named frame.
    """

    sigma_threshold: float = 0.04
    lambda_max: float = 0.04

    def __init__(
        self,
        urdf_path: str | os.PathLike | None = None,
        tool_frame: str = "tool_ball",
        sensor_frame: str = "ft_sensor",
        flange_frame: str = "flange",
    ) -> None:
        if urdf_path is None:
            from assets import asset_path

            urdf_path = asset_path("urdf", "tx90_polish.urdf")
        self.urdf_path = os.fspath(urdf_path)
        try:
            self._model = pin.buildModelFromUrdf(self.urdf_path)
        except (RuntimeError, ValueError, OSError) as exc:
            raise KinematicsError(
                f"cannot build a Pinocchio model from {self.urdf_path!r}: {exc}"
            ) from exc
        model = self._model
        if model.nq != 6 or model.nv != 6:
            raise KinematicsError(
                f"{self.urdf_path!r} has nq={model.nq}, nv={model.nv}; TX90Kinematics needs "
                "exactly 6 revolute joints"
            )
        self._data = model.createData()
        self.nq: int = model.nq
        self.joint_names: tuple[str, ...] = tuple(model.names[1:])
        self.q_min_rad = np.array(model.lowerPositionLimit, dtype=float)
        self.q_max_rad = np.array(model.upperPositionLimit, dtype=float)
        self.v_max_rad_s = np.array(model.velocityLimit, dtype=float)
        self.effort_nm = np.array(model.effortLimit, dtype=float)
        for arr in (self.q_min_rad, self.q_max_rad, self.v_max_rad_s, self.effort_nm):
            arr.setflags(write=False)
        if not (np.all(self.v_max_rad_s > 0) and np.all(self.q_max_rad > self.q_min_rad)):
            raise KinematicsError(
                f"{self.urdf_path!r} must give every joint lower < upper limits and a velocity "
                "limit > 0"
            )

        # Frame name -> id, preferring the BODY (link) frame when a name is used twice.
        self._frame_ids: dict[str, int] = {}
        for fid, frame in enumerate(model.frames):
            if frame.name not in self._frame_ids or frame.type == pin.FrameType.BODY:
                self._frame_ids[frame.name] = fid
        self.tool_frame = tool_frame
        self.sensor_frame = sensor_frame
        self.flange_frame = flange_frame
        self._tool_id = self._frame_id(tool_frame)
        self._sensor_id = self._frame_id(sensor_frame)
        self._flange_id = self._frame_id(flange_frame)

        if model.frames[self._tool_id].parentJoint != model.frames[self._sensor_id].parentJoint:
            raise KinematicsError(
                f"tool frame {tool_frame!r} and sensor frame {sensor_frame!r} must be on the same "
                "rigid body (after the last joint) for ᵀ_S R to be constant"
            )
        q0 = pin.neutral(model)
        R_B_tool = self._placement(q0, self._tool_id).rotation.copy()
        R_B_sensor = self._placement(q0, self._sensor_id).rotation.copy()
        self._R_tool_sensor = R_B_tool.T @ R_B_sensor
        self._R_tool_sensor.setflags(write=False)
        self._reach = self._reach_geometry()
        self._half_range_rad = 0.5 * float(np.min(self.q_max_rad - self.q_min_rad))
        self._chain_joints = self._joint_chain()
        self._chain_tool = self._frame_in_last_link(self._tool_id)
        self._chain_sensor = self._frame_in_last_link(self._sensor_id)
        self._tool_chain = (
            (*self._chain_joints, *self._chain_tool) if self._chain_tool is not None else None
        )

    # ------------------------------------------------------------------ compiled chain
    def _joint_chain(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(R_j, p_j, axis) of the 6 joints for :mod:`surftrack_env.kernels.chain`."""
        model = self._model
        R_j = np.empty((6, 3, 3))
        p_j = np.empty((6, 3))
        axis = np.empty((6, 3))
        unit = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}
        for i in range(6):
            j = model.joints[i + 1]
            name = j.shortname()
            if name.startswith("JointModelR") and name[-1] in unit and len(name) == 12:
                axis[i] = unit[name[-1]]
            elif name == "JointModelRevoluteUnaligned":
                axis[i] = np.asarray(j.extract().axis, dtype=float)
            else:
                raise KinematicsError(
                    f"joint {model.names[i + 1]!r} is a {name}; the TX90 chain needs revolute joints"
                )
            if model.parents[i + 1] != i:
                raise KinematicsError("the joints must form one serial chain, in q order")
            R_j[i] = model.jointPlacements[i + 1].rotation
            p_j[i] = model.jointPlacements[i + 1].translation
        return R_j, p_j, axis

    def _frame_in_last_link(self, fid: int) -> tuple[np.ndarray, np.ndarray] | None:
        """(R_f, p_f) of a frame carried by the last joint, or None."""
        frame = self._model.frames[fid]
        if frame.parentJoint != 6:
            return None
        return np.array(frame.placement.rotation), np.array(frame.placement.translation)

    def chain(self, frame: str = "tool") -> tuple[np.ndarray, ...]:
        """The arrays ``(R_j, p_j, axis, R_f, p_f)`` of :mod:`surftrack_env.kernels.chain` for
        the ``"tool"`` or the ``"sensor"`` frame (both on the last link)."""
        f = {"tool": self._chain_tool, "sensor": self._chain_sensor}.get(frame)
        if f is None:
            raise KinematicsError(f"frame {frame!r} is not a frame of the last link's chain")
        return (*self._chain_joints, *f)  # Chain

    # ------------------------------------------------------------------ validation helpers
    def _frame_id(self, frame: str) -> int:
        try:
            return self._frame_ids[frame]
        except (KeyError, TypeError):
            links = sorted(f.name for f in self._model.frames if f.type == pin.FrameType.BODY)
            raise KinematicsError(
                f"unknown frame {frame!r}; the model's links are {links}"
            ) from None

    @staticmethod
    def _array(x: object, shape: tuple[int, ...], name: str) -> np.ndarray:
        try:
            a = np.asarray(x, dtype=float)
        except (TypeError, ValueError) as exc:
            raise KinematicsError(
                f"{name} must be a numeric array of shape {shape}: {exc}"
            ) from None
        if a.shape != shape:
            raise KinematicsError(f"{name} must have shape {shape}, got {a.shape}")
        if not np.isfinite(a).all():
            raise KinematicsError(f"{name} must be finite, got {a.tolist()}")
        return a

    def _q(self, q_rad: object, name: str = "q_rad") -> np.ndarray:
        return self._array(q_rad, (6,), name)

    @staticmethod
    def _positive(x: object, name: str) -> float:
        try:
            v = float(x)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise KinematicsError(f"{name} must be a number, got {x!r}") from None
        if not (math.isfinite(v) and v > 0.0):
            raise KinematicsError(f"{name} must be finite and > 0, got {x!r}")
        return v

    def _margin(self, margin_rad: object) -> float:
        if type(margin_rad) in (float, int) and margin_rad == 0:
            return 0.0  # fast path for the per-cycle default
        try:
            m = float(margin_rad)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise KinematicsError(f"margin_rad must be a number, got {margin_rad!r}") from None
        if not (math.isfinite(m) and 0.0 <= m < self._half_range_rad):
            raise KinematicsError(
                f"margin_rad must be in [0, {self._half_range_rad:.4f}) rad, got {margin_rad!r}"
            )
        return m

    # ------------------------------------------------------------------ forward kinematics
    def _placement(self, q: np.ndarray, fid: int) -> pin.SE3:
        pin.forwardKinematics(self._model, self._data, q)
        return pin.updateFramePlacement(self._model, self._data, fid)

    def frame_pose(self, q_rad: np.ndarray, frame: str) -> tuple[np.ndarray, np.ndarray]:
        """Pose of a URDF link frame in {B}.

        Args:
            q_rad: joint positions [rad], shape (6,).
            frame: link name, e.g. ``"tool_ball"``, ``"ft_sensor"``, ``"flange"``, ``"link_6"``.

        Returns:
            ``(p_B_m, R_B_frame)``: origin [m], shape (3,), and rotation, shape (3, 3).
        """
        M = self._placement(self._q(q_rad), self._frame_id(frame))
        return M.translation.copy(), M.rotation.copy()

    def tool_pose(self, q_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pose ``(p_B_m, R_B_tool)`` of the tool frame (ball centre) in {B}."""
        q = self._q(q_rad)
        if self._chain_tool is None:
            M = self._placement(q, self._tool_id)
            return M.translation.copy(), M.rotation.copy()
        return _chain.frame_pose(q, self._tool_chain)

    def tool_pose_jacobian(self, q_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(p_B_m, R_B_tool, J)``: the tool pose and its Jacobian (6, 6), LOCAL_WORLD_ALIGNED
        (as :meth:`jacobian`), in one compiled pass. `q_rad` is not validated: the per-cycle path
        of callers that have checked it (the controller)."""
        if self._chain_tool is None:
            M = self._placement(np.asarray(q_rad, dtype=float), self._tool_id)
            J = self._tool_jacobian_lwa(np.asarray(q_rad, dtype=float))
            return M.translation.copy(), M.rotation.copy(), J
        return _chain.pose_jacobian(q_rad, self._tool_chain)

    def sensor_rotation_in_tool(self) -> np.ndarray:
        """Constant rotation ᵀ_S R = R_B_toolᵀ R_B_sensor (maps sensor-frame vectors to the tool
        frame, eq. (3): ᵀF = ᵀ_S R ˢF). Read-only array, shape (3, 3)."""
        return self._R_tool_sensor

    # ------------------------------------------------------------------ differential kinematics
    def jacobian(
        self,
        q_rad: np.ndarray,
        frame: str | None = None,
        reference: ReferenceName = "local_world_aligned",
    ) -> np.ndarray:
        """Frame Jacobian, shape (6, 6), rows ``[linear (m/s); angular (rad/s)]`` per rad/s.

        Args:
            q_rad: joint positions [rad], shape (6,).
            frame: link name; ``None`` = the tool frame.
            reference: ``"local_world_aligned"`` (base axes, at the frame origin), ``"local"``
                (frame axes, at the frame origin) or ``"world"`` (base axes, at the base origin).
        """
        q = self._q(q_rad)
        fid = self._tool_id if frame is None else self._frame_id(frame)
        try:
            ref = _REFERENCE_FRAMES[reference]
        except (KeyError, TypeError):
            raise KinematicsError(
                f"reference must be one of {sorted(_REFERENCE_FRAMES)}, got {reference!r}"
            ) from None
        return pin.computeFrameJacobian(self._model, self._data, q, fid, ref)

    def _tool_jacobian_lwa(self, q: np.ndarray) -> np.ndarray:
        return pin.computeFrameJacobian(
            self._model, self._data, q, self._tool_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )

    def joint_increment(
        self,
        q_rad: np.ndarray,
        twist_B: np.ndarray,
        dt_s: float,
        damping: float | None = None,
    ) -> np.ndarray:
        """Eq. (27): joint step Δθ = J(θ)⁻¹ v Δt that moves the tool frame with ``twist_B``.

        Args:
            q_rad: current joints θ_c [rad], shape (6,).
            twist_B: tool twist ``[v (m/s); ω (rad/s)]`` in LOCAL_WORLD_ALIGNED coordinates (base
                axes, reference point at the tool origin), shape (6,).
            dt_s: control period Δt [s], > 0.
            damping: ``None`` = the variable DLS rule of the module docstring (exact inverse when
                σ_min ≥ :attr:`sigma_threshold`); a number λ ≥ 0 = constant damping λ
                (0 gives the pseudo-inverse, with zero gain on exactly-zero singular values).

        Returns:
            Δθ [rad], shape (6,), always finite. Joint limits and speeds are not applied here
            (see :meth:`limit_increment`, :meth:`clamp_to_limits`).
        """
        q = self._q(q_rad)
        v = self._array(twist_B, (6,), "twist_B")
        dt = self._positive(dt_s, "dt_s")
        if damping is not None:
            try:
                damping = float(damping)
            except (TypeError, ValueError):
                raise KinematicsError(
                    f"damping must be a number or None, got {damping!r}"
                ) from None
            if not (math.isfinite(damping) and damping >= 0.0):
                raise KinematicsError(f"damping must be finite and >= 0, got {damping!r}")
        lam = -1.0 if damping is None else damping
        if self._chain_tool is None:  # a tool frame off the last link: Pinocchio's Jacobian
            return _chain.dls_increment(
                self._tool_jacobian_lwa(q), v, dt, lam, self.sigma_threshold, self.lambda_max
            )
        return _chain.joint_increment(
            q,
            v,
            dt,
            lam,
            self.sigma_threshold,
            self.lambda_max,
            self._tool_chain,
        )

    def min_singular_value(self, q_rad: np.ndarray) -> float:
        """Smallest singular value of the tool Jacobian (LOCAL_WORLD_ALIGNED); 0 at a singularity.
        Mixed units (m/rad for the linear rows, 1 for the angular rows)."""
        J = self._tool_jacobian_lwa(self._q(q_rad))
        return float(np.linalg.svd(J, compute_uv=False)[-1])

    # ------------------------------------------------------------------ dynamics
    def joint_inertia_and_gravity(
        self, q_rad: np.ndarray, gravity_m_s2: float = 9.81
    ) -> tuple[np.ndarray, np.ndarray]:
        """(M_jj [kg·m²], g(q) [N·m]) at `q_rad`: each joint's inertia with the other joints held
        (the diagonal of the joint-space mass matrix, CRBA) and the gravity torque along −z of {B}
        (RNEA at rest), from the URDF's inertials. The servo plant's torque limit uses them."""
        q = self._q(q_rad)
        model, data = self._model, self._data
        m_jj = np.diag(pin.crba(model, data, q)).copy()
        g_z = float(model.gravity.linear[2])
        if g_z == -float(gravity_m_s2):
            return m_jj, np.array(pin.computeGeneralizedGravity(model, data, q))
        saved = model.gravity.linear.copy()
        model.gravity.linear = np.array([0.0, 0.0, -float(gravity_m_s2)])
        try:
            g = np.array(pin.computeGeneralizedGravity(model, data, q))
        finally:
            model.gravity.linear = saved
        return m_jj, g

    # ------------------------------------------------------------------ limits
    def within_limits(self, q_rad: np.ndarray, margin_rad: float = 0.0) -> bool:
        """True when every joint lies in [q_min + margin, q_max − margin]."""
        q = self._q(q_rad)
        m = self._margin(margin_rad)
        return bool(np.all(q >= self.q_min_rad + m) and np.all(q <= self.q_max_rad - m))

    def check_limits(self, q_rad: np.ndarray, margin_rad: float = 0.0) -> None:
        """Raise :class:`KinematicsError` naming every joint outside
        [q_min + margin, q_max − margin], with its value and the allowed range in degrees."""
        q = self._q(q_rad)
        m = self._margin(margin_rad)
        lo, hi = self.q_min_rad + m, self.q_max_rad - m
        bad = np.flatnonzero((q < lo) | (q > hi))
        if bad.size:
            parts = [
                f"{self.joint_names[i]} = {math.degrees(q[i]):.3f} deg is outside "
                f"[{math.degrees(lo[i]):.3f}, {math.degrees(hi[i]):.3f}] deg"
                for i in bad
            ]
            suffix = f" (limits narrowed by a margin of {math.degrees(m):.3f} deg)" if m else ""
            raise KinematicsError("joint limit violated: " + "; ".join(parts) + suffix)

    def clamp_to_limits(self, q_rad: np.ndarray, margin_rad: float = 0.0) -> np.ndarray:
        """Copy of ``q_rad`` clipped into [q_min + margin, q_max − margin] [rad]."""
        q = self._q(q_rad)
        m = self._margin(margin_rad)
        return np.clip(q, self.q_min_rad + m, self.q_max_rad - m)

    def limit_increment(
        self, dq_rad: np.ndarray, dt_s: float, speed_fraction: float = 1.0
    ) -> np.ndarray:
        """Scale Δθ uniformly so that every |Δθ_i|/Δt ≤ speed_fraction · v_max_i.

        The direction of Δθ (hence of the tool motion, to first order) is preserved; an increment
        already within the limits is returned unchanged (as a copy).

        Args:
            dq_rad: joint increment [rad], shape (6,).
            dt_s: period over which it is executed [s], > 0.
            speed_fraction: fraction of the URDF joint speed limits allowed, in (0, 1].
        """
        dq = self._q(dq_rad, "dq_rad")
        dt = self._positive(dt_s, "dt_s")
        frac = self._positive(speed_fraction, "speed_fraction")
        if frac > 1.0:
            raise KinematicsError(f"speed_fraction must be in (0, 1], got {speed_fraction!r}")
        ratio = float(np.max(np.abs(dq) / (dt * frac * self.v_max_rad_s)))
        return dq / ratio if ratio > 1.0 else dq.copy()

    # ------------------------------------------------------------------ inverse kinematics
    def _reach_geometry(self) -> dict[str, float] | None:
        """TX90 (OPW-type) lengths for the reach pre-check, or None for another structure."""
        model = self._model
        if tuple(j.shortname() for j in model.joints[1:]) != _TX90_JOINT_TYPES:
            logger.info("joint structure is not TX90-like: IK reach pre-check disabled")
            return None
        if model.frames[self._tool_id].parentJoint != 6:
            return None
        t = [np.asarray(model.jointPlacements[i].translation) for i in range(1, 7)]
        return {
            "a1": float(t[1][0]),  # joint_2 x offset
            "b": float(t[2][1]),  # lateral (y) offset of the arm plane
            "c1": float(t[0][2]),  # shoulder height
            "reach": float(np.linalg.norm(t[2][[0, 2]]) + np.linalg.norm(t[4])),  # c2 + c3
            "c4": float(t[5][2]),  # wrist centre -> flange
        }

    def _check_reachable(self, oMdes: pin.SE3) -> None:
        g = self._reach
        if g is None:
            return
        # Wrist centre (link_5 origin, where axes 4, 5, 6 meet) of the requested tool pose.
        oM6 = oMdes * self._model.frames[self._tool_id].placement.inverse()
        p_wc = oM6.translation - g["c4"] * oM6.rotation[:, 2]
        r_xy = math.hypot(p_wc[0], p_wc[1])
        if r_xy < abs(g["b"]) - 1e-9:
            raise KinematicsError(
                f"unreachable: the wrist centre {np.round(p_wc, 4).tolist()} m would be "
                f"{r_xy:.4f} m from the joint-1 axis, less than the arm's lateral offset "
                f"{abs(g['b']):.4f} m"
            )
        rho = math.sqrt(max(r_xy * r_xy - g["b"] ** 2, 0.0))
        dz = p_wc[2] - g["c1"]
        dist = min(math.hypot(rho - g["a1"], dz), math.hypot(rho + g["a1"], dz))
        if dist > g["reach"] + 1e-9:
            raise KinematicsError(
                f"unreachable: the wrist centre {np.round(p_wc, 4).tolist()} m for this tool pose "
                f"is {dist:.4f} m from the shoulder (joint 2), beyond the arm's reach "
                f"{g['reach']:.4f} m (upper arm + forearm); move the target closer to the base"
            )

    def _wrap_into_limits(self, q: np.ndarray, q_seed: np.ndarray) -> np.ndarray:
        """Shift joints by multiples of 2π into their limits, picking the value nearest the seed."""
        q = q.copy()
        for i in range(self.nq):
            k_lo = math.ceil((self.q_min_rad[i] - q[i]) / _TWO_PI)
            k_hi = math.floor((self.q_max_rad[i] - q[i]) / _TWO_PI)
            if k_lo <= k_hi:
                cands = q[i] + _TWO_PI * np.arange(k_lo, k_hi + 1)
                q[i] = cands[np.argmin(np.abs(cands - q_seed[i]))]
        return q

    def inverse_kinematics(
        self,
        p_B_m: np.ndarray,
        R_B_tool: np.ndarray,
        q_seed_rad: np.ndarray,
        tol: float = 1e-10,
        max_iter: int = 300,
    ) -> np.ndarray:
        """Joint positions that put the tool frame at ``(p_B_m, R_B_tool)``, found from a seed.

        Newton iteration on the pose error ``e = log6(oMdesᵀ · oMtool)`` (a 6-vector in the
        desired frame): ``Δq = −J_eᵀ (J_e J_eᵀ + μ² I)⁻¹ e`` with ``J_e = Jlog6 · J_local`` and
        a small constant damping μ = 1e-6 (robust near singularities, quadratic convergence
        elsewhere); steps are capped at 0.5 rad. The result is shifted by 2π where that brings a
        joint into its limits.

        Args:
            p_B_m: tool origin (ball centre) in {B} [m], shape (3,).
            R_B_tool: tool orientation in {B}, shape (3, 3), a rotation matrix.
            q_seed_rad: starting configuration [rad], shape (6,); selects the solution branch.
            tol: convergence threshold on ‖e‖ (m and rad mixed), > 0.
            max_iter: iteration cap, ≥ 1.

        Returns:
            q [rad], shape (6,), within the joint limits.

        Raises:
            KinematicsError: invalid input; target out of reach (wrist-centre distance vs reach);
                no convergence within ``max_iter`` (residual reported); solution outside the joint
                limits (joints named).
        """
        p = self._array(p_B_m, (3,), "p_B_m")
        R = self._array(R_B_tool, (3, 3), "R_B_tool")
        if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
            raise KinematicsError("R_B_tool must be a rotation matrix (orthonormal, det = +1)")
        q_seed = self._q(q_seed_rad, "q_seed_rad")
        tol = self._positive(tol, "tol")
        if int(max_iter) != max_iter or max_iter < 1:
            raise KinematicsError(f"max_iter must be an integer >= 1, got {max_iter!r}")

        oMdes = pin.SE3(R, p)
        self._check_reachable(oMdes)
        model, data, fid = self._model, self._data, self._tool_id
        mu2 = 1e-12
        q = q_seed.copy()
        err_norm = math.inf
        for _ in range(int(max_iter)):
            dM = oMdes.actInv(self._placement(q, fid))
            err = pin.log6(dM).vector
            err_norm = float(np.linalg.norm(err))
            if err_norm < tol:
                break
            J = pin.computeFrameJacobian(model, data, q, fid, pin.ReferenceFrame.LOCAL)
            Je = pin.Jlog6(dM) @ J
            dq = -Je.T @ np.linalg.solve(Je @ Je.T + mu2 * np.eye(6), err)
            step = float(np.max(np.abs(dq)))
            if step > 0.5:
                dq *= 0.5 / step
            q = q + dq
        else:
            raise KinematicsError(
                f"inverse kinematics did not converge in {max_iter} iterations: pose error "
                f"{err_norm:.3e} > tol {tol:.1e} (target near a singularity or the workspace "
                "boundary, or a poor seed); try another q_seed_rad"
            )
        q = self._wrap_into_limits(q, q_seed)
        try:
            self.check_limits(q)
        except KinematicsError as exc:
            raise KinematicsError(
                f"inverse kinematics converged to a solution outside the joint limits ({exc}); "
                "try a q_seed_rad on another branch (elbow/wrist flip)"
            ) from None
        return q
