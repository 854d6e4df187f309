"""Session side of the force sensor: an RDT (ATI Net F/T protocol) client over UDP for the
OptoForce / OnRobot HEX Ethernet DAQ (wire format in :mod:`~surftrack_env.driver.rdt`).

Typical 10 ms control loop::

    with NetFTClient("192.168.1.1", timeout_s=0.05) as ft:
        ft.configure(period_ms=10, filter_code=4)  # 100 Hz records, 15 Hz low-pass (DAQ defaults)
        ft.bias()                                   # zero the reading (OptoForce bias on)
        ft.start_streaming()
        first = ft.read()                           # blocks ≤ timeout_s for a record
        while running:
            rec = ft.read_latest(max_age_s=0.05)     # never blocks: the newest record so far
            force_n = rec.force_n                   # (Fx, Fy, Fz) [N] in the sensor frame {S}
        ft.stop_streaming()

Record hygiene (counted in :attr:`NetFTClient.stats`): datagrams that are not a 36-byte record are
dropped as *malformed*; records whose ``rdt_sequence`` does not increase (duplicates, late
out-of-order datagrams) are dropped as *stale*; gaps in the sequence count as *lost*; records with
a nonzero status word are kept but *flagged* (and raise :class:`~.errors.SensorStatusError` when
``raise_on_status=True``). After ``resync_after`` consecutive stale records the client assumes
the device restarted its counter and follows the new sequence (*resyncs*).

The socket is non-blocking and every read drains it, so a slow consumer always gets the newest
record rather than a backlog. Not thread-safe: use one client per thread.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import select
import socket
import time
from dataclasses import dataclass

from .errors import (
    DriverConfigError,
    ProtocolError,
    SensorStatusError,
    SensorTimeout,
    SensorUnreachable,
)
from .rdt import (
    DEFAULT_COUNTS_PER_N,
    DEFAULT_COUNTS_PER_NM,
    RDT_PORT,
    U32_MAX,
    RdtRecord,
    RdtRequest,
    cutoff_for_filter_code,
    decode_record,
    encode_request,
    sequence_newer,
)

__all__ = ["NetFTClient", "SensorStats"]

log = logging.getLogger(__name__)

_RECV_BUFFER = 2048  # larger than any datagram we accept, so a long one is seen as long
_MAX_DRAIN = 10_000  # datagrams handled per drain at most (bounds the loop)


@dataclass(frozen=True, slots=True)
class SensorStats:
    """Counters of one :class:`NetFTClient` since :meth:`NetFTClient.open`.

    Attributes:
        datagrams: datagrams received.
        accepted: records accepted (sequence increased, or a resync).
        stale: records dropped because their ``rdt_sequence`` did not increase.
        lost: sequence numbers skipped (records the device sent that never arrived).
        malformed: datagrams that were not a valid 36-byte record.
        flagged: accepted records with a nonzero status word.
        resyncs: times the client followed a restarted sequence.
        timeouts: :meth:`NetFTClient.read` calls that timed out.
    """

    datagrams: int = 0
    accepted: int = 0
    stale: int = 0
    lost: int = 0
    malformed: int = 0
    flagged: int = 0
    resyncs: int = 0
    timeouts: int = 0


def _positive(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if not (math.isfinite(v) and v > 0):
        raise DriverConfigError(f"{name} must be a finite number > 0, got {value!r}")
    return v


class NetFTClient:
    """RDT client of one Net F/T-compatible force sensor.

    Args:
        host: sensor IP address or host name.
        port: sensor UDP port (49152 on the device; a test server's port otherwise).
        counts_per_n: force scaling [counts/N] (OptoForce / OnRobot 10 000; ATI per calibration).
        counts_per_nm: torque scaling [counts/(N·m)] (OptoForce / OnRobot 100 000).
        timeout_s: default wait of :meth:`read` [s].
        raise_on_status: raise :class:`SensorStatusError` when the record returned carries a
            nonzero status word (otherwise it is returned and counted as flagged).
        resync_after: consecutive stale records after which the client follows the new sequence
            (device reboot / counter reset), ≥ 1.
    """

    def __init__(
        self,
        host: str,
        port: int = RDT_PORT,
        *,
        counts_per_n: float = DEFAULT_COUNTS_PER_N,
        counts_per_nm: float = DEFAULT_COUNTS_PER_NM,
        timeout_s: float = 0.1,
        raise_on_status: bool = False,
        resync_after: int = 10,
    ) -> None:
        self.host = host
        self.port = int(port)
        if not 0 < self.port < 65536:
            raise DriverConfigError(f"port must be 1..65535 (device: {RDT_PORT}), got {port!r}")
        self.counts_per_n = _positive("counts_per_n", counts_per_n)
        self.counts_per_nm = _positive("counts_per_nm", counts_per_nm)
        self.timeout_s = _positive("timeout_s", timeout_s)
        if not (isinstance(resync_after, int) and resync_after >= 1):
            raise DriverConfigError(f"resync_after must be an int ≥ 1, got {resync_after!r}")
        self.raise_on_status = raise_on_status
        self.resync_after = resync_after
        self._sock: socket.socket | None = None
        self._reset_state()

    # ------------------------------------------------------------------ lifecycle

    def _reset_state(self) -> None:
        self._stats = SensorStats()
        self._latest: RdtRecord | None = None
        self._last_seq: int | None = None
        self._consecutive_stale = 0
        self._returned_accepted = 0  # stats.accepted when read()/read_latest() last returned

    def open(self) -> NetFTClient:
        """Create the UDP socket and connect it to the sensor (no datagram is sent yet)."""
        if self._sock is not None:
            return self
        self._reset_state()
        try:
            infos = socket.getaddrinfo(self.host, self.port, type=socket.SOCK_DGRAM)
        except OSError as exc:
            raise SensorUnreachable(
                f"cannot resolve force sensor host {self.host!r}: {exc}; check the address"
            ) from exc
        # Prefer IPv4 (the DAQ and NetFTServer are IPv4); "localhost" may list ::1 first.
        infos.sort(key=lambda info: info[0] != socket.AF_INET)
        family, _, _, _, address = infos[0]
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            sock.connect(address)
        except OSError as exc:
            sock.close()
            raise SensorUnreachable(
                f"cannot open a UDP socket to the force sensor at {self.host}:{self.port}: {exc}"
            ) from exc
        self._sock = sock
        log.debug("NetFT client connected to %s:%d", self.host, self.port)
        return self

    def close(self) -> None:
        """Close the socket (does not send STOP: call :meth:`stop_streaming` first if needed)."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> NetFTClient:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        if self._sock is not None:
            with contextlib.suppress(SensorUnreachable):
                self.stop_streaming()
        self.close()

    @property
    def local_address(self) -> tuple[str, int]:
        """(host, port) of the client socket."""
        return self._require_socket().getsockname()[:2]

    # ------------------------------------------------------------------ commands

    def _require_socket(self) -> socket.socket:
        if self._sock is None:
            raise SensorUnreachable("NetFTClient is not open; call open() or use it in `with`")
        return self._sock

    def send_request(self, request: RdtRequest) -> None:
        """Send one raw RDT request (the verbs below are the usual way)."""
        sock = self._require_socket()
        try:
            sock.send(encode_request(request))
        except OSError as exc:
            raise SensorUnreachable(
                f"could not send {request.command.name} to the force sensor at "
                f"{self.host}:{self.port}: {exc}"
            ) from exc

    def set_speed(self, period_ms: int = 10) -> None:
        """Record period [ms] (OptoForce 0x0082): 10 → 100 Hz, 1 → 1 kHz."""
        self.send_request(RdtRequest.set_speed(period_ms))

    def set_filter(self, filter_code: int = 4) -> None:
        """Low-pass filter code (OptoForce 0x0081): 0 none, 1 500 Hz, 2 150 Hz, 3 50 Hz,
        4 15 Hz, 5 5 Hz, 6 1.5 Hz (see :data:`~surftrack_env.driver.rdt.FILTER_CUTOFF_HZ`)."""
        cutoff_for_filter_code(filter_code)
        self.send_request(RdtRequest.set_filter(filter_code))

    def bias(self, on: bool = True) -> None:
        """OptoForce bias (0x0042): on = zero the current reading, off = raw readings again."""
        self.send_request(RdtRequest.bias(on))

    def configure(self, *, period_ms: int | None = 10, filter_code: int | None = 4) -> None:
        """Set speed and filter (``None`` leaves one unchanged). Defaults are the DAQ defaults
        and the paper's setting: 100 Hz records, 15 Hz filter."""
        if period_ms is not None:
            self.set_speed(period_ms)
        if filter_code is not None:
            self.set_filter(filter_code)

    def start_streaming(self, count: int = 0) -> None:
        """Ask for ``count`` records (0 = until :meth:`stop_streaming`)."""
        if not (isinstance(count, int) and 0 <= count <= U32_MAX):
            raise DriverConfigError(f"count must be an int 0..{U32_MAX} (0 = endless), got {count}")
        self.send_request(RdtRequest.start(count))

    def stop_streaming(self) -> None:
        """Ask the device to stop streaming."""
        self.send_request(RdtRequest.stop())

    # ------------------------------------------------------------------ reading

    @property
    def stats(self) -> SensorStats:
        """Counters since :meth:`open` (a snapshot)."""
        return self._stats

    @property
    def latest(self) -> RdtRecord | None:
        """The newest accepted record without touching the socket (``None`` before the first)."""
        return self._latest

    def _count(self, **increments: int) -> None:
        s = self._stats
        self._stats = dataclasses.replace(
            s, **{k: getattr(s, k) + v for k, v in increments.items()}
        )

    def _ingest(self, raw: bytes, received_s: float) -> None:
        self._count(datagrams=1)
        try:
            rec = decode_record(
                raw,
                counts_per_n=self.counts_per_n,
                counts_per_nm=self.counts_per_nm,
                received_s=received_s,
            )
        except ProtocolError as exc:
            self._count(malformed=1)
            log.debug("dropped malformed RDT datagram: %s", exc)
            return
        seq = rec.rdt_sequence
        if self._last_seq is None or sequence_newer(seq, self._last_seq):
            if self._last_seq is not None:
                gap = ((seq - self._last_seq) & U32_MAX) - 1
                if gap:
                    self._count(lost=gap)
        elif self._consecutive_stale + 1 >= self.resync_after:
            log.warning(
                "RDT sequence restarted (%d after %d, %d stale in a row): following it",
                seq,
                self._last_seq,
                self._consecutive_stale + 1,
            )
            self._count(resyncs=1)
        else:
            self._consecutive_stale += 1
            self._count(stale=1)
            return
        self._consecutive_stale = 0
        self._last_seq = seq
        self._latest = rec
        self._count(accepted=1, flagged=int(rec.status != 0))

    def _drain(self) -> None:
        """Read every datagram waiting on the socket, without blocking."""
        sock = self._require_socket()
        for _ in range(_MAX_DRAIN):
            try:
                raw = sock.recv(_RECV_BUFFER)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError as exc:
                raise SensorUnreachable(
                    f"the force sensor at {self.host}:{self.port} answered 'port unreachable': "
                    "nothing listens there; check the address, port and that the DAQ is on"
                ) from exc
            except OSError as exc:
                raise SensorUnreachable(
                    f"receiving from the force sensor at {self.host}:{self.port} failed: {exc}"
                ) from exc
            self._ingest(raw, time.monotonic())

    def _deliver(self, record: RdtRecord) -> RdtRecord:
        self._returned_accepted = self._stats.accepted
        if self.raise_on_status and record.status != 0:
            raise SensorStatusError(
                f"force sensor record {record.rdt_sequence} has status 0x{record.status:08X} "
                "(nonzero = warning or error: check the sensor, its cable and overload)",
                record=record,
                status=record.status,
            )
        return record

    def read_latest(self, max_age_s: float | None = None) -> RdtRecord | None:
        """Drain the socket and return the newest record received so far (possibly one already
        returned: compare ``rdt_sequence``), or ``None`` if none ever arrived. Never blocks.

        Args:
            max_age_s: if given, raise :class:`SensorTimeout` when the newest record is older
                than this [s] (or there is none).

        Raises:
            SensorTimeout, SensorStatusError (with ``raise_on_status``), SensorUnreachable.
        """
        self._drain()
        rec = self._latest
        if max_age_s is not None:
            now = time.monotonic()
            age = math.inf if rec is None or rec.received_s is None else now - rec.received_s
            if age > max_age_s:
                self._count(timeouts=1)
                raise SensorTimeout(
                    f"newest force record is {'missing' if rec is None else f'{age:.3f} s old'}"
                    f" (limit {max_age_s} s) from {self.host}:{self.port}; is streaming "
                    "started and the sensor powered?"
                )
        if rec is None:
            return None
        return self._deliver(rec)

    def read(self, timeout_s: float | None = None) -> RdtRecord:
        """Wait for a record newer than the last one returned, then return the newest.

        Args:
            timeout_s: longest wait [s]; default the client's ``timeout_s``.

        Raises:
            SensorTimeout: no new valid record within the timeout.
            SensorStatusError: the record has a nonzero status and ``raise_on_status`` is set.
            SensorUnreachable: the socket reports the sensor unreachable.
        """
        wait_s = self.timeout_s if timeout_s is None else _positive("timeout_s", timeout_s)
        sock = self._require_socket()
        deadline = time.monotonic() + wait_s
        while True:
            self._drain()
            if self._stats.accepted > self._returned_accepted and self._latest is not None:
                return self._deliver(self._latest)
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                self._count(timeouts=1)
                s = self._stats
                raise SensorTimeout(
                    f"no valid RDT record from {self.host}:{self.port} within {wait_s} s "
                    f"({s.datagrams} datagrams so far, {s.malformed} malformed, {s.stale} "
                    "stale); call start_streaming() and check the sensor address and power"
                )
            select.select([sock], [], [], remaining)
