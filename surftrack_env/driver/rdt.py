"""Wire format of the ATI Net F/T "RDT" protocol, as spoken by the OptoForce / OnRobot HEX
Ethernet DAQ (no sockets here: see :mod:`~surftrack_env.driver.sensor_client` and
:mod:`surftrack_env.devices` for the sessions).

Protocol (UDP, device port :data:`RDT_PORT` = 49152, everything **big-endian**):

* Request, client → device, :data:`REQUEST_SIZE` = 8 bytes::

      u16 header = 0x1234 | u16 command | u32 data

  Commands (:class:`RdtCommand`): 0x0000 stop; 0x0002 start streaming (data = number of records,
  0 = endless); 0x0003 buffered and 0x0004 multi-unit streaming (ATI); 0x0042 bias (OptoForce:
  data 0xFF = bias on, 0x00 = bias off; ATI: bias now, data 0); 0x0081 filter (OptoForce, data =
  filter code 0..6, see :data:`FILTER_CUTOFF_HZ`); 0x0082 speed (OptoForce, data = record period in
  ms: 10 → 100 Hz). For bias, filter and speed only the **low 16 bits** of data are meaningful: some
  ROS drivers copy the value into both halves (speed 10 arrives as 0x000A000A).

* Record, device → client, :data:`RECORD_SIZE` = 36 bytes, one per datagram::

      u32 rdt_sequence | u32 ft_sequence | u32 status | i32 Fx Fy Fz Tx Ty Tz  (counts)

  ``rdt_sequence`` starts at ≥ 1 and grows by one per datagram; ``status`` 0 is OK (ATI
  0x80010000 is a warning). Forces are counts / ``counts_per_n`` [N], torques counts /
  ``counts_per_nm`` [N·m]; the OptoForce / OnRobot defaults are :data:`DEFAULT_COUNTS_PER_N` =
  10 000 and :data:`DEFAULT_COUNTS_PER_NM` = 100 000 (an ATI box is typically 1 000 000 counts/N,
  read its calibration).

Public API: :class:`RdtCommand`, :class:`RdtRequest`, :class:`RdtRecord`, :func:`encode_request`,
:func:`decode_request`, :func:`encode_record`, :func:`decode_record`, :func:`wrench_to_counts`,
:func:`sequence_newer`, the filter-code helpers and the constants. Every decoder raises
:class:`~surftrack_env.driver.errors.ProtocolError` (a ``ValueError``) on bad input, never anything
else.
"""

from __future__ import annotations

import math
import operator
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum

from ..common.limits import positive_number
from .errors import DriverConfigError, ProtocolError

__all__ = [
    "BIAS_OFF",
    "BIAS_ON",
    "DEFAULT_COUNTS_PER_N",
    "DEFAULT_COUNTS_PER_NM",
    "FILTER_CUTOFF_HZ",
    "I32_MAX",
    "I32_MIN",
    "RDT_HEADER",
    "RDT_PORT",
    "RECORD_SIZE",
    "REQUEST_SIZE",
    "STATUS_ATI_WARNING",
    "U32_MAX",
    "RdtCommand",
    "RdtRecord",
    "RdtRequest",
    "cutoff_for_filter_code",
    "decode_record",
    "decode_request",
    "encode_record",
    "encode_request",
    "filter_code_for_cutoff",
    "sequence_newer",
    "wrench_to_counts",
]

RDT_PORT = 49152
"""UDP port the device listens on."""
RDT_HEADER = 0x1234
"""First u16 of every request."""
REQUEST_SIZE = 8
"""Bytes in one request."""
RECORD_SIZE = 36
"""Bytes in one record (one datagram)."""
DEFAULT_COUNTS_PER_N = 10_000.0
"""OptoForce / OnRobot default force scaling [counts/N]."""
DEFAULT_COUNTS_PER_NM = 100_000.0
"""OptoForce / OnRobot default torque scaling [counts/(N·m)]."""
BIAS_ON = 0xFF
"""OptoForce bias request data: subtract the current reading from now on."""
BIAS_OFF = 0x00
"""OptoForce bias request data: stop subtracting (ATI: data 0 means 'bias now')."""
STATUS_ATI_WARNING = 0x8001_0000
"""An ATI status word that flags a warning."""
U32_MAX = 0xFFFF_FFFF
I32_MIN = -(2**31)
I32_MAX = 2**31 - 1

FILTER_CUTOFF_HZ: dict[int, float | None] = {
    0: None,
    1: 500.0,
    2: 150.0,
    3: 50.0,
    4: 15.0,
    5: 5.0,
    6: 1.5,
}
"""OptoForce filter code → low-pass cut-off [Hz] (``None`` = no filter). Code 4 = 15 Hz is the DAQ
default and the paper's setting."""

