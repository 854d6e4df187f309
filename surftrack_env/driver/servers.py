"""Device side of the two protocols, as reusable servers: an RDT force-sensor emulator
(:class:`NetFTServer`) and a Stäubli VAL3 simple_message server (:class:`SimpleMessageServer`).

They serve the tests (on port 0, loopback) and the virtual cell, which puts a simulation behind
them: the sensor server asks a ``source`` callable for the newest wrench, the robot server drives
an object with ``get_joint_positions()`` / ``command(q, velocity_fraction, duration_s)``. Both
carry fault-injection hooks (:class:`SensorFaults`, :class:`RobotFaults`) so clients can be tested
against dropped, garbled, reordered, stalled and refused traffic.

Threads: each server runs its own daemon threads; ``close()`` (or leaving a ``with`` block) stops
them within ~0.1 s, and ``lifetime_s`` makes a server stop by itself. Sockets bind to loopback by
default.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import logging
import math
import random
import select
import socket
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np

from .errors import DriverConfigError, FramingError, ProtocolError
from .rdt import (
    DEFAULT_COUNTS_PER_N,
    DEFAULT_COUNTS_PER_NM,
    RECORD_SIZE,
    U32_MAX,
    RdtCommand,
    RdtRecord,
    cutoff_for_filter_code,
    decode_request,
    encode_record,
)
from .simple_message import (
    MAX_JOINTS,
    CommType,
    JointPosition,
    JointTrajPt,
    Message,
    MessageFramer,
    MsgType,
    ReplyCode,
    RobotMode,
    RobotStatus,
    SpecialSequence,
    TriState,
    encode_message,
)

__all__ = [
    "TX90_JOINT_LIMITS_RAD",
    "KinematicRobot",
    "NetFTServer",
    "RobotFaults",
    "SensorFaults",
    "SimpleMessageServer",
    "SimulatedRobot",
]

log = logging.getLogger(__name__)

_POLL_S = 0.02  # how often blocked server threads look at their stop flag [s]

WrenchSource = Callable[[], Sequence[float]]
"""Returns the newest (Fx, Fy, Fz [N], Tx, Ty, Tz [N·m]) in the sensor frame {S}."""


def _zero_wrench() -> Sequence[float]:
    return (0.0,) * 6


def _check_k(name: str, value: int) -> None:
    if not (isinstance(value, int) and value >= 0):
        raise DriverConfigError(f"{name} must be an int ≥ 0 (0 = off), got {value!r}")


# =============================================================================================
# Force sensor


@dataclass(frozen=True, slots=True)
class SensorFaults:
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

    drop_every: int = 0
    garbage_every: int = 0
    swap_every: int = 0
    duplicate_every: int = 0
    status_word: int = 0
    stalled: bool = False

    def __post_init__(self) -> None:
        for name in ("drop_every", "garbage_every", "swap_every", "duplicate_every"):
            _check_k(name, getattr(self, name))
        if not 0 <= self.status_word <= U32_MAX:
            raise DriverConfigError(f"status_word must fit a u32, got {self.status_word}")


class NetFTServer:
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
        counts_per_n: float = DEFAULT_COUNTS_PER_N,
        counts_per_nm: float = DEFAULT_COUNTS_PER_NM,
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
        cutoff_for_filter_code(filter_code)
        # Probe the scaling once (raises DriverConfigError if bad).
        RdtRecord.from_wrench(
            1, 0, 0, (0.0,) * 6, counts_per_n=counts_per_n, counts_per_nm=counts_per_nm
        )
        self._bind = bind
        self._source = source or _zero_wrench
        self.counts_per_n = float(counts_per_n)
        self.counts_per_nm = float(counts_per_nm)
        self.bias_mode = bias_mode
        self.faults = faults or SensorFaults()
        self.lifetime_s = lifetime_s
        self._rng = random.Random(seed)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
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
        if self._thread is not None:
            return self
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(self._bind)
        sock.setblocking(False)
        self._sock = sock
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="NetFTServer", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the thread and close the socket."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> NetFTServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def running(self) -> bool:
        """Whether the server thread is alive (``False`` after close or ``lifetime_s``)."""
        return self._thread is not None and self._thread.is_alive()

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
                req = decode_request(raw)
            except ProtocolError as exc:
                self.counters["bad_requests"] += 1
                log.debug("NetFTServer ignored a bad request from %s: %s", addr, exc)
                continue
            self._apply(req.command, req.argument, addr)

    def _apply(self, command: RdtCommand, argument: int, addr: tuple[str, int]) -> None:
        with self._lock:
            if command is RdtCommand.STOP:
                self._client = None
                self._held = None
            elif command in (
                RdtCommand.START,
                RdtCommand.START_BUFFERED,
                RdtCommand.START_MULTI_UNIT,
            ):
                self._client = addr
                self._remaining = argument or None
            elif command is RdtCommand.SET_SPEED:
                self._period_ms = argument
            elif command is RdtCommand.SET_FILTER:
                self._filter_code = argument
            elif command is RdtCommand.BIAS:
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
        cutoff = None if self.filtering == "source" else cutoff_for_filter_code(code)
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
            self._next_rdt = (seq + 1) & U32_MAX
            self._ft_sequence = (self._ft_sequence + period_ms) & U32_MAX
            ft_seq = self._ft_sequence
            if self._remaining is not None:
                self._remaining -= 1
                if self._remaining <= 0:
                    self._client = None
        self._generated += 1
        k = self._generated
        record = RdtRecord.from_wrench(
            seq,
            ft_seq,
            faults.status_word,
            out,
            counts_per_n=self.counts_per_n,
            counts_per_nm=self.counts_per_nm,
        )
        payload = encode_record(record)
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
            n = self._rng.choice([n for n in range(1, 80) if n != RECORD_SIZE])
            self._send(sock, client, bytes(self._rng.getrandbits(8) for _ in range(n)))
            self.counters["garbage"] += 1

    def _send(self, sock: socket.socket, client: tuple[str, int], payload: bytes) -> None:
        try:
            sock.sendto(payload, client)
            self.counters["datagrams_sent"] += 1
        except OSError as exc:
            self.counters["send_errors"] += 1
            log.debug("NetFTServer send to %s failed: %s", client, exc)


# =============================================================================================
# Robot

TX90_JOINT_LIMITS_RAD: tuple[tuple[float, float], ...] = tuple(
    (math.radians(lo), math.radians(hi))
    for lo, hi in ((-180, 180), (-130, 147.5), (-145, 145), (-270, 270), (-115, 140), (-270, 270))
)
"""Stäubli TX90 software joint ranges [rad] (datasheet J1..J6), the server's default."""


