"""Device side of the ATI Net F/T RDT protocol: :class:`NetFTServer`, an emulator of the
OptoForce / OnRobot HEX Ethernet DAQ (UDP port 49152 on the real device), with fault injection
(:class:`SensorFaults`: dropped, garbled, reordered, duplicated, stalled records, a status word).

It serves the tests (on port 0, loopback) and the virtual cell (:mod:`.virtual_cell`), which puts
a simulation behind it: the server asks a ``source`` callable for the newest wrench. The wire
format is :mod:`surftrack_env.driver.rdt` (shared with the real driver's client).

Threads: the server runs one daemon thread; ``close()`` (or leaving a ``with`` block) stops it
within ~0.1 s, and ``lifetime_s`` makes it stop by itself. The socket binds to loopback by
default.
"""

from __future__ import annotations

import collections
import logging
import math
import random
import select
import socket
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np

from ..common.limits import COUNT, Interval, Limit, LimitedConfig
from ..driver import rdt
from ..driver.errors import DriverConfigError, ProtocolError
from .service import ThreadedService

__all__ = ["NETFT_PORT", "NetFTServer", "SensorFaults", "WrenchSource"]

log = logging.getLogger(__name__)

NETFT_PORT = rdt.RDT_PORT
"""The UDP port of a real Net F/T / OptoForce DAQ, 49152 (every standard client talks to it)."""

_POLL_S = 0.02  # how often blocked server threads look at their stop flag [s]

WrenchSource = Callable[[], Sequence[float]]
"""Returns the newest (Fx, Fy, Fz [N], Tx, Ty, Tz [N·m]) in the sensor frame {S}."""


def _zero_wrench() -> Sequence[float]:
    return (0.0,) * 6


# =============================================================================================
# Force sensor


@dataclass(frozen=True, slots=True)
class SensorFaults(LimitedConfig, error=DriverConfigError, prefix="SensorFaults."):
    """Faults a :class:`NetFTServer` injects into its record stream (0 / False = off).

    Counting is over records generated (1, 2, 3, …), so ``drop_every=3`` drops records 3, 6, 9.

    Attributes:
        drop_every: do not send every k-th record; its sequence number is used up, so the client
            sees a gap (lost records).
        garbage_every: after every k-th record also send a datagram of random bytes whose length
            is not 36 (malformed).
        swap_every: hold every k-th record back and send it right after the next one (out of
            order: the late one is stale).
        duplicate_every: send every k-th record twice (stale duplicate).
        status_word: status word of every record (0 OK; e.g. ``STATUS_ATI_WARNING``).
        stalled: send no records at all (requests are still obeyed).
    """

    LIMITS: ClassVar[dict[str, Limit]] = {
        **dict.fromkeys(("drop_every", "garbage_every", "swap_every", "duplicate_every"), COUNT),
        "status_word": Interval(0, rdt.U32_MAX, integer=True),
    }

    drop_every: int = 0
    garbage_every: int = 0
    swap_every: int = 0
    duplicate_every: int = 0
    status_word: int = 0
    stalled: bool = False


