"""The simulated TX90: URDF in PyBullet, joint position servo, and the robot link's latency.

Servo model (documented values, docs/physics.md):
- Joints under PyBullet POSITION_CONTROL, torque limited to the TX90's joint efforts (tx90.md).
  `position_gain` sets how much of the remaining error the servo removes per physics step:
  gain 0.2 at 1 kHz is a first-order lag of τ ≈ dt/gain = 5 ms — the CS8's joint interpolation and
  servo seen from a 10 ms command stream (an industrial position loop of ~30 Hz bandwidth).
  The arm is stiff: under the ≤ 30 N contact loads its joints deviate by < 1 µrad.
- Link latency (the paper's PC ↔ CS8 Ethernet link): a joint target sent at control cycle n reaches
  the servo at cycle n + `cmd_latency_cycles`; the joint angles a cycle reads are those measured
  `state_latency_cycles` cycles earlier (SOAP read).

The URDF is loaded with URDF_MERGE_FIXED_LINKS: a collision shape on a fixed-joint link produced no
contact force in PyBullet 3.2.7 (pybullet_notes.md); merged, the ball sphere belongs to link_6.
"""

from __future__ import annotations

import collections
import operator
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
import pybullet as p

from assets import asset_path

from ..common.limits import Choice, Interval, Limit, LimitedConfig
from ..kernels.servo import cs8_setpoints
from .world import SimConfigError, World, quiet_c_stdout

URDF_NAME = "tx90_polish.urdf"
TOOL_LINKS_BELOW_SENSOR = ("tool_clamp", "spindle", "tool_ball")

_POSITION = operator.itemgetter(0)  # a joint state's position
#: what a cycle reads between two refreshes of a polled joint read (RobotConfig.stale_read)
STALE_READS = ("hold", "commanded")
#: how a joint target reaches the servo (RobotConfig.cmd_interpolation)
CMD_INTERPOLATIONS = ("hold", "cs8_4ms")
#: the CS8's interpolation period [s] (250 Hz; as_printed_part.md, "Controller link")
CS8_INTERPOLATION_S = 0.004


@dataclass(frozen=True)
class RobotConfig(LimitedConfig, error=SimConfigError):
    """Servo and link settings.

    Attributes:
        position_gain: PyBullet motor position gain in (0, 1] (fraction of error per physics step).
        velocity_gain: PyBullet motor velocity gain in [0, 1].
        effort_scale: motor torque limit as a multiple of the URDF effort.
        cmd_latency_cycles: control cycles between sending a target and the servo acting on it.
        state_latency_cycles: age, in control cycles, of the joint angles a cycle reads.
        state_refresh_cycles: the joint read refreshes every this many control cycles (1: every
            cycle, as before; the paper polls the joints over SOAP, and a public CS8 driver polls
            at 10–20 Hz: 5–10 cycles; docs/physics.md "The robot link").
        state_refresh_jitter_cycles: each interval between refreshes is drawn uniformly from
            ``state_refresh_cycles`` ± this (at least 1 cycle; seeded by the episode).
        stale_read: what a cycle reads between refreshes: ``"hold"`` the last fresh reading (a
            polled value, as SOAP returns it), ``"commanded"`` the driver's previous command in
            its place (a driver that uses a reading only once).
        cmd_interpolation: how a target reaches the servo: ``"hold"`` (default: held from the
            period's start) or ``"cs8_4ms"`` (the CS8's 250 Hz interpolator: the servo target
            moves from the previous target to the new one over one control period, updated at
            4 ms ticks; as_printed_part.md, "Controller link").
    """

    LIMITS: ClassVar[dict[str, Limit]] = {
        "position_gain": Interval(0.0, 1.0, lo_open=True),
        "velocity_gain": (0.0, 1.0),
        "effort_scale": (0.1, 100.0),
        "cmd_latency_cycles": Interval(0, 20, integer=True),
        "state_latency_cycles": Interval(0, 20, integer=True),
        "state_refresh_cycles": Interval(1, 20, integer=True),
        "state_refresh_jitter_cycles": Interval(0, 10, integer=True),
        "stale_read": Choice(STALE_READS),
        "cmd_interpolation": Choice(CMD_INTERPOLATIONS),
    }

    position_gain: float = 0.2
    velocity_gain: float = 1.0
    effort_scale: float = 1.0
    cmd_latency_cycles: int = 1
    state_latency_cycles: int = 1
    state_refresh_cycles: int = 1
    state_refresh_jitter_cycles: int = 0
    stale_read: str = "hold"
    cmd_interpolation: str = "hold"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.state_refresh_jitter_cycles >= max(self.state_refresh_cycles, 1) and (
            self.state_refresh_jitter_cycles > 0
        ):
            raise SimConfigError(
                f"state_refresh_jitter_cycles ({self.state_refresh_jitter_cycles}) must be less "
                f"than state_refresh_cycles ({self.state_refresh_cycles})"
            )

    @property
    def interpolated(self) -> bool:
        """A target reaches the servo through the CS8's interpolator (a setpoint per step)."""
        return self.cmd_interpolation != "hold"

    @property
    def polled(self) -> bool:
        """The joint read is not fresh every cycle (a poll period or jitter is set)."""
        return self.state_refresh_cycles > 1 or self.state_refresh_jitter_cycles > 0


