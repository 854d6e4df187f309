"""The PLA workpiece in PyBullet: a visual extrusion of the part and, for the ideal cell, its
contact planes.

The workpiece frame {P} sits at `p_B_workpiece_m` in the base frame with axes parallel to {B}
(docs/conventions.md).

- **Ideal cell** (``part=None``): the physical surface is the profile's `physical_polyline` (CAD
  plus layer steps). Contact is handled as described in :mod:`surftrack_env.sim.contact`: every
  control cycle the distinct closest features of the surface to the ball centre become thin static
  boxes whose top face is the tangent plane there; PyBullet's spring–damper contact and friction act
  on them.
- **As-printed cell** (an :class:`~surftrack_env.sim.part.AsPrintedPart`): the visual shows the
  printed surface; the contact is :class:`~surftrack_env.sim.compliant.CompliantContact`, solved by
  the cell, so no contact bodies are created.
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as p

from ..profiles import Profile
from .contact import ContactConfig, ContactFeature, PolylineSurface
from .part import AsPrintedPart
from .world import World

_BOX_HALF_M = (0.004, 0.02, 0.002)  # tangent-plane box: ±4 mm along the surface, 40 mm wide
_PARK_Z_M = -5.0  # where unused contact boxes wait
_VISUAL_MAX_POINTS = 1500


class Workpiece:
    """A profile placed in the world, with its contact planes.

    Args:
        world: the physics world.
        profile: the CAD profile (its physical surface includes layer steps).
        p_B_workpiece_m: origin of {P} in the base frame [m].
        contact: contact parameters.
        width_m: extrusion width across y (visual only; the contact planes are 40 mm wide).
    """

    def __init__(
        self,
        world: World,
        profile: Profile,
        p_B_workpiece_m: np.ndarray,
        contact: ContactConfig,
        width_m: float = 0.05,
        part: AsPrintedPart | None = None,
    ) -> None:
        self.world = world
        self.profile = profile
        self.origin_m = np.asarray(p_B_workpiece_m, dtype=float)
        self.contact = contact
        self.part = part
        if part is None:
            x, z = profile.physical_polyline(max_spacing_mm=0.1)
        else:
            x, z = part.x_mm, part.z_mm
        self.surface = PolylineSurface(x, z) if part is None else None
        c = world.client
        box = c.createCollisionShape(p.GEOM_BOX, halfExtents=list(_BOX_HALF_M))
        self.boxes: list[int] = []
        for i in range(contact.max_contacts if part is None else 0):
            b = c.createMultiBody(0.0, box, -1, [0.0, 0.2 * i, _PARK_Z_M])
            c.changeDynamics(
                b,
                -1,
                contactStiffness=contact.stiffness_n_mm * 1e3,
                contactDamping=contact.damping_n_s_mm * 1e3,
                lateralFriction=contact.friction,
                spinningFriction=0.0,
                rollingFriction=0.0,
                restitution=0.0,
            )
            self.boxes.append(b)
        self._active = [False] * len(self.boxes)
        self.features: list[ContactFeature] = []
        self._visual_xz_mm = (x, z)
        self._width_m = width_m
        #: the visual body's id; built at once with the GUI, else by the first render
        self.visual: int | None = None
        if world.gui:
            self.ensure_visual()

    def ensure_visual(self) -> int:
        """The visual body of the part (built on the first call), for the GUI and rgb_array.

        Not built in DIRECT mode until something renders: PyBullet's ``createVisualShape`` keeps
        a reference to the vertex and index sequences it is given (measured, PyBullet 3.2.6:
        ≈ 1.5 MB of Python lists per reset that are never freed, the leak of issue 25), and
        without a renderer the mesh is never seen.
        """
        if self.visual is None:
            x, z = self._visual_xz_mm
            self.visual = self._make_visual(x, z, self._width_m)
        return self.visual

    def _make_visual(self, x_mm: np.ndarray, z_mm: np.ndarray, width_m: float) -> int:
        """A visual-only extruded body (no collision) so GUI and rgb_array show the part."""
        step = max(1, len(x_mm) // _VISUAL_MAX_POINTS)
        xs, zs = x_mm[::step] * 1e-3, z_mm[::step] * 1e-3
        base = float(zs.min()) - 0.01
        verts: list[list[float]] = []
        idx: list[int] = []
        hw = width_m / 2
        for xi, zi in zip(xs, zs, strict=True):
            verts += [[xi, -hw, zi], [xi, hw, zi], [xi, -hw, base], [xi, hw, base]]
        for i in range(len(xs) - 1):
            a, b = 4 * i, 4 * (i + 1)
            idx += [a, b, a + 1, a + 1, b, b + 1]  # top
            idx += [a, a + 2, b, b, a + 2, b + 2]  # front side
            idx += [a + 1, b + 1, a + 3, a + 3, b + 1, b + 3]  # back side
        vis = self.world.client.createVisualShape(
            p.GEOM_MESH, vertices=verts, indices=idx, rgbaColor=[0.93, 0.85, 0.55, 1.0]
        )
        return self.world.client.createMultiBody(0.0, -1, vis, list(self.origin_m))

    def update_contacts(self, ball_centre_B_m: np.ndarray, ball_radius_mm: float) -> None:
        """Re-pose the contact planes for the ball centred at `ball_centre_B_m` (base frame, m)."""
        if self.surface is None:
            raise RuntimeError("an as-printed workpiece has no contact planes (CompliantContact)")
        rel = (np.asarray(ball_centre_B_m) - self.origin_m) * 1e3
        self.features = feats = self.surface.features(
            float(rel[0]), float(rel[2]), ball_radius_mm, self.contact
        )
        c = self.world.client
        h = _BOX_HALF_M[2]
        for i, b in enumerate(self.boxes):
            if i < len(feats):
                f = feats[i]
                pos = [
                    self.origin_m[0] + f.px_mm * 1e-3 - f.nx * h,
                    float(ball_centre_B_m[1]),
                    self.origin_m[2] + f.pz_mm * 1e-3 - f.nz * h,
                ]
                beta = math.atan2(f.nx, f.nz)  # rotation about y taking box +z to the normal
                c.resetBasePositionAndOrientation(
                    b, pos, (0.0, math.sin(beta / 2), 0.0, math.cos(beta / 2))
                )
                self._active[i] = True
            elif self._active[i]:
                c.resetBasePositionAndOrientation(b, [0.0, 0.2 * i, _PARK_Z_M], (0, 0, 0, 1))
                self._active[i] = False
