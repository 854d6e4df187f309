"""The PyBullet world: one bullet client per cell, explicit physics rate, small verbs.

Owning the client here (not in the env) keeps every PyBullet call of the project in `sim/`, one
client per environment instance (so several envs live in one process or in SubprocVecEnv workers).
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pybullet as p
from pybullet_utils import bullet_client

from ..common.limits import Interval, Limit, LimitedConfig

log = logging.getLogger(__name__)


@contextlib.contextmanager
def quiet_c_stdout() -> Iterator[None]:
    """Silence what the engine's C code prints on file descriptor 1 (URDF merge chatter)."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # no real stdout (captured): nothing to hide
        yield
        return
    sys.stdout.flush()
    saved = os.dup(fd)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), fd)
        yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)


class SimConfigError(ValueError):
    """A simulation parameter is out of range or inconsistent."""


@dataclass(frozen=True)
class WorldConfig(LimitedConfig, error=SimConfigError):
    """Engine settings.

    Attributes:
        physics_hz: physics rate (default 1 kHz); must be an integer multiple of the control rate.
        solver_iterations: constraint solver iterations per step (Bullet default 50; 20 gives the
            same force statistics to 4 decimals on exp1 at 35 % less physics time).
        gravity_m_s2: gravity along −z of {B}.
        batch_substeps: where the cell holds its inputs over a control period (the as-printed
            cell: servo targets and the contact force), run the period's physics steps in one
            engine call (PyBullet's ``numSubSteps``) instead of one call per step: the same
            physics (joint angles within 1e-10 rad in tracking; benchmarks/physics_settings.py),
            one Python round trip instead of ``physics_hz / control_hz``.
    """

    LIMITS: ClassVar[dict[str, Limit]] = {
        "physics_hz": (100.0, 20000.0),
        "solver_iterations": (1, 1000),
        "gravity_m_s2": (0.0, 20.0),
    }

    physics_hz: float = 1000.0
    solver_iterations: int = 20
    gravity_m_s2: float = 9.81
    batch_substeps: bool = True


class World:
    """A PyBullet physics client with the project's settings.

    Args:
        config: engine settings.
        gui: open the PyBullet GUI instead of DIRECT.
    """

    def __init__(self, config: WorldConfig | None = None, gui: bool = False) -> None:
        self.config = config or WorldConfig()
        self.gui = gui
        mode = p.GUI if gui else p.DIRECT
        with quiet_c_stdout():
            self.client = bullet_client.BulletClient(connection_mode=mode)
        self.dt_s = 1.0 / self.config.physics_hz
        self.reset()

    def reset(self, engine_substeps: int = 1) -> None:
        """Empty the world and apply the engine settings (deterministic rebuild).

        Args:
            engine_substeps: physics steps the engine runs inside one :meth:`step` call (PyBullet's
                ``numSubSteps``; 1 = one step per call). With n > 1 one call advances n·dt with
                an external force held over all n steps (Bullet clears applied forces once, after
                the call), so a control period costs one Python round trip instead of n.
        """
        n = Interval(1, 100, integer=True).check("engine_substeps", engine_substeps, SimConfigError)
        self.engine_substeps = n
        c = self.client
        c.resetSimulation()
        c.setPhysicsEngineParameter(
            fixedTimeStep=self.dt_s * n,
            numSolverIterations=self.config.solver_iterations,
            deterministicOverlappingPairs=1,
            numSubSteps=n if n > 1 else 0,
        )
        c.setGravity(0.0, 0.0, -self.config.gravity_m_s2)
        if self.gui:
            c.configureDebugVisualizer(c.COV_ENABLE_GUI, 0)

    @property
    def motor_force_scale(self) -> float:
        """Factor on a motor's force limit so that it is the same torque at any
        ``engine_substeps``: PyBullet turns the limit into an impulse over the whole call's time
        step (``fixedTimeStep``), not over one engine substep (measured: with the limit / n, n
        engine substeps track n single steps to 3e-6 rad in a saturated start and 1e-10 rad in
        tracking; without it the motors are n× stronger while saturated)."""
        return 1.0 / self.engine_substeps

    def step(self, n: int = 1, external_force: tuple | None = None) -> None:
        """Advance the physics by `n` steps of `dt_s`.

        Args:
            n: physics steps; with ``engine_substeps`` > 1 a multiple of it.
            external_force: (body, link, force_N (3,), point_m (3,)), both in the world frame,
                applied during every step (PyBullet clears external forces after each call).
        """
        cid = self.client._client  # raw call: bullet_client's per-call wrapper costs ~1 µs
        calls, rem = divmod(n, self.engine_substeps)
        if rem:
            raise SimConfigError(
                f"step({n}) is not a multiple of engine_substeps = {self.engine_substeps}"
            )
        if external_force is None:
            for _ in range(calls):
                p.stepSimulation(physicsClientId=cid)
            return
        body, link, force, point = external_force
        apply = p.applyExternalForce
        frame = p.WORLD_FRAME
        for _ in range(calls):
            apply(body, link, force, point, frame, physicsClientId=cid)
            p.stepSimulation(physicsClientId=cid)

    def render_rgb(
        self, target_m: np.ndarray, width: int = 480, height: int = 360, distance_m: float = 0.6
    ) -> np.ndarray:
        """An RGB image (H, W, 3) uint8 looking at `target_m` (TinyRenderer, works in DIRECT)."""
        c = self.client
        view = c.computeViewMatrixFromYawPitchRoll(
            cameraTargetPosition=list(map(float, target_m)),
            distance=distance_m,
            yaw=20.0,
            pitch=-20.0,
            roll=0.0,
            upAxisIndex=2,
        )
        proj = c.computeProjectionMatrixFOV(fov=50, aspect=width / height, nearVal=0.02, farVal=5)
        img = c.getCameraImage(width, height, view, proj, renderer=p.ER_TINY_RENDERER)
        rgba = np.reshape(np.asarray(img[2], dtype=np.uint8), (height, width, 4))
        return rgba[:, :, :3].copy()

    def close(self) -> None:
        """Disconnect the client (idempotent)."""
        with contextlib.suppress(p.error):  # already disconnected
            self.client.disconnect()
