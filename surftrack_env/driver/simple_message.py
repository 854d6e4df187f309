"""Wire format of ROS-Industrial *simple_message*, **little-endian** as the Stäubli VAL3 server
(ros-industrial/staubli_val3_driver) speaks it. No sockets here: see
:mod:`~surftrack_env.driver.robot_client` and :mod:`surftrack_env.devices`.

Frame (all i32 / f32, little-endian)::

    i32 LENGTH            bytes after this field = 12 + len(body)
    i32 msg_type          MsgType
    i32 comm_type         CommType: 1 topic, 2 service request, 3 service reply
    i32 reply_code        ReplyCode: 0 invalid/unused, 1 success, 2 failure
    body                  per msg_type, joint arrays always 10 slots [rad]

Bodies (:data:`BODY_SIZE`):

* PING 1: empty.
* JOINT_POSITION 10 (44 B): i32 sequence, f32 joints[10] [rad].
* JOINT_TRAJ_PT 11 (52 B): i32 sequence, f32 joints[10] [rad], f32 velocity fraction (0, 1],
  f32 duration [s]. Special sequences: :class:`SpecialSequence` (−1 start download, −2 start
  streaming, −3 end trajectory, −4 stop now).
* STATUS 13 (28 B): 7 × i32: drives_powered, e_stopped, error_code, in_error, in_motion, mode,
  motion_possible; the flags are tri-state (:class:`TriState` −1 unknown, 0 false, 1 true), ``mode``
  is :class:`RobotMode` (−1 unknown, 1 manual, 2 auto), ``error_code`` is the controller's number.
* JOINT_FEEDBACK 15 (132 B): i32 robot_id, i32 valid_fields (bit mask :class:`FeedbackField`),
  f32 time [s], f32 positions[10] [rad], f32 velocities[10] [rad/s], f32 accelerations[10] [rad/s²].

A service reply may carry the request's body (echo, what this package's server sends) or no body
at all; both decode. Message types outside this list are a :class:`~.errors.ProtocolError` unless
the decoder is given ``allow_unknown=True`` (then the body comes back as :class:`RawBody`).

Payload dataclasses store their floats **quantised to float32** (what the wire carries), so
``decode_message(encode_message(m)) == m`` for every message without NaN.

Public API: the enums, the payload dataclasses, :class:`Message`, :func:`encode_message`,
:func:`decode_message`, :class:`MessageFramer` (incremental TCP stream decoder) and the constants.
"""

from __future__ import annotations

import contextlib
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import IntEnum, IntFlag
from typing import ClassVar, TypeAlias

from .errors import DriverConfigError, FramingError, ProtocolError

__all__ = [
    "BODY_SIZE",
    "HEADER_SIZE",
    "MAX_JOINTS",
    "MAX_LENGTH",
    "MOTION_PORT",
    "PING_REQUEST",
    "PREFIX_SIZE",
    "STATE_PORT",
    "CommType",
    "FeedbackField",
    "JointFeedback",
    "JointPosition",
    "JointTrajPt",
    "Message",
    "MessageFramer",
    "MsgType",
    "Payload",
    "RawBody",
    "ReplyCode",
    "RobotMode",
    "RobotStatus",
    "SpecialSequence",
    "TriState",
    "decode_message",
    "encode_message",
]

MOTION_PORT = 11000
"""TCP port of the VAL3 server's motion (JOINT_TRAJ_PT service) socket."""
STATE_PORT = 11002
"""TCP port of the VAL3 server's state (JOINT_POSITION / STATUS topic) socket."""
MAX_JOINTS = 10
"""Slots in every simple_message joint array."""
PREFIX_SIZE = 4
"""Bytes of the LENGTH prefix."""
HEADER_SIZE = 12
"""Bytes of the header (msg_type, comm_type, reply_code)."""
MAX_LENGTH = 4096
"""Largest LENGTH the framer accepts [bytes after the prefix]. The largest standard message
(JOINT_TRAJ_PT_FULL) has LENGTH 148; anything above 4096 is taken as a corrupt stream."""

