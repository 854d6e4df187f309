"""The as-printed part: what the robot really touches, built from the CAD profile and a part seed.

The controller, the observation, schedules and policies see only the CAD profile — as on the real
cell. The simulated ball touches the *as-printed* surface built here (values and sources in
docs/physics.md, "The as-printed cell"):

1. **Layer staircase** — the profile's own ``layer_height_mm`` (exp2: 0.2 mm; generated parts
   0–0.3 mm): flat treads on the layer grid and vertical risers (``Profile.physical_polyline``).
   A profile with layer height 0 is taken as printed on its side, so the tracked face is a
   perimeter wall whose layer lines run along the path (assumption: the paper calls exp. I "fairly
   smooth" yet "rough", and shows no layer steps).
   Real staircases are 1.3–10× rougher than the ideal one (as_printed_part.md, medium trust): each
   layer's tread sits off its nominal height (extrusion and z-axis variation, "z-banding"); modelled
   as a per-layer height offset, uniform within ±(f − 1)·h/2 for a roughness factor f drawn from
   1.3–2 (the sourced range's lower part; a well-tuned printer, an assumption).
2. **Form error** — shrinkage (scale about the part's middle, 0.1–0.5 %) and a bow (half sine over
   the part's length, 0.05–0.3 mm; no source, estimate).
3. **Waviness** — a random surface with a 1/f² spectrum over wavelengths 2–50 mm, 10–30 µm RMS
   (desk estimate from FDM texture data; assumption with a range).
4. **Extrusion-line texture** — on a flat-printed (layered) part the top-face raster: lines of
   width 0.45 mm at the slicer's default ±45° cross the path every 0.45/sin 45° ≈ 0.64 mm,
   Ra 8.5–9.8 µm at 45° (Int. J. Polym. Sci. 2023); on a wall-printed part the along-line
   roughness, Ra 1.5–4.3 µm, as a random texture over 0.1–2 mm.
5. **Registration** — the part in the robot frame: offset along x and z and a tilt about y
   (fixturing without probing plus the arm's absolute accuracy: TX60 0.31 mm / 0.22°, no source for
   fixturing: estimate ±0.2–0.5 mm, ±0.1–0.3°).
6. **Friction variation** — the local friction coefficient varies along the part (texture, debris,
   polishing wear) as a smooth random field, relative std 0–10 % (desk estimate; assumption).

The contact patch averages what lies beneath it: a Hertz contact of the steel ball on PLA
(E 3.5 GPa, ν 0.36; steel 210 GPa, ν 0.3) has a radius a = (3FR/4E*)^⅓ ≈ 0.27 mm at 15 N
(0.20 mm at 6 N), and the texture is averaged over the patch width 2a before the ball's envelope is
taken (asperities under a 70–100 MPa contact pressure, near PLA's yield, flatten).

The ball (R = 7 mm) bridges features shorter than ≈ √(8 R h): it rides the **envelope** of the
surface, the locus of the ball centre rolled over it, E(x_c) = max_i z_i + √(R² − (x_i − x_c)²).
:class:`BallEnvelope` computes it on a uniform grid (exact at the staircase's corners) and answers
the contact query of the cell in O(1).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

import numpy as np

from ..common.limits import COUNT, Interval
from ..kernels import contact as _kc
from ..profiles import Profile
from .contact import ContactFeature

__all__ = ["AsPrintedPart", "BallEnvelope", "PartConfig", "PartConfigError", "PartSpec"]


class PartConfigError(ValueError):
    """A part parameter is out of its allowed range."""


@dataclass(frozen=True)
class PartConfig:
    """Ranges of the as-printed mechanisms; a part seed draws one :class:`PartSpec` from them.

    Each field is a (low, high) pair; a part's value is drawn uniformly (signed quantities: the
    magnitude uniformly and the sign at random). Units in the names.
    """

    shrink_frac: tuple[float, float] = (0.001, 0.005)
    bow_mm: tuple[float, float] = (0.05, 0.3)
    waviness_rms_mm: tuple[float, float] = (0.010, 0.030)
    texture_ra_layered_mm: tuple[float, float] = (0.0085, 0.0098)
    texture_ra_wall_mm: tuple[float, float] = (0.0015, 0.0043)
    offset_x_mm: tuple[float, float] = (0.0, 0.5)
    offset_z_mm: tuple[float, float] = (0.0, 0.2)
    tilt_deg: tuple[float, float] = (0.0, 0.2)
    friction_variation: tuple[float, float] = (0.0, 0.10)
    layer_roughness_factor: tuple[float, float] = (1.3, 2.0)

    def __post_init__(self) -> None:
        limits = {
            "shrink_frac": 0.05,
            "bow_mm": 5.0,
            "waviness_rms_mm": 0.5,
            "texture_ra_layered_mm": 0.2,
            "texture_ra_wall_mm": 0.2,
            "offset_x_mm": 5.0,
            "offset_z_mm": 2.0,
            "tilt_deg": 3.0,
            "friction_variation": 0.5,
            "layer_roughness_factor": 10.0,
        }
        for f in fields(self):
            v = getattr(self, f.name)
            try:
                lo, hi = (float(x) for x in v)
            except (TypeError, ValueError):
                raise PartConfigError(f"{f.name} must be a (low, high) pair, got {v!r}") from None
            floor = 1.0 if f.name == "layer_roughness_factor" else 0.0
            if not (
                math.isfinite(lo) and math.isfinite(hi) and floor <= lo <= hi <= limits[f.name]
            ):
                raise PartConfigError(
                    f"{f.name} must satisfy {floor:g} <= low <= high <= {limits[f.name]}, got {v!r}"
                )

    @classmethod
    def ideal(cls) -> PartConfig:
        """Every mechanism off: the part is its CAD plus the profile's (ideal) layer steps."""
        z = (0.0, 0.0)
        kw = {f.name: z for f in fields(cls)}
        kw["layer_roughness_factor"] = (1.0, 1.0)
        return cls(**kw)

    def with_roughness(self, scale: float) -> PartConfig:
        """The surface's roughness — waviness and line texture, not the form error, the
        registration or the layer steps — × `scale` (the identification's unknown; the
        datasheet-free ranges of as_printed_part.md are its 1)."""
        scale = Interval(0.0, 10.0).check("roughness scale", scale, PartConfigError)
        names = ("waviness_rms_mm", "texture_ra_layered_mm", "texture_ra_wall_mm")
        return replace(self, **{n: tuple(scale * x for x in getattr(self, n)) for n in names})

    def scaled(self, factor: float) -> PartConfig:
        """Every mechanism's magnitude × `factor` (for sensitivity studies; the layer roughness
        factor's excess over 1 is scaled)."""
        kw = {f.name: tuple(factor * x for x in getattr(self, f.name)) for f in fields(self)}
        kw["layer_roughness_factor"] = tuple(
            1.0 + factor * (x - 1.0) for x in self.layer_roughness_factor
        )
        return replace(self, **kw)


