"""Driver sessions against the reusable servers, all on 127.0.0.1 with port 0.

Every server gets ``lifetime_s`` so nothing outlives a test; every client call has a timeout.
"""

from __future__ import annotations

import itertools
import socket
import struct
import subprocess
import sys
import time

import numpy as np
import pytest

from surftrack_env.devices import (
    KinematicRobot,
    NetFTServer,
    RobotFaults,
    SensorFaults,
    SimpleMessageServer,
)
from surftrack_env.driver import simple_message as sm
from surftrack_env.driver.errors import (
    DriverConfigError,
    RobotConnectionLost,
    RobotReplyError,
    RobotTimeout,
    SafetyStop,
    SensorStatusError,
    SensorTimeout,
    SensorUnreachable,
)
from surftrack_env.driver.rdt import (
    STATUS_ATI_WARNING,
    RdtCommand,
    RdtRequest,
    decode_record,
    encode_request,
)
from surftrack_env.driver.robot_client import JointState, RobotLink, SimpleMessageRobotLink
from surftrack_env.driver.sensor_client import NetFTClient

LIFETIME_S = 10.0
WRENCH = (1.5, -2.0, 12.0, 0.1, -0.2, 0.05)  # N, N·m


def _wait_until(predicate, timeout_s=1.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.005)
    return predicate()


# =============================================================================================
# Force sensor


@pytest.fixture
def ft_server():
    with NetFTServer(source=lambda: WRENCH, period_ms=2, filter_code=0, lifetime_s=LIFETIME_S) as s:
        yield s


@pytest.fixture
def ft(ft_server):
    with NetFTClient(*ft_server.address, timeout_s=0.3) as c:
        yield c


def _collect(client, n, timeout_s=0.3):
    return [client.read(timeout_s) for _ in range(n)]


def test_sensor_streams_scaled_records(ft_server, ft):
    ft.start_streaming()
    rec = ft.read()
    assert rec.force_n == pytest.approx(WRENCH[:3], abs=1e-4)
    assert rec.torque_nm == pytest.approx(WRENCH[3:], abs=1e-5)
    assert rec.rdt_sequence >= 1 and rec.ok and rec.received_s is not None
    seqs = [r.rdt_sequence for r in _collect(ft, 5)]
    assert seqs == sorted(seqs) and len(set(seqs)) == 5
    assert ft.stats.lost == 0 and ft.stats.malformed == 0


def test_sensor_configure_speed_and_filter(ft_server, ft):
    ft.configure(period_ms=10, filter_code=4)  # the paper's 100 Hz / 15 Hz
    assert _wait_until(lambda: ft_server.period_ms == 10 and ft_server.filter_code == 4)
    # A ROS driver's doubled word (0x000A000A) means the same: low 16 bits.
    ft.send_request(RdtRequest(RdtCommand.SET_SPEED, 0x0003_0003))
    assert _wait_until(lambda: ft_server.period_ms == 3)
    with pytest.raises(DriverConfigError):
        ft.set_filter(7)


def test_sensor_filter_smooths_a_step():
    level = [0.0]
    with (
        NetFTServer(
            source=lambda: (level[0], 0, 0, 0, 0, 0),
            period_ms=2,
            filter_code=6,
            lifetime_s=LIFETIME_S,
        ) as srv,
        NetFTClient(*srv.address, timeout_s=0.3) as c,
    ):
        c.start_streaming()
        seq0 = c.read().rdt_sequence
        level[0] = 10.0
        recs = _collect(c, 5)
        values = [r.force_n[0] for r in recs]
        assert values == sorted(values) and values[-1] > 0.0
        # First-order 1.5 Hz low-pass updated every 2 ms: after n records at most
        # 10·(1 − (1 − a)ⁿ) of the 10 N step has come through.
        a = 1.0 - np.exp(-2.0 * np.pi * 1.5 * 0.002)
        n = recs[-1].rdt_sequence - seq0
        assert values[-1] <= 10.0 * (1.0 - (1.0 - a) ** n) + 1e-3
        assert values[-1] < 10.0
        c.set_filter(0)
        assert _wait_until(lambda: c.read().force_n[0] == pytest.approx(10.0))


