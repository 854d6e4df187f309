"""The tuner's observation, computed from what a real cell has (no simulator import).

Shared by :class:`surftrack_env.env.SurfTrackEnv` and the real driver, so a policy sees the same
numbers in simulation and on the robot. Layout (float32; :func:`obs_dim`: 22 in version 2, 21 in
version 1):

| idx | observation |
|---|---|
| 0–4 | measured normal force over the last decision interval, normalised by F_d: (mean − F_d), std, (max − F_d), (min − F_d), (last − F_d) |
| 5 | v2: distance since touchdown, min(x_c − contact start, 10 mm) / 10 mm (0 → 1 over the first 10 mm); v1: path progress (x_c − contact start)/(contact end − contact start) |
| 6 | tool height above the CAD ball-centre height [mm] (FK of measured joints vs CAD), clipped ±10; v2: high-passed — minus its running mean over the last ~10 mm of travel |
| 7, 8 | CAD prior at the contact point now: sin φ, κ·r (curvature × ball radius) |
| 9–14 | CAD preview at +2, +5, +10 mm ahead: sin φ (9–11), κ·r (12–14) |
| 15–18 | current action as applied (ε and the three multipliers, in [−1, 1]; 0 where unused) |
| 19, 20 | F_d / 15 N, Δx / 0.012 mm |
| 21 | v2 and v3: the part's print layer height h / 0.3 mm (``Profile.layer_height_mm``; 0 = printed on its side, layer lines along the path) |
| 22 | v3 only: the force ripple of the last interval — the standard deviation of F_n about the interval's least-squares line, / F_d (a slow change of the force along the part is the line; an oscillation of the loop is the ripple) |
| 23–37 | v3 only: the history — for each of the three decisions before this one (newest first): obs[0] (mean − F_d), obs[1] std, obs[22] ripple, obs[15] ε and obs[16] K_p of the action then applied (zeros before the first decisions) |

x_c, z_c: the ball centre in the workpiece frame {P} from forward kinematics of the measured
joints.

## Versions
Version 2 (:data:`OBS_VERSION`, the default) keeps only what transfers to a part the tuner has
never seen, and adds what an engineer knows of every part:

* Version 1's obs[5] was the path progress, which on one part is x itself: a policy trained on it
  can learn a gain ramp along one part (the exp2 policy ramped K_i down with it) that no other
  part shares. Its obs[6] followed the printed part's bow and shrinkage (correlation 0.81 with x on
  exp2), again a proxy of position. Version 2 keeps of obs[5] only the touchdown transient (the
  first 10 mm) and of obs[6] only the local form error.
* obs[21], the layer height, is a print setting of the part (the slicer's), known before the
  first contact. It decides the best fixed ε on the as-printed cell: on the 26 evaluation parts
  every layered part's best fixed ε is 0.15–0.3 and every part printed on its side has 0.5–0.6
  (docs/training.md), and no CAD feature of version 1 tells the two apart.

Version 3 (``observation_version=3``, 38 floats) is version 2 and what a tuner needs to infer the
cell it runs on from the force itself (issue "Tuners that hold up"): the real cell's stiffness,
latency and friction are not known, and a loop near its stability edge shows it as a growing
ripple at the loop's resonance (≈ 5 Hz on the calibrated cell, about 1.25 periods per 0.25 s
interval), which a single interval's statistics cannot tell from a rough patch. The history of
three decisions (0.75 s) and the actions then applied is frame stacking inside the observation:
the policy stays a feed-forward network, so the ONNX export and the driver need nothing new (the
driver builds this observation with this class too, decision by decision, as the env does).

A saved model records the version it was trained with (``env_kwargs.observation_version``; a run
recorded without one is version 1, :data:`LEGACY_OBS_VERSION`) and is evaluated with it.
"""

from __future__ import annotations

import math

import numpy as np

from .kernels.stats import interval_stats
from .paper import BALL_RADIUS_MM, DX_MM
from .profiles import Profile

PREVIEW_MM = (2.0, 5.0, 10.0)
#: The observation version new runs use.
OBS_VERSION = 2
#: Every version this build can compute, and its length.
OBS_DIMS: dict[int, int] = {1: 21, 2: 22, 3: 38}
OBS_VERSIONS = tuple(OBS_DIMS)
#: Length of the current version's observation.
OBS_DIM = OBS_DIMS[OBS_VERSION]
#: The version of a run or policy that records none (trained before versions existed).
LEGACY_OBS_VERSION = 1
#: v2: obs[5] saturates this far past the contact start [mm]; obs[6]'s high-pass length [mm].
TOUCHDOWN_MM = 10.0
HEIGHT_HIGHPASS_MM = 10.0
HEIGHT_CLIP_MM = 10.0
#: v2: obs[21] = layer height / this [mm] (the generator's thickest layer).
LAYER_SCALE_MM = 0.3
#: v3: decisions of history (obs[23:38]) and what each keeps: obs[0], obs[1], obs[22], obs[15],
#: obs[16] of that decision.
HISTORY_DECISIONS = 3
HISTORY_FIELDS = (0, 1, 22, 15, 16)
#: v3: index of the force ripple.
RIPPLE_INDEX = 22


class ObservationError(ValueError):
    """An observation version this build cannot compute, or inputs it cannot use."""


def check_observation_version(version: object) -> int:
    """``version`` as an int of :data:`OBS_VERSIONS`, else :class:`ObservationError`."""
    if isinstance(version, bool) or not isinstance(version, int | np.integer):
        raise ObservationError(
            f"observation_version must be an integer of {OBS_VERSIONS}, got {version!r}"
        )
    if int(version) not in OBS_VERSIONS:
        raise ObservationError(
            f"observation version {version} is unknown to this build (it computes "
            f"{', '.join(map(str, OBS_VERSIONS))}); a model trained by a newer surftrack needs "
            "that version of the package"
        )
    return int(version)


