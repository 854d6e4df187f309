"""The real-robot side of surftrack: force-sensor and robot drivers (no simulator imported).

Layout (wire format separate from session):

* :mod:`.errors` — typed exceptions (``DriverError`` family, each also a builtin where one fits).
* :mod:`.rdt` — ATI Net F/T RDT wire format (OptoForce / OnRobot HEX Ethernet DAQ), no sockets.
* :mod:`.simple_message` — ROS-Industrial simple_message wire format (Stäubli VAL3, little-endian),
  no sockets; :class:`~.simple_message.MessageFramer` splits a TCP stream into messages.
* :mod:`.sensor_client` — :class:`~.sensor_client.NetFTClient`, the UDP RDT session.
* :mod:`.robot_client` — :class:`~.robot_client.RobotLink` (the interface a transport implements)
  and :class:`~.robot_client.SimpleMessageRobotLink` (two TCP sockets to the VAL3 server).
* :mod:`.safety` — :class:`~.safety.SafetyMonitor`, its limits and the typed stop reasons
  (:class:`~.safety.SafetyViolation`, a :class:`~.errors.SafetyStop`; :class:`~.safety.StopReason`).
* :mod:`.gains` — where the gains come from: fixed, a gain schedule, an ONNX policy.
* :mod:`.config` — :class:`~.config.DriveConfig`, what a run is (set-point, episode rules, link
  timing, start-pose checks).
* :mod:`.loop` — :class:`~.loop.Driver`: connect, check the start pose, the 10 ms ticks, stop and
  close (every run-level name is importable from here).
* :mod:`.stages` — one cycle's stages (inputs → requests to end → command → send → phase and
  tuner, through :class:`surftrack_env.episode.EpisodeSequencer`).
* :mod:`.log` — the per-cycle drive log (CSV through :mod:`csv`, or JSON lines) and its reader;
  :mod:`.timing` — the run's :class:`~.timing.TimingReport`; :mod:`.realtime` — deadline
  sleep, the frozen heap, preallocated timing samples.
* :mod:`.cli` — ``surftrack-drive``.

The device side (the Net F/T and VAL3 emulators with fault injection, and
``surftrack-virtual-cell``, the PyBullet cell behind both protocols) lives in
:mod:`surftrack_env.devices`; nothing here imports it or the simulator.

Units: forces N, torques N·m, joints rad, durations s (the SI side of the conventions).
"""

from __future__ import annotations

from . import errors
from .errors import *  # noqa: F403  (every driver error is public: errors.__all__)
from .rdt import RdtRecord
from .robot_client import JointState, RobotLink, SimpleMessageRobotLink
from .safety import SafetyViolation, StopReason
from .sensor_client import NetFTClient, SensorStats
from .simple_message import RobotStatus

__all__ = [
    *errors.__all__,
    "JointState",
    "NetFTClient",
    "RdtRecord",
    "RobotLink",
    "RobotStatus",
    "SafetyViolation",
    "SensorStats",
    "SimpleMessageRobotLink",
    "StopReason",
]