def test_sensor_bias_on_and_off(ft_server, ft):
    ft.start_streaming()
    ft.read()
    ft.bias(True)
    assert _wait_until(lambda: abs(ft.read().force_n[2]) < 1e-3)
    assert ft.read().torque_nm == pytest.approx((0, 0, 0), abs=1e-4)
    ft.bias(False)
    assert _wait_until(lambda: ft.read().force_n[2] == pytest.approx(12.0))


def test_sensor_ati_bias_mode_biases_on_data_zero():
    with (
        NetFTServer(
            source=lambda: WRENCH, period_ms=2, bias_mode="ati", lifetime_s=LIFETIME_S
        ) as s,
        NetFTClient(*s.address, timeout_s=0.3) as c,
    ):
        c.start_streaming()
        c.read()
        c.send_request(RdtRequest(RdtCommand.BIAS, 0))  # ATI: "bias now"
        assert _wait_until(lambda: abs(c.read().force_n[2]) < 0.5)


def test_sensor_stop_and_finite_count(ft_server, ft):
    ft.start_streaming(count=4)
    got = []
    with pytest.raises(SensorTimeout, match="no valid RDT record"):
        for _ in range(10):
            got.append(ft.read(0.1))
    assert 1 <= len(got) <= 4 and ft.stats.accepted == 4
    ft.start_streaming()
    ft.read()
    ft.stop_streaming()
    assert _wait_until(lambda: not ft_server.streaming)
    ft.read_latest()  # drain what was in flight
    with pytest.raises(SensorTimeout):
        ft.read(0.05)
    assert ft.stats.timeouts >= 2


def test_sensor_read_latest_drains_to_the_newest(ft_server, ft):
    assert ft.read_latest() is None
    ft.start_streaming()
    first = ft.read()
    sent = ft_server.counters["datagrams_sent"]
    assert _wait_until(lambda: ft_server.counters["datagrams_sent"] >= sent + 5)  # a backlog
    latest = ft.read_latest()
    assert ft.stats.datagrams >= 5 and latest.rdt_sequence >= first.rdt_sequence + 5
    assert latest.rdt_sequence == ft.stats.accepted  # the newest, no backlog left
    assert ft.read_latest(max_age_s=1.0).rdt_sequence >= latest.rdt_sequence


def test_sensor_fault_dropped_packets_are_counted_lost(ft_server, ft):
    ft_server.faults = SensorFaults(drop_every=3)
    ft.start_streaming()
    recs = _collect(ft, 12)
    seqs = [r.rdt_sequence for r in recs]
    assert all(b > a for a, b in itertools.pairwise(seqs))
    assert all(s % 3 != 0 for s in seqs)
    assert ft.stats.lost >= 3


def test_sensor_fault_garbage_is_counted_malformed(ft_server, ft):
    ft_server.faults = SensorFaults(garbage_every=2)
    ft.start_streaming()
    recs = _collect(ft, 10)
    assert all(r.force_n[2] == pytest.approx(12.0) for r in recs)
    assert ft.stats.malformed >= 3


def test_sensor_fault_out_of_order_and_duplicates_are_dropped(ft_server, ft):
    ft_server.faults = SensorFaults(swap_every=3, duplicate_every=4)
    ft.start_streaming()
    seqs = [r.rdt_sequence for r in _collect(ft, 15)]
    assert all(b > a for a, b in itertools.pairwise(seqs))
    assert ft.stats.stale >= 3
    assert ft_server.counters["swapped"] >= 2 and ft_server.counters["duplicated"] >= 2


def test_sensor_fault_nonzero_status_is_flagged_or_raised(ft_server, ft):
    ft_server.faults = SensorFaults(status_word=STATUS_ATI_WARNING)
    ft.start_streaming()
    rec = ft.read()
    assert rec.status == STATUS_ATI_WARNING and not rec.ok
    assert ft.stats.flagged >= 1
    ft.raise_on_status = True
    with pytest.raises(SensorStatusError, match="0x80010000") as info:
        ft.read()
    assert info.value.status == STATUS_ATI_WARNING
    ft_server.faults = SensorFaults()
    assert _wait_until(lambda: ft.read().ok)