_I32_MIN = -(2**31)
_I32_MAX = 2**31 - 1
_PREFIX = struct.Struct("<i")
_HEADER = struct.Struct("<iii")
_F32 = struct.Struct("<f")


class MsgType(IntEnum):
    """simple_message standard message types used here."""

    PING = 1
    JOINT_POSITION = 10
    JOINT_TRAJ_PT = 11
    STATUS = 13
    JOINT_TRAJ_PT_FULL = 14
    JOINT_FEEDBACK = 15


class CommType(IntEnum):
    """Communication type of a frame."""

    INVALID = 0
    TOPIC = 1
    SERVICE_REQUEST = 2
    SERVICE_REPLY = 3


class ReplyCode(IntEnum):
    """Reply code of a frame (``INVALID`` = unused, for topics and requests)."""

    INVALID = 0
    SUCCESS = 1
    FAILURE = 2


class SpecialSequence(IntEnum):
    """JOINT_TRAJ_PT sequence values with a special meaning."""

    START_TRAJECTORY_DOWNLOAD = -1
    START_TRAJECTORY_STREAMING = -2
    END_TRAJECTORY = -3
    STOP_TRAJECTORY = -4


class TriState(IntEnum):
    """ROS-Industrial tri-state flag."""

    UNKNOWN = -1
    FALSE = 0
    TRUE = 1


class RobotMode(IntEnum):
    """ROS-Industrial robot mode."""

    UNKNOWN = -1
    MANUAL = 1
    AUTO = 2


class FeedbackField(IntFlag):
    """JOINT_FEEDBACK ``valid_fields`` bits."""

    TIME = 0x01
    POSITION = 0x02
    VELOCITY = 0x04
    ACCELERATION = 0x08


# ---------------------------------------------------------------------------------------------
# Field helpers


def _i32(name: str, value: int) -> int:
    try:
        v = int(value)
    except (TypeError, ValueError):
        raise DriverConfigError(f"{name} must be an integer, got {value!r}") from None
    if v != value or not _I32_MIN <= v <= _I32_MAX:
        raise DriverConfigError(f"{name} must be an int32 ({_I32_MIN}..{_I32_MAX}), got {value!r}")
    return v


def _f32(name: str, value: float) -> float:
    """``value`` rounded to the nearest float32 (what the wire carries)."""
    try:
        return _F32.unpack(_F32.pack(float(value)))[0]
    except (OverflowError, TypeError, ValueError):
        raise DriverConfigError(
            f"{name} must be a number representable as float32 (|x| < 3.4e38), got {value!r}"
        ) from None


def _joints(name: str, values: Sequence[float]) -> tuple[float, ...]:
    """10 float32 slots: fewer values are padded with 0.0 (unused joints)."""
    vals = list(values)
    if len(vals) > MAX_JOINTS:
        raise DriverConfigError(f"{name} has at most {MAX_JOINTS} joints, got {len(vals)}")
    vals += [0.0] * (MAX_JOINTS - len(vals))
    return tuple(_f32(f"{name}[{i}]", v) for i, v in enumerate(vals))


def _tri(name: str, value: int) -> TriState:
    try:
        return TriState(int(value))
    except ValueError:
        raise ProtocolError(
            f"STATUS {name} must be tri-state -1/0/1 (unknown/false/true), got {value}"
        ) from None


# ---------------------------------------------------------------------------------------------
# Payloads


@dataclass(frozen=True, slots=True)
class JointPosition:
    """JOINT_POSITION body: the controller's measured joint positions.

    Attributes:
        sequence: message counter (int32).
        joints_rad: 10 joint slots [rad] (float32; a 6-axis arm uses the first 6, the rest 0).
    """

    MSG_TYPE: ClassVar[MsgType] = MsgType.JOINT_POSITION
    _STRUCT: ClassVar[struct.Struct] = struct.Struct("<i10f")

    sequence: int
    joints_rad: tuple[float, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "sequence", _i32("sequence", self.sequence))
        object.__setattr__(self, "joints_rad", _joints("joints_rad", self.joints_rad))

    def pack(self) -> bytes:
        return self._STRUCT.pack(self.sequence, *self.joints_rad)

    @classmethod
    def unpack(cls, body: bytes) -> JointPosition:
        seq, *joints = cls._STRUCT.unpack(body)
        return cls(seq, tuple(joints))


