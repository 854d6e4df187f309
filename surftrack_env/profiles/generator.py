"""The seeded profile generator: :class:`GeneratorConfig` (bounds, units in the names) and
:class:`ProfileGenerator` (deterministic per seed and family; training draws avoid the committed
sets and never draw a held-out family, :data:`HELDOUT_FAMILIES`).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..common.limits import NON_NEGATIVE, POSITIVE, Interval, Limit, LimitedConfig, Span
from ..paper import BALL_RADIUS_MM
from .builder import SegmentBuilder
from .freeform import (
    FAMILIES,
    HELDOUT_FAMILIES,
    TRAINING_FAMILIES,
    check_families,
    draw_frame,
    draw_freeform,
    draw_layer,
    family_rng,
)
from .geometry import SAMPLE_SPACING_MM, Profile, ProfileError
from .reserved import committed_checksums, reserved_seeds

logger = logging.getLogger(__name__)

__all__ = [
    "FAMILIES",
    "HELDOUT_FAMILIES",
    "TRAINING_FAMILIES",
    "GeneratorConfig",
    "ProfileGenerator",
]


#: a print layer's height [mm]
_LAYER_HEIGHT = Interval(0.0, 5.0, lo_open=True, hi_open=True)


@dataclass(frozen=True)
class GeneratorConfig(LimitedConfig, error=ProfileError, prefix="GeneratorConfig."):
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

    LIMITS: ClassVar[dict[str, Limit]] = {
        "spacing_mm": Interval(0.0, 5.0, lo_open=True),
        "length_mm": Span(NON_NEGATIVE),
        "max_slope_deg": Interval(0.0, 80.0, lo_open=True, hi_open=True),
        "max_abs_height_mm": POSITIVE,
        "ball_radius_mm": POSITIVE,
        "convex_radius_mm": Span(POSITIVE),
        "concave_radius_mm": Span(POSITIVE),
        "min_turn_deg": POSITIVE,
        "max_arc_dx_mm": POSITIVE,
        "line_length_mm": Span(POSITIVE),
        **dict.fromkeys(("p_level", "p_arc_after_arc", "p_layered"), Interval(0.0, 1.0)),
        "lead_in_extra_mm": Span(NON_NEGATIVE),
        "contact_start_margin_mm": Span(NON_NEGATIVE),
        "contact_end_margin_mm": Span(NON_NEGATIVE),
        "approach_window_mm": Span(NON_NEGATIVE),
        "separation_window_mm": Span(NON_NEGATIVE),
    }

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
        super().__post_init__()
        if not 0 < self.min_turn_deg < 2 * self.max_slope_deg:
            raise ProfileError("GeneratorConfig.min_turn_deg must be in (0, 2·max_slope_deg)")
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
        if self.p_layered > 0 and (
            not self.layer_heights_mm
            or not all(_LAYER_HEIGHT.contains(h) for h in self.layer_heights_mm)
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
    """Seeded generator of realistic profiles in four families (:data:`FAMILIES`).

    - ``"segments"``: flats, ramps, convex and concave arcs (G1), the family of the committed
      held-out and validation sets;
    - ``"spline"``, ``"blend"``, ``"wave"``: free-form (:mod:`.freeform`); ``"wave"`` is held out
      (:data:`HELDOUT_FAMILIES`): :meth:`sample_training` never draws it.

    ``generate(seed, family=...)`` is deterministic per seed, family and configuration (it only
    uses ``Generator.random()`` of NumPy's PCG64, whose stream NumPy keeps stable). Every profile
    starts at (0, 0) on a straight stretch that covers the approach window and ends on one that
    covers the separation window; curved stretches in between are labelled as regions.

    Args:
        config: the bounds (default :class:`GeneratorConfig`).
        training_families: the families :meth:`sample_training` draws from, uniformly (default
            ``("segments",)``: the training stream of every earlier run, unchanged); any of
            :data:`TRAINING_FAMILIES`, never a held-out one.

    Raises:
        ProfileError: an unknown or held-out training family.
    """

    def __init__(
        self,
        config: GeneratorConfig | None = None,
        training_families: tuple[str, ...] = ("segments",),
    ) -> None:
        self.config = config if config is not None else GeneratorConfig()
        self.training_families = check_families(training_families, "training")
        self._reserved_sha: frozenset[str] | None = None

    # -- one profile -----------------------------------------------------------------------------

    def generate(self, seed: int, name: str | None = None, family: str = "segments") -> Profile:
        """The profile of ``seed`` (an int ≥ 0) in ``family``; ``name`` defaults to "gen:<seed>"
        (segments) or "gen:<family>:<seed>"."""
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ProfileError(f"seed must be a non-negative int, got {seed!r}")
        check_families((family,), "any")
        if name is None:
            name = f"gen:{seed}" if family == "segments" else f"gen:{family}:{seed}"
        rng = family_rng(int(seed), family)
        for _ in range(500):
            if family == "segments":
                prof = self._draw(rng, int(seed), name)
            else:
                prof = draw_freeform(self.config, rng, family, int(seed), name)
                if prof is not None and not self._within_bounds(prof):
                    prof = None
            if prof is not None:
                return prof
        raise RuntimeError(
            f"ProfileGenerator: no valid {family} profile for seed {seed} in 500 draws"
        )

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
        frame = draw_frame(c, u)
        length, cs, ce = frame.length, frame.cs, frame.ce
        lead, tail = frame.lead, frame.tail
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
        layer = draw_layer(c, u)
        try:
            prof = b.build(
                name,
                contact_start_mm=cs,
                contact_end_mm=ce,
                trim_windows_mm=frame.trims(),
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
            self._reserved_sha = committed_checksums()
        return self._reserved_sha

    def sample_training(self, rng: np.random.Generator) -> Profile:
        """A training profile from a seed drawn with ``rng``, named "train:<seed>" (segments) or
        "train:<family>:<seed>".

        The family is one of :attr:`training_families` (drawn with ``rng`` only when there are
        several, so a segments-only generator gives the stream it always gave), never a held-out
        family. The seed is never one of a committed set's seeds, and a profile whose sha256 is
        in a committed set is never returned (it is redrawn).
        """
        reserved = self.reserved_sha256()
        seeds = reserved_seeds()
        fams = self.training_families
        for _ in range(1000):
            seed = int(rng.integers(0, 2**62))
            family = fams[int(rng.integers(0, len(fams)))] if len(fams) > 1 else fams[0]
            if family in HELDOUT_FAMILIES:  # unreachable (checked at construction); kept explicit
                raise ProfileError(f"training drew the held-out family {family!r}")
            if any(seed in r for r in seeds):
                continue
            name = f"train:{seed}" if family == "segments" else f"train:{family}:{seed}"
            prof = self.generate(seed, name=name, family=family)
            if prof.sha256 in reserved:
                continue
            return prof
        raise RuntimeError("sample_training: 1000 draws hit reserved seeds/checksums")
