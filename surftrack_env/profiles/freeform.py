"""Free-form profile families of the generator: splines, curvature blends and waves (mm, rad).

The generator's first family, ``"segments"`` (G1 lines and circular arcs, the family of the
committed held-out and validation sets), lives in :mod:`.generator`. The families here are drawn
as a slope function φ(x) on a fine grid (0.01 mm) that is straight over the approach and lift-off
windows, integrated to the height z(x) = z(0) + ∫ tan φ dx and sampled every ``spacing_mm``:

- ``"spline"``: φ(x) is a clamped cubic spline through random slopes at knots 8–30 mm apart (the
  height steered back towards 0 as the segments family does). Curvature is continuous (G2), so
  the loop sees no curvature steps — unlike lines and arcs.
- ``"blend"``: the curvature dφ/dx is a chain of trapezoidal bumps with clothoid (linear) ramps,
  consecutive bumps overlapping with probability ½ — a convex bend blending into a concave one
  (S-curves) or into a tighter one (compound curves), as a road or a CAD fillet chain does.
- ``"wave"``: φ(x) is a ramp plus one or two sinusoids (wavelength 12–60 mm) under a raised-cosine
  envelope: a periodic surface. **Held out**: training never draws it
  (:data:`HELDOUT_FAMILIES`), so a tuner's gain on it is a gain on a shape it has never seen.

Every family keeps the limits of :class:`~.generator_config.GeneratorConfig`: |φ| ≤ ``max_slope_deg``,
|z − z(0)| ≤ ``max_abs_height_mm``, concave curvature ≤ 1/``concave_radius_mm[0]`` (so κ·r ≤ ½
for the 7 mm ball: single-point contact, monotone contact map) and convex curvature ≥
−1/``convex_radius_mm[0]``, on the sampled CAD's eq. (1) curvature. A draw that violates them
after its deviation from the lead-in slope has been scaled down (at most to 25 %, to keep the
family's character) is rejected and redrawn. Regions are the runs of one curvature sign
(|κ| > 1/500 mm⁻¹, ≥ 1 mm: the rule of a CSV without sidecar).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .base import ProfileError, _q
from .generator_config import GeneratorConfig
from .geometry import Profile
from .io import _regions_from_curvature

__all__ = [
    "FAMILIES",
    "FREEFORM_FAMILIES",
    "HELDOUT_FAMILIES",
    "TRAINING_FAMILIES",
    "check_families",
]

#: Every family the generator knows (index = its stream tag, see :func:`family_rng`).
FAMILIES: tuple[str, ...] = ("segments", "spline", "blend", "wave")
#: Families drawn by this module (the rest: :mod:`.generator`).
FREEFORM_FAMILIES: tuple[str, ...] = ("spline", "blend", "wave")
#: Families training may draw.
TRAINING_FAMILIES: tuple[str, ...] = ("segments", "spline", "blend")
#: Families reserved for evaluation: never drawn for training.
HELDOUT_FAMILIES: tuple[str, ...] = ("wave",)

_FINE_MM = 0.01  # integration grid of φ(x) [mm]
_MIN_SCALE = 0.25  # smallest accepted scaling of a draw's slope deviation
_MARGIN = 0.95  # fraction of a curvature/slope limit a draw may use


def check_families(
    families: tuple[str, ...] | list[str], purpose: str = "training"
) -> tuple[str, ...]:
    """Validate a family list; for ``purpose="training"`` refuse the held-out families.

    Raises:
        ProfileError: an empty list, an unknown family (listing the valid ones) or, for training,
            a held-out family.
    """
    fams = tuple(str(f).strip() for f in families)
    if not fams:
        raise ProfileError(f"need at least one profile family; valid: {', '.join(FAMILIES)}")
    for f in fams:
        if f not in FAMILIES:
            raise ProfileError(f"unknown profile family {f!r}; valid: {', '.join(FAMILIES)}")
        if purpose == "training" and f in HELDOUT_FAMILIES:
            raise ProfileError(
                f"profile family {f!r} is held out (HELDOUT_FAMILIES): training never draws it; "
                f"training families: {', '.join(TRAINING_FAMILIES)}"
            )
    if len(set(fams)) != len(fams):
        raise ProfileError(f"profile families listed twice: {fams}")
    return fams


def family_rng(seed: int, family: str) -> np.random.Generator:
    """The random stream of ``family`` for ``seed`` (the segments family: ``default_rng(seed)``,
    as it always was; the others: a stream tagged with the family's index)."""
    if family == "segments":
        return np.random.default_rng(int(seed))
    return np.random.default_rng([int(seed), FAMILIES.index(family)])


# ---------------------------------------------------------------------------------------------
# the frame every family shares: length, contact range, trim windows, straight lead-in and tail
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Frame:
    """Length and windows of one draw [mm]: contact from ``cs`` to ``ce``, approach window
    ``w_app`` after ``cs``, separation window ``w_sep`` before ``ce``; straight over ``[0, lead]``
    and ``[length − tail, length]``."""

    length: float
    cs: float
    w_app: float
    ce: float
    w_sep: float
    lead: float
    tail: float

    def trims(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """The approach and separation trim windows [mm]."""
        return (
            (self.cs, round(self.cs + self.w_app, 1)),
            (round(self.ce - self.w_sep, 1), self.ce),
        )


def draw_frame(c: GeneratorConfig, u: Callable[[], float]) -> Frame:
    """The frame of a draw from uniform numbers ``u()`` (7 calls, in the order the segments
    family has always used them: its profiles do not change)."""

    def uni(lo_hi: tuple[float, float]) -> float:
        return lo_hi[0] + (lo_hi[1] - lo_hi[0]) * u()

    sp = c.spacing_mm
    length = sp * round(uni(c.length_mm) / sp)
    length = min(max(length, c.length_mm[0]), c.length_mm[1])
    cs = round(uni(c.contact_start_margin_mm), 1)
    w_app = round(uni(c.approach_window_mm), 1)
    ce = round(length - uni(c.contact_end_margin_mm), 1)
    w_sep = round(uni(c.separation_window_mm), 1)
    lead = cs + w_app + uni(c.lead_in_extra_mm)
    tail = (length - ce) + w_sep + uni(c.lead_in_extra_mm)
    return Frame(length, cs, w_app, ce, w_sep, lead, tail)


def draw_layer(c: GeneratorConfig, u: Callable[[], float]) -> float:
    """Layer height of the printed part [mm] (0 = smooth), the last draws of every family."""
    if u() < c.p_layered:
        hs = c.layer_heights_mm
        return hs[min(int(u() * len(hs)), len(hs) - 1)]
    return 0.0


# ---------------------------------------------------------------------------------------------
# the families: slope deviation d(x) from the lead-in slope on the fine grid
# ---------------------------------------------------------------------------------------------


def _steer(c: GeneratorConfig, u: Callable[[], float], z_mm: float, max_phi: float) -> float:
    """A target slope [rad] that steers the height back towards 0 (the segments family's rule)."""
    p_down = min(max(0.5 + z_mm / c.max_abs_height_mm, 0.05), 0.95)
    sign = -1.0 if u() < p_down else 1.0
    return sign * max_phi * u()


def _spline(c: GeneratorConfig, u: Callable[[], float], f: Frame, x: np.ndarray, phi0: float):
    from scipy.interpolate import CubicSpline

    max_phi = 0.9 * math.radians(c.max_slope_deg)
    x1 = f.length - f.tail
    knots = [f.lead]
    while x1 - knots[-1] > 8.0:
        knots.append(min(knots[-1] + 8.0 + 22.0 * u(), x1))
    if knots[-1] < x1:
        knots[-1] = x1  # absorb a last gap shorter than 8 mm
    if len(knots) < 2:
        return None
    phis = [phi0]
    z = 0.0
    for a, b in itertools.pairwise(knots):
        nxt = _steer(c, u, z, max_phi)
        z += math.tan(0.5 * (phis[-1] + nxt)) * (b - a)
        phis.append(nxt)
    spline = CubicSpline(knots, phis, bc_type="clamped")  # dφ/dx = 0 at both ends: κ continuous
    d = np.zeros_like(x)
    mid = (x > f.lead) & (x < x1)
    d[mid] = spline(x[mid]) - phi0
    d[x >= x1] = phis[-1] - phi0
    return d


def _blend(c: GeneratorConfig, u: Callable[[], float], f: Frame, x: np.ndarray, phi0: float):
    max_phi = 0.9 * math.radians(c.max_slope_deg)
    k_cc = _MARGIN / c.concave_radius_mm[0]
    k_cv = _MARGIN / c.convex_radius_mm[0]
    x1 = f.length - f.tail
    k = np.zeros_like(x)  # dφ/dx [rad/mm]
    start, phi, z = f.lead, phi0, 0.0
    while x1 - start > 4.0:
        target = _steer(c, u, z, max_phi)
        turn = target - phi
        ramp = 2.0 + 10.0 * u()
        plateau = 20.0 * u()
        span = 2.0 * ramp + plateau
        if start + span > x1:  # shrink the bump into the room left
            s = (x1 - start) / span
            ramp, plateau, span = ramp * s, plateau * s, x1 - start
        amp = turn / (ramp + plateau)  # the trapezoid's area is amp·(ramp + plateau)
        lim = k_cc if amp > 0 else k_cv
        if abs(amp) > lim:
            amp = math.copysign(lim, amp)
        t = x - start
        shape = np.clip(np.minimum(t, span - t) / max(ramp, 1e-9), 0.0, 1.0)
        k += amp * shape
        phi += amp * (ramp + plateau)
        z += math.tan(phi) * span
        # the next bump overlaps this one's fall (a blend) or follows after a straight stretch
        start += span - ramp * u() if u() < 0.5 else span + 15.0 * u()
    k = np.clip(k, -k_cv, k_cc)
    d = np.concatenate(([0.0], np.cumsum(0.5 * (k[1:] + k[:-1]) * np.diff(x))))
    return d


def _wave(c: GeneratorConfig, u: Callable[[], float], f: Frame, x: np.ndarray, phi0: float):
    x1 = f.length - f.tail
    span = x1 - f.lead
    if span < 15.0:
        return None
    n = 1 if u() < 0.5 else 2
    d = np.zeros_like(x)
    for i in range(n):
        lam = math.exp(math.log(12.0) + (math.log(60.0) - math.log(12.0)) * u())
        amp = math.radians(c.max_slope_deg) * (0.3 + 0.7 * u()) / n
        psi = 2.0 * math.pi * u()
        d += amp * np.sin(2.0 * math.pi * (x - f.lead) / lam + psi) * (1.0 if i == 0 else 0.5)
    # raised-cosine envelope over 10 mm at each end (then straight, dφ/dx continuous)
    ramp = min(10.0, 0.25 * span)
    t = np.clip(np.minimum(x - f.lead, x1 - x) / ramp, 0.0, 1.0)
    env = 0.5 - 0.5 * np.cos(math.pi * t)
    return d * env


_DEVIATION = {"spline": _spline, "blend": _blend, "wave": _wave}


def draw_freeform(
    c: GeneratorConfig, rng: np.random.Generator, family: str, seed: int, name: str
) -> Profile | None:
    """One draw of a free-form family (None when it violates a limit: the caller redraws)."""
    if family not in _DEVIATION:
        raise ProfileError(f"not a free-form family: {family!r}; valid: {FREEFORM_FAMILIES}")
    u = rng.random
    f = draw_frame(c, u)
    max_phi = math.radians(c.max_slope_deg)
    phi0 = 0.0 if u() < 0.5 else (2 * u() - 1) * (0.35 if family == "wave" else 0.7) * max_phi
    x = np.arange(0.0, f.length + 0.5 * _FINE_MM, _FINE_MM)
    d = _DEVIATION[family](c, u, f, x, phi0)
    layer = draw_layer(c, u)
    if d is None:
        return None
    sp = c.spacing_mm
    n = math.floor(f.length / sp + 1e-9)
    xs = sp * np.arange(n + 1)
    if f.length - xs[-1] > 1e-9:
        xs = np.append(xs, f.length)
    pick = np.clip(np.rint(xs / _FINE_MM).astype(np.int64), 0, x.size - 1)
    scale = 1.0
    while scale >= _MIN_SCALE:
        phi = phi0 + scale * d
        z = np.concatenate(([0.0], np.cumsum(np.tan(0.5 * (phi[1:] + phi[:-1])) * _FINE_MM)))
        zs = np.array([_q(v) for v in z[pick]])
        xq = np.array([_q(v) for v in xs])
        over = _excess(c, xq, zs)
        if over <= 1.0:
            try:
                return Profile(
                    name=name,
                    x_mm=xq,
                    z_mm=zs,
                    contact_start_mm=f.cs,
                    contact_end_mm=f.ce,
                    trim_windows_mm=f.trims(),
                    regions=_regions_from_curvature(xq, zs),
                    layer_height_mm=layer,
                    description=(
                        f"ProfileGenerator seed {seed}, family {family}: slope deviation × "
                        f"{scale:.2f}, lead-in {math.degrees(phi0):+.1f}°"
                    ),
                )
            except ProfileError:
                return None
        scale *= min(0.9, 0.98 / over)
    return None


def _excess(c: GeneratorConfig, x: np.ndarray, z: np.ndarray) -> float:
    """How far the sampled CAD exceeds its limits (≤ 1: within them; else the worst ratio)."""
    dx = np.diff(x)
    phi = np.arctan(np.diff(z) / dx)
    kappa = np.diff(phi) / dx[:-1] * np.cos(phi[:-1])  # eq. (1)'s chord curvature
    ratios = [
        float(np.max(np.abs(phi))) / math.radians(c.max_slope_deg),
        float(np.max(np.abs(z - z[0]))) / c.max_abs_height_mm,
        float(max(kappa.max(), 0.0)) * c.concave_radius_mm[0],
        float(max(-kappa.min(), 0.0)) * c.convex_radius_mm[0],
    ]
    return max(ratios)