@dataclass(frozen=True, slots=True)
class JointTrajPt:
    """JOINT_TRAJ_PT body: one joint-space trajectory point.

    Attributes:
        sequence: point counter ≥ 0, or a :class:`SpecialSequence` (−4 = stop now).
        joints_rad: 10 joint slots [rad] (float32).
        velocity_fraction: fraction of the maximum joint speed, (0, 1] (float32); the VAL3 server
            answers FAILURE for ≤ 0.
        duration_s: segment duration [s] (float32).
    """

    MSG_TYPE: ClassVar[MsgType] = MsgType.JOINT_TRAJ_PT
    _STRUCT: ClassVar[struct.Struct] = struct.Struct("<i10fff")

    sequence: int
    joints_rad: tuple[float, ...]
    velocity_fraction: float
    duration_s: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "sequence", _i32("sequence", self.sequence))
        object.__setattr__(self, "joints_rad", _joints("joints_rad", self.joints_rad))
        object.__setattr__(
            self, "velocity_fraction", _f32("velocity_fraction", self.velocity_fraction)
        )
        object.__setattr__(self, "duration_s", _f32("duration_s", self.duration_s))

    def pack(self) -> bytes:
        return self._STRUCT.pack(
            self.sequence, *self.joints_rad, self.velocity_fraction, self.duration_s
        )

    @classmethod
    def unpack(cls, body: bytes) -> JointTrajPt:
        seq, *rest = cls._STRUCT.unpack(body)
        return cls(seq, tuple(rest[:MAX_JOINTS]), rest[MAX_JOINTS], rest[MAX_JOINTS + 1])


@dataclass(frozen=True, slots=True)
class RobotStatus:
    """STATUS body: the controller's state flags.

    Attributes:
        drives_powered, e_stopped, in_error, in_motion, motion_possible: :class:`TriState`.
        error_code: controller error number (0 = none).
        mode: :class:`RobotMode` value (kept as int so a vendor value survives a round trip).
    """

    MSG_TYPE: ClassVar[MsgType] = MsgType.STATUS
    _STRUCT: ClassVar[struct.Struct] = struct.Struct("<7i")

    drives_powered: TriState = TriState.UNKNOWN
    e_stopped: TriState = TriState.UNKNOWN
    error_code: int = 0
    in_error: TriState = TriState.UNKNOWN
    in_motion: TriState = TriState.UNKNOWN
    mode: int = RobotMode.UNKNOWN
    motion_possible: TriState = TriState.UNKNOWN

    def __post_init__(self) -> None:
        for name in ("drives_powered", "e_stopped", "in_error", "in_motion", "motion_possible"):
            try:
                object.__setattr__(self, name, TriState(int(getattr(self, name))))
            except ValueError:
                raise DriverConfigError(
                    f"RobotStatus.{name} must be -1/0/1, got {getattr(self, name)!r}"
                ) from None
        object.__setattr__(self, "error_code", _i32("error_code", self.error_code))
        object.__setattr__(self, "mode", _i32("mode", self.mode))

    @property
    def motion_allowed(self) -> bool:
        """``True`` unless the controller says e-stopped, in error, drives off or motion not
        possible (an UNKNOWN flag does not block: the VAL3 server may not fill every field)."""
        return self.blocking_reason() is None

    def blocking_reason(self) -> str | None:
        """Why motion must not be commanded, or ``None``."""
        if self.e_stopped is TriState.TRUE:
            return "the emergency stop is engaged: release it and re-enable the drives"
        if self.in_error is TriState.TRUE:
            return (
                f"the controller is in error (error_code {self.error_code}): clear it on the "
                "pendant"
            )
        if self.drives_powered is TriState.FALSE:
            return "the drives are not powered: enable power on the pendant"
        if self.motion_possible is TriState.FALSE:
            return "the controller reports that motion is not possible (check mode and power)"
        return None

    def pack(self) -> bytes:
        return self._STRUCT.pack(
            self.drives_powered,
            self.e_stopped,
            self.error_code,
            self.in_error,
            self.in_motion,
            self.mode,
            self.motion_possible,
        )

    @classmethod
    def unpack(cls, body: bytes) -> RobotStatus:
        d, e, code, err, mot, mode, poss = cls._STRUCT.unpack(body)
        return cls(
            drives_powered=_tri("drives_powered", d),
            e_stopped=_tri("e_stopped", e),
            error_code=code,
            in_error=_tri("in_error", err),
            in_motion=_tri("in_motion", mot),
            mode=mode,
            motion_possible=_tri("motion_possible", poss),
        )