def test_sensor_fault_stall_times_out_then_recovers(ft_server, ft):
    ft.start_streaming()
    ft.read()
    ft_server.faults = SensorFaults(stalled=True)
    time.sleep(0.01)
    ft.read_latest()
    with pytest.raises(SensorTimeout):
        ft.read(0.05)
    with pytest.raises(SensorTimeout, match="old"):
        ft.read_latest(max_age_s=0.02)
    ft_server.faults = SensorFaults()
    assert ft.read(0.3).ok


def test_sensor_resyncs_after_device_restart(ft_server):
    with NetFTClient(*ft_server.address, timeout_s=0.3, resync_after=3) as c:
        c.start_streaming()
        _collect(c, 20)
        ft_server.restart_sequence()
        assert _wait_until(lambda: c.read().rdt_sequence < 10)
        assert c.stats.resyncs == 1 and c.stats.stale == 2


def test_sensor_unreachable_port():
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()  # nothing listens there now
    with NetFTClient("127.0.0.1", port, timeout_s=0.2) as c:
        c.start_streaming()
        with pytest.raises(SensorUnreachable, match="unreachable"):
            c.read()


def test_sensor_server_ignores_bad_requests_and_serves_raw_peers(ft_server):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        raw.settimeout(0.5)
        raw.connect(ft_server.address)
        raw.send(b"\x00\x01garbage")
        raw.send(bytes.fromhex("1234008100000009"))  # filter code 9
        raw.send(encode_request(RdtRequest.start(1)))
        rec = decode_record(raw.recv(100))
        assert rec.force_n[0] == pytest.approx(WRENCH[0])
    assert ft_server.counters["bad_requests"] == 2


# =============================================================================================
# Robot


@pytest.fixture
def robot():
    return KinematicRobot()


@pytest.fixture
def rserver(robot):
    with SimpleMessageServer(
        robot=robot, joint_rate_hz=200, status_rate_hz=50, lifetime_s=LIFETIME_S
    ) as s:
        yield s


def _link(server, **kw):
    kw.setdefault("timeout_s", 0.5)
    return SimpleMessageRobotLink(
        "127.0.0.1", server.motion_address[1], server.state_address[1], **kw
    )


@pytest.fixture
def link(rserver):
    with _link(rserver) as lk:
        yield lk


def _raw_pair(server):
    motion = socket.create_connection(server.motion_address, timeout=0.5)
    state = socket.create_connection(server.state_address, timeout=0.5)
    return motion, state


def _transact_raw(sock, msg):
    sock.sendall(sm.encode_message(msg))
    framer = sm.MessageFramer()
    while True:
        got = framer.feed(sock.recv(4096))
        if got:
            return got[0]


def test_robot_state_and_motion(rserver, robot, link):
    state = link.read_joint_state()
    assert isinstance(state, JointState)
    assert state.q_rad.shape == (6,) and not state.q_rad.flags.writeable
    assert link.check_motion_allowed().motion_allowed
    targets = [np.full(6, 0.05 * i) for i in range(1, 4)]
    seqs = [link.send_joint_target(q, 0.5, 0.01) for q in targets]
    assert seqs == [0, 1, 2]
    assert _wait_until(lambda: len(robot.commands) == 3)
    assert robot.commands[-1][0] == pytest.approx(targets[-1], abs=1e-6)
    assert robot.commands[-1][1:] == pytest.approx((0.5, 0.01))
    assert _wait_until(lambda: link.read_joint_state().q_rad[0] == pytest.approx(0.15, abs=1e-6))
    assert link.stats.requests == 3 and link.stats.failures == 0


def test_robot_client_validates_arguments(link):
    for args in (
        (np.zeros(5), 0.5, 0.01),
        (np.full(6, np.nan), 0.5, 0.01),
        (np.zeros(6), 0.0, 0.01),
        (np.zeros(6), 1.5, 0.01),
        (np.zeros(6), 0.5, 0.0),
    ):
        with pytest.raises(DriverConfigError):
            link.send_joint_target(*args)
    assert link.stats.requests == 0