_REQUEST = struct.Struct(">HHI")
_RECORD = struct.Struct(">III6i")


class RdtCommand(IntEnum):
    """RDT request command codes (u16)."""

    STOP = 0x0000
    START = 0x0002
    START_BUFFERED = 0x0003
    START_MULTI_UNIT = 0x0004
    BIAS = 0x0042
    SET_FILTER = 0x0081
    SET_SPEED = 0x0082


_LOW16_COMMANDS = frozenset({RdtCommand.BIAS, RdtCommand.SET_FILTER, RdtCommand.SET_SPEED})


def filter_code_for_cutoff(cutoff_hz: float | None) -> int:
    """The OptoForce filter code for a cut-off frequency [Hz] (``None`` or 0 → code 0, no filter).

    Raises:
        DriverConfigError: the cut-off is not one the DAQ offers (500, 150, 50, 15, 5, 1.5 Hz).
    """
    if cutoff_hz is None or cutoff_hz == 0:
        return 0
    for code, hz in FILTER_CUTOFF_HZ.items():
        if hz is not None and math.isclose(hz, cutoff_hz, rel_tol=1e-9):
            return code
    offered = ", ".join(f"{hz:g}" for hz in FILTER_CUTOFF_HZ.values() if hz is not None)
    raise DriverConfigError(
        f"no OptoForce filter has a {cutoff_hz!r} Hz cut-off; choose one of {offered} Hz or None"
    )


def cutoff_for_filter_code(code: int) -> float | None:
    """The cut-off frequency [Hz] of an OptoForce filter code (``None`` for code 0, no filter).

    Raises:
        DriverConfigError: the code is not 0..6.
    """
    try:
        return FILTER_CUTOFF_HZ[int(code)]
    except (KeyError, TypeError, ValueError):
        raise DriverConfigError(
            f"OptoForce filter code must be 0..6 (0 none, 4 = 15 Hz), got {code!r}"
        ) from None


@dataclass(frozen=True, slots=True)
class RdtRequest:
    """One client → device request.

    Attributes:
        command: the command code.
        data: the full u32 data word as on the wire.
    """

    command: RdtCommand
    data: int = 0

    @property
    def argument(self) -> int:
        """The meaningful part of ``data``: its low 16 bits for bias, filter and speed (see the
        module docstring), the whole word otherwise (e.g. the record count of START)."""
        if self.command in _LOW16_COMMANDS:
            return self.data & 0xFFFF
        return self.data

    # Constructors for the requests a client sends (one per command; data as the device wants).
    @classmethod
    def start(cls, count: int = 0) -> RdtRequest:
        """Start streaming ``count`` records (0 = until STOP)."""
        return cls(RdtCommand.START, count)

    @classmethod
    def stop(cls) -> RdtRequest:
        """Stop streaming."""
        return cls(RdtCommand.STOP, 0)

    @classmethod
    def bias(cls, on: bool = True) -> RdtRequest:
        """OptoForce bias on (0xFF: zero the current reading) or off (0x00)."""
        return cls(RdtCommand.BIAS, BIAS_ON if on else BIAS_OFF)

    @classmethod
    def set_filter(cls, code: int) -> RdtRequest:
        """OptoForce low-pass filter by code 0..6 (4 = 15 Hz)."""
        cutoff_for_filter_code(code)  # validates
        return cls(RdtCommand.SET_FILTER, int(code))

    @classmethod
    def set_speed(cls, period_ms: int) -> RdtRequest:
        """OptoForce record period [ms] (10 → 100 Hz, 1 → 1 kHz)."""
        try:
            period = operator.index(period_ms)
        except TypeError:
            period = 0
        if not 1 <= period <= 0xFFFF:
            raise DriverConfigError(
                f"RDT speed is a record period in whole ms, 1..65535 (10 → 100 Hz), "
                f"got {period_ms!r}"
            )
        return cls(RdtCommand.SET_SPEED, period)


def encode_request(request: RdtRequest) -> bytes:
    """The 8 wire bytes of ``request``.

    Raises:
        ProtocolError: ``data`` does not fit a u32.
    """
    if not 0 <= request.data <= U32_MAX:
        raise ProtocolError(f"RDT request data must fit a u32 (0..{U32_MAX}), got {request.data}")
    return _REQUEST.pack(RDT_HEADER, int(request.command), request.data)


