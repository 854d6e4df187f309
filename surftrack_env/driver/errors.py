"""Typed exceptions of the real-robot driver.

Every exception derives from :class:`DriverError` (a ``RuntimeError``) *and*, where one fits, from
the builtin it refines, so callers can catch either the driver family or the builtin::

    DriverError(RuntimeError)
    ├── DriverConfigError(DriverError, ValueError)     bad argument given to the driver
    ├── ProtocolError(DriverError, ValueError)         malformed bytes on the wire
    │   └── FramingError(ProtocolError)                a TCP stream cannot be split into messages
    ├── SensorTimeout(DriverError, TimeoutError)       no RDT record within the timeout
    ├── SensorUnreachable(DriverError, ConnectionError) ICMP "port unreachable" from the sensor
    ├── SensorStatusError(DriverError)                 record with a nonzero status word
    ├── RobotConnectionLost(DriverError, ConnectionError) a robot socket closed or failed
    ├── RobotTimeout(DriverError, TimeoutError)        no reply / no fresh state within the timeout
    ├── RobotReplyError(DriverError)                   the controller answered FAILURE
    └── SafetyStop(DriverError)                        the controller reports e-stop / error

Messages say what was wrong and what to do about it. A failure of a link during a run names the
stop it causes (:attr:`DriverError.stop_reason`, a
:class:`~surftrack_env.driver.safety.StopReason` value), where it is defined.
"""

from __future__ import annotations

import inspect
from typing import Any, ClassVar

__all__ = [
    "DriverConfigError",
    "DriverError",
    "FramingError",
    "ProtocolError",
    "RobotConnectionLost",
    "RobotReplyError",
    "RobotTimeout",
    "SafetyStop",
    "SensorStatusError",
    "SensorTimeout",
    "SensorUnreachable",
]


class DriverError(RuntimeError):
    """Base class of every error raised by :mod:`surftrack_env.driver`.

    Attributes:
        stop_reason: the value of the :class:`~surftrack_env.driver.safety.StopReason` a run
            ends with when this error ends it (a link failure); None for the others.
    """

    stop_reason: ClassVar[str | None] = None


class _DetailedError(DriverError):
    """A driver error that carries details: the attributes annotated on its class, given by
    keyword after the message (each required unless the class gives it a default)."""

    def __init__(self, message: str, **details: Any) -> None:
        super().__init__(message)
        names = [
            name
            for klass in type(self).__mro__
            if issubclass(klass, _DetailedError)
            for name in inspect.get_annotations(klass)
        ]
        what = f"{type(self).__name__}()"
        unknown = sorted(details.keys() - set(names))
        if unknown:
            raise TypeError(f"{what} got unexpected keyword arguments {unknown}")
        for name in names:
            if name in details:
                setattr(self, name, details[name])
            elif not hasattr(self, name):
                raise TypeError(f"{what} missing required keyword argument {name!r}")


class DriverConfigError(DriverError, ValueError):
    """An argument given to a driver class is invalid (out of range, wrong shape, not finite)."""


class ProtocolError(DriverError, ValueError):
    """Bytes received (or about to be sent) do not follow the wire format."""


class FramingError(ProtocolError, _DetailedError):
    """A simple_message byte stream contained a frame that could not be decoded.

    Attributes:
        messages: the messages decoded *before* the bad frame in the same ``feed`` call (so no
            valid message is lost).
        desynchronized: ``True`` when the LENGTH prefix itself was invalid: the frame boundary is
            lost and the TCP connection must be closed and re-opened (the framer refuses further
            input until :meth:`MessageFramer.reset`). ``False`` when only the frame content was
            bad: the frame was skipped and the stream can go on.
    """

    messages: tuple[Any, ...] = ()
    desynchronized: bool


class SensorTimeout(DriverError, TimeoutError):  # noqa: N818 (names fixed by the driver API)
    """No valid RDT record arrived from the force sensor within the timeout."""


class SensorUnreachable(DriverError, ConnectionError):  # noqa: N818 (names fixed by the driver API)
    """The force sensor's address answered 'port unreachable' (nothing listens there)."""

    stop_reason = "sensor_lost"


class SensorStatusError(_DetailedError):
    """A record carried a nonzero status word (the sensor flags a warning or an error).

    Attributes:
        record: the :class:`~surftrack_env.driver.rdt.RdtRecord` that carried it.
        status: its status word.
    """

    record: Any
    status: int


class RobotConnectionLost(DriverError, ConnectionError):  # noqa: N818 (names fixed by the driver API)
    """A robot socket (motion or state) closed or failed; the controller stops the arm."""

    stop_reason = "robot_lost"


class RobotTimeout(DriverError, TimeoutError):  # noqa: N818 (names fixed by the driver API)
    """The robot controller did not reply, or its state stream went stale, within the timeout."""

    stop_reason = "robot_timeout"


class RobotReplyError(_DetailedError):
    """The controller answered a service request with FAILURE (or an invalid reply code).

    Attributes:
        reply_code: the reply code received (2 = FAILURE, 0 = invalid).
        sequence: the trajectory-point sequence number the request carried.
    """

    reply_code: int
    sequence: int
    stop_reason = "robot_failure"


class SafetyStop(_DetailedError):  # noqa: N818 (names fixed by the driver API)
    """The controller reports a state in which motion must not be commanded (e-stop, error,
    drives off or motion not possible).

    Attributes:
        status: the :class:`~surftrack_env.driver.simple_message.RobotStatus` that triggered it.
    """

    status: Any
    stop_reason = "robot_status"
