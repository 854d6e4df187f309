"""Contact model of the cell: parameters and the exact ball-versus-workpiece geometry.

Mechanism (documented in docs/physics.md):
- **Geometry** is exact: the workpiece is the profile's *physical* polyline (CAD plus 3-D-printing
  layer steps) extruded across y; the ball centre stays in the tracked XOZ plane, so the closest
  features of the extruded surface to the ball are the closest points of the 2-D polyline. Each
  distinct local minimum of the distance (one on a smooth curve; two where the ball straddles a
  layer step's tread and riser edge) is a contact.
- **Dynamics** is PyBullet's: each contact is handed to the engine as a thin static box whose face is
  the tangent plane at that closest point (re-posed every control cycle), with the engine's
  spring–damper contact (`contactStiffness`, `contactDamping`) and Coulomb friction.
  Why not a triangle mesh: a Bullet sphere on a concave triangle mesh keeps stale manifold points from
  neighbouring triangles; in a sliding test at 0.5 mm constant penetration on a 30 mm crest it gave
  13.2 ± 4.0 N instead of 10 N, the tangent plane 9.80 ± 0.00 N (see tests/test_sim_contact.py).
- **Stiffness** k is the series stiffness of everything between the robot's rigid flange and the part:
  the optical sensor's elastic body, clamp, spindle and ball stem, and the PLA part (printed infill).
  The paper gives no number; the default is calibrated (docs/physics.md) so the paper's gains act on
  a lightly damped loop as the paper reports, K_p·k·Δt ≈ 0.3. Hertzian ball–PLA contact alone is far
  stiffer (~2 kN/mm at 15 N) and is not the limiting compliance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ..common.limits import Interval, Limit, LimitedConfig


class ContactConfigError(ValueError):
    """A contact parameter is out of its allowed range."""


@dataclass(frozen=True)
class ContactConfig(LimitedConfig, error=ContactConfigError):
    """Spring–damper contact parameters (units in the names).

    Attributes:
        stiffness_n_mm: series contact stiffness k along the contact normal [N/mm]: in the ideal
            cell all of the loop's compliance; in the as-printed cell what remains besides the
            sensor's datasheet compliance (tool mount, printed part, fixture).
        damping_n_s_mm: contact damping c [N·s/mm] (PLA + tool structural damping; small).
        friction: Coulomb friction coefficient ball–PLA (docs/physics.md: 0.3, range 0.2–0.4).
        max_contacts: contact planes handed to the engine (2 covers a ball on a layer step).
        merge_distance_mm: closest points nearer than this are one contact (polyline discretisation).
        reach_margin_mm: features farther than ball radius + this are ignored.
    """

    LIMITS: ClassVar[dict[str, Limit]] = {
        "stiffness_n_mm": (0.1, 10000.0),
        "damping_n_s_mm": (0.0, 100.0),
        "friction": (0.0, 2.0),
        "max_contacts": Interval(1, 3, integer=True),
        "merge_distance_mm": (0.0, 5.0),
        "reach_margin_mm": (0.0, 10.0),
    }

    stiffness_n_mm: float = 19.0
    damping_n_s_mm: float = 0.05
    friction: float = 0.3
    max_contacts: int = 2
    merge_distance_mm: float = 0.5
    reach_margin_mm: float = 1.0


@dataclass(frozen=True)
class ComplianceConfig(LimitedConfig, error=ContactConfigError):
    """Compliance between the robot's rigid flange and the part, for the as-printed cell.

    The HEX-70's elastic body (datasheet V1.0, deformation at rated load: Fxy 1.7 mm at 200 N,
    Fz 0.3 mm at 200 N, Txy 2.5° at 10 N·m) seen at the ball centre, a lever ``lever_mm`` below the
    sensor's elastic centre, plus one series compliance along the contact normal (tool mount,
    printed part, fixture: the calibrated unknown of each experiment, ``ContactConfig.
    stiffness_n_mm`` in the as-printed cell). In the tracking plane, with
    the tool vertical, the compliance at the ball is C = diag(c_lat + c_tilt·L², c_ax) in the tool's
    (x, z); the stiffness along the contact normal n of a ball sliding with friction μ in the
    direction t_f (the friction force on the tool is μN·t_f) is

        1 / k_n = nᵀ C (n + μ t_f) + 1 / k_series,

    so it follows from the normal's angle to the tool axis (φ), the tool length and the friction
    force (docs/physics.md). :class:`~surftrack_env.sim.compliant.CompliantContact` uses it.
    Units in the names.
    """

    LIMITS: ClassVar[dict[str, Limit]] = {
        "axial_n_mm": (1.0, 1e6),
        "lateral_n_mm": (1.0, 1e6),
        "tilt_nm_rad": (1.0, 1e7),
    }

    axial_n_mm: float = 200.0 / 0.3
    lateral_n_mm: float = 200.0 / 1.7
    tilt_nm_rad: float = 10.0 / math.radians(2.5)

    def lateral_compliance_mm_n(self, lever_mm: float) -> float:
        """Compliance of the ball centre across the tool axis [mm/N]: shear plus tilt × L²."""
        return 1.0 / self.lateral_n_mm + lever_mm * lever_mm * 1e-3 / self.tilt_nm_rad


@dataclass(frozen=True, slots=True)
class ContactFeature:
    """One contact candidate in the workpiece frame {P} (mm).

    Attributes:
        px_mm, pz_mm: closest point on the physical surface.
        nx, nz: unit outward normal at that point (from the surface towards the ball centre).
        gap_mm: distance from the ball surface to the part (negative = penetration).
    """

    px_mm: float
    pz_mm: float
    nx: float
    nz: float
    gap_mm: float


class PolylineSurface:
    """Closest-feature queries of a ball against a 2-D polyline surface (x strictly non-decreasing).

    Args:
        x_mm, z_mm: polyline vertices in {P}; vertical risers (repeated x) are allowed.
    """

    def __init__(self, x_mm: np.ndarray, z_mm: np.ndarray) -> None:
        x = np.asarray(x_mm, dtype=float)
        z = np.asarray(z_mm, dtype=float)
        if x.ndim != 1 or x.shape != z.shape or len(x) < 2:
            raise ValueError("polyline needs matching 1-D x_mm, z_mm with at least 2 points")
        if np.any(np.diff(x) < 0) or not np.all(np.isfinite(x)) or not np.all(np.isfinite(z)):
            raise ValueError("polyline x_mm must be finite and non-decreasing")
        self.x_mm = x
        self.z_mm = z
        self._ax, self._az = x[:-1], z[:-1]
        self._dx, self._dz = np.diff(x), np.diff(z)
        self._len2 = np.maximum(self._dx**2 + self._dz**2, 1e-18)

    def features(
        self, cx_mm: float, cz_mm: float, radius_mm: float, config: ContactConfig
    ) -> list[ContactFeature]:
        """Distinct closest features to a ball centred at (cx, cz), nearest first.

        Returns at most `config.max_contacts` features whose gap is below `reach_margin_mm`.
        """
        reach = radius_mm + config.reach_margin_mm
        i0 = max(int(np.searchsorted(self.x_mm, cx_mm - reach, side="left")) - 1, 0)
        i1 = min(int(np.searchsorted(self.x_mm, cx_mm + reach, side="right")), len(self._dx))
        if i1 <= i0:
            return []
        ax, az = self._ax[i0:i1], self._az[i0:i1]
        dx, dz = self._dx[i0:i1], self._dz[i0:i1]
        t = ((cx_mm - ax) * dx + (cz_mm - az) * dz) / self._len2[i0:i1]
        np.clip(t, 0.0, 1.0, out=t)
        qx = ax + t * dx
        qz = az + t * dz
        d = np.hypot(cx_mm - qx, cz_mm - qz)
        # Local minima of the distance over the curve: every segment whose closest point is
        # interior (0 < t < 1) is one; a vertex is one when the chain's distance has a minimum
        # there (plateaus count once).
        n = len(d)
        interior = (t > 0.0) & (t < 1.0)
        if n == 1:
            chain_min = np.ones(1, dtype=bool)
        else:
            left = np.empty(n, dtype=bool)
            right = np.empty(n, dtype=bool)
            left[0] = True
            left[1:] = d[1:] <= d[:-1]
            right[-1] = True
            right[:-1] = d[:-1] < d[1:]
            chain_min = left & right
        idx = np.flatnonzero(interior | chain_min)
        idx = idx[d[idx] < reach]
        if idx.size == 0:
            return []
        idx = idx[np.argsort(d[idx], kind="stable")]
        out: list[ContactFeature] = []
        merge2 = config.merge_distance_mm**2
        for i in idx:
            pxi, pzi = float(qx[i]), float(qz[i])
            if any((f.px_mm - pxi) ** 2 + (f.pz_mm - pzi) ** 2 < merge2 for f in out):
                continue
            di = float(d[i])
            if di > 1e-12:
                nx, nz = (cx_mm - pxi) / di, (cz_mm - pzi) / di
            else:  # centre on the surface: use the segment's normal
                L = math.sqrt(float(self._len2[i0 + i]))
                nx, nz = -float(dz[i]) / L, float(dx[i]) / L
            out.append(ContactFeature(pxi, pzi, nx, nz, di - radius_mm))
            if len(out) >= config.max_contacts:
                break
        return out
