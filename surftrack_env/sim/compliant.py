"""The as-printed cell's contact: a rigid ball on the part's envelope behind a compliant sensor.

Mechanism (docs/physics.md, "The as-printed cell"). The ball (Ø14 mm steel) is far stiffer than
anything behind it (Hertz ball–PLA ≈ 2 kN/mm): it stays on the surface's envelope, and the loop's
compliance is in the sensor and the structure that carries the ball. In the tracking plane (base
x–z, tool vertical) the ball centre sits at ``p_b`` on the envelope while the undeflected tool
(forward kinematics of the true joints) would put it at ``p_v``; the tool is deflected by
``u = p_b − p_v`` and pushes on the part with

    F = K u,   K = C⁻¹,   C = diag(c_lat + c_tilt·L², c_ax) + c_series · n nᵀ,

the HEX-70's per-axis compliance seen at the ball a lever L below its elastic centre (datasheet)
plus the remaining series compliance along the contact normal n (tool mount, printed part, fixture:
the one calibrated unknown per experiment). Coulomb friction μ (local: μ₀ × the part's friction
scale) between ball and part, with a stick state: the ball stays where it is while the tangential
force is within μN, and slides along the envelope just far enough to bring it back onto the cone
when it is not. A viscous term ``c · dδ_n/dt`` along the normal (PLA and structure damping).

Why not PyBullet's contact: the engine's soft contact is one spring along the contact normal; it
cannot represent a sensor that is 6× softer across the tool than along it, whose normal stiffness
therefore depends on the surface angle and on the direction of friction, nor a stick state that
loads the lateral compliance. The force is solved here once per control cycle from the true joint
state (as the ideal cell's contact force was read once per cycle) and applied back to the arm in
PyBullet, so the servo carries the load. The arithmetic is :mod:`surftrack_env.kernels.contact`
(compiled); this class validates, owns the state and reports. The quasi-static model leaves out the tool's own mass on
the sensor (1.2 kg on ≈ 5 N/mm laterally: a ≈ 10 Hz mode, excited only by abrupt force changes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..kernels import contact as _kc
from .part import BallEnvelope

__all__ = ["CompliantContact", "ContactState"]


@dataclass(frozen=True, slots=True)
class ContactState:
    """Result of one contact update, in {P} (mm, N).

    Attributes:
        fx_n, fz_n: force of the part on the tool along base x and z [N].
        normal_n: normal force N ≥ 0 [N] (the true normal force).
        px_mm, pz_mm: touched point on the part surface.
        nx, nz: unit contact normal (envelope normal at the ball).
        ball_x_mm: the ball centre's true x (on the envelope).
        k_n_mm: incremental stiffness along the normal in the current friction state [N/mm].
        sliding: the ball slid this cycle.
    """

    fx_n: float
    fz_n: float
    normal_n: float
    px_mm: float
    pz_mm: float
    nx: float
    nz: float
    ball_x_mm: float
    k_n_mm: float
    sliding: bool

    @classmethod
    def from_row(cls, row: np.ndarray) -> ContactState:
        """From the kernel's output row (:mod:`surftrack_env.kernels.contact` ``R_*``)."""
        v = row.tolist()
        return cls(*v[: _kc.R_SLIDING], bool(v[_kc.R_SLIDING]))


