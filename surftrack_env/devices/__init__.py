"""Device emulators: what stands on the other end of the real driver's links, for tests and the
virtual cell. Nothing in :mod:`surftrack_env.driver` imports this package (the real driver is
free of them); the emulators import the driver's wire-format modules
(:mod:`~surftrack_env.driver.rdt`, :mod:`~surftrack_env.driver.simple_message`) so both sides
speak exactly the same bytes.

* :mod:`.netft` — :class:`~.netft.NetFTServer`, an ATI Net F/T RDT (OptoForce / OnRobot DAQ)
  emulator over UDP, with :class:`~.netft.SensorFaults`.
* :mod:`.val3` — :class:`~.val3.SimpleMessageServer`, the Stäubli VAL3 ROS-Industrial
  simple_message server over TCP, with :class:`~.val3.RobotFaults` and
  :class:`~.val3.KinematicRobot`.
* :mod:`.virtual_cell` — ``surftrack-virtual-cell``: the PyBullet cell served behind both (the
  only module here that imports the simulator).
* :mod:`.service` — :class:`~.service.ThreadedService`, the lifecycle the three share
  (``start()``/``close()``, a stop event, joined threads, ``with``).
"""

from __future__ import annotations

from .netft import NETFT_PORT, NetFTServer, SensorFaults
from .val3 import (
    MOTION_PORT,
    STATE_PORT,
    TX90_JOINT_LIMITS_RAD,
    KinematicRobot,
    RobotFaults,
    SimpleMessageServer,
    SimulatedRobot,
)

__all__ = [
    "MOTION_PORT",
    "NETFT_PORT",
    "STATE_PORT",
    "TX90_JOINT_LIMITS_RAD",
    "KinematicRobot",
    "NetFTServer",
    "RobotFaults",
    "SensorFaults",
    "SimpleMessageServer",
    "SimulatedRobot",
]
