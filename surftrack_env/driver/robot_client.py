"""Session side of the robot: the :class:`RobotLink` interface and its ROS-Industrial
simple_message implementation for the Stäubli VAL3 server (:class:`SimpleMessageRobotLink`).

A transport is one module with one class implementing :class:`RobotLink` (e.g. a future UDP
cyclic link for CS9); the controller code only sees the interface::

    with SimpleMessageRobotLink("192.168.0.254", timeout_s=0.5) as robot:
        state = robot.read_joint_state()          # JointState(sequence, q_rad (6,), stamp_s)
        robot.check_motion_allowed()              # SafetyStop if e-stopped / in error
        robot.send_joint_target(q_rad, velocity_fraction=0.2, duration_s=0.01)
        ...
        robot.stop()                              # sequence −4: stop now, queue flushed

Units: joints [rad], durations [s], velocity as a fraction (0, 1] of the maximum joint speed,
stamps ``time.monotonic()`` [s].
"""

from __future__ import annotations

import abc
import contextlib
import logging
import math
import socket
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple, TypeVar

import numpy as np

from ..common.limits import Interval, positive_number
from . import simple_message as sm
from .errors import (
    DriverConfigError,
    FramingError,
    ProtocolError,
    RobotConnectionLost,
    RobotReplyError,
    RobotTimeout,
    SafetyStop,
)

__all__ = ["JointState", "LinkStats", "RobotLink", "SimpleMessageRobotLink"]

log = logging.getLogger(__name__)

#: JOINT_TRAJ_PT's velocity field: a fraction of the joints' max speed
_VELOCITY_FRACTION = Interval(0.0, 1.0, lo_open=True)

_POLL_S = 0.02  # how often the state thread looks at its stop flag [s]
#: A reply deadline noticed later than this [s] means this process was descheduled: a blocking
#: receive with a timeout wakes within ≈ 0.1–1 ms of it otherwise (loopback, 2-core VM under load).
STALL_THRESHOLD_S = 0.005
_I32_MAX = 2**31 - 1
_T = TypeVar("_T")


class JointState(NamedTuple):
    """Measured joint state.

    Attributes:
        sequence: the controller's message counter.
        q_rad: joint positions [rad], shape (n_joints,), read-only.
        stamp_s: ``time.monotonic()`` when it was received [s].
    """

    sequence: int
    q_rad: np.ndarray
    stamp_s: float


@dataclass(frozen=True, slots=True)
class LinkStats:
    """Counters of a robot link since :meth:`RobotLink.connect`.

    Attributes:
        joint_states, statuses: state messages received.
        bad_messages: state frames skipped because their content was invalid.
        requests: service requests sent on the motion socket.
        failures: FAILURE (or invalid) replies received.
        stall_graces: reply waits that this process itself overslept past ``timeout_s`` (it was
            descheduled) and that were given ``stall_grace_s`` more after waking.
    """

    joint_states: int = 0
    statuses: int = 0
    bad_messages: int = 0
    requests: int = 0
    failures: int = 0
    stall_graces: int = 0


