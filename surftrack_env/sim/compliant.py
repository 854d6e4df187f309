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
PyBullet, so the servo carries the load. The quasi-static model leaves out the tool's own mass on
the sensor (1.2 kg on ≈ 5 N/mm laterally: a ≈ 10 Hz mode, excited only by abrupt force changes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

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


_NO_CONTACT = ContactState(0.0, 0.0, 0.0, math.nan, math.nan, 0.0, 1.0, math.nan, 0.0, False)


class CompliantContact:
    """Stateful contact of the ball with the envelope (see the module docstring).

    Args:
        envelope: the ball-centre envelope of the as-printed part.
        c_lat_mm_n: compliance of the ball centre across the tool axis [mm/N] (shear + tilt·L²).
        c_ax_mm_n: compliance along the tool axis [mm/N].
        series_n_mm: remaining stiffness along the contact normal [N/mm].
        friction: μ₀.
        friction_scale: callable x [mm] → μ(x)/μ₀ of the part.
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
        friction_scale,
        damping_n_s_mm: float,
        dt_s: float,
    ) -> None:
        self.envelope = envelope
        self.c_lat = float(c_lat_mm_n)
        self.c_ax = float(c_ax_mm_n)
        self.c_ser = 1.0 / float(series_n_mm)
        self.mu0 = float(friction)
        self.friction_scale = friction_scale
        self.damping = float(damping_n_s_mm)
        self.dt_s = float(dt_s)
        self.reset()

    def reset(self) -> None:
        """Ball off the part, no stored deflection."""
        self._xb: float | None = None
        self._dn_prev = 0.0
        self.state = _NO_CONTACT

    # K u for the ball at x_b; returns (Fx, Fz, N, Ft, nx, nz, zb, ux, uz, cxx, cxz, czz)
    def _force_at(self, xb: float, vx: float, vz: float) -> tuple[float, ...]:
        zb, de = self.envelope.centre_height(xb)
        inv = 1.0 / math.sqrt(1.0 + de * de)
        nx, nz = -de * inv, inv
        ux, uz = xb - vx, zb - vz
        cs = self.c_ser
        cxx = self.c_lat + cs * nx * nx
        cxz = cs * nx * nz
        czz = self.c_ax + cs * nz * nz
        det = cxx * czz - cxz * cxz
        fx = (czz * ux - cxz * uz) / det
        fz = (cxx * uz - cxz * ux) / det
        normal = fx * nx + fz * nz
        tang = fx * nz - fz * nx  # along t = (nz, −nx)
        return fx, fz, normal, tang, nx, nz, zb, cxx, cxz, czz

    def update(self, vx_mm: float, vz_mm: float) -> ContactState:
        """Contact for the undeflected ball centre at (vx, vz) in {P} [mm]; advances the state."""
        env = self.envelope
        e, _ = env.centre_height(vx_mm)
        if vz_mm >= e:  # the undeflected ball is clear of the part: no load, no stored deflection
            self._xb = None
            self._dn_prev = 0.0
            self.state = _NO_CONTACT
            return self.state
        xb = vx_mm if self._xb is None else self._xb
        fx, fz, normal, tang, nx, nz, zb, cxx, cxz, czz = self._force_at(xb, vx_mm, vz_mm)
        if normal <= 0.0:  # stored deflection would pull: the ball re-seats under the tool
            xb = vx_mm
            fx, fz, normal, tang, nx, nz, zb, cxx, cxz, czz = self._force_at(xb, vx_mm, vz_mm)
        mu = self.mu0 * self.friction_scale(xb)
        sliding = abs(tang) > mu * normal
        if sliding:
            s = 1.0 if tang > 0.0 else -1.0
            # Slide along the envelope until the tangential force is back on the cone:
            # h(x_b) = F_t − s μ N = 0. Moving the ball along −s·t lowers s·h, so the root lies
            # on that side; it is bracketed within MAX_SLIP_MM (the ball cannot jump) and found by
            # bisection (robust where roughness makes h non-smooth).
            # the envelope is a graph z(x): its tangent t = (nz, −nx) has t_x = nz > 0, so moving
            # along −s·t is moving along x by −s
            lo, hi = xb, xb - s * self.MAX_SLIP_MM
            f_hi = self._force_at(hi, vx_mm, vz_mm)
            mu_hi = self.mu0 * self.friction_scale(hi)
            if s * (f_hi[3] - s * mu_hi * f_hi[2]) > 0.0:
                xb = hi  # still outside the cone at the bracket's end: slide the whole way
            else:
                for _ in range(40):
                    mid = 0.5 * (lo + hi)
                    fm = self._force_at(mid, vx_mm, vz_mm)
                    mu_m = self.mu0 * self.friction_scale(mid)
                    if s * (fm[3] - s * mu_m * fm[2]) > 0.0:
                        lo = mid
                    else:
                        hi = mid
                    if abs(hi - lo) < 1e-7:
                        break
                xb = 0.5 * (lo + hi)
            fx, fz, normal, tang, nx, nz, zb, cxx, cxz, czz = self._force_at(xb, vx_mm, vz_mm)
            mu = self.mu0 * self.friction_scale(xb)
            tfx, tfz = s * nz, -s * nx  # friction on the tool: along s·t
        else:
            tfx = tfz = 0.0
        if normal <= 0.0:
            self._xb = None
            self._dn_prev = 0.0
            self.state = _NO_CONTACT
            return self.state
        self._xb = xb
        # viscous term along the normal from the normal deflection rate
        dn = (xb - vx_mm) * nx + (zb - vz_mm) * nz
        damp = self.damping * (dn - self._dn_prev) / self.dt_s
        self._dn_prev = dn
        if damp < -normal:
            damp = -normal  # the damper cannot pull the ball onto the part
        fx += damp * nx
        fz += damp * nz
        normal += damp
        # incremental normal stiffness in this friction state: 1 / nᵀ C (n + μ t_f)
        g = nx * (cxx * (nx + mu * tfx) + cxz * (nz + mu * tfz)) + nz * (
            cxz * (nx + mu * tfx) + czz * (nz + mu * tfz)
        )
        k_n = 1.0 / g if g > 1e-12 else math.inf
        r = env.radius_mm
        self.state = ContactState(
            fx, fz, normal, xb - r * nx, zb - r * nz, nx, nz, xb, k_n, sliding
        )
        return self.state