@dataclass(frozen=True)
class PartSpec:
    """One printed part's mechanism values (drawn from a :class:`PartConfig` by a part seed)."""

    seed: int
    shrink_frac: float
    bow_mm: float
    waviness_rms_mm: float
    texture_ra_mm: float
    offset_x_mm: float
    offset_z_mm: float
    tilt_rad: float
    friction_variation: float
    layer_roughness_factor: float

    @classmethod
    def draw(cls, config: PartConfig, seed: int, layered: bool) -> PartSpec:
        """The part of seed `seed` (deterministic); `layered`: printed flat with layer steps.

        Seed 0 is the **nominal part**: every mechanism at the middle of its range (signed ones
        positive), texture and waviness phases from seed 0. The paper's two parts are modelled as
        nominal parts: one part each, nothing known about where in the ranges they fell.
        """
        seed = COUNT.check("part seed", seed, PartConfigError)
        rng = np.random.default_rng([seed, 0x5A27])
        nominal = seed == 0

        def mag(r: tuple[float, float]) -> float:
            return 0.5 * (r[0] + r[1]) if nominal else float(rng.uniform(*r))

        def signed(r: tuple[float, float]) -> float:
            v = mag(r)
            return v if nominal or rng.random() < 0.5 else -v

        ra = config.texture_ra_layered_mm if layered else config.texture_ra_wall_mm
        return cls(
            seed=seed,
            shrink_frac=mag(config.shrink_frac),
            bow_mm=signed(config.bow_mm),
            waviness_rms_mm=mag(config.waviness_rms_mm),
            texture_ra_mm=mag(ra),
            offset_x_mm=signed(config.offset_x_mm),
            offset_z_mm=signed(config.offset_z_mm),
            tilt_rad=math.radians(signed(config.tilt_deg)),
            friction_variation=mag(config.friction_variation),
            layer_roughness_factor=mag(config.layer_roughness_factor),
        )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _band_noise(
    rng: np.random.Generator,
    n: int,
    h_mm: float,
    lam_min_mm: float,
    lam_max_mm: float,
    slope: float,
) -> np.ndarray:
    """Zero-mean unit-RMS random signal on a uniform grid, PSD ∝ f^slope within the band."""
    nfft = 1 << math.ceil(math.log2(max(n, 16)))
    f = np.fft.rfftfreq(nfft, d=h_mm)  # cycles/mm
    amp = np.zeros_like(f)
    band = (f >= 1.0 / lam_max_mm) & (f <= 1.0 / lam_min_mm)
    amp[band] = f[band] ** (slope / 2.0)
    spec = amp * np.exp(2j * math.pi * rng.random(f.size))
    sig = np.fft.irfft(spec, nfft)[:n]
    sig -= sig.mean()
    rms = float(np.sqrt(np.mean(sig**2)))
    return sig / rms if rms > 0 else sig


