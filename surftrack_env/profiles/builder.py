"""Profiles from segments: :class:`SegmentBuilder` (G1 lines and circular arcs, exact in x) and the
built-in profiles ``exp1`` and ``exp2`` reconstructed from the paper (mm, rad).
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..paper import PAPER_EXPERIMENTS
from .base import ProfileError, Region, _q
from .geometry import SAMPLE_SPACING_MM, Profile

logger = logging.getLogger(__name__)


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


def _paper_profile(
    b: SegmentBuilder, name: str, experiment: str, layer_height_mm: float
) -> Profile:
    """The profile of the paper's experiment `name` from its segments `b`, with the contact
    range and the excluded data the paper gives (:data:`surftrack_env.paper.PAPER_EXPERIMENTS`),
    on the nominal part (part seed 0, surftrack_env/sim/part.py).

    Args:
        experiment: what the paper calls it, for the description.
        layer_height_mm: as :meth:`SegmentBuilder.build` (not the paper's: an assumption).
    """
    paper = PAPER_EXPERIMENTS[name]
    prof = b.build(
        name,
        contact_start_mm=paper.contact_mm[0],
        contact_end_mm=paper.contact_mm[1],
        trim_windows_mm=paper.trim_windows_mm,
        layer_height_mm=layer_height_mm,
        description=f"{experiment}, reconstructed from the text: {b.describe()}",
    )
    return dataclasses.replace(prof, part_seed=0)


def _build_exp1() -> Profile:
    b = SegmentBuilder()
    b.flat(5.0)
    b.convex_arc(math.radians(-25.0), dx_mm=7.0)  # 5–12 mm, R ≈ 16.6 mm
    b.ramp(53.0)  # 12–65 mm at −25°
    b.concave_arc(math.radians(20.0), dx_mm=20.0)  # 65–85 mm, R ≈ 26.2 mm
    b.ramp(35.0)  # 85–120 mm at +20°
    return _paper_profile(b, "exp1", "Experiment I (continuous, fairly smooth surface)", 0.0)


def _build_exp2() -> Profile:
    b = SegmentBuilder(phi0_rad=math.radians(10.0))
    b.ramp(125.0)  # 0–125 mm rising at +10°
    b.convex_arc(math.radians(-10.0), dx_mm=20.0)  # crest 125–145 mm, R ≈ 57.6 mm
    b.ramp(20.0)  # 145–165 mm at −10°
    # the paper says only "layered sections": 0.2 mm is a common FDM layer (assumed; docs/physics.md)
    return _paper_profile(
        b, "exp2", "Experiment II (rougher surface with 0.2 mm 3-D printing layer steps)", 0.2
    )


_BUILTINS = {"exp1": _build_exp1, "exp2": _build_exp2}


def builtin_names() -> tuple[str, ...]:
    """Names of the built-in profiles: ("exp1", "exp2")."""
    return tuple(_BUILTINS)


@functools.cache
def _builtin(name: str) -> Profile:
    return _BUILTINS[name]()