def test_robot_out_of_range_is_failure(link):
    with pytest.raises(RobotReplyError, match="FAILURE") as info:
        link.send_joint_target([4.0, 0, 0, 0, 0, 0], 0.5, 0.01)  # J1 beyond ±180°
    assert info.value.reply_code == sm.ReplyCode.FAILURE and info.value.sequence == 0
    assert link.send_joint_target(np.zeros(6), 0.5, 0.01) == 1  # the link is still usable


def test_robot_server_rules_on_the_raw_wire(rserver, robot):
    motion, state = _raw_pair(rserver)
    with motion, state:

        def point(seq, q=(0.0,) * 6, v=0.5, d=0.01):
            return sm.Message.request(sm.JointTrajPt(seq, q, v, d))

        assert _transact_raw(motion, sm.PING_REQUEST).reply_code is sm.ReplyCode.SUCCESS
        fail = sm.ReplyCode.FAILURE
        assert _transact_raw(motion, point(0, v=0.0)).reply_code is fail  # velocity ≤ 0
        assert _transact_raw(motion, point(1, v=-0.1)).reply_code is fail
        assert _transact_raw(motion, point(2, q=(np.nan,) * 6)).reply_code is fail
        assert _transact_raw(motion, point(-7)).reply_code is fail  # not a special sequence
        for special in (-1, -2, -3):
            assert _transact_raw(motion, point(special)).reply_code is sm.ReplyCode.SUCCESS
        reply = _transact_raw(motion, point(3))
        assert reply.reply_code is sm.ReplyCode.SUCCESS
        assert reply.comm_type is sm.CommType.SERVICE_REPLY and reply.payload.sequence == 3
        # A topic (not a request) is obeyed without a reply.
        motion.sendall(
            sm.encode_message(sm.Message.topic(sm.JointTrajPt(4, (0.1,) * 6, 0.5, 0.01)))
        )
        assert _wait_until(lambda: len(robot.commands) == 2)
        # The state port streams JOINT_POSITION and STATUS.
        framer, kinds = sm.MessageFramer(), set()
        while len(kinds) < 2:
            kinds |= {m.msg_type for m in framer.feed(state.recv(4096))}
        assert kinds == {sm.MsgType.JOINT_POSITION, sm.MsgType.STATUS}


def test_robot_queue_full_is_failure_and_stop_flushes(rserver, robot, link):
    accepted, failed = 0, None
    for i in range(12):
        try:
            link.send_joint_target(np.full(6, 0.01 * i), 0.5, 2.0)  # 2 s moves: queue fills
            accepted += 1
        except RobotReplyError as exc:
            failed = exc
            break
    assert failed is not None and accepted in (10, 11)  # 10 queued (+1 being executed)
    assert 9 <= rserver.queue_length <= 10  # the executor may have taken one since
    assert _wait_until(lambda: link.read_status().in_motion is sm.TriState.TRUE)
    link.stop()
    assert rserver.queue_length == 0 and robot.stops >= 1
    assert _wait_until(lambda: link.read_status().in_motion is sm.TriState.FALSE)
    link.send_joint_target(np.zeros(6), 0.5, 0.01)  # motion resumes after a stop


def test_robot_fault_reply_failure(rserver, link):
    rserver.faults = RobotFaults(failure_every=2)
    outcomes = []
    for _ in range(4):
        try:
            link.send_joint_target(np.zeros(6), 0.5, 0.01)
            outcomes.append(True)
        except RobotReplyError:
            outcomes.append(False)
    assert outcomes == [True, False, True, False]
    assert link.stats.failures == 2


def test_robot_fault_reply_stall_times_out_and_closes_the_link(rserver, robot):
    rserver.faults = RobotFaults(reply_delay_s=0.5)
    with _link(rserver, timeout_s=0.1) as lk:
        with pytest.raises(RobotTimeout, match="no reply"):
            lk.send_joint_target(np.zeros(6), 0.5, 0.01)
        assert not lk.connected
        with pytest.raises(RobotConnectionLost):
            lk.send_joint_target(np.zeros(6), 0.5, 0.01)
    assert _wait_until(lambda: rserver.counters["session_drops"] >= 1)


