"""CAD surface profiles for surface tracking: the paper's eqs. (1)–(2), contact geometry, built-ins,
a seeded generator and the committed held-out/validation sets.

Units are mm and rad throughout. A profile lives in the workpiece frame {P}
(``docs/conventions.md``): x along the feed, z up; ``z_mm`` is CAD height. φ = atan(dz/dx)
(rising slope φ > 0); curvature κ = dφ/ds [1/mm] is negative on convex crests and positive in
concave valleys, the sign of Δφ per mm of forward travel in the paper's eq. (19).

Prior inclination (the paper, section 1.1)
------------------------------------------
For CAD points P_i = (x_i, z_i), i = 1..n:

(1) φ(P_k) = atan[(z_{k+1} − z_k) / (x_{k+1} − x_k)], k = 1..n−1, extended with φ(P_n) = φ(P_{n−1});
(2) at a contact point m with x_k ≤ m_x ≤ x_{k+1}: φ(m) = linear interpolation of φ(P_k), φ(P_{k+1})
    in m_x; clamped to φ(P_1) / φ(P_n) outside [x_1, x_n].

Eq. (1) assigns the forward chord angle to its left node, so φ(m) leads the true tangent angle by
about half a sample spacing; this is the paper's definition and is kept as is. ``curvature_at`` is
the derivative of that same φ along the CAD polyline: on chord k,
κ = (φ_{k+1} − φ_k)/(x_{k+1} − x_k) · cos φ_k (ds = dx / cos φ_k on the chord), piecewise
constant and 0 outside the profile. Chord k's κ describes the bend at node k+1, so κ, like φ, runs
about half a spacing (at most one) ahead of the CAD arcs; ``regions`` are the exact arcs.

Outside [x_1, x_n] the CAD is continued along its end chords (``height_at`` extrapolates linearly),
which is what the clamped φ of eq. (2) describes; the contact map is defined there too.

Ball contact
------------
A ball of radius r resting on the CAD surface with contact point m has its centre at
c = m + r·n, n = (−sin φ(m), cos φ(m)) the outward normal, φ from eq. (2). For each radius the dense
offset curve c(m) is tabulated once (8 points per CAD chord, exact on straight chords) and inverted
by interpolation: ``contact_x_for_centre`` and ``centre_height_at``. The map is monotone as long as
r·κ < 1 along the profile (dc_x/dm = 1 − r·cos φ·dφ/dm); a profile that violates this for the given
radius raises :class:`ProfileError` naming the place.

Physical surface and layer steps
--------------------------------
A part printed with its layers stacked along z (experiment II, "分层断面") has a staircase surface:
a slicer prints layer j wherever the CAD cross-section at the layer's mid-height is solid, so the
physical height is z_phys = h·floor(z_cad/h + 1/2) with the layer grid aligned to z = 0 of {P}
(|z_phys − z_cad| ≤ h/2, risers exactly h tall, vertical). ``layer_height_mm = 0`` means smooth: the
CAD is the surface (experiment I was printed with the tracked surface perpendicular to the bed, so
the layers run along the track and do not show in the profile).

Built-in profiles (reconstructed; the paper's figures 14 and 17 are lost)
-------------------------------------------------------------------------
Only the text survives: regions, contact and excluded windows in x, the Ø14 mm ball, PLA print and
"continuous, fairly smooth" (I) vs "rougher, with layered cross-sections" (II). The shapes below are
the simplest G1 profiles with exactly the curved regions that the text names (every other stretch is
straight, so no curvature appears where the paper reports none). ``docs/profiles.md`` gives the
reasoning in full.

``exp1`` (0–120 mm, smooth): flat 0–5 mm; convex arc 5–12 mm turning 0° → −25°
(R = 7/sin 25° ≈ 16.6 mm); ramp at −25° 12–65 mm; concave arc 65–85 mm turning −25° → +20°
(R = 20/(sin 25° + sin 20°) ≈ 26.2 mm ≥ 2·7 mm); ramp at +20° 85–120 mm. Lowest point ≈ −28.7 mm.
Contact 2.4 → 117.3 mm; trims (2.4, 3.0), (116.7, 117.3). The 25° crest/valley follows a 2-D study
of this paper; +20° is the low end of the plausible +20…+25° so the height span stays under 30 mm.

``exp2`` (0–165 mm, layer height 0.2 mm, a common FDM layer): ramp rising at +10° 0–125 mm; convex
crest 125–145 mm turning +10° → −10° (R = 10/sin 10° ≈ 57.6 mm); ramp at −10° 145–165 mm. Top
≈ +22.9 mm. Contact 12.6 → 160.4 mm; trims (12.6, 12.8), (160.0, 160.4). At 10° the 0.2 mm layers
give a riser every 1.13 mm on the ramps and wide terraces over the crest top.

Sampling: 0.5 mm
----------------
Built-in and generated CAD points are spaced 0.5 mm. The paper ties the point count to the feed
increment Δx = 0.012 mm per 10 ms cycle and fills the gaps with eq. (2); at 0.5 mm a chord spans
≈ 42 cycles, the chord sagitta on the tightest allowed arc (R = 14 mm) is h²/(8R) ≈ 2 µm (far below
the 0.2 mm layers and the contact deformation), φ changes by ≤ 2° per chord, and files stay small
(≤ 361 points).

Files
-----
CSV with header ``x_mm,z_mm`` (values written with 6 decimals, i.e. 1 nm) and a JSON sidecar with
the same stem holding the metadata (see :meth:`Profile.to_csv`). Sets under
``assets/profiles/<set>/`` with a ``manifest.json`` (name, seed, sha256, generator config);
``python -m surftrack_env.profiles --write-sets`` regenerates them, ``--verify`` checks them.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import hashlib
import itertools
import json
import logging
import math
import os
from bisect import bisect_right
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path
from typing import Any, Literal

import numpy as np

from .util import atomic_write_text

__all__ = [
    "BALL_RADIUS_MM",
    "HELDOUT_SEEDS",
    "VALIDATION_SEEDS",
    "GeneratorConfig",
    "Profile",
    "ProfileError",
    "ProfileGenerator",
    "Region",
    "SegmentBuilder",
    "builtin_names",
    "get_profile",
    "load_profile_set",
    "main",
]

logger = logging.getLogger(__name__)

#: Radius of the paper's Ø14 mm ball polishing head [mm].
BALL_RADIUS_MM = 7.0
#: CAD sample spacing of built-in and generated profiles [mm] (see the module docstring).
SAMPLE_SPACING_MM = 0.5
#: Seeds whose profiles form the committed held-out test set; never drawn for training.
HELDOUT_SEEDS = range(1_000_000, 1_000_024)
#: Seeds whose profiles form the committed validation set; never drawn for training.
VALIDATION_SEEDS = range(2_000_000, 2_000_012)

_SET_SEEDS: dict[str, range] = {"heldout": HELDOUT_SEEDS, "validation": VALIDATION_SEEDS}
_CSV_HEADER = "x_mm,z_mm"
_SIDECAR_FORMAT = "surftrack-profile/1"
_MANIFEST_FORMAT = "surftrack-profile-set/1"
_HASH_VERSION = "surftrack-profile-sha/1"
_DECIMALS = 6
_OFFSET_POINTS_PER_CHORD = 8
_REGION_KAPPA_MIN = 1.0 / 500.0  # |κ| [1/mm] above which a chord counts as curved (R < 0.5 m)
_REGION_MIN_LENGTH_MM = 1.0
_DEFAULT_TRIM_MM = 0.6
_DEFAULT_CONTACT_MARGIN_MM = 2.5


class ProfileError(ValueError):
    """A profile, profile file, profile set or generator configuration is invalid."""


# ---------------------------------------------------------------------------------------------
# small helpers
# ---------------------------------------------------------------------------------------------


def _q(v: float) -> float:
    """Round to the canonical 6-decimal grid through text (so files round-trip bit-exactly)."""
    return float(f"{v:.{_DECIMALS}f}") + 0.0


def _fmt(v: float) -> str:
    """Canonical fixed-precision text of a float (no '-0.000000')."""
    return f"{round(float(v), _DECIMALS) + 0.0:.{_DECIMALS}f}"


_atomic_write_text = atomic_write_text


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

    __slots__ = ("_s", "_sl", "_x", "_xl", "_y", "_yl", "extrapolate", "x", "y")

    def __init__(self, x: np.ndarray, y: np.ndarray, extrapolate: bool = False) -> None:
        self.x = np.asarray(x, dtype=np.float64)
        self.y = np.asarray(y, dtype=np.float64)
        self.extrapolate = extrapolate
        self._xl = self.x.tolist()
        self._yl = self.y.tolist()
        self._s = (np.diff(self.y) / np.diff(self.x)).tolist()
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
class Region:
    """A convex (crest, κ < 0) or concave (valley, κ > 0) stretch of a profile, x0 < x1 [mm]."""

    kind: Literal["convex", "concave"]
    x0_mm: float
    x1_mm: float

    def __post_init__(self) -> None:
        if self.kind not in ("convex", "concave"):
            raise ProfileError(f"region kind {self.kind!r} is not 'convex' or 'concave'")
        x0, x1 = float(self.x0_mm), float(self.x1_mm)
        if not (math.isfinite(x0) and math.isfinite(x1) and x0 < x1):
            raise ProfileError(
                f"region ({self.kind}, {self.x0_mm}, {self.x1_mm}) needs finite x0_mm < x1_mm"
            )
        object.__setattr__(self, "x0_mm", x0)
        object.__setattr__(self, "x1_mm", x1)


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
        return {
            "format": _SIDECAR_FORMAT,
            "name": self.name,
            "description": self.description,
            "contact_start_mm": self.contact_start_mm,
            "contact_end_mm": self.contact_end_mm,
            "trim_windows_mm": [[a, b] for a, b in self.trim_windows_mm],
            "regions": [{"kind": r.kind, "x0_mm": r.x0_mm, "x1_mm": r.x1_mm} for r in self.regions],
            "layer_height_mm": self.layer_height_mm,
            **({} if self.part_seed is None else {"part_seed": self.part_seed}),
            "sha256": self.sha256,
        }

    def to_csv(self, path: str | os.PathLike[str]) -> None:
        """Write the CAD points as CSV (header ``x_mm,z_mm``, 6 decimals) and a JSON sidecar.

        The sidecar has the same stem and suffix ``.json`` and holds the keys ``format``, ``name``,
        ``description``, ``contact_start_mm``, ``contact_end_mm``, ``trim_windows_mm`` (list of
        [x0, x1]), ``regions`` (list of {kind, x0_mm, x1_mm}), ``layer_height_mm`` and ``sha256``.
        Both files are written atomically.
        """
        path = Path(path)
        rows = "".join(
            f"{_fmt(a)},{_fmt(b)}\n" for a, b in zip(self._xl, self.z_mm.tolist(), strict=True)
        )
        _atomic_write_text(path, _CSV_HEADER + "\n" + rows)
        _atomic_write_text(path.with_suffix(".json"), json.dumps(self.metadata(), indent=2) + "\n")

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
        path = Path(path)
        x, z = _read_csv(path)
        side = path.with_suffix(".json")
        meta = _read_sidecar(side) if side.exists() else {}
        if not meta:
            logger.info("no sidecar %s: using default contact range, trims and regions", side)
        kw = _profile_kwargs_from_meta(meta, x, z, side)
        prof_name = name if name is not None else meta.get("name", path.stem)
        try:
            prof = cls(name=prof_name, x_mm=x, z_mm=z, **kw)
        except ProfileError as exc:
            raise ProfileError(f"{side}: {exc}") from None
        stored = meta.get("sha256")
        if stored is not None and stored != prof.sha256:
            logger.warning(
                "%s: sidecar sha256 %s does not match the content (%s); the CSV or sidecar "
                "was edited by hand",
                side,
                stored,
                prof.sha256,
            )
        return prof


# ---------------------------------------------------------------------------------------------
# CSV and sidecar parsing
# ---------------------------------------------------------------------------------------------


def _read_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise ProfileError(f"{path}: profile file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ProfileError(f"{path}: cannot read profile file ({exc})") from None
    lines = text.splitlines()
    header_no = next((i for i, ln in enumerate(lines) if ln.strip()), None)
    if header_no is None:
        raise ProfileError(
            f"{path}, line 1: file is empty; write a header line '{_CSV_HEADER}' followed by one "
            "'x,z' row per CAD point (mm)"
        )
    header = [c.strip() for c in lines[header_no].split(",")]
    if header != ["x_mm", "z_mm"]:
        first_is_numeric = True
        try:
            [float(c) for c in header]
        except ValueError:
            first_is_numeric = False
        hint = (
            "the header line is missing: insert it as the first line"
            if first_is_numeric
            else "use exactly two columns named x_mm and z_mm (mm, z up in {P})"
        )
        raise ProfileError(
            f"{path}, line {header_no + 1}: header is {lines[header_no].strip()!r}, expected "
            f"{_CSV_HEADER!r}; {hint}"
        )
    xs: list[float] = []
    zs: list[float] = []
    line_of: list[int] = []
    for i in range(header_no + 1, len(lines)):
        raw = lines[i].strip()
        if not raw or raw.startswith("#"):
            continue
        no = i + 1
        cells = [c.strip() for c in raw.split(",")]
        if len(cells) != 2:
            raise ProfileError(
                f"{path}, line {no}: expected 2 values 'x_mm,z_mm', found {len(cells)} "
                f"({raw!r}); remove extra columns or fill the missing one"
            )
        vals = []
        for col, cell in zip(("x_mm", "z_mm"), cells, strict=True):
            try:
                v = float(cell)
            except ValueError:
                raise ProfileError(
                    f"{path}, line {no}: {col} value {cell!r} is not a number; write a decimal "
                    "number in mm (e.g. 12.5)"
                ) from None
            if not math.isfinite(v):
                raise ProfileError(
                    f"{path}, line {no}: {col} value {cell!r} is not finite; replace NaN/inf "
                    "with a measured value or delete the row"
                )
            vals.append(v)
        if xs and vals[0] <= xs[-1]:
            what = "duplicates" if vals[0] == xs[-1] else "is smaller than"
            raise ProfileError(
                f"{path}, line {no}: x_mm = {cells[0]} {what} x_mm = {xs[-1]!r} on line "
                f"{line_of[-1]}; x must be strictly increasing: sort the rows by x and remove "
                "duplicate x values"
            )
        xs.append(vals[0])
        zs.append(vals[1])
        line_of.append(no)
    if len(xs) < 2:
        raise ProfileError(
            f"{path}, line {len(lines) if lines else 1}: found {len(xs)} data row(s), need at "
            "least 2 points 'x_mm,z_mm' after the header"
        )
    return np.array(xs), np.array(zs)


_SIDECAR_KEYS = (
    "format",
    "name",
    "description",
    "contact_start_mm",
    "contact_end_mm",
    "trim_windows_mm",
    "regions",
    "layer_height_mm",
    "part_seed",
    "sha256",
)


def _read_sidecar(path: Path) -> dict[str, Any]:
    try:
        meta = json.loads(path.read_text(encoding="utf-8-sig"))
    except json.JSONDecodeError as exc:
        raise ProfileError(
            f"{path}, line {exc.lineno}: sidecar is not valid JSON ({exc.msg}); fix the syntax "
            "or delete the sidecar to use defaults"
        ) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ProfileError(f"{path}: cannot read sidecar ({exc})") from None
    if not isinstance(meta, dict):
        raise ProfileError(f"{path}: sidecar must be a JSON object, got {type(meta).__name__}")
    for key in meta:
        if key not in _SIDECAR_KEYS:
            raise ProfileError(
                f"{path}: unknown sidecar key {key!r}; allowed keys: {', '.join(_SIDECAR_KEYS)}"
            )
    return meta


def _num(meta: dict[str, Any], key: str, path: Path) -> float:
    v = meta[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ProfileError(f"{path}: sidecar key {key!r} must be a finite number (mm), got {v!r}")
    return float(v)


def _profile_kwargs_from_meta(
    meta: dict[str, Any], x: np.ndarray, z: np.ndarray, path: Path
) -> dict[str, Any]:
    kw: dict[str, Any] = {}
    for key in ("name", "description", "format", "sha256"):
        if key in meta and not isinstance(meta[key], str):
            raise ProfileError(f"{path}: sidecar key {key!r} must be a string, got {meta[key]!r}")
    if "format" in meta and meta["format"] != _SIDECAR_FORMAT:
        raise ProfileError(
            f"{path}: sidecar key 'format' is {meta['format']!r}, expected {_SIDECAR_FORMAT!r}"
        )
    length = float(x[-1] - x[0])
    margin = min(_DEFAULT_CONTACT_MARGIN_MM, 0.05 * length)
    cs = _num(meta, "contact_start_mm", path) if "contact_start_mm" in meta else x[0] + margin
    ce = _num(meta, "contact_end_mm", path) if "contact_end_mm" in meta else x[-1] - margin
    if not (x[0] <= cs < ce <= x[-1]):
        if not x[0] <= cs <= x[-1]:
            key = "contact_start_mm"
        elif not x[0] <= ce <= x[-1]:
            key = "contact_end_mm"
        else:
            key = "contact_start_mm' and 'contact_end_mm"
        raise ProfileError(
            f"{path}: sidecar key {key!r}: need {x[0]} ≤ contact_start_mm < contact_end_mm ≤ "
            f"{x[-1]} (the CSV's x range), got {cs} and {ce}"
        )
    kw["contact_start_mm"], kw["contact_end_mm"] = float(cs), float(ce)
    if "trim_windows_mm" in meta:
        tw = meta["trim_windows_mm"]
        ok = isinstance(tw, list) and all(
            isinstance(w, list)
            and len(w) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in w)
            and all(math.isfinite(v) for v in w)
            and w[0] < w[1]
            for w in tw
        )
        if not ok:
            raise ProfileError(
                f"{path}: sidecar key 'trim_windows_mm' must be a list of [x0_mm, x1_mm] pairs "
                f"with x0 < x1, got {tw!r}"
            )
        kw["trim_windows_mm"] = tuple((float(a), float(b)) for a, b in tw)
    else:
        w = min(_DEFAULT_TRIM_MM, 0.25 * (ce - cs))
        kw["trim_windows_mm"] = ((cs, cs + w), (ce - w, ce))
    if "regions" in meta:
        regs = meta["regions"]
        if not isinstance(regs, list):
            raise ProfileError(f"{path}: sidecar key 'regions' must be a list, got {regs!r}")
        out = []
        for r in regs:
            if not (isinstance(r, dict) and set(r) == {"kind", "x0_mm", "x1_mm"}):
                raise ProfileError(
                    f"{path}: sidecar key 'regions': each entry must be an object with keys "
                    f"kind, x0_mm, x1_mm, got {r!r}"
                )
            try:
                out.append(Region(r["kind"], r["x0_mm"], r["x1_mm"]))
            except (ProfileError, TypeError) as exc:
                raise ProfileError(f"{path}: sidecar key 'regions': {exc}") from None
        kw["regions"] = tuple(out)
    else:
        kw["regions"] = _regions_from_curvature(x, z)
    if "layer_height_mm" in meta:
        lh = _num(meta, "layer_height_mm", path)
        if lh < 0:
            raise ProfileError(f"{path}: sidecar key 'layer_height_mm' must be ≥ 0, got {lh}")
        kw["layer_height_mm"] = lh
    if "part_seed" in meta:
        ps = meta["part_seed"]
        if isinstance(ps, bool) or not isinstance(ps, int) or not 0 <= ps < 2**63:
            raise ProfileError(
                f"{path}: sidecar key 'part_seed' must be an integer in [0, 2^63), got {ps!r}"
            )
        kw["part_seed"] = ps
    if "description" in meta:
        kw["description"] = meta["description"]
    return kw


def _regions_from_curvature(
    x: np.ndarray,
    z: np.ndarray,
    kappa_min: float = _REGION_KAPPA_MIN,
    min_length_mm: float = _REGION_MIN_LENGTH_MM,
) -> tuple[Region, ...]:
    """Label chords with |κ| > kappa_min by the sign of κ and merge runs into regions."""
    dx = np.diff(x)
    phi = np.arctan(np.diff(z) / dx)
    kappa = np.append(np.diff(phi) / dx[:-1] * np.cos(phi[:-1]), 0.0)
    sign = np.where(kappa > kappa_min, 1, np.where(kappa < -kappa_min, -1, 0))
    regions: list[Region] = []
    i = 0
    while i < sign.size:
        if sign[i] == 0:
            i += 1
            continue
        j = i
        while j + 1 < sign.size and sign[j + 1] == sign[i]:
            j += 1
        # chord k's κ describes the bend at node k+1, so the region spans nodes i..j+2
        x0, x1 = float(x[i]), float(x[min(j + 2, x.size - 1)])
        if x1 - x0 >= min_length_mm:
            kind = "concave" if sign[i] > 0 else "convex"
            if regions and regions[-1].kind == kind and x0 - regions[-1].x1_mm < min_length_mm:
                regions[-1] = Region(kind, regions[-1].x0_mm, x1)
            elif regions and x0 < regions[-1].x1_mm:
                regions.append(Region(kind, regions[-1].x1_mm, x1))
            else:
                regions.append(Region(kind, x0, x1))
        i = j + 1
    return tuple(regions)


# ---------------------------------------------------------------------------------------------
# segment builder (built-ins and generator)
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Seg:
    x0: float
    x1: float
    z0: float
    phi0: float
    phi1: float
    kappa: float  # 0 for lines; +1/R concave, −1/R convex

    def z(self, x: np.ndarray) -> np.ndarray:
        if self.kappa == 0.0:
            return self.z0 + math.tan(self.phi0) * (x - self.x0)
        k = self.kappa
        s = np.clip(math.sin(self.phi0) + k * (x - self.x0), -1.0, 1.0)
        return self.z0 - (np.sqrt(1.0 - s * s) - math.cos(self.phi0)) / k


class SegmentBuilder:
    """G1 (tangent-continuous) profile from straight lines and circular arcs, exact in x.

    Lengths are x extents [mm]; angles are slopes φ [rad] in {P}. The builder starts at
    (x0_mm, z0_mm) with slope ``phi0_rad`` and every segment starts with the slope the previous
    one ended with. ``flat`` needs the current slope to be 0; ``ramp`` continues the current slope.

    Example::

        b = SegmentBuilder()
        b.flat(5.0).convex_arc(math.radians(-25), dx_mm=7.0).ramp(53.0)
        prof = b.build("demo", contact_start_mm=2.0, contact_end_mm=60.0, ...)
    """

    def __init__(self, x0_mm: float = 0.0, z0_mm: float = 0.0, phi0_rad: float = 0.0) -> None:
        if abs(phi0_rad) >= math.pi / 2:
            raise ProfileError(f"phi0_rad must be in (−π/2, π/2), got {phi0_rad}")
        self.x_mm = float(x0_mm)
        self.z_mm = float(z0_mm)
        self.phi_rad = float(phi0_rad)
        self.segments: list[_Seg] = []
        self._x_start = self.x_mm

    # -- segments --------------------------------------------------------------------------------

    def _push(self, seg: _Seg) -> SegmentBuilder:
        self.segments.append(seg)
        self.x_mm = seg.x1
        self.z_mm = float(seg.z(np.array([seg.x1]))[0])
        self.phi_rad = seg.phi1
        return self

    def line(self, length_mm: float) -> SegmentBuilder:
        """Straight segment at the current slope over an x extent ``length_mm`` > 0."""
        if not length_mm > 0:
            raise ProfileError(f"line length_mm must be > 0, got {length_mm}")
        p = self.phi_rad
        if self.segments and self.segments[-1].kappa == 0.0:  # extend the previous straight
            last = self.segments.pop()
            return self._push(_Seg(last.x0, self.x_mm + length_mm, last.z0, p, p, 0.0))
        return self._push(_Seg(self.x_mm, self.x_mm + length_mm, self.z_mm, p, p, 0.0))

    def flat(self, length_mm: float) -> SegmentBuilder:
        """Level segment (current slope must be 0; precede it with an arc to 0 otherwise)."""
        if abs(self.phi_rad) > 1e-12:
            raise ProfileError(
                f"flat() needs slope 0 but the profile is at {math.degrees(self.phi_rad):.3f}°; "
                "add an arc to 0 first (G1 continuity)"
            )
        return self.line(length_mm)

    def ramp(self, length_mm: float) -> SegmentBuilder:
        """Straight segment continuing the current slope (alias of :meth:`line`)."""
        return self.line(length_mm)

    def arc(
        self, to_phi_rad: float, radius_mm: float | None = None, dx_mm: float | None = None
    ) -> SegmentBuilder:
        """Circular arc from the current slope to ``to_phi_rad``; give the radius or x extent.

        Convex (κ = −1/R) when the slope decreases, concave (κ = +1/R) when it increases. The x
        extent is R·|sin φ1 − sin φ0|.
        """
        p0, p1 = self.phi_rad, float(to_phi_rad)
        if abs(p1) >= math.pi / 2 or p1 == p0:
            raise ProfileError(f"arc needs to_phi_rad in (−π/2, π/2) and ≠ {p0}, got {p1}")
        ds = abs(math.sin(p1) - math.sin(p0))
        if (radius_mm is None) == (dx_mm is None):
            raise ProfileError("arc() takes exactly one of radius_mm or dx_mm")
        radius = float(radius_mm) if radius_mm is not None else float(dx_mm) / ds
        if not (math.isfinite(radius) and radius > 0):
            raise ProfileError(f"arc radius must be a finite positive number, got {radius}")
        dx = radius * ds if dx_mm is None else float(dx_mm)
        kappa = (1.0 if p1 > p0 else -1.0) / radius
        return self._push(_Seg(self.x_mm, self.x_mm + dx, self.z_mm, p0, p1, kappa))

    def convex_arc(
        self, to_phi_rad: float, radius_mm: float | None = None, dx_mm: float | None = None
    ) -> SegmentBuilder:
        """Convex arc (crest, slope decreasing) to ``to_phi_rad`` < current slope."""
        if not to_phi_rad < self.phi_rad:
            raise ProfileError(
                f"convex arc must turn the slope down: {to_phi_rad} ≥ current {self.phi_rad}"
            )
        return self.arc(to_phi_rad, radius_mm=radius_mm, dx_mm=dx_mm)

    def concave_arc(
        self, to_phi_rad: float, radius_mm: float | None = None, dx_mm: float | None = None
    ) -> SegmentBuilder:
        """Concave arc (valley, slope increasing) to ``to_phi_rad`` > current slope."""
        if not to_phi_rad > self.phi_rad:
            raise ProfileError(
                f"concave arc must turn the slope up: {to_phi_rad} ≤ current {self.phi_rad}"
            )
        return self.arc(to_phi_rad, radius_mm=radius_mm, dx_mm=dx_mm)

    # -- evaluation ------------------------------------------------------------------------------

    def evaluate(self, x_mm: np.ndarray) -> np.ndarray:
        """Exact CAD height [mm] of the built curve at x (within its x range)."""
        x = np.asarray(x_mm, dtype=np.float64)
        if not self.segments:
            raise ProfileError("no segments to evaluate")
        ends = np.array([s.x1 for s in self.segments])
        idx = np.minimum(np.searchsorted(ends, x, side="left"), len(self.segments) - 1)
        out = np.empty_like(x)
        for i, seg in enumerate(self.segments):
            sel = idx == i
            if sel.any():
                out[sel] = seg.z(x[sel])
        return out

    def regions(self) -> tuple[Region, ...]:
        """One region per arc, adjacent arcs of the same kind merged."""
        out: list[Region] = []
        for s in self.segments:
            if s.kappa == 0.0:
                continue
            kind = "concave" if s.kappa > 0 else "convex"
            if out and out[-1].kind == kind and abs(out[-1].x1_mm - s.x0) < 1e-9:
                out[-1] = Region(kind, out[-1].x0_mm, s.x1)
            else:
                out.append(Region(kind, s.x0, s.x1))
        return tuple(out)

    def describe(self) -> str:
        """Human-readable list of segments."""
        parts = []
        for s in self.segments:
            if s.kappa == 0.0:
                parts.append(f"line {s.x0:.1f}–{s.x1:.1f} mm @ {math.degrees(s.phi0):+.1f}°")
            else:
                kind = "concave" if s.kappa > 0 else "convex"
                parts.append(
                    f"{kind} R{1 / abs(s.kappa):.1f} {s.x0:.1f}–{s.x1:.1f} mm "
                    f"{math.degrees(s.phi0):+.1f}°→{math.degrees(s.phi1):+.1f}°"
                )
        return "; ".join(parts)

    def build(
        self,
        name: str,
        contact_start_mm: float,
        contact_end_mm: float,
        trim_windows_mm: Sequence[tuple[float, float]],
        layer_height_mm: float = 0.0,
        description: str = "",
        spacing_mm: float = SAMPLE_SPACING_MM,
    ) -> Profile:
        """Sample the curve every ``spacing_mm`` from its start (and at its end) into a Profile.

        Values are rounded to the 6-decimal file grid, so a CSV round trip is bit-exact.
        """
        if not self.segments:
            raise ProfileError("build() needs at least one segment")
        x0, x1 = self._x_start, self.x_mm
        n = math.floor((x1 - x0) / spacing_mm + 1e-9)
        xs = x0 + spacing_mm * np.arange(n + 1)
        if x1 - xs[-1] > 1e-9:
            xs = np.append(xs, x1)
        zs = self.evaluate(xs)
        xs = np.array([_q(v) for v in xs])
        zs = np.array([_q(v) for v in zs])
        return Profile(
            name=name,
            x_mm=xs,
            z_mm=zs,
            contact_start_mm=contact_start_mm,
            contact_end_mm=contact_end_mm,
            trim_windows_mm=tuple(tuple(w) for w in trim_windows_mm),
            regions=tuple(Region(r.kind, _q(r.x0_mm), _q(r.x1_mm)) for r in self.regions()),
            layer_height_mm=layer_height_mm,
            description=description,
        )


# ---------------------------------------------------------------------------------------------
# built-ins
# ---------------------------------------------------------------------------------------------


def _build_exp1() -> Profile:
    b = SegmentBuilder()
    b.flat(5.0)
    b.convex_arc(math.radians(-25.0), dx_mm=7.0)  # 5–12 mm, R ≈ 16.6 mm
    b.ramp(53.0)  # 12–65 mm at −25°
    b.concave_arc(math.radians(20.0), dx_mm=20.0)  # 65–85 mm, R ≈ 26.2 mm
    b.ramp(35.0)  # 85–120 mm at +20°
    prof = b.build(
        "exp1",
        contact_start_mm=2.4,
        contact_end_mm=117.3,
        trim_windows_mm=((2.4, 3.0), (116.7, 117.3)),
        layer_height_mm=0.0,
        description=(
            "Experiment I (continuous, fairly smooth surface), reconstructed from the text: "
            + b.describe()
        ),
    )
    return dataclasses.replace(prof, part_seed=0)  # the nominal part (surftrack_env/sim/part.py)


def _build_exp2() -> Profile:
    b = SegmentBuilder(phi0_rad=math.radians(10.0))
    b.ramp(125.0)  # 0–125 mm rising at +10°
    b.convex_arc(math.radians(-10.0), dx_mm=20.0)  # crest 125–145 mm, R ≈ 57.6 mm
    b.ramp(20.0)  # 145–165 mm at −10°
    prof = b.build(
        "exp2",
        contact_start_mm=12.6,
        contact_end_mm=160.4,
        trim_windows_mm=((12.6, 12.8), (160.0, 160.4)),
        layer_height_mm=0.2,
        description=(
            "Experiment II (rougher surface with 0.2 mm 3-D printing layer steps), reconstructed "
            "from the text: " + b.describe()
        ),
    )
    return dataclasses.replace(prof, part_seed=0)  # the nominal part (surftrack_env/sim/part.py)


_BUILTINS = {"exp1": _build_exp1, "exp2": _build_exp2}


def builtin_names() -> tuple[str, ...]:
    """Names of the built-in profiles: ("exp1", "exp2")."""
    return tuple(_BUILTINS)


@functools.cache
def _builtin(name: str) -> Profile:
    return _BUILTINS[name]()


def get_profile(spec: str) -> Profile:
    """A profile by spec: "exp1", "exp2", "heldout:<i>", "validation:<i>" or a CSV path.

    Built-ins and sets are cached; profiles are immutable, so sharing them is safe.

    Raises:
        ProfileError: for an unknown spec (listing the valid names) or a bad file/index.
    """
    s = str(spec).strip()
    if s in _BUILTINS:
        return _builtin(s)
    kind, sep, idx = s.partition(":")
    if sep and kind in _SET_SEEDS:
        profiles = _load_set_cached(kind)
        try:
            i = int(idx)
        except ValueError:
            i = None
        if i is None or not 0 <= i < len(profiles):
            raise ProfileError(
                f"profile spec {spec!r}: index must be an integer 0..{len(profiles) - 1}"
            )
        return profiles[i]
    p = Path(s)
    if p.suffix.lower() == ".csv" or p.exists():
        return Profile.from_csv(p)
    raise ProfileError(
        f"unknown profile {spec!r}; valid: {', '.join(builtin_names())}, "
        f"heldout:0..{len(HELDOUT_SEEDS) - 1}, validation:0..{len(VALIDATION_SEEDS) - 1}, "
        "or a path to a .csv file"
    )


# ---------------------------------------------------------------------------------------------
# generator
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GeneratorConfig:
    """Bounds of generated profiles (units in the names; angles in degrees for readability).

    The defaults keep a Ø14 mm ball in single-point contact and the part within a TX90 workspace
    with the tool vertical:

    Attributes:
        spacing_mm: CAD sample spacing [mm] (0.5, see the module docstring).
        length_mm: (min, max) x extent of a profile [mm]; 80–180 (robot x range ≈ 0.2–0.25 m).
        max_slope_deg: |φ| bound [deg] everywhere (30).
        max_abs_height_mm: |z − z(0)| bound [mm] (30).
        ball_radius_mm: tool ball radius [mm] the bounds are made for (7).
        convex_radius_mm: (min, max) radius of convex arcs [mm] (10–250), drawn log-uniformly.
        concave_radius_mm: (min, max) radius of concave arcs [mm] (14–250); min ≥ 2·ball radius
            keeps curvature·radius ≤ 0.5 < 1, so the ball touches at one point and the contact
            map is monotone.
        min_turn_deg: smallest slope change of one arc [deg] (5).
        max_arc_dx_mm: largest x extent of one arc [mm] (40).
        line_length_mm: (min, max) x extent of a flat/ramp between arcs [mm] (4–40).
        p_level: probability that an arc ends level (a flat follows) (0.25).
        p_arc_after_arc: probability that an arc directly follows an arc (S-curve, compound)
            (0.2).
        lead_in_extra_mm: (min, max) length [mm] by which the first straight extends past the
            approach window, and the last straight before the separation window (2–10).
        contact_start_margin_mm: (min, max) contact start after x = 0 [mm] (2.0–13.0; paper 2.4,
            12.6).
        contact_end_margin_mm: (min, max) contact end before the profile end [mm] (2.0–5.0).
        approach_window_mm: (min, max) length of the approach trim window [mm] (0.2–0.6).
        separation_window_mm: (min, max) length of the separation trim window [mm] (0.4–0.6).
        p_layered: probability that the physical part shows layer steps (0.5).
        layer_heights_mm: layer heights drawn from for layered parts [mm] (0.1–0.3, FDM).
    """

    spacing_mm: float = SAMPLE_SPACING_MM
    length_mm: tuple[float, float] = (80.0, 180.0)
    max_slope_deg: float = 30.0
    max_abs_height_mm: float = 30.0
    ball_radius_mm: float = BALL_RADIUS_MM
    convex_radius_mm: tuple[float, float] = (10.0, 250.0)
    concave_radius_mm: tuple[float, float] = (14.0, 250.0)
    min_turn_deg: float = 5.0
    max_arc_dx_mm: float = 40.0
    line_length_mm: tuple[float, float] = (4.0, 40.0)
    p_level: float = 0.25
    p_arc_after_arc: float = 0.2
    lead_in_extra_mm: tuple[float, float] = (2.0, 10.0)
    contact_start_margin_mm: tuple[float, float] = (2.0, 13.0)
    contact_end_margin_mm: tuple[float, float] = (2.0, 5.0)
    approach_window_mm: tuple[float, float] = (0.2, 0.6)
    separation_window_mm: tuple[float, float] = (0.4, 0.6)
    p_layered: float = 0.5
    layer_heights_mm: tuple[float, ...] = (0.1, 0.15, 0.2, 0.25, 0.3)

    def __post_init__(self) -> None:
        def rng_ok(name: str, lo_min: float = 0.0) -> None:
            v = getattr(self, name)
            if not (
                len(v) == 2 and all(math.isfinite(float(t)) for t in v) and lo_min <= v[0] <= v[1]
            ):
                raise ProfileError(f"GeneratorConfig.{name} must be (min, max) ≥ {lo_min}: {v!r}")

        for n in (
            "length_mm",
            "convex_radius_mm",
            "concave_radius_mm",
            "line_length_mm",
            "lead_in_extra_mm",
            "contact_start_margin_mm",
            "contact_end_margin_mm",
            "approach_window_mm",
            "separation_window_mm",
        ):
            rng_ok(n)
        if not 0 < self.spacing_mm <= 5.0:
            raise ProfileError(
                f"GeneratorConfig.spacing_mm must be in (0, 5], got {self.spacing_mm}"
            )
        if not 0 < self.max_slope_deg < 80:
            raise ProfileError(
                f"GeneratorConfig.max_slope_deg must be in (0, 80): {self.max_slope_deg}"
            )
        if not 0 < self.min_turn_deg < 2 * self.max_slope_deg:
            raise ProfileError("GeneratorConfig.min_turn_deg must be in (0, 2·max_slope_deg)")
        if self.convex_radius_mm[0] <= 0 or self.line_length_mm[0] <= 0:
            raise ProfileError("GeneratorConfig radii and line lengths must be > 0")
        if self.concave_radius_mm[0] <= self.ball_radius_mm:
            raise ProfileError(
                f"GeneratorConfig.concave_radius_mm min {self.concave_radius_mm[0]} must exceed "
                f"ball_radius_mm {self.ball_radius_mm} (curvature·radius < 1); use ≥ 2× radius"
            )
        if self.concave_radius_mm[0] < 2 * self.ball_radius_mm:
            logger.warning(
                "GeneratorConfig.concave_radius_mm min %.1f < 2·ball radius: contact map is "
                "steep in tight valleys",
                self.concave_radius_mm[0],
            )
        for n in ("p_level", "p_arc_after_arc", "p_layered"):
            if not 0.0 <= getattr(self, n) <= 1.0:
                raise ProfileError(f"GeneratorConfig.{n} must be a probability in [0, 1]")
        if self.p_layered > 0 and (
            not self.layer_heights_mm or any(not 0 < h < 5 for h in self.layer_heights_mm)
        ):
            raise ProfileError("GeneratorConfig.layer_heights_mm must be non-empty, each in (0, 5)")
        min_len = (
            self.contact_start_margin_mm[1]
            + self.approach_window_mm[1]
            + self.contact_end_margin_mm[1]
            + self.separation_window_mm[1]
            + 2 * self.lead_in_extra_mm[1]
        )
        if self.length_mm[0] < min_len:
            raise ProfileError(
                f"GeneratorConfig.length_mm min {self.length_mm[0]} is shorter than the lead-in "
                f"and tail it needs ({min_len:.1f} mm)"
            )

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dict (tuples as lists)."""
        return {
            k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GeneratorConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ProfileError."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ProfileError(f"unknown GeneratorConfig key(s) {sorted(unknown)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


class ProfileGenerator:
    """Seeded generator of realistic profiles: flats, ramps, convex and concave arcs, layers.

    ``generate(seed)`` is deterministic per seed and configuration (it only uses
    ``Generator.random()`` of NumPy's PCG64, whose stream NumPy keeps stable). Every profile starts
    at (0, 0) on a straight stretch that covers the approach window and ends on one that covers the
    separation window; arcs in between are labelled as regions.
    """

    def __init__(self, config: GeneratorConfig | None = None) -> None:
        self.config = config if config is not None else GeneratorConfig()
        self._reserved_sha: frozenset[str] | None = None

    # -- one profile -----------------------------------------------------------------------------

    def generate(self, seed: int, name: str | None = None) -> Profile:
        """The profile of ``seed`` (an int ≥ 0); ``name`` defaults to "gen:<seed>"."""
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ProfileError(f"seed must be a non-negative int, got {seed!r}")
        rng = np.random.default_rng(int(seed))
        for _ in range(500):
            prof = self._draw(rng, int(seed), name if name is not None else f"gen:{seed}")
            if prof is not None:
                return prof
        raise RuntimeError(f"ProfileGenerator: no valid profile for seed {seed} in 500 draws")

    def _draw(self, rng: np.random.Generator, seed: int, name: str) -> Profile | None:
        c = self.config
        u = rng.random

        def uni(lo_hi: tuple[float, float]) -> float:
            return lo_hi[0] + (lo_hi[1] - lo_hi[0]) * u()

        def loguni(lo_hi: tuple[float, float]) -> float:
            return math.exp(math.log(lo_hi[0]) + (math.log(lo_hi[1]) - math.log(lo_hi[0])) * u())

        sp = c.spacing_mm
        max_phi = math.radians(c.max_slope_deg)
        min_turn = math.radians(c.min_turn_deg)
        zmax = c.max_abs_height_mm
        length = sp * round(uni(c.length_mm) / sp)
        length = min(max(length, c.length_mm[0]), c.length_mm[1])
        cs = round(uni(c.contact_start_margin_mm), 1)
        w_app = round(uni(c.approach_window_mm), 1)
        ce = round(length - uni(c.contact_end_margin_mm), 1)
        w_sep = round(uni(c.separation_window_mm), 1)
        lead = cs + w_app + uni(c.lead_in_extra_mm)
        tail = (length - ce) + w_sep + uni(c.lead_in_extra_mm)
        phi0 = 0.0 if u() < 0.5 else (2 * u() - 1) * 0.7 * max_phi
        b = SegmentBuilder(phi0_rad=phi0)
        b.line(lead)
        arc_room_min = 1.0
        for _ in range(10_000):  # bounded: a config with no feasible turn finishes straight
            room = length - tail - b.x_mm
            if room < arc_room_min:
                break
            phi = b.phi_rad
            # target slope: level sometimes, else steer the height back towards 0
            if u() < c.p_level and abs(phi) >= min_turn:
                target = 0.0
            else:
                p_down = min(max(0.5 + b.z_mm / zmax, 0.05), 0.95)
                sign = -1.0 if u() < p_down else 1.0
                target = sign * max_phi * u()
                if abs(target - phi) < min_turn:
                    continue
            lo, hi = c.concave_radius_mm if target > phi else c.convex_radius_mm
            radius = loguni((lo, hi))
            ds = abs(math.sin(target) - math.sin(phi))
            dx = radius * ds
            cap = min(c.max_arc_dx_mm, room)
            if dx > cap:
                radius = cap / ds
                dx = cap
                if radius < lo:
                    if room < c.max_arc_dx_mm:
                        break  # no room left for this turn; finish straight
                    continue
            b.arc(target, radius_mm=radius)
            room = length - tail - b.x_mm
            if room <= 0 or u() < c.p_arc_after_arc:
                continue
            seg = uni(c.line_length_mm)
            t = math.tan(b.phi_rad)
            if t * b.z_mm > 0:  # heading away from 0: keep |z| ≲ 0.6·zmax
                seg = min(seg, max((0.6 * zmax - abs(b.z_mm)) / abs(t), 0.0))
            seg = min(seg, room)
            if seg > 1e-6:
                b.line(seg)
        b.line(length - b.x_mm)
        layer = 0.0
        if u() < c.p_layered:
            layer = c.layer_heights_mm[
                min(int(u() * len(c.layer_heights_mm)), len(c.layer_heights_mm) - 1)
            ]
        try:
            prof = b.build(
                name,
                contact_start_mm=cs,
                contact_end_mm=ce,
                trim_windows_mm=((cs, round(cs + w_app, 1)), (round(ce - w_sep, 1), ce)),
                layer_height_mm=layer,
                description=f"ProfileGenerator seed {seed}: {b.describe()}",
                spacing_mm=sp,
            )
        except ProfileError:
            return None
        return prof if self._within_bounds(prof) else None

    def _within_bounds(self, p: Profile) -> bool:
        c = self.config
        tol = 1e-6
        return bool(
            c.length_mm[0] - tol <= p.length_mm <= c.length_mm[1] + tol
            and np.max(np.abs(p.z_mm - p.z_mm[0])) <= c.max_abs_height_mm + tol
            and np.max(np.abs(p.phi_nodes_rad)) <= math.radians(c.max_slope_deg) + 1e-5
            and np.max(np.abs(p._kappa)) * c.ball_radius_mm < 1.0
        )

    # -- training draws --------------------------------------------------------------------------

    def reserved_sha256(self) -> frozenset[str]:
        """Checksums of the committed held-out and validation profiles (from their manifests)."""
        if self._reserved_sha is None:
            shas: set[str] = set()
            for set_name in _SET_SEEDS:
                try:
                    manifest = _read_manifest(_set_dir(set_name))
                except ProfileError as exc:
                    logger.warning("reserved set %s unavailable (%s)", set_name, exc)
                    continue
                shas.update(e["sha256"] for e in manifest["profiles"])
            self._reserved_sha = frozenset(shas)
        return self._reserved_sha

    def sample_training(self, rng: np.random.Generator) -> Profile:
        """A training profile from a seed drawn with ``rng``, named "train:<seed>".

        The seed is never in HELDOUT_SEEDS or VALIDATION_SEEDS, and a profile whose sha256 is in
        either committed set is never returned (it is redrawn).
        """
        reserved = self.reserved_sha256()
        for _ in range(1000):
            seed = int(rng.integers(0, 2**62))
            if seed in HELDOUT_SEEDS or seed in VALIDATION_SEEDS:
                continue
            prof = self.generate(seed, name=f"train:{seed}")
            if prof.sha256 in reserved:
                continue
            return prof
        raise RuntimeError("sample_training: 1000 draws hit reserved seeds/checksums")


# ---------------------------------------------------------------------------------------------
# committed sets
# ---------------------------------------------------------------------------------------------


def _set_dir(set_name: str) -> Path:
    return Path(str(files("assets").joinpath("profiles", set_name)))


def _read_manifest(folder: Path) -> dict[str, Any]:
    path = folder / "manifest.json"
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ProfileError(
            f"{path} not found; run 'python -m surftrack_env.profiles --write-sets'"
        ) from None
    except (OSError, json.JSONDecodeError) as exc:
        raise ProfileError(f"{path}: cannot read manifest ({exc})") from None
    if (
        not isinstance(manifest, dict)
        or manifest.get("format") != _MANIFEST_FORMAT
        or not isinstance(manifest.get("profiles"), list)
    ):
        raise ProfileError(f"{path}: not a {_MANIFEST_FORMAT} manifest")
    for e in manifest["profiles"]:
        if not (isinstance(e, dict) and {"name", "seed", "file", "sha256"} <= set(e)):
            raise ProfileError(f"{path}: entry {e!r} needs keys name, seed, file, sha256")
    return manifest


def load_profile_set(name: Literal["heldout", "validation"]) -> list[Profile]:
    """Load a committed profile set, verifying each profile's sha256 against the manifest.

    Raises:
        ProfileError: unknown set name, missing manifest/file, or a checksum mismatch.
    """
    return list(_load_set_cached(name))


@functools.cache
def _load_set_cached(name: str) -> tuple[Profile, ...]:
    if name not in _SET_SEEDS:
        raise ProfileError(f"unknown profile set {name!r}; valid: {', '.join(_SET_SEEDS)}")
    folder = _set_dir(name)
    manifest = _read_manifest(folder)
    out = []
    for e in manifest["profiles"]:
        prof = Profile.from_csv(folder / e["file"], name=e["name"])
        if prof.sha256 != e["sha256"]:
            raise ProfileError(
                f"{folder / e['file']}: sha256 {prof.sha256} does not match the manifest "
                f"({e['sha256']}); the file was modified — restore it from git or rerun "
                "'python -m surftrack_env.profiles --write-sets'"
            )
        out.append(prof)
    return tuple(out)


def write_sets(root: Path | None = None, config: GeneratorConfig | None = None) -> list[Path]:
    """Generate and write the held-out and validation sets (CSV + sidecar + manifest.json).

    Returns the manifest paths. Each file is written atomically; the manifest last.
    """
    gen = ProfileGenerator(config)
    written = []
    for set_name, seeds in _SET_SEEDS.items():
        folder = (root / set_name) if root is not None else _set_dir(set_name)
        entries = []
        for i, seed in enumerate(seeds):
            pname = f"{set_name}_{i:02d}"
            # each profile of a set is one fixed printed part: its part seed is the set seed
            prof = dataclasses.replace(gen.generate(seed, name=pname), part_seed=seed)
            prof.to_csv(folder / f"{pname}.csv")
            entries.append(
                {
                    "name": pname,
                    "seed": seed,
                    "part_seed": prof.part_seed,
                    "file": f"{pname}.csv",
                    "sha256": prof.sha256,
                    "layer_height_mm": prof.layer_height_mm,
                    "length_mm": prof.length_mm,
                }
            )
        manifest = {
            "format": _MANIFEST_FORMAT,
            "set": set_name,
            "seeds": [seeds.start, seeds.stop],
            "generator_config": gen.config.to_dict(),
            "sha256_note": "Profile.sha256: 6-decimal text of x, z, contact, trims, layer height",
            "profiles": entries,
        }
        mpath = folder / "manifest.json"
        _atomic_write_text(mpath, json.dumps(manifest, indent=2) + "\n")
        written.append(mpath)
        logger.info("wrote %d profiles to %s", len(entries), folder)
    _load_set_cached.cache_clear()
    return written


def main(argv: Iterable[str] | None = None) -> int:
    """CLI: ``python -m surftrack_env.profiles --write-sets | --verify | --show SPEC``."""
    ap = argparse.ArgumentParser(
        prog="python -m surftrack_env.profiles", description=__doc__.split("\n")[0]
    )
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--write-sets", action="store_true", help="regenerate the committed sets")
    g.add_argument("--verify", action="store_true", help="check the committed sets' checksums")
    g.add_argument("--show", metavar="SPEC", help="print a summary of a profile")
    args = ap.parse_args(list(argv) if argv is not None else None)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if args.write_sets:
        for p in write_sets():
            logger.info("manifest %s", p)
        return 0
    if args.verify:
        for set_name in _SET_SEEDS:
            profs = load_profile_set(set_name)
            n_layer = sum(p.layer_height_mm > 0 for p in profs)
            logger.info("%s: %d profiles OK (%d layered)", set_name, len(profs), n_layer)
        return 0
    p = get_profile(args.show)
    info = {
        "repr": repr(p),
        "sha256": p.sha256,
        "z_range_mm": [float(p.z_mm.min()), float(p.z_mm.max())],
        "phi_range_deg": [
            float(np.degrees(p.phi_nodes_rad).min()),
            float(np.degrees(p.phi_nodes_rad).max()),
        ],
        "regions": [dataclasses.astuple(r) for r in p.regions],
        "trim_windows_mm": p.trim_windows_mm,
        "description": p.description,
    }
    print(json.dumps(info, indent=2))  # CLI output
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
