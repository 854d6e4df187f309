"""surftrack: a simulated TX90 polishing cell, the paper's prior-velocity force controller,
and Gymnasium environments for learning to tune it.

Importing this package registers ``SurfTrack-v0`` by string entry point; it does not import PyBullet.
"""

from __future__ import annotations

__version__ = "0.1.0"

from gymnasium.envs.registration import register as _register

_register(
    id="SurfTrack-v0",
    entry_point="surftrack_env.env:SurfTrackEnv",
    kwargs={},  # every SurfTrackEnv keyword has a default; pass env_kwargs to override
)