@dataclass(frozen=True, slots=True)
class JointFeedback:
    """JOINT_FEEDBACK body: measured joint state with optional velocities / accelerations.

    Attributes:
        robot_id: robot / group index.
        valid_fields: :class:`FeedbackField` bit mask saying which arrays are filled.
        time_s: controller time stamp [s] (float32).
        positions_rad, velocities_rad_s, accelerations_rad_s2: 10 slots each (float32).
    """

    MSG_TYPE: ClassVar[MsgType] = MsgType.JOINT_FEEDBACK
    _STRUCT: ClassVar[struct.Struct] = struct.Struct("<iif30f")

    robot_id: int = 0
    valid_fields: int = 0
    time_s: float = 0.0
    positions_rad: tuple[float, ...] = field(default=())
    velocities_rad_s: tuple[float, ...] = field(default=())
    accelerations_rad_s2: tuple[float, ...] = field(default=())

    def __post_init__(self) -> None:
        object.__setattr__(self, "robot_id", _i32("robot_id", self.robot_id))
        object.__setattr__(self, "valid_fields", _i32("valid_fields", self.valid_fields))
        object.__setattr__(self, "time_s", _f32("time_s", self.time_s))
        for name in ("positions_rad", "velocities_rad_s", "accelerations_rad_s2"):
            object.__setattr__(self, name, _joints(name, getattr(self, name)))

    def pack(self) -> bytes:
        return self._STRUCT.pack(
            self.robot_id,
            self.valid_fields,
            self.time_s,
            *self.positions_rad,
            *self.velocities_rad_s,
            *self.accelerations_rad_s2,
        )

    @classmethod
    def unpack(cls, body: bytes) -> JointFeedback:
        rid, valid, t, *arrays = cls._STRUCT.unpack(body)
        return cls(rid, valid, t, tuple(arrays[:10]), tuple(arrays[10:20]), tuple(arrays[20:30]))


@dataclass(frozen=True, slots=True)
class RawBody:
    """Body of a message type this module does not know (only with ``allow_unknown=True``)."""

    data: bytes

    def pack(self) -> bytes:
        return bytes(self.data)


Payload: TypeAlias = JointPosition | JointTrajPt | RobotStatus | JointFeedback | RawBody

_PAYLOAD_CLASSES: dict[int, type] = {
    MsgType.JOINT_POSITION: JointPosition,
    MsgType.JOINT_TRAJ_PT: JointTrajPt,
    MsgType.STATUS: RobotStatus,
    MsgType.JOINT_FEEDBACK: JointFeedback,
}

BODY_SIZE: dict[MsgType, int] = {
    MsgType.PING: 0,
    MsgType.JOINT_POSITION: JointPosition._STRUCT.size,  # 44
    MsgType.JOINT_TRAJ_PT: JointTrajPt._STRUCT.size,  # 52
    MsgType.STATUS: RobotStatus._STRUCT.size,  # 28
    MsgType.JOINT_FEEDBACK: JointFeedback._STRUCT.size,  # 132
}
"""Body size [bytes] of each message type this module decodes (JOINT_TRAJ_PT_FULL 14 is named
in :class:`MsgType` but not decoded)."""