def obs_dim(version: int = OBS_VERSION) -> int:
    """Length of the observation of ``version``."""
    return OBS_DIMS[check_observation_version(version)]


def version_of_dim(n: int) -> int | None:
    """The observation version of length ``n`` (None if no version has it)."""
    return next((v for v, d in OBS_DIMS.items() if d == n), None)


class ObservationBuilder:
    """Builds the observation vector of one episode (see the module docstring).

    Versions 2 and 3 have state (obs[6]'s running mean of the height along the path; v3's
    history of decisions): call :meth:`reset` at the start of every episode, and call the
    builder once per decision, as the env and the driver do.

    Args:
        version: the observation version (:data:`OBS_VERSIONS`).
        ball_radius_mm: tool ball radius [mm].
    """

    def __init__(self, version: int = OBS_VERSION, ball_radius_mm: float = BALL_RADIUS_MM) -> None:
        self.version = check_observation_version(version)
        self.dim = OBS_DIMS[self.version]
        self.ball_radius_mm = float(ball_radius_mm)
        self.reset()

    def reset(self) -> None:
        """A new episode: forget the height's running mean and the history."""
        self._height_mean_mm: float | None = None
        self._x_prev_mm = 0.0
        self._history = np.zeros((HISTORY_DECISIONS, len(HISTORY_FIELDS)))

    def __call__(
        self,
        forces_n: np.ndarray,
        x_c_mm: float,
        z_c_mm: float,
        profile: Profile,
        action: np.ndarray,
        force_d_n: float,
        dx_mm: float,
    ) -> np.ndarray:
        """The observation now.

        Args:
            forces_n: measured normal forces F_n of the last decision interval [N] (≥ 1 value).
            x_c_mm, z_c_mm: ball centre in the workpiece frame {P} from FK of the measured
                joints [mm].
            profile: the CAD profile being tracked.
            action: the action currently applied, in [−1, 1] (1 to 4 entries).
            force_d_n: set-point F_d [N]; dx_mm: feed per cycle Δx [mm].
        """
        fw = np.ascontiguousarray(forces_n, dtype=float).reshape(-1)
        if fw.size == 0:
            raise ObservationError("forces_n needs at least one force sample")
        a = np.asarray(action, dtype=float).reshape(-1).tolist()
        if not 1 <= len(a) <= 4:
            raise ObservationError(f"action must have 1 to 4 entries, got {len(a)}")
        mean, var, f_max, f_min, f_last, _ = interval_stats(fw, 0.0)
        fd = float(force_d_n)
        r = self.ball_radius_mm
        m_x = float(profile.contact_x_for_centre(x_c_mm, r))
        phi = profile.phi_at
        kappa = profile.curvature_at
        ahead = [m_x + d for d in PREVIEW_MM]
        height = _clip(z_c_mm - float(profile.centre_height_at(x_c_mm, r)), HEIGHT_CLIP_MM)
        along = x_c_mm - profile.contact_start_mm
        if self.version == 1:
            span = max(profile.contact_end_mm - profile.contact_start_mm, 1e-6)
            place, height_obs = along / span, height
        else:
            place = min(max(along, 0.0), TOUCHDOWN_MM) / TOUCHDOWN_MM
            height_obs = height - self._height_mean(x_c_mm, height)
        values = [
            (mean - fd) / fd,
            math.sqrt(var) / fd,
            (f_max - fd) / fd,
            (f_min - fd) / fd,
            (f_last - fd) / fd,
            place,
            height_obs,
            math.sin(float(phi(m_x))),
            float(kappa(m_x)) * r,
            *(math.sin(float(phi(x))) for x in ahead),
            *(float(kappa(x)) * r for x in ahead),
            *a,
            *([0.0] * (4 - len(a))),
            fd / 15.0,
            dx_mm / DX_MM,
        ]
        if self.version >= 2:
            values.append(float(profile.layer_height_mm) / LAYER_SCALE_MM)
        if self.version >= 3:
            values.append(force_ripple(fw) / fd)
            now = np.array([values[i] for i in HISTORY_FIELDS])
            values.extend(self._history.reshape(-1).tolist())
            self._history = np.roll(self._history, 1, axis=0)
            self._history[0] = now
        return np.array(values, dtype=np.float32)

    def _height_mean(self, x_mm: float, height_mm: float) -> float:
        """The height's running mean over the last ~10 mm of travel, updated with this sample:
        an exponential mean in distance, h̄ += (1 − exp(−|Δx|/10 mm))·(h − h̄); the first
        sample of an episode starts it."""
        if self._height_mean_mm is None:
            self._height_mean_mm = height_mm
        else:
            w = 1.0 - math.exp(-abs(x_mm - self._x_prev_mm) / HEIGHT_HIGHPASS_MM)
            self._height_mean_mm += w * (height_mm - self._height_mean_mm)
        self._x_prev_mm = x_mm
        return self._height_mean_mm


def force_ripple(forces_n: np.ndarray) -> float:
    """The standard deviation [N] of ``forces_n`` about their least-squares line over the
    sample index (0 for fewer than three samples): what is left of the interval's force when its
    slow change along the part is taken out."""
    f = np.asarray(forces_n, dtype=float).reshape(-1)
    n = f.size
    if n < 3:
        return 0.0
    t = np.arange(n, dtype=float) - 0.5 * (n - 1)
    d = f - f.mean()
    slope = float(t @ d) / float(t @ t)
    return float(np.sqrt(np.mean((d - slope * t) ** 2)))


def _clip(v: float, limit: float) -> float:
    return min(max(v, -limit), limit)
