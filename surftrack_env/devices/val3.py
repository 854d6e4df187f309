"""Device side of the Stäubli VAL3 ROS-Industrial simple_message server:
:class:`SimpleMessageServer` (motion port 11000, state port 11002 on the real controller), the
robot it drives (:class:`SimulatedRobot`; :class:`KinematicRobot`, a perfect joint-space robot)
and its fault injection (:class:`RobotFaults`: FAILURE replies, late or garbled replies, stalled
or garbled state, e-stop).

It serves the tests (on port 0, loopback) and the virtual cell (:mod:`.virtual_cell`), whose
robot object drives a simulation. The wire format is :mod:`surftrack_env.driver.simple_message`
(shared with the real driver's client).

Threads: the server runs its own daemon threads; ``close()`` (or leaving a ``with`` block) stops
them within ~0.1 s, and ``lifetime_s`` makes it stop by itself. Sockets bind to loopback by
default.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import functools
import logging
import math
import select
import socket
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from ..common.limits import COUNT, NON_NEGATIVE, Limit, LimitedConfig
from ..driver.errors import DriverConfigError, FramingError
from ..driver.simple_message import (
    MAX_JOINTS,
    MOTION_PORT,
    STATE_PORT,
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
from .service import ThreadedService

__all__ = [
    "MOTION_PORT",
    "STATE_PORT",
    "TX90_JOINT_LIMITS_RAD",
    "KinematicRobot",
    "PointRecord",
    "RobotFaults",
    "SimpleMessageServer",
    "SimulatedRobot",
]

log = logging.getLogger(__name__)

_POLL_S = 0.02  # how often blocked server threads look at their stop flag [s]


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
class RobotFaults(LimitedConfig, error=DriverConfigError, prefix="RobotFaults."):
    """Faults a :class:`SimpleMessageServer` injects (0 / False = off).

    Attributes:
        failure_every: answer every k-th JOINT_TRAJ_PT request FAILURE (point not queued).
        reply_delay_s: delay motion replies by this long [s] (a stall, or a late reply).
        delay_every: with ``reply_delay_s``, delay only every k-th reply (0 = every reply).
        reply_garbage: answer motion requests with a frame whose LENGTH is corrupt.
        state_stalled: stream nothing on the state port (connection stays open).
        state_garbage: send one frame with a corrupt LENGTH on the state port, then go on.
        e_stopped: report e_stopped TRUE / motion_possible FALSE and refuse every point.
    """

    LIMITS: ClassVar[dict[str, Limit]] = {
        "failure_every": COUNT,
        "delay_every": COUNT,
        "reply_delay_s": NON_NEGATIVE,
    }

    failure_every: int = 0
    reply_delay_s: float = 0.0
    delay_every: int = 0
    reply_garbage: bool = False
    state_stalled: bool = False
    state_garbage: bool = False
    e_stopped: bool = False


_GARBAGE_FRAME = (-7).to_bytes(4, "little", signed=True) + b"\xde\xad\xbe\xef" * 3


class PointRecord(Sequence[JointTrajPt]):
    """The JOINT_TRAJ_PT requests a server received, newest last, in a preallocated ring buffer.

    One float64 row per point (sequence, 10 joint slots [rad], velocity fraction, duration [s]):
    a long run keeps no Python object per point, so the record adds nothing for the garbage
    collector to walk (a deque of message objects made the full collections of a two-minute run
    tens of ms long). Items are rebuilt as :class:`JointTrajPt` when read.

    Args:
        capacity: most points kept (the oldest are overwritten); 0 keeps none.
    """

    _WIDTH = 1 + MAX_JOINTS + 2

    def __init__(self, capacity: int) -> None:
        if not (isinstance(capacity, int) and capacity >= 0):
            raise DriverConfigError(f"record capacity must be an int ≥ 0, got {capacity!r}")
        self._cap = capacity
        self._buf = np.zeros((capacity, self._WIDTH))
        self._n = 0  # points appended since the last clear
        self._lock = threading.Lock()

    def append(self, pt: JointTrajPt) -> None:
        """Record one point (overwrites the oldest when full)."""
        if self._cap == 0:
            return
        with self._lock:
            row = self._buf[self._n % self._cap]
            row[0] = pt.sequence
            row[1 : 1 + MAX_JOINTS] = pt.joints_rad
            row[-2] = pt.velocity_fraction
            row[-1] = pt.duration_s
            self._n += 1

    def clear(self) -> None:
        """Forget every point."""
        with self._lock:
            self._n = 0

    @property
    def total(self) -> int:
        """Points appended since the last :meth:`clear` (kept or overwritten)."""
        return self._n

    def __len__(self) -> int:
        return min(self._n, self._cap)

    def _point(self, i: int) -> JointTrajPt:
        row = self._buf[(self._n - len(self) + i) % self._cap]
        return JointTrajPt(
            int(row[0]), tuple(float(v) for v in row[1 : 1 + MAX_JOINTS]), row[-2], row[-1]
        )

    def __getitem__(self, index: int | slice) -> Any:
        with self._lock:
            n = len(self)
            if isinstance(index, slice):
                return [self._point(i) for i in range(*index.indices(n))]
            i = index + n if index < 0 else index
            if not 0 <= i < n:
                raise IndexError(f"point index {index} out of range ({n} kept)")
            return self._point(i)


@dataclass(frozen=True, slots=True)
class _QueuedPoint:
    sequence: int
    q_rad: np.ndarray
    velocity_fraction: float
    duration_s: float
    received_s: float  # time.monotonic() when it was queued


@dataclass(slots=True)
class MotionPacing:
    """When the motion queue starts each point: the rule of :class:`SimpleMessageServer`'s
    "Execution timing", kept apart from the threads so that it can be checked on any arrival
    times (times are ``time.monotonic()`` seconds).

    Point n starts at max(its arrival, start(n−1) + (1 − ``blend_fraction``)·d(n−1)). With a
    fraction > 0, a point that waited behind a burst starts earlier than the previous one's end,
    so a late sender's backlog drains at (1 − fraction) of the stream's period; with 0 it waits
    the whole previous duration and the backlog stays for the rest of the stream.

    Attributes:
        blend_fraction: in [0, 1), how early a point hands over to the next one.
        free_at_s: earliest start of the next point [s] (−inf: the arm is at rest).
    """

    blend_fraction: float
    free_at_s: float = -math.inf

    def start_s(self, received_s: float) -> float:
        """Start time [s] of the next point, which arrived at ``received_s``."""
        return max(self.free_at_s, received_s)

    def executed(self, start_s: float, duration_s: float) -> None:
        """Record that a point started at ``start_s`` and moves for ``duration_s`` [s]."""
        self.free_at_s = start_s + (1.0 - self.blend_fraction) * duration_s

    def rest(self) -> None:
        """The arm stopped: the next point starts when it arrives."""
        self.free_at_s = -math.inf


class SimpleMessageServer(ThreadedService):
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
        record_limit: most JOINT_TRAJ_PT kept in :attr:`points_received` (oldest dropped;
            preallocated, 104 bytes a point).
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
        record_limit: int = 100_000,
    ) -> None:
        if not (math.isfinite(blend_fraction) and 0.0 <= blend_fraction < 1.0):
            raise DriverConfigError(f"blend_fraction must be in [0, 1), got {blend_fraction!r}")
        self.blend_fraction = float(blend_fraction)
        self.points_received = PointRecord(record_limit)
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
        super().__init__()
        self._host = host
        self._ports = (motion_port, state_port)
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
        self._state_garbage_sent = False
        self._requests = 0
        self._replies = 0
        self.counters: collections.Counter[str] = collections.Counter()
        """requests, success, failure, stops, session_drops, bad_frames, joint_msgs, status_msgs,
        executed, robot_refusals."""
        self.on_session_end: Callable[[], None] | None = None
        """Called once per ended session, after the arm was stopped and before either socket
        can accept a new client (the virtual cell resets its world there)."""
        self.accept_gate = threading.Event()
        """Set while new clients may be accepted; whoever clears it (e.g. ``on_session_end``)
        sets it again once the cell is ready for the next session."""
        self.accept_gate.set()

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> SimpleMessageServer:
        """Bind both ports and start the threads (idempotent)."""
        if self.started:
            return self
        for name, port in zip(("motion", "state"), self._ports, strict=True):
            lst = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            lst.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            lst.bind((self._host, port))
            lst.listen(1)
            lst.settimeout(_POLL_S)
            self._listeners[name] = lst
        self._deadline = math.inf if self.lifetime_s is None else time.monotonic() + self.lifetime_s
        self._start_threads(
            (functools.partial(self._accept_loop, "motion", self._serve_motion), "SM-motion"),
            (functools.partial(self._accept_loop, "state", self._serve_state), "SM-state"),
            (self._executor_loop, "SM-executor"),
        )
        return self

    def close(self) -> None:
        """Stop the threads and close every socket."""
        self._stop.set()
        self._drop_session("server closing")
        with self._queue_cv:
            self._queue_cv.notify_all()
        self._stop_threads()
        for lst in self._listeners.values():
            lst.close()
        self._listeners = {}

    def _address(self, name: str) -> tuple[str, int]:
        if name not in self._listeners:
            raise DriverConfigError("SimpleMessageServer is not started; call start() or `with`")
        return self._listeners[name].getsockname()[:2]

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
        if self.on_session_end is not None:
            self.on_session_end()
        for c in conns:
            with contextlib.suppress(OSError):
                c.shutdown(socket.SHUT_RDWR)

    # ------------------------------------------------------------------ threads

    def _accept(self, name: str) -> socket.socket | None:
        lst = self._listeners[name]
        while self._running():
            if not self.accept_gate.wait(_POLL_S):
                continue  # the cell is getting ready for the next session
            try:
                conn, addr = lst.accept()
            except TimeoutError:
                continue
            except OSError:
                return None
            while not self.accept_gate.wait(_POLL_S):  # a session ended meanwhile
                if not self._running():
                    conn.close()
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

    def _accept_loop(self, name: str, serve: Callable[[socket.socket], str]) -> None:
        """One socket's thread: accept a client, serve it until it goes, release it, again."""
        while self._running():
            conn = self._accept(name)
            if conn is None:
                return
            reason = serve(conn)
            self._release(name, conn, reason)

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
        self._replies += 1
        if faults.reply_delay_s > 0 and (
            not faults.delay_every or self._replies % faults.delay_every == 0
        ):
            self.counters["delayed_replies"] += 1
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
        pacing = MotionPacing(self.blend_fraction)
        generation = self._stop_generation
        while self._running():
            with self._queue_cv:
                if generation != self._stop_generation:  # stopped: the arm is at rest now
                    generation = self._stop_generation
                    pacing.rest()
                if not self._queue:
                    self._queue_cv.wait(_POLL_S)
                    continue
                now = time.monotonic()
                if now < pacing.free_at_s:  # the previous point still runs; this one waits
                    self._queue_cv.wait(min(pacing.free_at_s - now, _POLL_S))
                    continue
                point = self._queue.popleft()
                self._executing = True
                self._interrupt.clear()
            # on the deadline grid when the point waited for its turn, else when it arrived
            start = pacing.start_s(point.received_s)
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
                    pacing.executed(start, point.duration_s)
                    if not self._interrupt.is_set():
                        self._busy_until = start + point.duration_s
                else:
                    self.counters["robot_refusals"] += 1
                    self._error_code = 1
                    self._queue.clear()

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
