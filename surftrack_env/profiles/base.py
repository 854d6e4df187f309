"""The primitives a profile and its file share: :class:`ProfileError`, :class:`Region`, and the
canonical 6-decimal number text (:func:`_q`, :func:`_fmt`) of the CSV and the checksum. Lengths
in mm.

The lowest module of :mod:`surftrack_env.profiles`: :mod:`.geometry` and :mod:`.io` both build on
it, so neither needs the other's names (:mod:`.geometry`'s file methods call :mod:`.io`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

__all__ = ["ProfileError", "Region"]

#: Header of the profile CSV; also a line of the checksum's canonical text.
_CSV_HEADER = "x_mm,z_mm"
_DECIMALS = 6


class ProfileError(ValueError):
    """A profile, profile file, profile set or generator configuration is invalid."""


def _q(v: float) -> float:
    """Round to the canonical 6-decimal grid through text (so files round-trip bit-exactly)."""
    return float(f"{v:.{_DECIMALS}f}") + 0.0


def _fmt(v: float) -> str:
    """Canonical fixed-precision text of a float (no '-0.000000')."""
    return f"{round(float(v), _DECIMALS) + 0.0:.{_DECIMALS}f}"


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
