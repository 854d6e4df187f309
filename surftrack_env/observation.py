"""The tuner's observation, computed from what a real cell has (no simulator import).

Shared by :class:`surftrack_env.env.SurfTrackEnv` and the real driver, so a policy sees the same
numbers in simulation and on the robot. Layout (float32, :data:`OBS_DIM` = 21):

| idx | observation |
|---|---|
| 0–4 | measured normal force over the last decision interval, normalised by F_d: (mean − F_d), std, (max − F_d), (min − F_d), (last − F_d) |
| 5 | path progress (x_c − contact start)/(contact end − contact start), x_c from FK of the measured joints |
| 6 | tool height above the CAD ball-centre height [mm] (FK of measured joints vs CAD), clipped ±10 |
| 7, 8 | CAD prior at the contact point now: sin φ, κ·r (curvature × ball radius) |
| 9–14 | CAD preview at +2, +5, +10 mm ahead: sin φ (9–11), κ·r (12–14) |
| 15–18 | current action as applied (ε and the three multipliers, in [−1, 1]; 0 where unused) |
| 19, 20 | F_d / 15 N, Δx / 0.012 mm |
"""

from __future__ import annotations

import math

import numpy as np

from .kernels.stats import interval_stats
from .profiles import Profile

OBS_DIM = 21
PREVIEW_MM = (2.0, 5.0, 10.0)


def build_observation(
    forces_n: np.ndarray,
    x_c_mm: float,
    z_c_mm: float,
    profile: Profile,
    action: np.ndarray,
    force_d_n: float,
    dx_mm: float,
    ball_radius_mm: float = 7.0,
) -> np.ndarray:
    """The observation vector (see the module docstring).

    Args:
        forces_n: measured normal forces F_n of the last decision interval [N] (≥ 1 value).
        x_c_mm, z_c_mm: ball centre in the workpiece frame {P} from FK of the measured joints [mm].
        profile: the CAD profile being tracked.
        action: the action currently applied, in [−1, 1] (1 or 4 entries).
        force_d_n: set-point F_d [N]; dx_mm: feed per cycle Δx [mm].
        ball_radius_mm: tool ball radius [mm].
    """
    fw = np.ascontiguousarray(forces_n, dtype=float).reshape(-1)
    if fw.size == 0:
        raise ValueError("forces_n needs at least one force sample")
    mean, var, f_max, f_min, f_last, _ = interval_stats(fw, 0.0)
    fd = float(force_d_n)
    r = ball_radius_mm
    m_x = float(profile.contact_x_for_centre(x_c_mm, r))
    span = max(profile.contact_end_mm - profile.contact_start_mm, 1e-6)
    phi = profile.phi_at
    kappa = profile.curvature_at
    ahead = [m_x + d for d in PREVIEW_MM]
    a = np.asarray(action, dtype=float).reshape(-1).tolist()
    if not 1 <= len(a) <= 4:
        raise ValueError(f"action must have 1 to 4 entries, got {len(a)}")
    values = [
        (mean - fd) / fd,
        math.sqrt(var) / fd,
        (f_max - fd) / fd,
        (f_min - fd) / fd,
        (f_last - fd) / fd,
        (x_c_mm - profile.contact_start_mm) / span,
        min(max(z_c_mm - float(profile.centre_height_at(x_c_mm, r)), -10.0), 10.0),
        math.sin(float(phi(m_x))),
        float(kappa(m_x)) * r,
        *(math.sin(float(phi(x))) for x in ahead),
        *(float(kappa(x)) * r for x in ahead),
        *a,
        *([0.0] * (4 - len(a))),
        fd / 15.0,
        dx_mm / 0.012,
    ]
    obs = np.array(values, dtype=np.float32)
    return obs