def test_robot_point_sent_without_waiting_is_acknowledged_by_the_next_call(rserver, robot):
    """``send_joint_target_nowait`` returns once the point is sent, before the controller's
    answer (here 0.3 s late); the next motion call collects it (one point in flight at most),
    and a FAILURE to it is raised there with its sequence."""
    rserver.faults = RobotFaults(reply_delay_s=0.3)
    with _link(rserver, timeout_s=1.0) as lk:
        t0 = time.monotonic()
        assert lk.send_joint_target_nowait(np.zeros(6), 0.5, 0.01) == 0
        assert time.monotonic() - t0 < 0.2  # not the 0.3 s round trip
        assert lk.send_joint_target_nowait(np.full(6, 0.01), 0.5, 0.01) == 1  # collects 0
        lk.collect_reply()  # collects 1
        lk.collect_reply()  # none outstanding: no-op
        assert lk.stats.requests == 2 and lk.stats.failures == 0
        assert _wait_until(lambda: len(robot.commands) == 2)
        rserver.faults = RobotFaults()
        lk.send_joint_target_nowait([4.0, 0, 0, 0, 0, 0], 0.5, 0.01)  # J1 beyond ±180°
        with pytest.raises(RobotReplyError, match="FAILURE") as info:
            lk.collect_reply()
        assert info.value.sequence == 2 and lk.connected


def test_robot_point_sent_without_waiting_times_out_at_the_next_call(rserver):
    """An unacknowledged point's reply is due within the timeout from when it was sent: no
    reply by then is a timeout at the next motion call, and the link closes."""
    rserver.faults = RobotFaults(reply_delay_s=0.5)
    with _link(rserver, timeout_s=0.05) as lk:
        lk.send_joint_target_nowait(np.zeros(6), 0.5, 0.01)
        t0 = time.monotonic()
        with pytest.raises(RobotTimeout, match="no reply to JOINT_TRAJ_PT 0"):
            lk.send_joint_target_nowait(np.zeros(6), 0.5, 0.01)
        assert time.monotonic() - t0 < 0.4 and not lk.connected  # not the 0.5 s reply


def test_robot_stop_goes_out_after_a_refused_outstanding_point(rserver, robot):
    """The stop is sent even when the point before it was refused."""
    with _link(rserver, timeout_s=0.2) as lk:
        lk.send_joint_target_nowait([4.0, 0, 0, 0, 0, 0], 0.5, 0.01)
        lk.stop()
        assert robot.stops >= 1 and lk.stats.failures == 1 and lk.connected


class _StallingClock:
    """``time`` for the robot link whose ``monotonic`` jumps ahead by ``jump_s`` the first time the
    reply wait reads it after ``arm()``: what the link sees when its process is descheduled (a PC
    stall) right after sending — the wait wakes long after its deadline. Keyed to that read, not
    to wall time, so a loaded test machine cannot move the jump before the deadline is taken."""

    def __init__(self, jump_s: float) -> None:
        self.jump_s = jump_s
        self._armed = False
        self._offset = 0.0

    def arm(self) -> None:
        self._armed = True

    def monotonic(self) -> float:
        if self._armed and sys._getframe(1).f_code.co_name == "_receive_locked":
            self._offset, self._armed = self.jump_s, False
        return time.monotonic() + self._offset

    def __getattr__(self, name):
        return getattr(time, name)


@pytest.mark.parametrize("late_controller", [False, True])
def test_robot_reply_wait_overslept_by_this_process_gets_one_grace(
    rserver, monkeypatch, late_controller
):
    """A reply wait that this process overslept (descheduled 80 ms past its 8 ms budget) gets one
    grace after waking: a reply that comes within it is taken; a controller later than that still
    times out and the link closes."""
    from surftrack_env.driver import robot_client

    clock = _StallingClock(jump_s=0.08)
    monkeypatch.setattr(robot_client, "time", clock)
    rserver.faults = RobotFaults(reply_delay_s=0.6 if late_controller else 0.015)
    with _link(rserver, timeout_s=0.5, state_timeout_s=5.0, stall_grace_s=0.2) as lk:
        lk.read_joint_state()
        lk.timeout_s = 0.008
        clock.arm()
        if late_controller:
            with pytest.raises(RobotTimeout, match="no reply"):
                lk.send_joint_target(np.zeros(6), 0.5, 0.01)
            assert not lk.connected
        else:
            assert lk.send_joint_target(np.zeros(6), 0.5, 0.01) == 0
            assert lk.connected
        assert lk.stats.stall_graces == 1


