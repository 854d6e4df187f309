"""The bounds of generated profiles: :class:`GeneratorConfig` (units in the names).

Its own module because both the generator (:mod:`.generator`) and the freeform families it draws
(:mod:`.freeform`) read it: the generator builds on the families, so the bounds live below both.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from typing import Any, ClassVar

from ..common.limits import NON_NEGATIVE, POSITIVE, Interval, Limit, LimitedConfig, Span
from ..paper import BALL_RADIUS_MM
from .base import ProfileError
from .geometry import SAMPLE_SPACING_MM

logger = logging.getLogger(__name__)

__all__ = ["GeneratorConfig"]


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