def tool_mass_below_sensor(urdf_path: Path) -> tuple[float, np.ndarray]:
    """Mass [kg] and centre of mass [m, sensor frame] of the links the sensor carries.

    Reads the fixed-joint chain below `ft_sensor` from the URDF (identity rotations are assumed for
    these joints, which the URDF documents).
    """
    root = ET.parse(urdf_path).getroot()
    links = {ln.get("name"): ln for ln in root.findall("link")}
    joints = {j.find("child").get("link"): j for j in root.findall("joint")}

    def offset_from_sensor(link: str) -> np.ndarray:
        off = np.zeros(3)
        while link != "ft_sensor":
            j = joints[link]
            off += np.array([float(v) for v in j.find("origin").get("xyz").split()])
            link = j.find("parent").get("link")
        return off

    m_total, mc = 0.0, np.zeros(3)
    for name in TOOL_LINKS_BELOW_SENSOR:
        inert = links[name].find("inertial")
        m = float(inert.find("mass").get("value"))
        com = np.array([float(v) for v in inert.find("origin").get("xyz").split()])
        m_total += m
        mc += m * (offset_from_sensor(name) + com)
    return m_total, mc / m_total


class RobotLink:
    """The robot link's latency queues, shared by both plants' robots (docs/physics.md).

    A joint target sent at control cycle n reaches the servo at cycle n + ``cmd_latency_cycles``;
    the joint angles a cycle reads were sampled ``state_latency_cycles`` cycles earlier. Subclasses
    give the servo: :meth:`_apply_target` (the target that reached it) and :meth:`true_q` (the
    joints now).
    """

    config: RobotConfig

    def _reset_link(self, q: np.ndarray, seed: int | list[int] | None = None) -> None:
        q = np.array(q, dtype=float)
        q.flags.writeable = False
        self._cmd_q: collections.deque[np.ndarray] = collections.deque(
            [q] * self.config.cmd_latency_cycles
        )
        self._state_q: collections.deque[np.ndarray] = collections.deque(
            [q] * (self.config.state_latency_cycles + 1)
        )
        #: the last three targets that reached the servo, oldest first (the CS8 interpolator's)
        self._targets = (q, q, q)
        self._n_sent = 0
        self._read = q
        #: the last read was refreshed in this cycle (False between a polled read's refreshes)
        self.read_fresh = True
        self._polled = self.config.polled
        self._interpolated = self.config.interpolated
        self._poll_rng = np.random.default_rng(seed) if self._polled else None
        self._until_refresh = self._draw_refresh_interval()

    def _draw_refresh_interval(self) -> int:
        c = self.config
        j = c.state_refresh_jitter_cycles
        n = c.state_refresh_cycles
        if j and self._poll_rng is not None:
            n += int(self._poll_rng.integers(-j, j + 1))
        return max(1, n)

    def _apply_target(self, q: np.ndarray) -> None:
        raise NotImplementedError

    def true_q(self) -> np.ndarray:
        """Joint angles now [rad] (simulator truth, not what the controller sees)."""
        raise NotImplementedError

    def send(self, q_target_rad: np.ndarray) -> None:
        """Queue a joint target; the one that has travelled through the link reaches the servo."""
        q = np.asarray(q_target_rad, dtype=float)
        if q.flags.writeable:  # keep our own, immutable copy of what was sent
            q = q.copy()
            q.flags.writeable = False
        self._cmd_q.append(q)
        reached = self._cmd_q.popleft()
        if self._interpolated:  # the CS8's interpolator ramps from the previous targets
            self._targets = (self._targets[1], self._targets[2], reached)
            self._n_sent += 1
        self._apply_target(reached)

    def sample_state(self) -> None:
        """Record the joint angles at the end of a control cycle (enter the state link), and
        refresh the read when the poll is due."""
        q = self.true_q()
        q.setflags(write=False)
        self._state_q.append(q)
        self._state_q.popleft()
        if not self._polled:  # a fresh read every cycle
            self._read = self._state_q[0]
            return
        self._until_refresh -= 1
        if self._until_refresh <= 0:
            self._read = self._state_q[0]
            self.read_fresh = True
            self._until_refresh = self._draw_refresh_interval()
        else:
            self.read_fresh = False

    @property
    def latest_q(self) -> np.ndarray:
        """The joint angles sampled at the end of the last cycle [rad] (truth, no latency).
        Read-only."""
        return self._state_q[-1]

    def read_q(self) -> np.ndarray:
        """Joint angles as the controller reads them [rad]: sampled `state_latency_cycles` cycles
        ago, at the last refresh of the poll (every cycle by default). Read-only; see
        :attr:`read_fresh` and ``RobotConfig.stale_read``."""
        return self._read

    def servo_targets(self, substeps: int, physics_dt_s: float) -> np.ndarray | None:
        """(substeps, 6) servo targets over the coming control period under the CS8's 4 ms
        interpolator (``cmd_interpolation="cs8_4ms"``); None when the target is held.

        The command that reaches the servo at the start T_n of period n is interpolated linearly
        from the previous command, over one control period P: s(τ) = θ(n−1) + (τ − T_n)/P ·
        (θ(n) − θ(n−1)) for τ in [T_n, T_n + P], so the setpoint is continuous; the servo sees
        s at the last 4 ms tick (ticks on the clock since the reset, T_n = n·P)."""
        if not self._interpolated:
            return None
        q2, q1, q0 = self._targets  # θ(n−2), θ(n−1), θ(n)
        dt_us = round(physics_dt_s * 1e6)
        start_us = (self._n_sent - 1) * substeps * dt_us
        tick_us = round(CS8_INTERPOLATION_S * 1e6)
        return cs8_setpoints(q2, q1, q0, start_us, dt_us, substeps, tick_us)


