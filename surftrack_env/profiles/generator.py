"""The seeded profile generator: :class:`GeneratorConfig` (bounds, units in the names; defined
in :mod:`.generator_config`, which the freeform families read too) and :class:`ProfileGenerator` (deterministic per seed and family; training draws avoid the committed
sets and never draw a held-out family, :data:`HELDOUT_FAMILIES`).
"""

from __future__ import annotations

import logging
import math

import numpy as np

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
from .generator_config import GeneratorConfig
from .geometry import Profile, ProfileError
from .reserved import committed_checksums, reserved_seeds

logger = logging.getLogger(__name__)

__all__ = [
    "FAMILIES",
    "HELDOUT_FAMILIES",
    "TRAINING_FAMILIES",
    "GeneratorConfig",
    "ProfileGenerator",
]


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