def test_robot_reply_later_than_the_budget_without_a_stall_is_a_timeout(rserver):
    """A reply 40 ms late on a 10 ms budget is a timeout (even if a slow host made this process
    oversleep and earned it the 10 ms grace)."""
    rserver.faults = RobotFaults(reply_delay_s=0.04)
    with _link(rserver, timeout_s=0.01) as lk:
        with pytest.raises(RobotTimeout, match="no reply"):
            lk.send_joint_target(np.zeros(6), 0.5, 0.01)
        assert not lk.connected


def test_robot_fault_reply_garbage_loses_the_link(rserver, link):
    rserver.faults = RobotFaults(reply_garbage=True)
    with pytest.raises(RobotConnectionLost, match="corrupt"):
        link.send_joint_target(np.zeros(6), 0.5, 0.01)
    with pytest.raises(RobotConnectionLost):
        link.read_joint_state()


def test_robot_fault_state_garbage_loses_the_link(rserver, link):
    link.read_joint_state()
    rserver.faults = RobotFaults(state_garbage=True)
    assert _wait_until(lambda: not link.connected)
    with pytest.raises(RobotConnectionLost, match="corrupt"):
        link.read_joint_state()


def test_robot_fault_state_stall_is_a_timeout(rserver):
    with _link(rserver, timeout_s=0.2, state_timeout_s=0.05) as lk:
        lk.read_joint_state()
        rserver.faults = RobotFaults(state_stalled=True)
        with pytest.raises(RobotTimeout, match="joint state"):
            time.sleep(0.06)
            lk.read_joint_state()
        rserver.faults = RobotFaults()
        assert lk.read_joint_state().q_rad.shape == (6,)


def test_wait_joint_state_newer_hands_over_the_next_state(rserver):
    with _link(rserver, timeout_s=0.5, state_timeout_s=0.5) as lk:
        js = lk.read_joint_state()
        newer = lk.wait_joint_state_newer(js.stamp_s, 1.0)
        assert newer.stamp_s > js.stamp_s and newer.sequence != js.sequence
        rserver.faults = RobotFaults(state_stalled=True)

        def all_received():
            return lk.stats.joint_states == rserver.counters["joint_msgs"]

        assert _wait_until(all_received)
        time.sleep(0.02)  # a message being built as the fault was set
        assert _wait_until(all_received)
        last = lk.read_joint_state()
        # nothing newer comes: after the wait, the newest one whatever its age (still fresh here)
        assert lk.wait_joint_state_newer(last.stamp_s, 0.02).stamp_s == last.stamp_s


def test_robot_fault_estop_is_a_safety_stop(rserver):
    rserver.faults = RobotFaults(e_stopped=True)
    with _link(rserver) as lk:
        assert _wait_until(lambda: lk.read_status().e_stopped is sm.TriState.TRUE)
        with pytest.raises(SafetyStop, match="emergency stop"):
            lk.check_motion_allowed()
        with pytest.raises(SafetyStop):
            lk.send_joint_target(np.zeros(6), 0.5, 0.01)
        assert lk.stats.requests == 0  # nothing was sent
    with (
        _link(rserver, check_status=False) as lk,
        pytest.raises(RobotReplyError),  # the controller refuses it too
    ):
        lk.send_joint_target(np.zeros(6), 0.5, 0.01)


def test_robot_fault_dropped_socket_stops_the_arm_and_reconnects(rserver, robot, link):
    link.read_joint_state()  # the state session is served (so the drop below reaches it)
    link.send_joint_target(np.full(6, 0.1), 0.5, 1.0)
    rserver.drop_connections()
    assert _wait_until(lambda: not link.connected)
    with pytest.raises(RobotConnectionLost):
        link.read_joint_state()
    with pytest.raises(RobotConnectionLost):
        link.send_joint_target(np.zeros(6), 0.5, 0.01)
    assert robot.stops >= 1 and rserver.queue_length == 0
    link.connect()  # a fresh session
    assert link.read_joint_state().q_rad.shape == (6,)
    assert link.send_joint_target(np.zeros(6), 0.5, 0.01) == 0