class NetFTServer(ThreadedService):
    """Emulates an OptoForce / OnRobot HEX Ethernet DAQ (ATI Net F/T RDT over UDP).

    Obeys STOP, START (0x0002; 0x0003 buffered and 0x0004 multi-unit are served as plain START,
    one record per datagram), BIAS, SET_FILTER and SET_SPEED (low 16 bits of data). Records go to
    the address of the last START, every ``period_ms``; ``rdt_sequence`` starts at 1 and grows by
    one per record generated; ``ft_sequence`` counts the device's internal 1 kHz samples (grows
    by ``period_ms`` per record). Malformed requests are counted and ignored, as a device does.

    Filtering: the DAQ's filter type is not documented; with ``filtering="server"`` (default)
    this emulator applies a first-order low-pass at the code's cut-off, updated once per record (a
    modelling choice). With ``filtering="source"`` the source already is the DAQ's filtered output
    (a sensor model with its own filter, e.g. the virtual cell's): the server records the filter
    code a client sets (:attr:`filter_code`, for the source to follow) but sends the source's
    values unfiltered, so nothing is filtered twice.

    Clock: with ``clock="internal"`` (default) the server thread sends a record every
    ``period_ms``. With ``clock="external"`` the thread only answers requests and the owner calls
    :meth:`publish` once per sample of its own clock (a simulation's physics tick), so records are
    phase-locked to the simulated measurement; :attr:`period_ms` is then for the owner to honour.

    Args:
        bind: (host, port) to bind; port 0 picks a free one (see :attr:`address`).
        source: callable returning the newest (Fx, Fy, Fz [N], Tx, Ty, Tz [N·m]); called from the
            server thread once per record. Default: zero wrench.
        counts_per_n, counts_per_nm: scaling written into the records.
        period_ms: initial record period [ms] (DAQ default 10 → 100 Hz).
        filter_code: initial filter code (DAQ default 4 → 15 Hz).
        bias_mode: ``"optoforce"`` (data 0xFF bias on, 0x00 off) or ``"ati"`` (any data: bias now).
        faults: injected faults; replace them any time with :attr:`faults`.
        lifetime_s: stop by itself after this long [s] (``None`` = until :meth:`close`).
        seed: seed of the garbage generator.
        filtering: ``"server"`` (filter here) or ``"source"`` (the source is already filtered).
        clock: ``"internal"`` (records every ``period_ms``) or ``"external"`` (:meth:`publish`).
    """

    def __init__(
        self,
        bind: tuple[str, int] = ("127.0.0.1", 0),
        source: WrenchSource | None = None,
        *,
        counts_per_n: float = rdt.DEFAULT_COUNTS_PER_N,
        counts_per_nm: float = rdt.DEFAULT_COUNTS_PER_NM,
        period_ms: int = 10,
        filter_code: int = 4,
        bias_mode: Literal["optoforce", "ati"] = "optoforce",
        faults: SensorFaults | None = None,
        lifetime_s: float | None = None,
        seed: int = 0,
        filtering: Literal["server", "source"] = "server",
        clock: Literal["internal", "external"] = "internal",
    ) -> None:
        if bias_mode not in ("optoforce", "ati"):
            raise DriverConfigError(f"bias_mode must be 'optoforce' or 'ati', got {bias_mode!r}")
        if filtering not in ("server", "source"):
            raise DriverConfigError(f"filtering must be 'server' or 'source', got {filtering!r}")
        if clock not in ("internal", "external"):
            raise DriverConfigError(f"clock must be 'internal' or 'external', got {clock!r}")
        self.filtering = filtering
        self.clock = clock
        if not (isinstance(period_ms, int) and 1 <= period_ms <= 0xFFFF):
            raise DriverConfigError(f"period_ms must be an int 1..65535, got {period_ms!r}")
        rdt.cutoff_for_filter_code(filter_code)
        # Probe the scaling once (raises DriverConfigError if bad).
        rdt.RdtRecord.from_wrench(
            1, 0, 0, (0.0,) * 6, counts_per_n=counts_per_n, counts_per_nm=counts_per_nm
        )
        super().__init__()
        self._bind = bind
        self._source = source or _zero_wrench
        self.counts_per_n = float(counts_per_n)
        self.counts_per_nm = float(counts_per_nm)
        self.bias_mode = bias_mode
        self.faults = faults or SensorFaults()
        self.lifetime_s = lifetime_s
        self._rng = random.Random(seed)
        self._lock = threading.Lock()
        self._sock: socket.socket | None = None
        # Device state (guarded by _lock where read from other threads).
        self._period_ms = period_ms
        self._filter_code = filter_code
        self._filtered: np.ndarray | None = None
        self._bias = np.zeros(6)
        self._client: tuple[str, int] | None = None
        self._remaining: int | None = None  # records left to send; None = endless
        self._next_rdt = 1
        self._ft_sequence = 0
        self._generated = 0
        self._held: bytes | None = None
        self.counters: collections.Counter[str] = collections.Counter()
        """records_sent, datagrams_sent, requests, bad_requests, dropped, garbage, swapped,
        duplicated, source_errors."""

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> NetFTServer:
        """Bind and start the server thread (idempotent)."""
        if self.started:
            return self
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(self._bind)
        sock.setblocking(False)
        self._sock = sock
        self._start_threads((self._run, "NetFTServer"))
        return self

    def close(self) -> None:
        """Stop the thread and close the socket."""
        self._stop_threads()
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    @property
    def address(self) -> tuple[str, int]:
        """(host, port) the server listens on."""
        if self._sock is None:
            raise DriverConfigError("NetFTServer is not started; call start() or use `with`")
        return self._sock.getsockname()[:2]

    # ------------------------------------------------------------------ device state

    @property
    def streaming(self) -> bool:
        """Whether records are being sent."""
        with self._lock:
            return self._client is not None

    @property
    def period_ms(self) -> int:
        """Current record period [ms]."""
        with self._lock:
            return self._period_ms

    @property
    def filter_code(self) -> int:
        """Current filter code."""
        with self._lock:
            return self._filter_code

    @property
    def bias_offset(self) -> tuple[float, ...]:
        """Wrench currently subtracted by the bias [N, N·m] (zeros when bias is off)."""
        with self._lock:
            return tuple(float(v) for v in self._bias)

    def restart_sequence(self) -> None:
        """Emulate a device reboot: the next record has ``rdt_sequence`` 1 again."""
        with self._lock:
            self._next_rdt = 1

    # ------------------------------------------------------------------ server thread

    def _run(self) -> None:
        sock = self._sock
        if sock is None:  # pragma: no cover - start() sets it before the thread runs
            return
        end = math.inf if self.lifetime_s is None else time.monotonic() + self.lifetime_s
        next_send = time.monotonic()
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if now >= end:
                    log.info("NetFTServer lifetime (%s s) over: stopping", self.lifetime_s)
                    break
                with self._lock:
                    streaming = self._client is not None and self.clock == "internal"
                    period_s = self._period_ms / 1000.0
                wait = min(_POLL_S, max(0.0, next_send - now)) if streaming else _POLL_S
                readable, _, _ = select.select([sock], [], [], wait)
                if readable:
                    self._handle_requests(sock)
                now = time.monotonic()
                with self._lock:
                    streaming = self._client is not None and self.clock == "internal"
                if not streaming:
                    next_send = now
                    continue
                if now >= next_send:
                    self._tick(sock, period_s)
                    next_send += period_s
                    if next_send < now - period_s:  # fell far behind: no burst, restart clock
                        next_send = now + period_s
        except Exception:  # pragma: no cover - logged, a test would see the stream stop
            log.exception("NetFTServer thread failed")

    def publish(self) -> bool:
        """``clock="external"``: generate one record from the source now and send it (subject to
        faults) if a client is streaming. Returns whether a record was generated.

        Raises:
            DriverConfigError: the server is not started or runs its own clock.
        """
        if self.clock != "external":
            raise DriverConfigError("publish() is for clock='external'; this server times itself")
        sock = self._sock
        if sock is None or not self.running:
            raise DriverConfigError("NetFTServer is not started; call start() or use `with`")
        with self._lock:
            streaming = self._client is not None
            period_s = self._period_ms / 1000.0
        if not streaming:
            return False
        self._tick(sock, period_s)
        return True

    def _handle_requests(self, sock: socket.socket) -> None:
        for _ in range(1000):
            try:
                raw, addr = sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ICMP from a vanished client
                return
            self.counters["requests"] += 1
            try:
                req = rdt.decode_request(raw)
            except ProtocolError as exc:
                self.counters["bad_requests"] += 1
                log.debug("NetFTServer ignored a bad request from %s: %s", addr, exc)
                continue
            self._apply(req.command, req.argument, addr)

    def _apply(self, command: rdt.RdtCommand, argument: int, addr: tuple[str, int]) -> None:
        with self._lock:
            if command is rdt.RdtCommand.STOP:
                self._client = None
                self._held = None
            elif command in (
                rdt.RdtCommand.START,
                rdt.RdtCommand.START_BUFFERED,
                rdt.RdtCommand.START_MULTI_UNIT,
            ):
                self._client = addr
                self._remaining = argument or None
            elif command is rdt.RdtCommand.SET_SPEED:
                self._period_ms = argument
            elif command is rdt.RdtCommand.SET_FILTER:
                self._filter_code = argument
            elif command is rdt.RdtCommand.BIAS:
                if self.bias_mode == "optoforce" and argument == 0:
                    self._bias = np.zeros(6)
                else:
                    if self.filtering == "source" or self._filtered is None:
                        current = self._sample()  # the source is the DAQ's output now
                    else:
                        current = self._filtered
                    self._bias = np.array(current, dtype=float)
        log.debug("NetFTServer %s %d from %s", command.name, argument, addr)

    def _sample(self) -> np.ndarray:
        try:
            w = np.asarray(self._source(), dtype=float).reshape(6)
        except Exception as exc:  # the source is user code: keep the device alive
            self.counters["source_errors"] += 1
            log.warning("NetFTServer source failed (%s): sending the last value", exc)
            return self._filtered if self._filtered is not None else np.zeros(6)
        return w

    def _tick(self, sock: socket.socket, period_s: float) -> None:
        """Generate one record and send it (subject to faults)."""
        with self._lock:
            client = self._client
            code = self._filter_code
            period_ms = self._period_ms
        if client is None:
            return
        raw = self._sample()
        cutoff = None if self.filtering == "source" else rdt.cutoff_for_filter_code(code)
        if self._filtered is None or cutoff is None:
            filtered = raw
        else:
            alpha = 1.0 - math.exp(-2.0 * math.pi * cutoff * period_s)
            filtered = self._filtered + alpha * (raw - self._filtered)
        faults = self.faults
        with self._lock:
            self._filtered = filtered
            out = filtered - self._bias
            seq = self._next_rdt
            self._next_rdt = (seq + 1) & rdt.U32_MAX
            self._ft_sequence = (self._ft_sequence + period_ms) & rdt.U32_MAX
            ft_seq = self._ft_sequence
            if self._remaining is not None:
                self._remaining -= 1
                if self._remaining <= 0:
                    self._client = None
        self._generated += 1
        k = self._generated
        record = rdt.RdtRecord.from_wrench(
            seq,
            ft_seq,
            faults.status_word,
            out,
            counts_per_n=self.counts_per_n,
            counts_per_nm=self.counts_per_nm,
        )
        payload = rdt.encode_record(record)
        self.counters["records_generated"] += 1
        if faults.stalled:
            self.counters["stalled"] += 1
            return
        if faults.drop_every and k % faults.drop_every == 0:
            self.counters["dropped"] += 1
            return
        if faults.swap_every and k % faults.swap_every == 0 and self._held is None:
            self._held = payload
            self.counters["swapped"] += 1
            return
        self._send(sock, client, payload)
        self.counters["records_sent"] += 1
        if self._held is not None:
            self._send(sock, client, self._held)
            self._held = None
            self.counters["records_sent"] += 1
        if faults.duplicate_every and k % faults.duplicate_every == 0:
            self._send(sock, client, payload)
            self.counters["duplicated"] += 1
        if faults.garbage_every and k % faults.garbage_every == 0:
            n = self._rng.choice([n for n in range(1, 80) if n != rdt.RECORD_SIZE])
            self._send(sock, client, bytes(self._rng.getrandbits(8) for _ in range(n)))
            self.counters["garbage"] += 1

    def _send(self, sock: socket.socket, client: tuple[str, int], payload: bytes) -> None:
        try:
            sock.sendto(payload, client)
            self.counters["datagrams_sent"] += 1
        except OSError as exc:
            self.counters["send_errors"] += 1
            log.debug("NetFTServer send to %s failed: %s", client, exc)
