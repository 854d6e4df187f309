"""Profile geometry: :class:`Profile` and :class:`Region` in the workpiece frame {P} (mm, rad),
eqs. (1)–(2), curvature, the ball contact map, the physical (layered) polyline and the checksum.

See the package docstring (:mod:`surftrack_env.profiles`) for the conventions.
"""

from __future__ import annotations

import hashlib
import itertools
import logging
import math
import os
from bisect import bisect_right
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .base import _CSV_HEADER, ProfileError, Region, _fmt
from .io import read_profile_file, sidecar_metadata, write_profile_csv

logger = logging.getLogger(__name__)


#: CAD sample spacing of built-in and generated profiles [mm] (see the module docstring).
SAMPLE_SPACING_MM = 0.5
_HASH_VERSION = "surftrack-profile-sha/1"
_OFFSET_POINTS_PER_CHORD = 8


# ---------------------------------------------------------------------------------------------
# small helpers
# ---------------------------------------------------------------------------------------------


def _readonly(a: Any) -> np.ndarray:
    arr = np.array(a, dtype=np.float64, copy=True)
    arr.setflags(write=False)
    return arr


class _Linear:
    """Piecewise-linear function on strictly increasing knots with a fast scalar path.

    Outside the knots it is clamped (``extrapolate=False``) or continued along the end segments.
    A Python/NumPy float goes through ``bisect`` on lists (≈0.3–0.5 µs); anything else through
    ``np.interp``.
    """

    __slots__ = ("_s", "_sl", "_x", "_xl", "_y", "_yl", "extrapolate", "slopes", "x", "y")

    def __init__(self, x: np.ndarray, y: np.ndarray, extrapolate: bool = False) -> None:
        self.x = np.asarray(x, dtype=np.float64)
        self.y = np.asarray(y, dtype=np.float64)
        self.extrapolate = extrapolate
        self._xl = self.x.tolist()
        self._yl = self.y.tolist()
        self.slopes = np.diff(self.y) / np.diff(self.x)
        self._s = self.slopes.tolist()
        self._sl = (self._s[0], self._s[-1])

    def __call__(self, x: Any) -> float | np.ndarray:
        if isinstance(x, (float, int)):
            return self.scalar(float(x))
        arr = np.asarray(x, dtype=np.float64)
        out = np.interp(arr, self.x, self.y)
        if self.extrapolate:
            lo = arr < self._xl[0]
            hi = arr > self._xl[-1]
            if lo.any() or hi.any():
                out = np.where(lo, self._yl[0] + self._sl[0] * (arr - self._xl[0]), out)
                out = np.where(hi, self._yl[-1] + self._sl[1] * (arr - self._xl[-1]), out)
        if out.ndim == 0:
            return float(out)
        return out

    def scalar(self, x: float) -> float:
        xl = self._xl
        if x <= xl[0]:
            return self._yl[0] + self._sl[0] * (x - xl[0]) if self.extrapolate else self._yl[0]
        if x >= xl[-1]:
            return self._yl[-1] + self._sl[1] * (x - xl[-1]) if self.extrapolate else self._yl[-1]
        k = bisect_right(xl, x) - 1
        return self._yl[k] + self._s[k] * (x - xl[k])


# ---------------------------------------------------------------------------------------------
# Region and Profile
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Offset:
    """Dense offset curve of one ball radius: contact x ``m``, centre x ``cx`` and z ``cz``."""

    m: _Linear  # cx -> m
    cz: _Linear  # cx -> cz