# ---------------------------------------------------------------------------------------------
# Message


@dataclass(frozen=True, slots=True)
class Message:
    """One simple_message frame.

    Attributes:
        msg_type: a :class:`MsgType` (or any int32 with a :class:`RawBody` payload).
        comm_type: topic, service request or service reply.
        reply_code: ``INVALID`` for topics and requests; ``SUCCESS`` / ``FAILURE`` in replies.
        payload: the decoded body, or ``None`` for an empty body (PING, or a reply without echo).
    """

    msg_type: int
    comm_type: CommType = CommType.TOPIC
    reply_code: ReplyCode = ReplyCode.INVALID
    payload: Payload | None = None

    def __post_init__(self) -> None:
        mt = _i32("msg_type", self.msg_type)
        with contextlib.suppress(ValueError):
            mt = MsgType(mt)  # keep a plain int for an unknown type
        object.__setattr__(self, "msg_type", mt)
        try:
            object.__setattr__(self, "comm_type", CommType(self.comm_type))
            object.__setattr__(self, "reply_code", ReplyCode(self.reply_code))
        except ValueError as exc:
            raise DriverConfigError(f"invalid simple_message header field: {exc}") from None
        payload = self.payload
        expected = _PAYLOAD_CLASSES.get(mt)
        if payload is None:
            if expected is not None and self.comm_type is not CommType.SERVICE_REPLY:
                raise DriverConfigError(
                    f"a {MsgType(mt).name} {self.comm_type.name} needs a "
                    f"{expected.__name__} payload (only replies may have an empty body)"
                )
        elif isinstance(payload, RawBody):
            if mt in BODY_SIZE:
                raise DriverConfigError(
                    f"RawBody is only for unknown message types, not {MsgType(mt).name}"
                )
        elif expected is None or not isinstance(payload, expected):
            raise DriverConfigError(
                f"payload {type(payload).__name__} does not match msg_type {mt!r}"
            )

    @classmethod
    def topic(cls, payload: Payload) -> Message:
        """A topic (streamed) message carrying ``payload``."""
        return cls(payload.MSG_TYPE, CommType.TOPIC, ReplyCode.INVALID, payload)  # type: ignore[union-attr]

    @classmethod
    def request(cls, payload: Payload) -> Message:
        """A service request carrying ``payload``."""
        return cls(payload.MSG_TYPE, CommType.SERVICE_REQUEST, ReplyCode.INVALID, payload)  # type: ignore[union-attr]

    def reply(self, code: ReplyCode, *, echo: bool = True) -> Message:
        """The service reply to this request, with ``code`` and (if ``echo``) the same body."""
        return Message(self.msg_type, CommType.SERVICE_REPLY, code, self.payload if echo else None)


PING_REQUEST = Message(MsgType.PING, CommType.SERVICE_REQUEST, ReplyCode.INVALID, None)
"""A PING service request (empty body)."""


def encode_message(message: Message) -> bytes:
    """The wire bytes of ``message`` (prefix + header + body)."""
    body = b"" if message.payload is None else message.payload.pack()
    length = HEADER_SIZE + len(body)
    if length > MAX_LENGTH:
        raise ProtocolError(f"message LENGTH {length} exceeds MAX_LENGTH {MAX_LENGTH}")
    return (
        _PREFIX.pack(length)
        + _HEADER.pack(int(message.msg_type), int(message.comm_type), int(message.reply_code))
        + body
    )