class SimRobot(RobotLink):
    """The TX90 in a :class:`World`, with a latency-delayed command and state path.

    Args:
        world: the physics world.
        config: servo and link settings.
        urdf_path: URDF to load (default: the shipped `tx90_polish.urdf`).
    """

    def __init__(
        self, world: World, config: RobotConfig | None = None, urdf_path: Path | None = None
    ) -> None:
        self.world = world
        self.config = config or RobotConfig()
        self.urdf_path = Path(urdf_path) if urdf_path else asset_path("urdf", URDF_NAME)
        c = world.client
        with quiet_c_stdout():
            self.body = c.loadURDF(
                str(self.urdf_path),
                basePosition=[0, 0, 0],
                useFixedBase=True,
                flags=p.URDF_MERGE_FIXED_LINKS,
            )
        self.joints = [
            j
            for j in range(c.getNumJoints(self.body))
            if c.getJointInfo(self.body, j)[2] == p.JOINT_REVOLUTE
        ]
        if len(self.joints) != 6:
            raise SimConfigError(
                f"expected 6 revolute joints in {self.urdf_path}, found {len(self.joints)}"
            )
        self.ball_link = self.joints[-1]  # merged: the ball sphere lives on link_6
        self.efforts = np.array([c.getJointInfo(self.body, j)[10] for j in self.joints])
        # Friction coefficients multiply in Bullet: the ball carries 1, the part carries μ.
        c.changeDynamics(
            self.body,
            self.ball_link,
            lateralFriction=1.0,
            spinningFriction=0.0,
            rollingFriction=0.0,
        )
        for j in range(-1, c.getNumJoints(self.body)):
            c.changeDynamics(self.body, j, linearDamping=0.0, angularDamping=0.0)
        self._forces = list(self.efforts * self.config.effort_scale * world.motor_force_scale)
        self._pg = [self.config.position_gain] * 6
        self._vg = [self.config.velocity_gain] * 6
        self._cid = c._client  # the raw client id for the per-cycle calls
        self._reset_link(np.zeros(6))

    def reset(self, q_rad: np.ndarray, seed: int | list[int] | None = None) -> None:
        """Put the arm at `q_rad` at rest, servo holding it, latency queues filled with it;
        `seed` draws the poll's jitter (``state_refresh_jitter_cycles``)."""
        q = np.asarray(q_rad, dtype=float)
        c = self.world.client
        for j, qj in zip(self.joints, q, strict=True):
            c.resetJointState(self.body, j, float(qj), 0.0)
        self._apply_target(q)
        self._reset_link(q, seed)

    @property
    def motor_settings(self) -> tuple[list[float], list[float], list[float]]:
        """(force limits [N·m] as given to the engine per call, position gains, velocity gains) of
        the six motors (for a replay of the engine alone: surftrack_env/bench.py)."""
        return list(self._forces), list(self._pg), list(self._vg)

    def _apply_target(self, q: np.ndarray) -> None:
        p.setJointMotorControlArray(  # raw call: bullet_client's wrapper costs ~1 µs a call
            self.body,
            self.joints,
            p.POSITION_CONTROL,
            targetPositions=q.tolist(),
            forces=self._forces,
            positionGains=self._pg,
            velocityGains=self._vg,
            physicsClientId=self._cid,
        )

    def true_q(self) -> np.ndarray:
        states = p.getJointStates(self.body, self.joints, physicsClientId=self._cid)
        return np.array(list(map(_POSITION, states)))