@runtime_checkable
class SimulatedRobot(Protocol):
    """What :class:`SimpleMessageServer` drives (a simulation, or :class:`KinematicRobot`).

    Methods are called from server threads; implementations must be thread-safe. Optional extras,
    used when present: ``stop()`` (halt now, called on sequence −4 and on connection loss) and
    ``get_status() -> RobotStatus``.
    """

    def get_joint_positions(self) -> Sequence[float]:
        """Measured joint positions [rad], one per joint."""
        ...

    def command(self, q_rad: np.ndarray, velocity_fraction: float, duration_s: float) -> bool:
        """Start a joint move to ``q_rad`` [rad] at ``velocity_fraction`` of the maximum speed,
        lasting ``duration_s`` [s]; return ``False`` if the robot refuses (the server then goes to
        error and refuses motion until :meth:`SimpleMessageServer.clear_error`)."""
        ...


class KinematicRobot:
    """A perfect joint-space robot: moves linearly to each target over its duration.

    Args:
        q0_rad: initial joint positions [rad] (default 6 zeros).
    """

    def __init__(self, q0_rad: Sequence[float] | None = None) -> None:
        q0 = np.zeros(6) if q0_rad is None else np.asarray(q0_rad, dtype=float)
        self._lock = threading.Lock()
        self._from = q0.copy()
        self._to = q0.copy()
        self._t0 = time.monotonic()
        self._dur = 0.0
        self.commands: list[tuple[np.ndarray, float, float]] = []
        """Every accepted command (q_rad, velocity_fraction, duration_s)."""
        self.stops = 0
        """How many times :meth:`stop` was called."""

    def _now_q(self, now: float) -> np.ndarray:
        if self._dur <= 0 or now >= self._t0 + self._dur:
            return self._to.copy()
        s = (now - self._t0) / self._dur
        return self._from + s * (self._to - self._from)

    def get_joint_positions(self) -> np.ndarray:
        with self._lock:
            return self._now_q(time.monotonic())

    def command(self, q_rad: np.ndarray, velocity_fraction: float, duration_s: float) -> bool:
        with self._lock:
            now = time.monotonic()
            self._from = self._now_q(now)
            self._to = np.asarray(q_rad, dtype=float).copy()
            self._t0 = now
            self._dur = float(duration_s)
            self.commands.append((self._to.copy(), float(velocity_fraction), float(duration_s)))
        return True

    def stop(self) -> None:
        with self._lock:
            q = self._now_q(time.monotonic())
            self._from = q
            self._to = q.copy()
            self._dur = 0.0
            self.stops += 1