class CompliantContact:
    """Stateful contact of the ball with the envelope (see the module docstring).

    Args:
        envelope: the ball-centre envelope of the as-printed part.
        c_lat_mm_n: compliance of the ball centre across the tool axis [mm/N] (shear + tilt·L²).
        c_ax_mm_n: compliance along the tool axis [mm/N].
        series_n_mm: remaining stiffness along the contact normal [N/mm].
        friction: μ₀.
        friction_scale: μ(x)/μ₀ of the part on the envelope's grid (an array of its length), or a
            constant.
        damping_n_s_mm: viscous damping along the normal [N·s/mm].
        dt_s: update period [s].
    """

    #: the farthest the ball can slide along x in one update [mm]
    MAX_SLIP_MM = 0.5

    def __init__(
        self,
        envelope: BallEnvelope,
        c_lat_mm_n: float,
        c_ax_mm_n: float,
        series_n_mm: float,
        friction: float,
        friction_scale: np.ndarray | float,
        damping_n_s_mm: float,
        dt_s: float,
    ) -> None:
        vals = {
            "c_lat_mm_n": c_lat_mm_n,
            "c_ax_mm_n": c_ax_mm_n,
            "series_n_mm": series_n_mm,
            "dt_s": dt_s,
        }
        for name, v in vals.items():
            if not (math.isfinite(float(v)) and float(v) > 0.0):
                raise ValueError(f"CompliantContact: {name} must be finite and > 0, got {v!r}")
        for name, v in (("friction", friction), ("damping_n_s_mm", damping_n_s_mm)):
            if not (math.isfinite(float(v)) and float(v) >= 0.0):
                raise ValueError(f"CompliantContact: {name} must be finite and >= 0, got {v!r}")
        n = envelope.centre_z_mm.size
        fric = np.broadcast_to(np.asarray(friction_scale, dtype=float), (n,))
        if not np.all(np.isfinite(fric) & (fric >= 0.0)):
            raise ValueError("CompliantContact: friction_scale must be finite and >= 0")
        self.envelope = envelope
        self.c_lat = float(c_lat_mm_n)
        self.c_ax = float(c_ax_mm_n)
        self.c_ser = 1.0 / float(series_n_mm)
        self.mu0 = float(friction)
        self.damping = float(damping_n_s_mm)
        self.dt_s = float(dt_s)
        self._env = np.ascontiguousarray(envelope.centre_z_mm, dtype=float)
        self._fric = np.ascontiguousarray(fric)
        par = np.zeros(_kc.N_PAR)
        par[_kc.C_LAT] = self.c_lat
        par[_kc.C_AX] = self.c_ax
        par[_kc.C_SER] = self.c_ser
        par[_kc.C_MU0] = self.mu0
        par[_kc.C_DAMP] = self.damping
        par[_kc.C_DT] = self.dt_s
        par[_kc.C_RADIUS] = envelope.radius_mm
        par[_kc.C_MAX_SLIP] = self.MAX_SLIP_MM
        par[_kc.C_X0] = envelope.x0_mm
        par[_kc.C_H] = envelope.h_mm
        self._par = par
        self._st = np.zeros(2)
        #: the newest update's output row (kernels/contact.py ``R_*``)
        self.row = np.zeros(_kc.N_OUT)
        self.reset()

    def reset(self) -> None:
        """Ball off the part, no stored deflection."""
        self._st[:] = (np.nan, 0.0)
        self.row[:] = 0.0
        self.row[[_kc.R_PX, _kc.R_PZ, _kc.R_XB]] = np.nan
        self.row[_kc.R_NZ] = 1.0

    @property
    def state(self) -> ContactState:
        """The newest update's contact."""
        return ContactState.from_row(self.row)

    @property
    def normal_n(self) -> float:
        """The newest update's normal force [N] (0: no contact)."""
        return float(self.row[_kc.R_NORMAL])

    def update(self, vx_mm: float, vz_mm: float) -> ContactState:
        """Contact for the undeflected ball centre at (vx, vz) in {P} [mm]; advances the state."""
        vx, vz = float(vx_mm), float(vz_mm)
        if not (math.isfinite(vx) and math.isfinite(vz)):
            raise ValueError(f"CompliantContact.update: non-finite ball centre ({vx}, {vz}) mm")
        _kc.update(self._env, self._fric, self._par, self._st, vx, vz, self.row)
        return self.state

    def step_from_joints(
        self,
        q_rad: np.ndarray,
        chains: tuple[np.ndarray, ...],
        p_B_workpiece_m: np.ndarray,
        tool_weight_n: float,
        com_S_m: np.ndarray,
        wrench_S: np.ndarray,
        p_ball_B_m: np.ndarray,
        f_ext_B: np.ndarray,
    ) -> None:
        """The per-cycle path: FK of the ball from the true joints, :meth:`update`, and the
        wrench on the tool in {S} (contact + tool weight) into `wrench_S`; the FK ball centre in
        {B} into `p_ball_B_m`; the contact force on the tool and the touched point in {B} [N, m]
        into `f_ext_B` (6,). `chains` = ((R_j, p_j, axis), the ball centre p_f, then the
        sensor's (R_f, p_f) (:meth:`~surftrack_env.kinematics.TX90Kinematics.chain`)."""
        _kc.step(
            q_rad,
            *chains,
            p_B_workpiece_m,
            self._env,
            self._fric,
            self._par,
            self._st,
            tool_weight_n,
            com_S_m,
            self.row,
            wrench_S,
            p_ball_B_m,
            f_ext_B,
        )