def _wrong_size(what: str, size: int, got: int, advice: str = "") -> ProtocolError:
    """The error for an RDT `what` ("request", "record") of `got` bytes instead of `size`."""
    return ProtocolError(
        f"an RDT {what} is {size} bytes, got {got} "
        f"({'short' if got < size else 'long'} by {abs(got - size)}){advice}"
    )


def decode_request(data: bytes | bytearray | memoryview) -> RdtRequest:
    """Parse one 8-byte request.

    Raises:
        ProtocolError: wrong length, wrong header, unknown command, a filter code outside 0..6 or a
            speed period of 0 ms.
    """
    raw = bytes(data)
    if len(raw) != REQUEST_SIZE:
        raise _wrong_size("request", REQUEST_SIZE, len(raw))
    header, command, word = _REQUEST.unpack(raw)
    if header != RDT_HEADER:
        raise ProtocolError(
            f"RDT request header must be 0x{RDT_HEADER:04X}, got 0x{header:04X} "
            "(not an RDT request, or byte order swapped)"
        )
    try:
        cmd = RdtCommand(command)
    except ValueError:
        known = ", ".join(f"0x{c:04X}" for c in RdtCommand)
        raise ProtocolError(f"unknown RDT command 0x{command:04X}; known: {known}") from None
    request = RdtRequest(cmd, word)
    if cmd is RdtCommand.SET_FILTER and request.argument not in FILTER_CUTOFF_HZ:
        raise ProtocolError(
            f"RDT filter code must be 0..6, got {request.argument} (data 0x{word:08X})"
        )
    if cmd is RdtCommand.SET_SPEED and request.argument == 0:
        raise ProtocolError(f"RDT speed period must be ≥ 1 ms, got 0 (data 0x{word:08X})")
    return request


@dataclass(frozen=True, slots=True)
class RdtRecord:
    """One force/torque record, as it travels on the wire plus its SI values.

    Attributes:
        rdt_sequence: datagram counter (u32, +1 per datagram).
        ft_sequence: sample counter of the sensor's internal sampling (u32).
        status: status word (0 = OK; anything else is a warning or an error).
        counts: (Fx, Fy, Fz, Tx, Ty, Tz) in raw counts (i32), exactly as on the wire.
        force_n: (Fx, Fy, Fz) [N] in the sensor frame {S} = counts / counts_per_n.
        torque_nm: (Tx, Ty, Tz) [N·m] in {S} = counts / counts_per_nm.
        received_s: ``time.monotonic()`` [s] when a client received it; ``None`` when it was
            built or decoded outside a session.
    """

    rdt_sequence: int
    ft_sequence: int
    status: int
    counts: tuple[int, int, int, int, int, int]
    force_n: tuple[float, float, float]
    torque_nm: tuple[float, float, float]
    received_s: float | None = None

    @property
    def ok(self) -> bool:
        """``True`` when the status word is 0."""
        return self.status == 0

    @property
    def wrench(self) -> tuple[float, float, float, float, float, float]:
        """(Fx, Fy, Fz [N], Tx, Ty, Tz [N·m]) in {S}."""
        return (*self.force_n, *self.torque_nm)

    @classmethod
    def from_counts(
        cls,
        rdt_sequence: int,
        ft_sequence: int,
        status: int,
        counts: Sequence[int],
        *,
        counts_per_n: float = DEFAULT_COUNTS_PER_N,
        counts_per_nm: float = DEFAULT_COUNTS_PER_NM,
        received_s: float | None = None,
    ) -> RdtRecord:
        """Build a record from raw counts, scaling them to N and N·m."""
        _check_scale(counts_per_n, counts_per_nm)
        c = tuple(int(v) for v in counts)
        if len(c) != 6:
            raise DriverConfigError(f"an RDT record has 6 count values, got {len(c)}")
        return cls(
            rdt_sequence=int(rdt_sequence),
            ft_sequence=int(ft_sequence),
            status=int(status),
            counts=c,  # type: ignore[arg-type]
            force_n=(c[0] / counts_per_n, c[1] / counts_per_n, c[2] / counts_per_n),
            torque_nm=(c[3] / counts_per_nm, c[4] / counts_per_nm, c[5] / counts_per_nm),
            received_s=received_s,
        )

    @classmethod
    def from_wrench(
        cls,
        rdt_sequence: int,
        ft_sequence: int,
        status: int,
        wrench: Sequence[float],
        *,
        counts_per_n: float = DEFAULT_COUNTS_PER_N,
        counts_per_nm: float = DEFAULT_COUNTS_PER_NM,
    ) -> RdtRecord:
        """Build the record a device would send for ``wrench`` = (Fx, Fy, Fz [N], Tx, Ty, Tz
        [N·m]): values are quantised to counts (rounded, saturated at i32, NaN → 0), so
        ``force_n``/``torque_nm`` are what the client will read back."""
        counts = wrench_to_counts(wrench, counts_per_n=counts_per_n, counts_per_nm=counts_per_nm)
        return cls.from_counts(
            rdt_sequence,
            ft_sequence,
            status,
            counts,
            counts_per_n=counts_per_n,
            counts_per_nm=counts_per_nm,
        )