@dataclass(frozen=True, slots=True)
class RobotFaults:
    """Faults a :class:`SimpleMessageServer` injects (0 / False = off).

    Attributes:
        failure_every: answer every k-th JOINT_TRAJ_PT request FAILURE (point not queued).
        reply_delay_s: delay every motion reply by this long [s] (stall).
        reply_garbage: answer motion requests with a frame whose LENGTH is corrupt.
        state_stalled: stream nothing on the state port (connection stays open).
        state_garbage: send one frame with a corrupt LENGTH on the state port, then go on.
        e_stopped: report e_stopped TRUE / motion_possible FALSE and refuse every point.
    """

    failure_every: int = 0
    reply_delay_s: float = 0.0
    reply_garbage: bool = False
    state_stalled: bool = False
    state_garbage: bool = False
    e_stopped: bool = False

    def __post_init__(self) -> None:
        _check_k("failure_every", self.failure_every)
        if not (math.isfinite(self.reply_delay_s) and self.reply_delay_s >= 0):
            raise DriverConfigError(f"reply_delay_s must be ≥ 0, got {self.reply_delay_s!r}")


_GARBAGE_FRAME = (-7).to_bytes(4, "little", signed=True) + b"\xde\xad\xbe\xef" * 3


@dataclass(frozen=True, slots=True)
class _QueuedPoint:
    sequence: int
    q_rad: np.ndarray
    velocity_fraction: float
    duration_s: float
    received_s: float  # time.monotonic() when it was queued


