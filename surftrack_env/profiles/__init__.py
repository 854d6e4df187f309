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

Modules
-------
``geometry`` (:class:`Profile`, :class:`Region`, interpolation, the physical polyline, the
checksum) · ``io`` (CSV through :mod:`csv`, the JSON sidecar schema) · ``builder``
(:class:`SegmentBuilder`, the built-ins) · ``generator`` (:class:`GeneratorConfig`,
:class:`ProfileGenerator`) · ``freeform`` (the spline, blend and held-out wave families) · ``sets`` (the committed sets, manifests, :func:`get_profile`) ·
``cli`` (``python -m surftrack_env.profiles``). Everything public is importable from here.
"""

from __future__ import annotations

from ..paper import BALL_RADIUS_MM
from .builder import SegmentBuilder, builtin_names
from .cli import main
from .freeform import FAMILIES, HELDOUT_FAMILIES, TRAINING_FAMILIES, check_families
from .generator import GeneratorConfig, ProfileGenerator
from .geometry import (
    SAMPLE_SPACING_MM,
    Profile,
    ProfileError,
    Region,
    read_profile_csv,
)
from .io import write_profile_csv
from .reserved import (
    HELDOUT_SEEDS,
    HELDOUT_SETS,
    HELDOUT_WAVE_SEEDS,
    VALIDATION_SEEDS,
    committed_checksums,
    reserved_seeds,
    set_names,
)
from .sets import get_profile, load_profile_set, write_sets

__all__ = [
    "BALL_RADIUS_MM",
    "FAMILIES",
    "HELDOUT_FAMILIES",
    "HELDOUT_SEEDS",
    "HELDOUT_SETS",
    "HELDOUT_WAVE_SEEDS",
    "SAMPLE_SPACING_MM",
    "TRAINING_FAMILIES",
    "VALIDATION_SEEDS",
    "GeneratorConfig",
    "Profile",
    "ProfileError",
    "ProfileGenerator",
    "Region",
    "SegmentBuilder",
    "builtin_names",
    "check_families",
    "committed_checksums",
    "get_profile",
    "load_profile_set",
    "main",
    "read_profile_csv",
    "reserved_seeds",
    "set_names",
    "write_profile_csv",
    "write_sets",
]