def _check_scale(counts_per_n: float, counts_per_nm: float) -> None:
    for name, value in (("counts_per_n", counts_per_n), ("counts_per_nm", counts_per_nm)):
        try:
            positive_number(name, value, error=DriverConfigError)
        except DriverConfigError as exc:
            raise DriverConfigError(
                f"{exc} (OptoForce default {DEFAULT_COUNTS_PER_N:g} counts/N, "
                f"{DEFAULT_COUNTS_PER_NM:g} counts/N·m)"
            ) from None


def _saturate_i32(value: float) -> int:
    if math.isnan(value):
        return 0
    if value >= I32_MAX:
        return I32_MAX
    if value <= I32_MIN:
        return I32_MIN
    return round(value)


def wrench_to_counts(
    wrench: Sequence[float],
    *,
    counts_per_n: float = DEFAULT_COUNTS_PER_N,
    counts_per_nm: float = DEFAULT_COUNTS_PER_NM,
) -> tuple[int, int, int, int, int, int]:
    """Quantise (Fx, Fy, Fz [N], Tx, Ty, Tz [N·m]) to i32 counts: rounded to nearest, saturated at
    the i32 limits (±inf too), NaN → 0.

    Raises:
        DriverConfigError: not 6 values, or a scale that is not finite and positive.
    """
    _check_scale(counts_per_n, counts_per_nm)
    values = [float(v) for v in wrench]
    if len(values) != 6:
        raise DriverConfigError(
            f"a wrench is 6 values (Fx, Fy, Fz [N], Tx, Ty, Tz [N·m]), got {len(values)}"
        )
    scales = (counts_per_n,) * 3 + (counts_per_nm,) * 3
    return tuple(_saturate_i32(v * s) for v, s in zip(values, scales, strict=True))  # type: ignore[return-value]


def encode_record(record: RdtRecord) -> bytes:
    """The 36 wire bytes of ``record`` (its ``counts`` are sent; they saturate at i32).

    Raises:
        ProtocolError: a sequence or the status does not fit a u32.
    """
    for name in ("rdt_sequence", "ft_sequence", "status"):
        value = getattr(record, name)
        if not 0 <= value <= U32_MAX:
            raise ProtocolError(f"RDT {name} must fit a u32 (0..{U32_MAX}), got {value}")
    counts = [min(max(int(c), I32_MIN), I32_MAX) for c in record.counts]
    if len(counts) != 6:
        raise ProtocolError(f"an RDT record has 6 count values, got {len(counts)}")
    return _RECORD.pack(record.rdt_sequence, record.ft_sequence, record.status, *counts)


def decode_record(
    data: bytes | bytearray | memoryview,
    *,
    counts_per_n: float = DEFAULT_COUNTS_PER_N,
    counts_per_nm: float = DEFAULT_COUNTS_PER_NM,
    received_s: float | None = None,
) -> RdtRecord:
    """Parse one 36-byte record (one datagram) and scale it to N and N·m.

    Raises:
        ProtocolError: the datagram is not exactly 36 bytes (a truncated, extended or foreign
            datagram, e.g. an 8-byte request echoed back).
        DriverConfigError: a scale that is not finite and positive.
    """
    raw = bytes(data)
    if len(raw) != RECORD_SIZE:
        raise _wrong_size("record", RECORD_SIZE, len(raw), "; check that the peer is an RDT device")
    rdt_seq, ft_seq, status, *counts = _RECORD.unpack(raw)
    return RdtRecord.from_counts(
        rdt_seq,
        ft_seq,
        status,
        counts,
        counts_per_n=counts_per_n,
        counts_per_nm=counts_per_nm,
        received_s=received_s,
    )


def sequence_newer(new: int, last: int) -> bool:
    """Whether u32 sequence ``new`` comes after ``last`` (serial-number arithmetic, so the counter
    may wrap from 2³²−1 to 0): ``0 < (new − last) mod 2³² < 2³¹``."""
    diff = (new - last) & U32_MAX
    return 0 < diff < 2**31