def _decode_after_prefix(view: bytes, *, allow_unknown: bool) -> Message:
    """Decode header + body (the ``LENGTH`` bytes after the prefix)."""
    msg_type, comm_type, reply_code = _HEADER.unpack_from(view, 0)
    body = view[HEADER_SIZE:]
    try:
        comm = CommType(comm_type)
    except ValueError:
        raise ProtocolError(
            f"simple_message comm_type must be 1 topic, 2 request or 3 reply, got {comm_type}"
        ) from None
    if comm is CommType.INVALID:
        raise ProtocolError("simple_message comm_type 0 (invalid) is never sent by a peer")
    try:
        code = ReplyCode(reply_code)
    except ValueError:
        raise ProtocolError(
            f"simple_message reply_code must be 0 invalid, 1 success or 2 failure, got {reply_code}"
        ) from None
    try:
        mt = MsgType(msg_type)
    except ValueError:
        if not allow_unknown:
            raise ProtocolError(
                f"unknown simple_message msg_type {msg_type} ({len(body)} B body); known: "
                + ", ".join(f"{t.name} {int(t)}" for t in BODY_SIZE)
            ) from None
        return Message(msg_type, comm, code, RawBody(bytes(body)))
    if mt not in BODY_SIZE:
        if not allow_unknown:
            raise ProtocolError(f"simple_message {mt.name} ({int(mt)}) is not decoded here")
        return Message(mt, comm, code, RawBody(bytes(body)))
    size = BODY_SIZE[mt]
    if len(body) == 0 and (size == 0 or comm is CommType.SERVICE_REPLY):
        return Message(mt, comm, code, None)
    if len(body) != size:
        allowed = f"{size}" + (" or 0" if comm is CommType.SERVICE_REPLY and size else "")
        raise ProtocolError(
            f"simple_message {mt.name} {comm.name} body must be {allowed} bytes, got {len(body)}"
        )
    payload = _PAYLOAD_CLASSES[mt].unpack(bytes(body))
    return Message(mt, comm, code, payload)


def decode_message(
    frame: bytes | bytearray | memoryview, *, allow_unknown: bool = False
) -> Message:
    """Parse exactly one complete frame (prefix included).

    Raises:
        ProtocolError: shorter than 16 bytes, LENGTH that does not match the frame size or is
            outside 12..:data:`MAX_LENGTH`, unknown comm_type / reply_code / msg_type, a body size
            that does not match the type, or a STATUS flag that is not tri-state.
    """
    raw = bytes(frame)
    if len(raw) < PREFIX_SIZE + HEADER_SIZE:
        raise ProtocolError(
            f"a simple_message frame is at least {PREFIX_SIZE + HEADER_SIZE} bytes "
            f"(prefix + header), got {len(raw)}"
        )
    (length,) = _PREFIX.unpack_from(raw, 0)
    if not HEADER_SIZE <= length <= MAX_LENGTH:
        raise ProtocolError(
            f"simple_message LENGTH must be {HEADER_SIZE}..{MAX_LENGTH}, got {length}"
        )
    if length != len(raw) - PREFIX_SIZE:
        raise ProtocolError(
            f"simple_message LENGTH says {length} bytes follow the prefix, the frame has "
            f"{len(raw) - PREFIX_SIZE}"
        )
    return _decode_after_prefix(raw[PREFIX_SIZE:], allow_unknown=allow_unknown)