@pytest.mark.parametrize("closed", ["motion", "state"])
def test_robot_server_stops_when_either_client_socket_drops(rserver, robot, closed):
    motion, state = _raw_pair(rserver)
    assert _wait_until(lambda: rserver.connected)
    pt = sm.Message.request(sm.JointTrajPt(0, (0.1,) * 6, 0.5, 1.0))
    assert _transact_raw(motion, pt).reply_code is sm.ReplyCode.SUCCESS
    (motion if closed == "motion" else state).close()
    other = state if closed == "motion" else motion
    other.settimeout(1.0)
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline and other.recv(4096):
        pass  # drain until the server closes the other socket too
    other.close()
    assert robot.stops >= 1 and rserver.counters["session_drops"] >= 1


def test_robot_refusal_sets_error_until_cleared(rserver, link):
    class Refuses(KinematicRobot):
        def command(self, q_rad, velocity_fraction, duration_s):
            return False

    rserver.robot = Refuses()
    link.send_joint_target(np.zeros(6), 0.5, 0.01)  # queued, then refused by the robot
    assert _wait_until(lambda: link.read_status().in_error is sm.TriState.TRUE)
    with pytest.raises(SafetyStop, match="in error"):
        link.send_joint_target(np.zeros(6), 0.5, 0.01)
    rserver.robot = KinematicRobot()
    rserver.clear_error()
    assert _wait_until(lambda: link.read_status().motion_allowed)
    link.send_joint_target(np.zeros(6), 0.5, 0.01)


def test_robot_connect_to_nothing_is_connection_lost():
    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    with pytest.raises(RobotConnectionLost, match="cannot connect"):
        SimpleMessageRobotLink("127.0.0.1", port, port, timeout_s=0.2).connect()


def test_servers_stop_by_themselves():
    with SimpleMessageServer(lifetime_s=0.05) as rs, NetFTServer(lifetime_s=0.05) as fs:
        assert _wait_until(lambda: not rs.running and not fs.running, 1.0)


def test_robot_link_is_an_interface_a_transport_implements():
    """Another transport is one class implementing RobotLink (here an in-memory one)."""

    class MemoryLink(RobotLink):
        def __init__(self):
            self.q = np.zeros(6)
            self.stopped = False

        def connect(self):
            pass

        def close(self):
            pass

        def read_joint_state(self):
            return JointState(0, self.q.copy(), time.monotonic())

        def read_status(self):
            return sm.RobotStatus(e_stopped=sm.TriState.FALSE, motion_possible=sm.TriState.TRUE)

        def send_joint_target(self, q_rad, velocity_fraction, duration_s):
            self.q = np.asarray(q_rad, dtype=float)
            return 0

        def stop(self):
            self.stopped = True

    with pytest.raises(TypeError):
        RobotLink()  # abstract
    with MemoryLink() as lk:
        lk.check_motion_allowed()
        lk.send_joint_target(np.ones(6), 0.5, 0.01)
        assert lk.read_joint_state().q_rad == pytest.approx(np.ones(6))
        lk.stop()
        assert lk.stopped


def test_joint_position_frames_are_little_endian_on_the_wire(rserver):
    with socket.create_connection(rserver.state_address, timeout=0.5) as state:
        head = b""
        while len(head) < 16:
            head += state.recv(16 - len(head))
        length, msg_type, comm, code = struct.unpack("<iiii", head)
        assert (msg_type, comm, code) in {(10, 1, 0), (13, 1, 0)}
        assert length == 12 + sm.BODY_SIZE[sm.MsgType(msg_type)]


def test_driver_imports_no_simulator():
    """The real-robot side must run without PyBullet."""
    code = (
        "import sys; import surftrack_env.driver as d; "
        "import surftrack_env.driver.robot_client, "
        "surftrack_env.driver.sensor_client; "
        "assert 'pybullet' not in sys.modules, 'pybullet imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