class BallEnvelope:
    """Envelope of a ball of radius R rolled over a surface z(x): the locus of its centre.

    Args:
        x_mm, z_mm: the surface, uniformly spaced in x (spacing ``h_mm``).
        radius_mm: ball radius.
        corners: extra exact surface points (x, z) [mm] — e.g. the staircase's step corners, which a
            uniform grid would miss by up to one spacing.
    """

    def __init__(
        self,
        x_mm: np.ndarray,
        z_mm: np.ndarray,
        radius_mm: float,
        corners: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        x = np.asarray(x_mm, dtype=float)
        z = np.asarray(z_mm, dtype=float)
        if x.ndim != 1 or x.shape != z.shape or x.size < 3:
            raise ValueError("envelope needs matching 1-D x_mm, z_mm with at least 3 points")
        h = float(x[1] - x[0])
        if not (h > 0 and np.allclose(np.diff(x), h, rtol=1e-6, atol=1e-9)):
            raise ValueError("envelope needs a uniform x grid")
        R = float(radius_mm)
        m = int(R / h)
        k = np.arange(-m, m + 1)
        cap = np.sqrt(np.maximum(R * R - (k * h) ** 2, 0.0))
        n = x.size
        env = np.full(n, -np.inf)
        zp = np.concatenate((np.full(m, -np.inf), z, np.full(m, -np.inf)))
        for j, kj in enumerate(k):  # max-plus convolution with the ball's cap
            np.maximum(env, zp[m + kj : m + kj + n] + cap[j], out=env)
        if corners is not None:
            for cx, cz in zip(*corners, strict=True):
                i0 = max(math.ceil((cx - R - x[0]) / h), 0)
                i1 = min(math.floor((cx + R - x[0]) / h) + 1, n)
                if i1 <= i0:
                    continue
                u = x[i0:i1] - cx
                np.maximum(env[i0:i1], cz + np.sqrt(np.maximum(R * R - u * u, 0.0)), out=env[i0:i1])
        self.radius_mm = R
        self.x0_mm = float(x[0])
        self.h_mm = h
        self.x_mm = x
        self.centre_z_mm = env
        self.slope = np.gradient(env, h)

    def centre_height(self, x_centre_mm: float) -> tuple[float, float]:
        """(E, dE/dx) at the ball-centre x [mm] (linear interpolation; clamped at the ends)."""
        return _kc.centre_height(self.centre_z_mm, self.x0_mm, self.h_mm, float(x_centre_mm))

    def feature(self, cx_mm: float, cz_mm: float) -> ContactFeature:
        """The contact of a ball centred at (cx, cz): the point of the surface it touches, the
        envelope's normal there and the gap (negative: the ball is pressed in by that much)."""
        e, de = self.centre_height(cx_mm)
        inv = 1.0 / math.sqrt(1.0 + de * de)
        nx, nz = -de * inv, inv
        gap = (cz_mm - e) * inv
        R = self.radius_mm
        # the centre projected onto the envelope, then R back along the normal: the touched point
        ex, ez = cx_mm - gap * nx, cz_mm - gap * nz
        return ContactFeature(ex - R * nx, ez - R * nz, nx, nz, gap)


#: Young's modulus [Pa] and Poisson ratio of PLA and of the steel ball (as_printed_part.md)
_E_PLA, _NU_PLA, _E_STEEL, _NU_STEEL = 3.5e9, 0.36, 210e9, 0.30


def hertz_contact_radius_mm(force_n: float, radius_mm: float) -> float:
    """Hertz contact radius of the steel ball on PLA [mm] at normal force `force_n`."""
    e_star = 1.0 / ((1 - _NU_PLA**2) / _E_PLA + (1 - _NU_STEEL**2) / _E_STEEL)
    return (3.0 * max(force_n, 0.0) * radius_mm * 1e-3 / (4.0 * e_star)) ** (1.0 / 3.0) * 1e3


class AsPrintedPart:
    """The printed part of one CAD profile and one :class:`PartSpec`, in the workpiece frame {P}.

    Attributes:
        x_mm, z_mm: the as-printed surface on a uniform grid (``spacing_mm``), registration applied.
        envelope: the ball-centre envelope over it.
        friction_scale: μ(x)/μ₀ on the same grid (≥ 0.5).
    """

    def __init__(
        self,
        profile: Profile,
        spec: PartSpec,
        ball_radius_mm: float,
        contact_force_n: float = 10.0,
        spacing_mm: float = 0.01,
    ) -> None:
        self.profile = profile
        self.spec = spec
        h = float(spacing_mm)
        R = float(ball_radius_mm)
        x0, x1 = float(profile.x_mm[0]), float(profile.x_mm[-1])
        n = math.floor((x1 - x0) / h) + 1
        x = x0 + h * np.arange(n)
        rng = np.random.default_rng([spec.seed, 0xC0FFEE])
        layered = profile.layer_height_mm > 0.0
        # 1. staircase (or the CAD curve) sampled on the grid, with the step corners kept exactly
        px, pz = profile.physical_polyline(max_spacing_mm=0.05)
        if layered:
            # tread level of each grid point: the polyline is piecewise constant between risers
            lh = profile.layer_height_mm
            idx = np.searchsorted(px, x, side="right") - 1
            z = pz[np.clip(idx, 0, pz.size - 1)]
            riser = np.flatnonzero(np.diff(px) == 0.0)
            cx = px[riser]
            cz = np.maximum(pz[riser], pz[riser + 1])
            # each layer's tread off its nominal height (the staircase's excess roughness)
            lev = np.rint(z / lh).astype(np.int64)
            lev_c = np.rint(cz / lh).astype(np.int64)
            lo = int(min(lev.min(), lev_c.min() if lev_c.size else lev.min()))
            hi = int(max(lev.max(), lev_c.max() if lev_c.size else lev.max()))
            half = 0.5 * (spec.layer_roughness_factor - 1.0) * lh
            offset = rng.uniform(-half, half, hi - lo + 1) if half > 0 else np.zeros(hi - lo + 1)
            z = z + offset[lev - lo]
            cz = cz + offset[lev_c - lo]
        else:
            z = np.interp(x, px, pz)
            cx = cz = np.zeros(0)
        # 2. form error: shrink about the part's middle, bow as a half sine over its length
        xm = 0.5 * (x0 + x1)
        s = spec.shrink_frac
        bow = spec.bow_mm * np.sin(math.pi * (x - x0) / (x1 - x0))
        # 3.-4. waviness and texture (added to the printed surface)
        wav = spec.waviness_rms_mm * _band_noise(rng, n, h, 2.0, 50.0, -2.0)
        if layered:
            lam = 0.45 / math.sin(math.radians(45.0))
            a = spec.texture_ra_mm * math.pi / 2.0  # sinusoid: Ra = 2a/π
            tex = a * np.cos(2.0 * math.pi * x / lam + 2.0 * math.pi * rng.random())
        else:
            tex = (
                spec.texture_ra_mm
                * math.sqrt(math.pi / 2.0)
                * _band_noise(rng, n, h, 0.1, 2.0, 0.0)
            )
        # the Hertz patch (width 2a at the working force) averages the texture beneath it
        self.patch_width_mm = 2.0 * hertz_contact_radius_mm(contact_force_n, R)
        w = max(round(self.patch_width_mm / h), 1)
        if w > 1:
            tex = np.convolve(tex, np.full(w, 1.0 / w), mode="same")
        fric = 1.0 + spec.friction_variation * _band_noise(rng, n, h, 5.0, 50.0, 0.0)
        # printed part in its own frame: x' = xm + (x − xm)(1 − s), z' = z (1 − s) + bow + wav + tex
        xs = xm + (x - xm) * (1.0 - s)
        zs = z * (1.0 - s) + bow + wav + tex
        cxs = xm + (cx - xm) * (1.0 - s)
        czs = cz * (1.0 - s) + np.interp(cx, x, bow + wav + tex) if cx.size else cz
        # 5. registration: rotate by the tilt about the {P} origin, then offset
        ct, st = math.cos(spec.tilt_rad), math.sin(spec.tilt_rad)

        def place(xa: np.ndarray, za: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            return (ct * xa - st * za + spec.offset_x_mm, st * xa + ct * za + spec.offset_z_mm)

        xr, zr = place(xs, zs)
        cxr, czr = place(cxs, czs)
        # back onto a uniform grid in {P} (the placed x is still monotonic: tilt ≪ 45°)
        self.x_mm = x
        self.z_mm = np.interp(x, xr, zr)
        self.friction_scale = np.maximum(np.interp(x, xr, fric), 0.5)
        self.envelope = BallEnvelope(x, self.z_mm, R, corners=(cxr, czr) if cx.size else None)

    def friction_scale_at(self, x_mm: float) -> float:
        """μ(x)/μ₀ at the contact x [mm] (nearest grid point)."""
        env = self.envelope
        return _kc.friction_scale(self.friction_scale, env.x0_mm, env.h_mm, float(x_mm))

    def deviation_from_cad(self) -> np.ndarray:
        """As-printed minus CAD height at the grid x [mm] (layer steps included)."""
        return self.z_mm - np.asarray(self.profile.height_at(self.x_mm))