class MessageFramer:
    """Incremental decoder of a simple_message TCP byte stream.

    ``feed(chunk)`` accepts any split of the stream (partial prefixes, headers, bodies) and
    returns the messages completed by that chunk, in order.

    Errors (both :class:`~.errors.FramingError`, a ``ProtocolError``):

    * LENGTH outside 12..``max_length`` (checked as soon as the 4 prefix bytes are in, so a corrupt
      prefix is never waited on): the stream is **desynchronised**; the framer drops its buffer and
      refuses further input until :meth:`reset` (close and re-open the connection).
    * A frame with a valid LENGTH but bad content (unknown type, body size that does not match the
      type, …): that frame is skipped, the framer stays usable.

    In both cases ``error.messages`` holds the messages decoded before the bad frame in the same
    call; frames after a skipped one stay buffered and come out of the next ``feed`` (``feed(b"")``
    will do). :meth:`feed_skip_bad` does that loop for you.

    Args:
        max_length: largest LENGTH accepted [bytes], 12..:data:`MAX_LENGTH`.
        allow_unknown: pass unknown message types through as :class:`RawBody` instead of failing.
    """

    def __init__(self, *, max_length: int = MAX_LENGTH, allow_unknown: bool = False) -> None:
        if not HEADER_SIZE <= max_length <= MAX_LENGTH:
            raise DriverConfigError(
                f"max_length must be {HEADER_SIZE}..{MAX_LENGTH} bytes, got {max_length}"
            )
        self._max_length = max_length
        self._allow_unknown = allow_unknown
        self._buf = bytearray()
        self._desync_reason: str | None = None
        self.bytes_fed = 0
        """Bytes accepted since the last :meth:`reset`."""

    @property
    def desynchronized(self) -> bool:
        """``True`` after a bad LENGTH, until :meth:`reset`."""
        return self._desync_reason is not None

    @property
    def buffered(self) -> int:
        """Bytes held waiting for the rest of a frame."""
        return len(self._buf)

    def reset(self) -> None:
        """Forget buffered bytes and any desynchronisation (call it for a new connection)."""
        self._buf.clear()
        self._desync_reason = None
        self.bytes_fed = 0

    def feed(self, data: bytes | bytearray | memoryview) -> list[Message]:
        """Add ``data`` to the stream; return the messages it completes.

        Raises:
            FramingError: see the class docstring.
        """
        if self._desync_reason is not None:
            raise FramingError(
                f"stream is desynchronised ({self._desync_reason}); close the connection, "
                "reconnect and call reset()",
                desynchronized=True,
            )
        buf = self._buf
        buf += data
        offset_base = self.bytes_fed
        self.bytes_fed += len(data)
        out: list[Message] = []
        pos = 0
        try:
            while len(buf) - pos >= PREFIX_SIZE:
                (length,) = _PREFIX.unpack_from(buf, pos)
                if not HEADER_SIZE <= length <= self._max_length:
                    stream_offset = offset_base - (len(buf) - len(data)) + pos
                    self._desync_reason = (
                        f"LENGTH {length} at stream byte {stream_offset} is outside "
                        f"{HEADER_SIZE}..{self._max_length}"
                    )
                    buf.clear()
                    pos = 0
                    raise FramingError(
                        f"simple_message {self._desync_reason}: the stream is corrupt or not "
                        "simple_message (little-endian); reconnect",
                        messages=tuple(out),
                        desynchronized=True,
                    )
                end = pos + PREFIX_SIZE + length
                if len(buf) < end:
                    break
                frame = bytes(buf[pos + PREFIX_SIZE : end])
                pos = end
                try:
                    out.append(_decode_after_prefix(frame, allow_unknown=self._allow_unknown))
                except ProtocolError as exc:
                    raise FramingError(
                        f"{exc} (frame skipped)", messages=tuple(out), desynchronized=False
                    ) from exc
        finally:
            if pos:
                del buf[:pos]
        return out

    def feed_skip_bad(
        self, data: bytes | bytearray | memoryview
    ) -> tuple[list[Message], list[FramingError]]:
        """Like :meth:`feed`, but skips frames with bad content instead of stopping at them.

        Returns:
            (messages, skipped): every valid message completed by ``data``, in order, and one
            error per skipped frame.

        Raises:
            FramingError: only when the stream is desynchronised (bad LENGTH); its ``messages``
                are the valid ones before the bad prefix.
        """
        messages: list[Message] = []
        skipped: list[FramingError] = []
        chunk: bytes | bytearray | memoryview = data
        while True:  # each pass consumes at least one frame, so this ends
            try:
                messages += self.feed(chunk)
                return messages, skipped
            except FramingError as exc:
                messages += exc.messages
                if exc.desynchronized:
                    raise FramingError(
                        str(exc), messages=tuple(messages), desynchronized=True
                    ) from exc
                skipped.append(exc)
                chunk = b""