@dataclass(frozen=True, eq=False)
class Profile:
    """A CAD profile (the tracked curve, intersection of the surface with the XOZ plane) in {P}.

    Attributes:
        name: identifier ("exp1", "heldout_03", "gen:42", a file stem …).
        x_mm: CAD sample points' x [mm], strictly increasing (read-only array).
        z_mm: CAD height [mm], up, in {P} (read-only array). Never contains layer steps.
        contact_start_mm: x where the tool touches down (the approach starts here) [mm].
        contact_end_mm: x where tracking ends and the tool lifts off [mm].
        trim_windows_mm: x windows [mm] excluded from statistics (approach and separation).
        regions: convex/concave regions, sorted and disjoint (for reporting).
        layer_height_mm: 3-D printing layer height of the physical part [mm]; 0 = smooth.
        part_seed: seed of the as-printed part made from this CAD (roughness, form error,
            registration: surftrack_env/sim/part.py); None: derived from the CAD checksum.
        description: free text.
        phi_nodes_rad: eq. (1) φ(P_k) [rad] for every node (φ(P_n) = φ(P_{n−1})), read-only.

    Equality is identity (``eq=False``); compare :attr:`sha256` for content.
    """

    name: str
    x_mm: np.ndarray
    z_mm: np.ndarray
    contact_start_mm: float
    contact_end_mm: float
    trim_windows_mm: tuple[tuple[float, float], ...]
    regions: tuple[Region, ...]
    layer_height_mm: float = 0.0
    description: str = ""
    part_seed: int | None = None
    phi_nodes_rad: np.ndarray = field(init=False, repr=False)

    # -- construction and validation -----------------------------------------------------------

    def __post_init__(self) -> None:
        x = np.asarray(self.x_mm, dtype=np.float64)
        z = np.asarray(self.z_mm, dtype=np.float64)
        name = str(self.name)
        if x.ndim != 1 or z.ndim != 1 or x.shape != z.shape:
            raise ProfileError(
                f"profile {name!r}: x_mm and z_mm must be 1-D arrays of equal length, "
                f"got shapes {x.shape} and {z.shape}"
            )
        if x.size < 2:
            raise ProfileError(f"profile {name!r}: needs at least 2 points, got {x.size}")
        bad = ~(np.isfinite(x) & np.isfinite(z))
        if bad.any():
            i = int(np.argmax(bad))
            raise ProfileError(
                f"profile {name!r}: point {i} ({x[i]}, {z[i]}) is not finite; remove NaN/inf"
            )
        dx = np.diff(x)
        if (dx <= 0).any():
            i = int(np.argmax(dx <= 0)) + 1
            raise ProfileError(
                f"profile {name!r}: x_mm must be strictly increasing, but x[{i}] = {x[i]} "
                f"follows x[{i - 1}] = {x[i - 1]}; sort the points and drop duplicates"
            )
        cs, ce = float(self.contact_start_mm), float(self.contact_end_mm)
        if not (math.isfinite(cs) and math.isfinite(ce) and x[0] <= cs < ce <= x[-1]):
            raise ProfileError(
                f"profile {name!r}: need x0 ≤ contact_start_mm < contact_end_mm ≤ xn with "
                f"x0 = {x[0]}, xn = {x[-1]}; got {cs}, {ce}"
            )
        trims = []
        for w in self.trim_windows_mm:
            try:
                a, b = (float(v) for v in w)
            except (TypeError, ValueError):
                raise ProfileError(
                    f"profile {name!r}: trim window {w!r} is not a pair (x0_mm, x1_mm)"
                ) from None
            if not (math.isfinite(a) and math.isfinite(b) and a < b):
                raise ProfileError(
                    f"profile {name!r}: trim window ({a}, {b}) needs finite x0_mm < x1_mm"
                )
            trims.append((a, b))
        regions = sorted(
            (r if isinstance(r, Region) else Region(*r) for r in self.regions),
            key=lambda r: r.x0_mm,
        )
        for r0, r1 in itertools.pairwise(regions):
            if r1.x0_mm < r0.x1_mm - 1e-9:
                raise ProfileError(f"profile {name!r}: regions {r0} and {r1} overlap")
        lh = float(self.layer_height_mm)
        if not (math.isfinite(lh) and lh >= 0.0):
            raise ProfileError(f"profile {name!r}: layer_height_mm must be ≥ 0, got {lh}")
        ps = self.part_seed
        if ps is not None and (
            isinstance(ps, bool) or not isinstance(ps, int | np.integer) or not 0 <= ps < 2**63
        ):
            raise ProfileError(
                f"profile {name!r}: part_seed must be an integer in [0, 2^63) or None, got {ps!r}"
            )

        phi = np.arctan(np.diff(z) / dx)
        phi_nodes = np.append(phi, phi[-1])
        kappa = np.diff(phi_nodes) / dx * np.cos(phi)  # per chord; last chord is 0

        set_ = object.__setattr__
        set_(self, "name", name)
        set_(self, "x_mm", _readonly(x))
        set_(self, "z_mm", _readonly(z))
        set_(self, "contact_start_mm", cs)
        set_(self, "contact_end_mm", ce)
        set_(self, "trim_windows_mm", tuple(trims))
        set_(self, "regions", tuple(regions))
        set_(self, "layer_height_mm", lh)
        set_(self, "part_seed", None if ps is None else int(ps))
        set_(self, "description", str(self.description))
        set_(self, "phi_nodes_rad", _readonly(phi_nodes))
        set_(self, "_kappa", _readonly(kappa))
        set_(self, "_kappa_l", kappa.tolist())
        set_(self, "_xl", x.tolist())
        set_(self, "_phi", _Linear(self.x_mm, self.phi_nodes_rad))
        set_(self, "_z", _Linear(self.x_mm, self.z_mm, extrapolate=True))
        set_(self, "_region_x0", [r.x0_mm for r in regions])
        set_(self, "_offsets", {})
        set_(self, "_sha", None)

    def __reduce__(self) -> tuple[Any, ...]:
        # pickle/deepcopy the defining fields only; derived tables and caches are rebuilt
        return (
            type(self),
            (
                self.name,
                self.x_mm,
                self.z_mm,
                self.contact_start_mm,
                self.contact_end_mm,
                self.trim_windows_mm,
                self.regions,
                self.layer_height_mm,
                self.description,
                self.part_seed,
            ),
        )

    def __repr__(self) -> str:
        return (
            f"Profile(name={self.name!r}, n={self.x_mm.size}, "
            f"x=[{self.x_mm[0]:g}, {self.x_mm[-1]:g}] mm, "
            f"contact=[{self.contact_start_mm:g}, {self.contact_end_mm:g}] mm, "
            f"regions={len(self.regions)}, layer_height_mm={self.layer_height_mm:g})"
        )

    # -- eqs. (1)/(2) and geometry -------------------------------------------------------------

    @property
    def length_mm(self) -> float:
        """x extent of the CAD profile [mm]."""
        return float(self.x_mm[-1] - self.x_mm[0])

    def phi_at(self, x_mm: Any) -> float | np.ndarray:
        """Prior contour inclination φ(m) [rad] at contact x ``x_mm`` [mm], eq. (2).

        Linear interpolation of the eq. (1) node angles; clamped outside [x_1, x_n]. A scalar in
        gives a float out (≈0.4 µs); an array gives an array.
        """
        return self._phi(x_mm)

    def height_at(self, x_mm: Any) -> float | np.ndarray:
        """CAD height z [mm] in {P} (linear interpolation; end chords continued outside)."""
        return self._z(x_mm)

    def surface_height_at(self, x_mm: Any) -> float | np.ndarray:
        """Physical surface height [mm]: the CAD rounded to the layer grid, h·floor(z/h + 1/2).

        Equals :meth:`height_at` when ``layer_height_mm == 0``.
        """
        h = self.layer_height_mm
        z = self._z(x_mm)
        if h <= 0.0:
            return z
        if isinstance(z, float):
            return h * math.floor(z / h + 0.5)
        return h * np.floor(z / h + 0.5)

    def curvature_at(self, x_mm: Any) -> float | np.ndarray:
        """Curvature κ = dφ/ds [1/mm] of the eq. (2) φ along the CAD polyline; convex < 0.

        Piecewise constant per chord [x_k, x_{k+1}); 0 outside the profile.
        """
        xl = self._xl
        if isinstance(x_mm, (float, int)):
            x = float(x_mm)
            if x < xl[0] or x >= xl[-1]:
                return 0.0
            return self._kappa_l[bisect_right(xl, x) - 1]
        arr = np.asarray(x_mm, dtype=np.float64)
        k = np.clip(np.searchsorted(self.x_mm, arr, side="right") - 1, 0, len(xl) - 2)
        out = np.where((arr < xl[0]) | (arr >= xl[-1]), 0.0, self._kappa[k])
        if out.ndim == 0:
            return float(out)
        return out

    def region_at(self, x_mm: float) -> str:
        """ "convex", "concave" or "other" at x [mm] (regions are closed intervals)."""
        x = float(x_mm)
        i = bisect_right(self._region_x0, x) - 1
        if i >= 0 and x <= self.regions[i].x1_mm:
            return self.regions[i].kind
        return "other"

    # -- ball contact ----------------------------------------------------------------------------

    def _offset(self, ball_radius_mm: float) -> _Offset:
        off = self._offsets.get(ball_radius_mm)
        if off is not None:
            return off
        r = float(ball_radius_mm)
        if not (math.isfinite(r) and r > 0.0):
            raise ProfileError(f"ball_radius_mm must be a finite positive number, got {r}")
        x = self.x_mm
        k = _OFFSET_POINTS_PER_CHORD
        t = np.arange(k) / k
        m = (x[:-1, None] + np.diff(x)[:, None] * t[None, :]).ravel()
        ext = 4.0 * r + 10.0  # continue along the end chords so centres near the ends map too
        m = np.concatenate(([x[0] - ext], m, [x[-1], x[-1] + ext]))
        phi = np.asarray(self._phi(m))
        cx = m - r * np.sin(phi)
        cz = np.asarray(self._z(m)) + r * np.cos(phi)
        dcx = np.diff(cx)
        if (dcx <= 0).any():
            i = int(np.argmax(dcx <= 0))
            kr = float(np.max(np.abs(self._kappa)) * r)
            raise ProfileError(
                f"profile {self.name!r} is too concave for a ball of radius {r} mm near "
                f"x = {m[i]:.3f} mm (max curvature·radius = {kr:.3f}, must stay < 1): the "
                "ball would touch at two points; use a smaller ball or smooth the CAD profile"
            )
        off = _Offset(m=_Linear(cx, m), cz=_Linear(cx, cz))
        self._offsets[ball_radius_mm] = off
        return off

    def phi_table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """φ as a clamped piecewise-linear table: (knots x [mm], φ [rad], slopes [rad/mm]) — what
        :meth:`phi_at` interpolates, for compiled code."""
        return self._phi.x, self._phi.y, self._phi.slopes

    def contact_table(self, ball_radius_mm: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The ball-centre x → contact x map of :meth:`contact_x_for_centre` as a clamped
        piecewise-linear table: (centre x [mm], contact x [mm], slopes)."""
        m = self._offset(ball_radius_mm).m
        return m.x, m.y, m.slopes

    def contact_x_for_centre(self, x_centre_mm: Any, ball_radius_mm: float) -> float | np.ndarray:
        """x [mm] of the contact point m for a ball whose centre is at ``x_centre_mm``.

        The centre lies on the CAD surface's normal offset curve c = m + r·(−sin φ(m), cos φ(m)).
        On a ramp of slope φ: m = x_c + r·sin φ. Vectorised; the offset curve is tabulated once per
        radius. Beyond the tabulated range (4r + 10 mm past the ends) the result is clamped.
        """
        return self._offset(ball_radius_mm).m(x_centre_mm)

    def centre_height_at(self, x_centre_mm: Any, ball_radius_mm: float) -> float | np.ndarray:
        """z [mm] of the centre of a ball of radius r resting on the CAD surface, centre at x."""
        return self._offset(ball_radius_mm).cz(x_centre_mm)

    # -- physical surface ------------------------------------------------------------------------

    def _risers(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Layer-step risers: x [mm], level left and level right (integers, z = level·h)."""
        h = self.layer_height_mm
        x, z = self.x_mm, self.z_mm
        q = np.floor(z / h + 0.5).astype(np.int64)
        xs: list[float] = []
        left: list[int] = []
        right: list[int] = []
        for k in np.flatnonzero(np.diff(q) != 0):
            q0, q1 = int(q[k]), int(q[k + 1])
            step = 1 if q1 > q0 else -1
            for lev in range(q0, q1, step):
                boundary = (lev + 0.5 * step) * h  # z where the level changes
                xr = x[k] + (boundary - z[k]) / (z[k + 1] - z[k]) * (x[k + 1] - x[k])
                xs.append(float(min(max(xr, x[k]), x[k + 1])))
                left.append(lev)
                right.append(lev + step)
        return np.array(xs), np.array(left, dtype=np.int64), np.array(right, dtype=np.int64)

    def physical_polyline(self, max_spacing_mm: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
        """(x, z) [mm] of the physical surface over [x_1, x_n] for building a workpiece mesh.

        Smooth profiles: the CAD polyline resampled at ≤ ``max_spacing_mm`` (CAD nodes kept).
        Layered profiles: flat treads on the layer grid and vertical risers, each riser as two
        consecutive points at the same x (lower then upper when rising), so x is non-decreasing.
        """
        sp = float(max_spacing_mm)
        if not (math.isfinite(sp) and sp > 0.0):
            raise ProfileError(f"max_spacing_mm must be a finite positive number, got {sp}")
        x = self.x_mm
        dx = np.diff(x)
        nsub = np.maximum(np.ceil(dx / sp - 1e-9).astype(np.int64), 1)
        idx = np.repeat(np.arange(dx.size), nsub)
        frac = (np.arange(idx.size) - np.repeat(np.cumsum(nsub) - nsub, nsub)) / nsub[idx]
        xd = np.append(x[idx] + dx[idx] * frac, x[-1])
        h = self.layer_height_mm
        if h <= 0.0:
            return xd, np.asarray(self._z(xd))
        xr, lv0, lv1 = self._risers()
        if xr.size == 0:
            return xd, np.full_like(xd, h * math.floor(float(self.z_mm[0]) / h + 0.5))
        # tread level of each dense point from the riser table (consistent with the risers)
        lev_after = np.concatenate(([lv0[0]], lv1))
        keep = ~np.isin(xd, xr)
        xd = xd[keep]
        zd = h * lev_after[np.searchsorted(xr, xd, side="right")]
        xa = np.concatenate((xd, xr, xr))
        za = np.concatenate((zd, h * lv0, h * lv1))
        order_key = np.concatenate((np.ones(xd.size), np.zeros(xr.size), np.full(xr.size, 2.0)))
        seq = np.concatenate((np.zeros(xd.size), np.arange(xr.size), np.arange(xr.size)))
        order = np.lexsort((order_key, seq, xa))
        return xa[order], za[order]

    # -- identity and files ----------------------------------------------------------------------

    def _canonical_text(self) -> str:
        lines = [
            _HASH_VERSION,
            f"layer_height_mm={_fmt(self.layer_height_mm)}",
            f"contact_mm={_fmt(self.contact_start_mm)},{_fmt(self.contact_end_mm)}",
            "trim_windows_mm=" + ";".join(f"{_fmt(a)},{_fmt(b)}" for a, b in self.trim_windows_mm),
        ]
        if self.part_seed is not None:  # the printed part is part of the identity once fixed
            lines.append(f"part_seed={self.part_seed}")
        lines.append(_CSV_HEADER)
        lines.extend(
            f"{_fmt(a)},{_fmt(b)}" for a, b in zip(self._xl, self.z_mm.tolist(), strict=True)
        )
        return "\n".join(lines) + "\n"

    @property
    def sha256(self) -> str:
        """SHA-256 of the canonical content: x, z, contact range, trim windows, layer height and,
        when set, the part seed.

        Values are hashed as 6-decimal text, so the checksum is the same across runs and platforms
        and survives a CSV round trip. Name, description and regions are not part of it.
        """
        if self._sha is None:
            digest = hashlib.sha256(self._canonical_text().encode("ascii")).hexdigest()
            object.__setattr__(self, "_sha", digest)
        return self._sha

    def metadata(self) -> dict[str, Any]:
        """The JSON sidecar content (see :meth:`to_csv`)."""
        return sidecar_metadata(self)

    def to_csv(self, path: str | os.PathLike[str]) -> None:
        """Write the CAD points as CSV (header ``x_mm,z_mm``, 6 decimals) and a JSON sidecar.

        The sidecar has the same stem and suffix ``.json`` and holds the keys ``format``, ``name``,
        ``description``, ``contact_start_mm``, ``contact_end_mm``, ``trim_windows_mm`` (list of
        [x0, x1]), ``regions`` (list of {kind, x0_mm, x1_mm}), ``layer_height_mm`` and ``sha256``.
        Both files are written atomically (:func:`surftrack_env.profiles.io.write_profile_csv`).
        """
        write_profile_csv(self, path)

    @classmethod
    def from_csv(cls, path: str | os.PathLike[str], name: str | None = None) -> Profile:
        """Read a profile CSV (header ``x_mm,z_mm``) and its optional JSON sidecar.

        Without a sidecar: contact over the whole range less a margin of min(2.5 mm, 5 % of the
        length) at each end, trim windows of min(0.6 mm, ¼ of the contact span) at each end of the
        contact, regions from the curvature sign (|κ| > 1/500 mm⁻¹, ≥ 1 mm long), smooth
        (``layer_height_mm = 0``). ``name`` defaults to the sidecar's name, else the file stem.

        Raises:
            ProfileError: naming the file, the 1-based line and the fix for a malformed CSV, or
                the key for a malformed sidecar.
        """
        f = read_profile_file(path, name=name)
        try:
            prof = cls(name=f.name, x_mm=f.x_mm, z_mm=f.z_mm, **f.kwargs)
        except ProfileError as exc:
            raise ProfileError(f"{f.sidecar}: {exc}") from None
        if f.sha256 is not None and f.sha256 != prof.sha256:
            logger.warning(
                "%s: sidecar sha256 %s does not match the content (%s); the CSV or sidecar "
                "was edited by hand",
                f.sidecar,
                f.sha256,
                prof.sha256,
            )
        return prof


def read_profile_csv(path: str | os.PathLike[str], name: str | None = None) -> Profile:
    """Read a profile CSV and its optional sidecar: :meth:`Profile.from_csv`."""
    return Profile.from_csv(path, name=name)