class SimpleMessageServer:
    """The Stäubli VAL3 ROS-Industrial server side, over two TCP ports.

    * Motion port: JOINT_TRAJ_PT service requests, one reply each. A point is queued (10 slots,
      executed in order as joint moves of ``duration_s`` by ``robot.command``) and answered
      SUCCESS, or answered FAILURE when a joint is out of range or not finite, the velocity
      fraction is ≤ 0 (or not finite), the queue is full, or the controller is e-stopped / in
      error. Sequence −4 stops now (queue flushed, ``robot.stop()``) and is answered SUCCESS;
      −1, −2, −3 are acknowledged and not queued; other negatives are refused. PING is answered.
    * State port: JOINT_POSITION at ``joint_rate_hz`` and STATUS at ``status_rate_hz``.
    * One client per port; losing either socket stops the arm and closes the other socket (the
      VAL3 behaviour); the server then accepts a new pair.

    Execution timing: points run back to back on absolute deadlines, so a stream of points of
    duration d is executed at exactly one point per d on average (no drift from thread wake-ups).
    Point n starts at max(its arrival, start(n−1) + (1 − ``blend_fraction``)·d(n−1)): with
    ``blend_fraction`` 0 (default) a point waits until the previous one has run its whole
    duration; a fraction > 0 models VAL3 blending (the next move starts before the previous one
    has finished), so a point that arrives a little early does not leave the queue lagging for
    the rest of the stream. Every JOINT_TRAJ_PT received is kept in :attr:`points_received`.

    Args:
        host: address to bind (loopback by default).
        motion_port, state_port: ports to bind, 0 = a free one (see :attr:`motion_address`,
            :attr:`state_address`); a real VAL3 server uses 11000 and 11002.
        robot: the :class:`SimulatedRobot` to drive (default a :class:`KinematicRobot`).
        n_joints: joints used of the 10 slots.
        joint_limits_rad: (low, high) per joint [rad]; default :data:`TX90_JOINT_LIMITS_RAD`.
        joint_rate_hz, status_rate_hz: state streaming rates [Hz].
        queue_size: motion queue slots (VAL3: 10).
        faults: injected faults; replace them any time with :attr:`faults`.
        lifetime_s: stop by itself after this long [s] (``None`` = until :meth:`close`).
        io_timeout_s: timeout of every socket send [s].
        blend_fraction: in [0, 1): how early (as a fraction of its duration) a point may hand
            over to the next queued one (see "Execution timing").
        record_limit: most JOINT_TRAJ_PT kept in :attr:`points_received` (oldest dropped).
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        motion_port: int = 0,
        state_port: int = 0,
        robot: SimulatedRobot | None = None,
        *,
        n_joints: int = 6,
        joint_limits_rad: Sequence[tuple[float, float]] | None = None,
        joint_rate_hz: float = 50.0,
        status_rate_hz: float = 10.0,
        queue_size: int = 10,
        faults: RobotFaults | None = None,
        lifetime_s: float | None = None,
        io_timeout_s: float = 1.0,
        blend_fraction: float = 0.0,
        record_limit: int = 1_000_000,
    ) -> None:
        if not (math.isfinite(blend_fraction) and 0.0 <= blend_fraction < 1.0):
            raise DriverConfigError(f"blend_fraction must be in [0, 1), got {blend_fraction!r}")
        if not (isinstance(record_limit, int) and record_limit >= 0):
            raise DriverConfigError(f"record_limit must be an int ≥ 0, got {record_limit!r}")
        self.blend_fraction = float(blend_fraction)
        self.points_received: collections.deque[JointTrajPt] = collections.deque(
            maxlen=record_limit
        )
        """Every JOINT_TRAJ_PT request received on the motion port, in order (special sequences
        and refused points included), for tests to check what a client sent."""
        if not 1 <= n_joints <= MAX_JOINTS:
            raise DriverConfigError(f"n_joints must be 1..{MAX_JOINTS}, got {n_joints}")
        limits = TX90_JOINT_LIMITS_RAD if joint_limits_rad is None else tuple(joint_limits_rad)
        if len(limits) != n_joints:
            raise DriverConfigError(
                f"joint_limits_rad needs one (low, high) per joint ({n_joints}), got {len(limits)}"
            )
        for name, rate in (("joint_rate_hz", joint_rate_hz), ("status_rate_hz", status_rate_hz)):
            if not (math.isfinite(rate) and rate > 0):
                raise DriverConfigError(f"{name} must be > 0, got {rate!r}")
        if queue_size < 1:
            raise DriverConfigError(f"queue_size must be ≥ 1, got {queue_size}")
        self.robot: Any = robot if robot is not None else KinematicRobot()
        self.n_joints = n_joints
        self._lo = np.array([lo for lo, _ in limits], dtype=float)
        self._hi = np.array([hi for _, hi in limits], dtype=float)
        self.joint_rate_hz = float(joint_rate_hz)
        self.status_rate_hz = float(status_rate_hz)
        self.queue_size = queue_size
        self.faults = faults or RobotFaults()
        self.lifetime_s = lifetime_s
        self.io_timeout_s = io_timeout_s
        self._host = host
        self._ports = (motion_port, state_port)
        self._stop = threading.Event()
        self._lock = threading.RLock()
        self._queue_cv = threading.Condition(self._lock)
        self._queue: collections.deque[_QueuedPoint] = collections.deque()
        self._executing = False
        self._busy_until = -math.inf  # monotonic end of the point being executed [s]
        self._stop_generation = 0  # bumped by every stop (the executor's pacing restarts)
        self._interrupt = threading.Event()
        self._command_lock = threading.Lock()
        self._error_code = 0
        self._conns: dict[str, socket.socket | None] = {"motion": None, "state": None}
        self._listeners: dict[str, socket.socket] = {}
        self._threads: list[threading.Thread] = []
        self._state_garbage_sent = False
        self._requests = 0
        self.counters: collections.Counter[str] = collections.Counter()
        """requests, success, failure, stops, session_drops, bad_frames, joint_msgs, status_msgs,
        executed, robot_refusals."""

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> SimpleMessageServer:
        """Bind both ports and start the threads (idempotent)."""
        if self._threads:
            return self
        self._stop.clear()
        for name, port in zip(("motion", "state"), self._ports, strict=True):
            lst = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            lst.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            lst.bind((self._host, port))
            lst.listen(1)
            lst.settimeout(_POLL_S)
            self._listeners[name] = lst
        self._deadline = math.inf if self.lifetime_s is None else time.monotonic() + self.lifetime_s
        for target, name in (
            (self._motion_loop, "SM-motion"),
            (self._state_loop, "SM-state"),
            (self._executor_loop, "SM-executor"),
        ):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def close(self) -> None:
        """Stop the threads and close every socket."""
        self._stop.set()
        self._drop_session("server closing")
        with self._queue_cv:
            self._queue_cv.notify_all()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads = []
        for lst in self._listeners.values():
            lst.close()
        self._listeners = {}

    def __enter__(self) -> SimpleMessageServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _address(self, name: str) -> tuple[str, int]:
        if name not in self._listeners:
            raise DriverConfigError("SimpleMessageServer is not started; call start() or `with`")
        return self._listeners[name].getsockname()[:2]

    @property
    def running(self) -> bool:
        """Whether the server threads are alive (``False`` after close or ``lifetime_s``)."""
        return any(t.is_alive() for t in self._threads)

    @property
    def motion_address(self) -> tuple[str, int]:
        """(host, port) of the motion socket."""
        return self._address("motion")

    @property
    def state_address(self) -> tuple[str, int]:
        """(host, port) of the state socket."""
        return self._address("state")

    def _running(self) -> bool:
        if self._stop.is_set():
            return False
        if time.monotonic() >= self._deadline:
            log.info("SimpleMessageServer lifetime (%s s) over: stopping", self.lifetime_s)
            self._stop.set()
            self._drop_session("lifetime over")
            return False
        return True

    # ------------------------------------------------------------------ controller state

    @property
    def queue_length(self) -> int:
        """Points waiting in the motion queue."""
        with self._lock:
            return len(self._queue)

    @property
    def connected(self) -> bool:
        """Whether both a motion and a state client are connected."""
        with self._lock:
            return all(c is not None for c in self._conns.values())

    def clear_error(self) -> None:
        """Clear the error set when the robot refused a command (the pendant's reset)."""
        with self._lock:
            self._error_code = 0

    def drop_connections(self) -> None:
        """Fault hook: close both client sockets now (the arm stops, as on a cable pull)."""
        self._drop_session("dropped by fault injection")

    def status(self) -> RobotStatus:
        """The STATUS the server streams now."""
        base = None
        get_status = getattr(self.robot, "get_status", None)
        if callable(get_status):
            base = get_status()
        with self._lock:
            moving = self._executing or bool(self._queue) or time.monotonic() < self._busy_until
            err = self._error_code
        estop = self.faults.e_stopped
        blocked = estop or err != 0
        if base is None:
            base = RobotStatus(
                drives_powered=TriState.TRUE,
                e_stopped=TriState.FALSE,
                error_code=0,
                in_error=TriState.FALSE,
                in_motion=TriState.FALSE,
                mode=RobotMode.AUTO,
                motion_possible=TriState.TRUE,
            )
        return dataclasses.replace(
            base,
            e_stopped=TriState.TRUE if estop else base.e_stopped,
            error_code=err or base.error_code,
            in_error=TriState.TRUE if err else base.in_error,
            in_motion=TriState.TRUE if moving else TriState.FALSE,
            motion_possible=TriState.FALSE if blocked else base.motion_possible,
        )

    def _stop_motion(self) -> None:
        with self._queue_cv:
            self._queue.clear()
            self._interrupt.set()
            self._busy_until = -math.inf
            self._stop_generation += 1
            self._queue_cv.notify_all()
        # Under the command lock: a point popped just before this either reached the robot
        # already (and is halted here) or sees the interrupt and is skipped.
        with self._command_lock:
            stop = getattr(self.robot, "stop", None)
            if callable(stop):
                try:
                    stop()
                except Exception:  # pragma: no cover - user code
                    log.exception("robot.stop() failed")
        self.counters["stops"] += 1

    def _drop_session(self, reason: str) -> None:
        """Stop the arm and shut both client sockets (their threads close them). Idempotent:
        the sockets are taken out of the session, so a second call finds none."""
        with self._lock:
            conns = [c for c in self._conns.values() if c is not None]
            self._conns = {"motion": None, "state": None}
        if not conns:
            return
        log.info("SimpleMessageServer session dropped: %s; stopping the arm", reason)
        self._stop_motion()
        self.counters["session_drops"] += 1
        for c in conns:
            with contextlib.suppress(OSError):
                c.shutdown(socket.SHUT_RDWR)

    # ------------------------------------------------------------------ threads

    def _accept(self, name: str) -> socket.socket | None:
        lst = self._listeners[name]
        while self._running():
            try:
                conn, addr = lst.accept()
            except TimeoutError:
                continue
            except OSError:
                return None
            conn.settimeout(self.io_timeout_s)
            if name == "motion":
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._conns[name] = conn
            log.debug("SimpleMessageServer %s client %s connected", name, addr)
            return conn
        return None

    def _release(self, name: str, conn: socket.socket, reason: str) -> None:
        with self._lock:
            mine = self._conns[name] is conn
        if mine:
            self._drop_session(f"{name} socket: {reason}")
        conn.close()

    def _motion_loop(self) -> None:
        while self._running():
            conn = self._accept("motion")
            if conn is None:
                return
            reason = self._serve_motion(conn)
            self._release("motion", conn, reason)

    def _serve_motion(self, conn: socket.socket) -> str:
        framer = MessageFramer()
        while self._running():
            r, _, _ = select.select([conn], [], [], _POLL_S)
            if not r:
                continue
            try:
                data = conn.recv(4096)
            except OSError as exc:
                return f"recv failed ({exc})"
            if not data:
                return "closed by the client"
            try:
                messages, skipped = framer.feed_skip_bad(data)
            except FramingError as exc:
                self.counters["bad_frames"] += 1
                for m in exc.messages:
                    self._answer(conn, m)
                return f"corrupt stream ({exc})"
            for exc in skipped:
                self.counters["bad_frames"] += 1
                log.debug("motion frame skipped: %s", exc)
            for m in messages:
                if not self._answer(conn, m):
                    return "send failed"
        return "server stopping"

    def _answer(self, conn: socket.socket, msg: Message) -> bool:
        reply = self._handle(msg)
        if reply is None:
            return True
        faults = self.faults
        if faults.reply_delay_s > 0:
            self._stop.wait(faults.reply_delay_s)
        data = _GARBAGE_FRAME if faults.reply_garbage else encode_message(reply)
        try:
            conn.sendall(data)
        except OSError as exc:
            log.debug("motion reply failed: %s", exc)
            return False
        return True

    def _handle(self, msg: Message) -> Message | None:
        """Process one motion-port message; return its reply (``None`` for topics)."""
        wants_reply = msg.comm_type is CommType.SERVICE_REQUEST
        if msg.msg_type == MsgType.PING:
            return msg.reply(ReplyCode.SUCCESS) if wants_reply else None
        if msg.msg_type != MsgType.JOINT_TRAJ_PT or not isinstance(msg.payload, JointTrajPt):
            self.counters["unsupported"] += 1
            return msg.reply(ReplyCode.FAILURE) if wants_reply else None
        self.counters["requests"] += 1
        self._requests += 1
        self.points_received.append(msg.payload)
        ok = self._handle_point(msg.payload)
        self.counters["success" if ok else "failure"] += 1
        if not wants_reply:
            return None
        return msg.reply(ReplyCode.SUCCESS if ok else ReplyCode.FAILURE)

    def _handle_point(self, pt: JointTrajPt) -> bool:
        faults = self.faults
        if faults.failure_every and self._requests % faults.failure_every == 0:
            return False
        if pt.sequence == SpecialSequence.STOP_TRAJECTORY:
            self._stop_motion()
            return True
        if pt.sequence in (
            SpecialSequence.START_TRAJECTORY_DOWNLOAD,
            SpecialSequence.START_TRAJECTORY_STREAMING,
            SpecialSequence.END_TRAJECTORY,
        ):
            return True
        if pt.sequence < 0:
            return False
        q = np.array(pt.joints_rad[: self.n_joints], dtype=float)
        v = pt.velocity_fraction
        d = pt.duration_s
        if not (np.all(np.isfinite(q)) and np.all(q >= self._lo) and np.all(q <= self._hi)):
            log.debug("point %d refused: joint out of range %s", pt.sequence, q)
            return False
        if not (math.isfinite(v) and v > 0) or not (math.isfinite(d) and d >= 0):
            log.debug("point %d refused: velocity %r, duration %r", pt.sequence, v, d)
            return False
        with self._queue_cv:
            if faults.e_stopped or self._error_code:
                return False
            if len(self._queue) >= self.queue_size:
                log.debug("point %d refused: queue full", pt.sequence)
                return False
            self._queue.append(_QueuedPoint(pt.sequence, q, min(v, 1.0), d, time.monotonic()))
            self._queue_cv.notify_all()
        return True

    def _executor_loop(self) -> None:
        free_at = -math.inf  # earliest start of the next point [monotonic s]
        generation = self._stop_generation
        while self._running():
            with self._queue_cv:
                if generation != self._stop_generation:  # stopped: the arm is at rest now
                    generation = self._stop_generation
                    free_at = -math.inf
                if not self._queue:
                    self._queue_cv.wait(_POLL_S)
                    continue
                now = time.monotonic()
                if now < free_at:  # the previous point still runs; the next one stays queued
                    self._queue_cv.wait(min(free_at - now, _POLL_S))
                    continue
                point = self._queue.popleft()
                self._executing = True
                self._interrupt.clear()
            # on the deadline grid when the point waited for its turn, else when it arrived
            start = max(free_at, point.received_s)
            with self._command_lock:
                if self._interrupt.is_set():  # stopped between pop and here: skip the point
                    with self._lock:
                        self._executing = False
                    continue
                try:
                    ok = bool(
                        self.robot.command(point.q_rad, point.velocity_fraction, point.duration_s)
                    )
                except Exception:  # pragma: no cover - user code
                    log.exception("robot.command failed")
                    ok = False
            with self._queue_cv:
                self._executing = False
                if ok:
                    self.counters["executed"] += 1
                    free_at = start + (1.0 - self.blend_fraction) * point.duration_s
                    if not self._interrupt.is_set():
                        self._busy_until = start + point.duration_s
                else:
                    self.counters["robot_refusals"] += 1
                    self._error_code = 1
                    self._queue.clear()

    def _state_loop(self) -> None:
        while self._running():
            conn = self._accept("state")
            if conn is None:
                return
            reason = self._serve_state(conn)
            self._release("state", conn, reason)

    def _serve_state(self, conn: socket.socket) -> str:
        joint_period = 1.0 / self.joint_rate_hz
        status_period = 1.0 / self.status_rate_hz
        now = time.monotonic()
        next_joint, next_status = now, now
        seq = 0
        while self._running():
            now = time.monotonic()
            wait = max(0.0, min(next_joint, next_status, now + _POLL_S) - now)
            r, _, _ = select.select([conn], [], [], wait)
            if r:  # the client never sends on this port: readable = closed (or junk)
                try:
                    if not conn.recv(4096):
                        return "closed by the client"
                except OSError as exc:
                    return f"recv failed ({exc})"
            now = time.monotonic()
            out = b""
            faults = self.faults
            if now >= next_joint:
                next_joint = max(next_joint + joint_period, now)
                if not faults.state_stalled:
                    q = np.asarray(self.robot.get_joint_positions(), dtype=float)
                    out += encode_message(Message.topic(JointPosition(seq, tuple(q))))
                    seq = (seq + 1) & 0x7FFF_FFFF
                    self.counters["joint_msgs"] += 1
            if now >= next_status:
                next_status = max(next_status + status_period, now)
                if not faults.state_stalled:
                    out += encode_message(Message.topic(self.status()))
                    self.counters["status_msgs"] += 1
            if faults.state_garbage and not self._state_garbage_sent:
                self._state_garbage_sent = True
                out += _GARBAGE_FRAME
            if out:
                try:
                    conn.sendall(out)
                except OSError as exc:
                    return f"send failed ({exc})"
        return "server stopping"