class RobotLink(abc.ABC):
    """What the controller needs from a robot, whatever the transport.

    Implementations raise only :class:`~.errors.DriverError` subclasses:
    :class:`~.errors.RobotConnectionLost` when the link died (the controller stops the arm),
    :class:`~.errors.RobotTimeout` when nothing fresh arrived in time,
    :class:`~.errors.RobotReplyError` when the controller refused a command,
    :class:`~.errors.SafetyStop` when its status forbids motion, and
    :class:`~.errors.DriverConfigError` for bad arguments.
    """

    n_joints: int = 6

    @abc.abstractmethod
    def connect(self) -> None:
        """Open the link (idempotent)."""

    @abc.abstractmethod
    def close(self) -> None:
        """Close the link (idempotent). Dropping the link stops the arm on the controller."""

    @abc.abstractmethod
    def read_joint_state(self) -> JointState:
        """The newest measured joint state (waits for the first one up to the link timeout)."""

    def wait_joint_state_newer(self, stamp_s: float, timeout_s: float) -> JointState:
        """The newest joint state once one received after ``stamp_s`` (``time.monotonic()``
        [s]) is there, or after ``timeout_s`` [s] whatever its age. For a loop that was itself
        descheduled: the link's reader may hold states that arrived meanwhile. Default: no
        waiting, :meth:`read_joint_state`."""
        return self.read_joint_state()

    @abc.abstractmethod
    def read_status(self) -> sm.RobotStatus:
        """The newest controller status (waits for the first one up to the link timeout)."""

    @abc.abstractmethod
    def send_joint_target(
        self, q_rad: Sequence[float], velocity_fraction: float, duration_s: float
    ) -> int:
        """Command a joint move to ``q_rad`` [rad] at ``velocity_fraction`` (0, 1] of the
        maximum joint speed over ``duration_s`` [s]; return the point's sequence number once the
        controller accepted it."""

    def send_joint_target_nowait(
        self, q_rad: Sequence[float], velocity_fraction: float, duration_s: float
    ) -> int:
        """As :meth:`send_joint_target`, but the controller's answer is collected by the next
        motion call (:meth:`collect_reply`, the next point, :meth:`stop`): at most one point is
        unacknowledged, and the round trip overlaps the caller's wait for its next cycle.
        Default (a transport without it): :meth:`send_joint_target`."""
        return self.send_joint_target(q_rad, velocity_fraction, duration_s)

    def collect_reply(self) -> None:
        """Wait for the answer to a point sent with :meth:`send_joint_target_nowait` (within
        the link's reply timeout from when it was sent) and check it; no-op when none is
        outstanding. Raises as :meth:`send_joint_target`."""
        return None

    @abc.abstractmethod
    def stop(self) -> None:
        """Stop now: halt the arm and drop every queued point."""

    def check_motion_allowed(self) -> sm.RobotStatus:
        """Return the newest status, or raise :class:`SafetyStop` if it forbids motion."""
        status = self.read_status()
        reason = status.blocking_reason()
        if reason is not None:
            raise SafetyStop(f"robot motion blocked: {reason}", status=status)
        return status

    def __enter__(self) -> RobotLink:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SimpleMessageRobotLink(RobotLink):
    """:class:`RobotLink` over ROS-Industrial simple_message to the Stäubli VAL3 server.

    Two TCP sockets: the *state* socket, read by a background thread that keeps the newest
    JOINT_POSITION (or JOINT_FEEDBACK) and STATUS; the *motion* socket, on which each
    :meth:`send_joint_target` is one JOINT_TRAJ_PT service request answered by one reply whose
    code is checked. Losing either socket makes every later call raise
    :class:`~.errors.RobotConnectionLost` (the VAL3 server stops the arm when a socket drops);
    call :meth:`connect` again to start over.

    Args:
        host: controller address.
        motion_port, state_port: VAL3 server ports (11000, 11002).
        timeout_s: connect, send and reply timeout [s]; also how long the first state is waited
            for.
        state_timeout_s: a joint state or status older than this raises
            :class:`~.errors.RobotTimeout` [s] (default ``timeout_s``; the server streams joints
            at ≈50 Hz and status at ≈10 Hz).
        n_joints: joints used of the 10 simple_message slots.
        check_status: refuse to send a point (:class:`~.errors.SafetyStop`) when the newest
            status forbids motion.
        stall_grace_s: a reply wait whose deadline this process noticed more than
            :data:`STALL_THRESHOLD_S` late — it was itself descheduled, so the wait did not
            really last ``timeout_s`` — gets this long after waking, once, for a reply that
            arrived meanwhile (or is about to: the controller may have stalled with it) [s];
            0 disables it. Default one 10 ms cycle, as the loop's ``state_grace_s``.
    """

    def __init__(
        self,
        host: str,
        motion_port: int = sm.MOTION_PORT,
        state_port: int = sm.STATE_PORT,
        *,
        timeout_s: float = 1.0,
        state_timeout_s: float | None = None,
        n_joints: int = 6,
        check_status: bool = True,
        stall_grace_s: float = 0.01,
    ) -> None:
        if not 1 <= n_joints <= sm.MAX_JOINTS:
            raise DriverConfigError(f"n_joints must be 1..{sm.MAX_JOINTS}, got {n_joints}")
        self.host = host
        self.motion_port = int(motion_port)
        self.state_port = int(state_port)
        self.timeout_s = positive_number("timeout_s", timeout_s, error=DriverConfigError)
        self.state_timeout_s = (
            self.timeout_s
            if state_timeout_s is None
            else positive_number("state_timeout_s", state_timeout_s, error=DriverConfigError)
        )
        self.n_joints = n_joints
        self.check_status = check_status
        self.stall_grace_s = Interval(0.0, 1.0).check(
            "stall_grace_s", stall_grace_s, DriverConfigError
        )
        self._motion: socket.socket | None = None
        self._state: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._closing = threading.Event()
        self._cv = threading.Condition()
        self._motion_lock = threading.Lock()
        self._motion_framer = sm.MessageFramer()
        self._reset_session()

    def _reset_session(self) -> None:
        self._joint: JointState | None = None
        self._status: sm.RobotStatus | None = None
        self._status_stamp = -math.inf
        self._error: RobotConnectionLost | None = None
        self._next_seq = 0
        self._pending: tuple[int, float] | None = None  # (sequence, reply deadline) in flight
        self._stats = {k: 0 for k in LinkStats.__dataclass_fields__}
        self._motion_framer.reset()

    # ------------------------------------------------------------------ lifecycle

    @property
    def connected(self) -> bool:
        """Whether both sockets are open and healthy."""
        return self._motion is not None and self._error is None

    @property
    def stats(self) -> LinkStats:
        """Counters since :meth:`connect` (a snapshot)."""
        with self._cv:
            return LinkStats(**self._stats)

    def connect(self) -> None:
        if self.connected:
            return
        self.close()
        self._reset_session()
        self._closing.clear()
        try:
            state = socket.create_connection((self.host, self.state_port), self.timeout_s)
        except OSError as exc:
            raise RobotConnectionLost(
                f"cannot connect to the robot state port {self.host}:{self.state_port} "
                f"({exc}); is the VAL3 ROS server running and the address right?"
            ) from exc
        try:
            motion = socket.create_connection((self.host, self.motion_port), self.timeout_s)
        except OSError as exc:
            state.close()
            raise RobotConnectionLost(
                f"cannot connect to the robot motion port {self.host}:{self.motion_port} "
                f"({exc}); is the VAL3 ROS server running and the address right?"
            ) from exc
        motion.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        motion.settimeout(self.timeout_s)
        state.settimeout(_POLL_S)
        self._motion, self._state = motion, state
        self._thread = threading.Thread(
            target=self._state_loop, args=(state,), name="SimpleMessageRobotLink-state", daemon=True
        )
        self._thread.start()
        log.info(
            "robot link up: motion %s:%d, state %s:%d",
            self.host,
            self.motion_port,
            self.host,
            self.state_port,
        )

    def close(self) -> None:
        self._closing.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._thread = None
        for sock in (self._motion, self._state):
            if sock is not None:
                sock.close()
        self._motion = self._state = None
        with self._cv:
            if self._error is None:
                self._error = RobotConnectionLost("robot link closed; call connect() to reopen")
            self._cv.notify_all()

    # ------------------------------------------------------------------ state

    def _fail(self, error: RobotConnectionLost) -> None:
        """Record the first fatal error and shut both sockets (the controller stops the arm)."""
        with self._cv:
            if self._error is None:
                self._error = error
                log.error("robot link lost: %s", error)
            self._cv.notify_all()
        for sock in (self._motion, self._state):
            if sock is not None:
                with contextlib.suppress(OSError):
                    sock.shutdown(socket.SHUT_RDWR)

    def _state_loop(self, sock: socket.socket) -> None:
        framer = sm.MessageFramer()
        while not self._closing.is_set():
            try:
                data = sock.recv(4096)
            except TimeoutError:
                continue
            except OSError as exc:
                if not self._closing.is_set():
                    self._fail(RobotConnectionLost(f"robot state socket failed: {exc}"))
                return
            if not data:
                if not self._closing.is_set():
                    self._fail(
                        RobotConnectionLost(
                            "the controller closed the state socket (it stops the arm); "
                            "check the controller, then connect() again"
                        )
                    )
                return
            fatal: RobotConnectionLost | None = None
            try:
                messages, skipped = framer.feed_skip_bad(data)
            except FramingError as exc:
                messages, skipped = list(exc.messages), []
                fatal = RobotConnectionLost(f"robot state stream corrupt ({exc}); connect() again")
                fatal.__cause__ = exc
            for exc in skipped:
                log.warning("robot state message skipped: %s", exc)
            now = time.monotonic()
            with self._cv:
                self._stats["bad_messages"] += len(skipped)
                for m in messages:
                    self._take_state(m, now)
                self._cv.notify_all()
            if fatal is not None:
                self._fail(fatal)
                return

    def _take_state(self, msg: sm.Message, now: float) -> None:
        p = msg.payload
        if isinstance(p, sm.JointPosition):
            q = np.array(p.joints_rad[: self.n_joints], dtype=float)
            q.setflags(write=False)
            self._joint = JointState(p.sequence, q, now)
            self._stats["joint_states"] += 1
        elif isinstance(p, sm.JointFeedback):
            q = np.array(p.positions_rad[: self.n_joints], dtype=float)
            q.setflags(write=False)
            self._joint = JointState(self._stats["joint_states"], q, now)
            self._stats["joint_states"] += 1
        elif isinstance(p, sm.RobotStatus):
            self._status = p
            self._status_stamp = now
            self._stats["statuses"] += 1

    def _wait_fresh(self, what: str, get: Callable[[], tuple[_T | None, float]]) -> _T:
        """Wait (≤ ``timeout_s``) until ``get()`` gives a value younger than
        ``state_timeout_s``; ``get`` returns (value or None, its stamp [s])."""
        deadline = time.monotonic() + self.timeout_s
        with self._cv:
            while True:
                if self._error is not None:
                    raise self._error
                value, stamp = get()
                now = time.monotonic()
                if value is not None and now - stamp <= self.state_timeout_s:
                    return value
                remaining = deadline - now
                if remaining <= 0:
                    age = "none received" if value is None else f"newest is {now - stamp:.3f} s old"
                    raise RobotTimeout(
                        f"no fresh robot {what} ({age}, limit {self.state_timeout_s} s) on "
                        f"{self.host}:{self.state_port}; the controller stopped streaming"
                    )
                self._cv.wait(remaining)

    def read_joint_state(self) -> JointState:
        """The newest joint state.

        Raises:
            RobotConnectionLost: the state socket died.
            RobotTimeout: none arrived within ``timeout_s``, or the newest is older than
                ``state_timeout_s``.
        """
        return self._wait_fresh(
            "joint state",
            lambda: (self._joint, self._joint.stamp_s if self._joint else -math.inf),
        )

    def wait_joint_state_newer(self, stamp_s: float, timeout_s: float) -> JointState:
        """See :meth:`RobotLink.wait_joint_state_newer` (waits on the reader thread, releasing
        the GIL to it). Same errors as :meth:`read_joint_state`."""
        deadline = time.monotonic() + max(0.0, timeout_s)
        with self._cv:
            while True:
                if self._error is not None:
                    raise self._error
                js = self._joint
                if js is not None and js.stamp_s > stamp_s:
                    return js
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                self._cv.wait(remaining)
        return self.read_joint_state()

    def read_status(self) -> sm.RobotStatus:
        """The newest controller status (same errors as :meth:`read_joint_state`)."""
        return self._wait_fresh("status", lambda: (self._status, self._status_stamp))

    # ------------------------------------------------------------------ motion

    def _transact(self, request: sm.Message, sequence: int) -> sm.Message:
        """Send one service request, return its reply (any reply code); an outstanding
        point's reply is collected first."""
        with self._motion_lock:
            self._collect_locked()
            deadline = self._send_locked(request)
            return self._receive_locked(request.msg_type, sequence, deadline)

    def _motion_socket(self) -> socket.socket:
        if self._error is not None:
            raise self._error
        sock = self._motion
        if sock is None:
            raise RobotConnectionLost("robot link is not connected; call connect()")
        return sock

    def _send_locked(self, request: sm.Message) -> float:
        """Send one request (motion lock held); return the deadline of its reply
        (``time.monotonic()`` [s])."""
        sock = self._motion_socket()
        sock.settimeout(self.timeout_s)  # a reply wait leaves its own timeout behind
        with self._cv:
            self._stats["requests"] += 1
        try:
            sock.sendall(sm.encode_message(request))
        except TimeoutError as exc:
            err = RobotConnectionLost(
                f"sending to the robot motion socket timed out after {self.timeout_s} s; "
                "the link was closed (the controller stops the arm)"
            )
            self._fail(err)
            raise err from exc
        except OSError as exc:
            err = RobotConnectionLost(f"robot motion socket failed on send: {exc}")
            self._fail(err)
            raise err from exc
        return time.monotonic() + self.timeout_s

    def _receive_locked(self, msg_type: int, sequence: int, deadline: float) -> sm.Message:
        """The reply to request ``sequence`` of ``msg_type``, by ``deadline`` (motion lock
        held)."""
        sock = self._motion_socket()
        graced = polled = False
        while True:
            now = time.monotonic()
            remaining = deadline - now
            overslept_s = -remaining
            if overslept_s > STALL_THRESHOLD_S and not graced and self.stall_grace_s > 0:
                # Noticed the deadline late: this process was descheduled (the PC stalled),
                # so the wait did not last timeout_s. One grace after waking: a reply sent
                # meanwhile is in the buffer; one from a controller that stalled with us
                # comes within it. A controller that is really late still times out.
                graced = True
                deadline = now + self.stall_grace_s
                remaining = self.stall_grace_s
                with self._cv:
                    self._stats["stall_graces"] += 1
                log.warning(
                    "reply wait for JOINT_TRAJ_PT %d overslept by %.1f ms (this process "
                    "was descheduled): %.0f ms grace",
                    sequence,
                    overslept_s * 1e3,
                    self.stall_grace_s * 1e3,
                )
            if remaining <= 0 and not polled:  # one look at what is already received
                polled, remaining = True, 1e-6
            if remaining <= 0:
                err = RobotConnectionLost(
                    f"no reply to JOINT_TRAJ_PT {sequence} within {self.timeout_s} s; "
                    "the link was closed (the controller stops the arm); connect() again"
                )
                self._fail(err)
                raise RobotTimeout(str(err)) from None
            sock.settimeout(remaining)
            try:
                data = sock.recv(4096)
            except TimeoutError:
                continue
            except OSError as exc:
                err = RobotConnectionLost(f"robot motion socket failed: {exc}")
                self._fail(err)
                raise err from exc
            if not data:
                if self._error is not None:  # we shut it (state socket died first)
                    raise self._error
                err = RobotConnectionLost(
                    "the controller closed the motion socket (it stops the arm); connect() again"
                )
                self._fail(err)
                raise err
            try:
                messages, skipped = self._motion_framer.feed_skip_bad(data)
            except FramingError as exc:
                err = RobotConnectionLost(
                    f"robot motion stream corrupt ({exc}); the link was closed"
                )
                self._fail(err)
                raise err from exc
            if skipped and not messages:
                # The reply itself was unreadable: its code is unknown, fail loudly.
                raise ProtocolError(f"unreadable reply to point {sequence}: {skipped[0]}")
            for m in messages:
                if m.comm_type is sm.CommType.SERVICE_REPLY and m.msg_type == msg_type:
                    p = m.payload
                    if isinstance(p, sm.JointTrajPt) and p.sequence != sequence:
                        err = RobotConnectionLost(
                            f"reply is for point {p.sequence}, expected {sequence}: "
                            "motion replies out of step; the link was closed"
                        )
                        self._fail(err)
                        raise err
                    return m
                log.debug("ignored %s on the motion socket", m)

    def _collect_locked(self) -> None:
        pending, self._pending = self._pending, None
        if pending is not None:
            seq, deadline = pending
            reply = self._receive_locked(int(sm.MsgType.JOINT_TRAJ_PT), seq, deadline)
            self._check_reply(reply, seq, "JOINT_TRAJ_PT")

    def collect_reply(self) -> None:
        with self._motion_lock:
            self._collect_locked()

    def _check_reply(self, reply: sm.Message, sequence: int, what: str) -> None:
        if reply.reply_code is sm.ReplyCode.SUCCESS:
            return
        with self._cv:
            self._stats["failures"] += 1
        raise RobotReplyError(
            f"the controller answered {reply.reply_code.name} to {what} (sequence {sequence}): "
            "a joint is out of range, the velocity is ≤ 0, the 10-point queue is full, or the "
            "controller is stopped/in error; check the target and the command rate",
            reply_code=int(reply.reply_code),
            sequence=sequence,
        )

    def _point(
        self, q_rad: Sequence[float], velocity_fraction: float, duration_s: float
    ) -> sm.JointTrajPt:
        """The next point's JOINT_TRAJ_PT (checked; the status checked where asked)."""
        q = np.asarray(q_rad, dtype=float)
        if q.shape != (self.n_joints,) or not np.all(np.isfinite(q)):
            raise DriverConfigError(
                f"q_rad must be {self.n_joints} finite joint angles [rad], got {q_rad!r}"
            )
        v = _VELOCITY_FRACTION.check("velocity_fraction", velocity_fraction, DriverConfigError)
        d = positive_number("duration_s", duration_s, error=DriverConfigError)
        if self.check_status:
            with self._cv:
                status = self._status
            if status is not None and (reason := status.blocking_reason()) is not None:
                raise SafetyStop(f"robot motion blocked: {reason}", status=status)
        seq = self._next_seq
        self._next_seq = 0 if seq >= _I32_MAX else seq + 1
        return sm.JointTrajPt(seq, tuple(q), v, d)

    def send_joint_target(
        self, q_rad: Sequence[float], velocity_fraction: float, duration_s: float
    ) -> int:
        """Queue a joint move on the controller and wait for its reply; return its sequence
        number.

        Raises:
            DriverConfigError: ``q_rad`` is not ``n_joints`` finite values, or the velocity
                fraction is not in (0, 1], or the duration is not finite > 0.
            SafetyStop: ``check_status`` and the newest status forbids motion.
            RobotReplyError: the controller answered FAILURE (to this point or to an
                outstanding one).
            RobotTimeout: no reply within ``timeout_s`` (the link is then closed).
            RobotConnectionLost: a socket died.
        """
        pt = self._point(q_rad, velocity_fraction, duration_s)
        reply = self._transact(sm.Message.request(pt), pt.sequence)
        self._check_reply(reply, pt.sequence, "JOINT_TRAJ_PT")
        return pt.sequence

    def send_joint_target_nowait(
        self, q_rad: Sequence[float], velocity_fraction: float, duration_s: float
    ) -> int:
        """Collect the outstanding point's reply (:meth:`collect_reply`), then send this one
        without waiting for its own; raises as :meth:`send_joint_target`."""
        pt = self._point(q_rad, velocity_fraction, duration_s)
        with self._motion_lock:
            self._collect_locked()
            self._pending = (pt.sequence, self._send_locked(sm.Message.request(pt)))
        return pt.sequence

    def stop(self) -> None:
        """Send JOINT_TRAJ_PT with sequence −4 (stop now, queue flushed) and check the reply.

        Raises:
            RobotConnectionLost: the link is already down (the controller stopped the arm itself).
            RobotReplyError, RobotTimeout: as :meth:`send_joint_target`.
        """
        seq = int(sm.SpecialSequence.STOP_TRAJECTORY)
        pt = sm.JointTrajPt(seq, (0.0,) * self.n_joints, 0.0, 0.0)
        try:
            self.collect_reply()
        except (RobotReplyError, ProtocolError) as exc:  # the stop goes out all the same
            log.warning("outstanding point before the stop: %s", exc)
        reply = self._transact(sm.Message.request(pt), seq)
        self._check_reply(reply, seq, "STOP (sequence -4)")
