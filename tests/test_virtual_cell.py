"""The virtual cell (surftrack-virtual-cell): the simulated cell's physics driven from outside,
served in real time behind the Net F/T RDT and simple_message protocols on loopback — and the
server options it relies on (external clock, source filtering, drift-free motion queue)."""

from __future__ import annotations

import gc
import json
import math
import subprocess
import sys
import time

import numpy as np
import pytest
from _driver_fixtures import short_profile, virtual_cell

from surftrack_env.controller import ControllerGains
from surftrack_env.devices import KinematicRobot, NetFTServer, SimpleMessageServer
from surftrack_env.devices.val3 import MotionPacing, PointRecord
from surftrack_env.driver import simple_message as sm
from surftrack_env.driver.errors import DriverConfigError, RobotReplyError
from surftrack_env.driver.robot_client import SimpleMessageRobotLink
from surftrack_env.driver.sensor_client import NetFTClient
from surftrack_env.sim.cell import CellConfig, PolishingCell
from surftrack_env.sim.external import ExternallyDrivenCell


@pytest.fixture(scope="module")
def profile():
    return short_profile(4.0)


def _wait_until(predicate, timeout_s=2.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.005)
    return predicate()


# =============================================================================================
# the physics without the controller


def test_externally_driven_cell_replays_the_simulator_exactly(profile):
    """The same joint targets give the same physics as PolishingCell (same steps, same order)."""
    ref = PolishingCell(profile, gains=ControllerGains.paper_exp1(eps=0.12))
    ext = ExternallyDrivenCell(profile)
    try:
        ref.reset(seed=3)
        ext.reset(seed=3)
        assert np.allclose(ext.q_start, ref.q_start)
        for _ in range(150):  # approach and first contact
            ref.step_cycle()
            sample = ext.step_physics(ref.q_cmd_rad)
            assert np.allclose(sample.q_rad, ref.q_true_rad, atol=1e-12)
            assert sample.force_true_n == pytest.approx(ref.force_true_n, abs=1e-9)
        assert sample.n_contacts >= 1 and sample.force_true_n > 5.0
        assert not hasattr(ext, "step_cycle") and not hasattr(ext, "controller")
    finally:
        ref.close()
        ext.close()


def test_externally_driven_sensor_is_not_tared(profile):
    ext = ExternallyDrivenCell(profile)
    try:
        ext.reset(seed=0)
        s = ext.step_physics()
        # the tool's weight (~1.2 kg) shows along the sensor z until the client biases
        assert s.wrench_meas_S[2] == pytest.approx(s.wrench_true_S[2], abs=2.5)
        assert s.wrench_true_S[2] > 10.0
        ext.set_sensor_filter(None)
        assert ext.sensor.config.filter_cutoff_hz is None
        ext.set_sensor_filter(500.0)  # above the 50 Hz Nyquist limit of 100 Hz records
        assert ext.sensor.config.filter_cutoff_hz is None
    finally:
        ext.close()


# =============================================================================================
# server options the virtual cell uses


def test_netft_server_external_clock_and_source_filtering():
    value = {"w": (0.0,) * 6}
    with NetFTServer(
        source=lambda: value["w"], filtering="source", clock="external", lifetime_s=10
    ) as srv:
        with pytest.raises(DriverConfigError):
            NetFTServer(filtering="twice")
        assert not srv.publish()  # nobody streaming yet
        with NetFTClient(*srv.address, timeout_s=0.5) as ft:
            ft.configure(period_ms=10, filter_code=4)
            ft.start_streaming()
            assert _wait_until(lambda: srv.streaming)
            time.sleep(0.05)
            assert ft.read_latest() is None  # the server does not time itself
            assert srv.publish()
            assert ft.read(0.5).force_n == (0.0, 0.0, 0.0)
            value["w"] = (0.0, 0.0, 10.0, 0.0, 0.0, 0.0)  # a step
            srv.publish()
            # the source is already filtered: no second (15 Hz) low-pass on the step
            assert ft.read(0.5).force_n[2] == pytest.approx(10.0)
            assert srv.filter_code == 4  # recorded for the source to follow
    with (
        NetFTServer(source=lambda: (0.0,) * 6, lifetime_s=5) as internal,
        pytest.raises(DriverConfigError),
    ):
        internal.publish()


def _paced_stream(arrivals_s: list[float], duration_s: float, blend: float):
    """Start times of points arriving at ``arrivals_s`` under the server's pacing rule, and the
    queue length each arrival leaves (points arrived and not started yet, itself included)."""
    pacing = MotionPacing(blend)
    starts = []
    for received in arrivals_s:
        starts.append(pacing.start_s(received))
        pacing.executed(starts[-1], duration_s)
    queued = [sum(s > a + 1e-9 for s in starts[: i + 1]) for i, a in enumerate(arrivals_s)]
    return np.array(starts), queued


def test_motion_pacing_drains_a_late_senders_burst_with_blending():
    """Points of 10 ms sent every 10 ms; the sender stalls 50 ms once and sends the six points it
    owes at once. Blending (0.5) drains that backlog within a dozen points; without it the 50 ms
    lag (five queued points) stays to the end of the stream."""
    arrivals = [0.01 * i for i in range(150)]
    arrivals[45:51] = [arrivals[50]] * 6  # the stall: 45…50 arrive together
    starts, queued = _paced_stream(arrivals, 0.01, blend=0.5)
    lag = starts - np.array(arrivals)
    assert max(queued) == 5 and queued[-1] == 0  # the burst's first point starts at once
    assert lag[:45] == pytest.approx(0.0) and lag[50] == pytest.approx(0.025)  # 5 · 5 ms
    assert lag[60:] == pytest.approx(0.0, abs=1e-12)  # drained, the stream on time again
    starts0, queued0 = _paced_stream(arrivals, 0.01, blend=0.0)
    assert starts0[-1] - arrivals[-1] == pytest.approx(0.05) and queued0[-1] == 5  # lags on
    assert np.diff(starts0[50:]) == pytest.approx(0.01)  # on the grid of the late burst
    pacing = MotionPacing(0.5, free_at_s=3.0)
    pacing.rest()  # a stop: the next point starts when it arrives
    assert pacing.start_s(1.0) == 1.0


def test_motion_queue_executes_a_10ms_stream_in_order():
    """Points of 10 ms sent every 10 ms over the wire: each one is answered, executed in the
    order sent and recorded; an out-of-range point is refused and recorded too. (How fast the
    queue drains is checked on the pacing rule above, not against this machine's clock.)"""
    robot = KinematicRobot()
    with (
        SimpleMessageServer(robot=robot, blend_fraction=0.5, lifetime_s=10) as srv,
        SimpleMessageRobotLink(
            "127.0.0.1", srv.motion_address[1], srv.state_address[1], timeout_s=0.5
        ) as link,
    ):
        t0 = time.perf_counter()
        for i in range(150):
            while time.perf_counter() < t0 + i * 0.01:
                time.sleep(0.0005)
            link.send_joint_target(np.full(6, 1e-4 * i), 0.5, 0.01)
        assert _wait_until(lambda: srv.counters["executed"] == 150)
        assert srv.queue_length == 0
        assert len(srv.points_received) == 150
        assert [p.sequence for p in srv.points_received] == list(range(150))
        assert robot.commands[-1][0] == pytest.approx(np.full(6, 1e-4 * 149))
        with pytest.raises(RobotReplyError):
            link.send_joint_target(np.full(6, 9.0), 0.5, 0.01)  # out of range: FAILURE
        assert srv.points_received[-1].joints_rad[0] == pytest.approx(9.0)  # recorded too


def test_point_record_is_a_bounded_ring():
    rec = PointRecord(3)
    for i in range(5):
        rec.append(sm.JointTrajPt(i, (0.1 * i,) * 6, 0.5, 0.01))
    assert len(rec) == 3 and rec.total == 5
    assert [p.sequence for p in rec] == [2, 3, 4]  # the oldest overwritten
    assert rec[-1].joints_rad[:6] == pytest.approx((0.4,) * 6) and rec[
        0
    ].duration_s == pytest.approx(0.01)
    assert [p.sequence for p in rec[1:]] == [3, 4]
    with pytest.raises(IndexError):
        rec[3]
    rec.clear()
    assert len(rec) == 0 and list(PointRecord(0)) == []


def test_robot_server_keeps_no_python_object_per_point():
    """What made the virtual cell's full garbage collections grow over a run: the server must not
    keep one tracked object per point it receives."""
    with (
        SimpleMessageServer(robot=KinematicRobot(), queue_size=2000, lifetime_s=10) as srv,
        SimpleMessageRobotLink(
            "127.0.0.1", srv.motion_address[1], srv.state_address[1], timeout_s=0.5
        ) as link,
    ):
        link.send_joint_target(np.zeros(6), 0.5, 0.001)
        gc.collect()
        before = len(gc.get_objects())
        for i in range(1000):
            link.send_joint_target(np.full(6, 1e-5 * i), 0.5, 0.001)
        assert _wait_until(lambda: srv.counters["executed"] == 1001)
        gc.collect()
        grown = len(gc.get_objects()) - before
    assert len(srv.points_received) == 1001
    assert grown < 200, grown  # KinematicRobot keeps its own command list: not the server's


# =============================================================================================
# the virtual cell in real time


def test_virtual_cell_streams_in_real_time(profile):
    with virtual_cell(profile) as cell:
        p = cell.ports
        with NetFTClient(p.host, p.sensor, timeout_s=0.5) as ft:
            ft.configure(period_ms=10, filter_code=4)
            ft.start_streaming()
            first = ft.read(1.0)
            t0, ticks0 = time.monotonic(), cell.ticks
            time.sleep(1.0)
            last = ft.read_latest()
            dt = time.monotonic() - t0
        ticks = cell.ticks - ticks0
        records = last.rdt_sequence - first.rdt_sequence
        # paced by the clock: never faster than real time (100 Hz), and it does advance; how
        # close to 100 Hz it keeps under load is a benchmark figure (cell.timing()), not a test
        assert 0 < ticks <= 110 * dt, ticks
        assert abs(records - ticks) <= 3, (records, ticks)  # one record per tick
        assert set(cell.timing()) >= {"lateness_p99.9_ms", "lateness_max_ms", "busy_p99.9_ms"}
        assert cell.lateness_ms().size == cell.timing()["ticks"] > 0
    assert gc.get_freeze_count() > 0  # the heap was frozen once the world was built


def test_virtual_cell_bias_and_robot_motion(profile):
    with virtual_cell(profile) as cell:
        p = cell.ports
        with NetFTClient(p.host, p.sensor, timeout_s=0.5) as ft:
            ft.configure(period_ms=10, filter_code=4)
            ft.start_streaming()
            raw = ft.read(1.0).force_n
            assert raw[2] > 9.0  # the tool's weight (~12 N) plus the sensor offset, unbiased
            ft.bias(True)
            assert _wait_until(lambda: abs(ft.read(0.5).force_n[2]) < 0.2)
        with SimpleMessageRobotLink(p.host, p.motion, p.state, timeout_s=0.5) as link:
            q0 = link.read_joint_state().q_rad
            assert np.allclose(q0, cell.q_start, atol=1e-4)
            target = q0.copy()
            target[0] += 0.002  # ~1 mm sideways
            link.send_joint_target(target, 0.3, 0.01)
            assert _wait_until(lambda: abs(link.read_joint_state().q_rad[0] - target[0]) < 1e-4)
            link.stop()
            assert cell.robot.stops >= 1
            bad = q0.copy()
            bad[1] = 10.0
            with pytest.raises(RobotReplyError):
                link.send_joint_target(bad, 0.3, 0.01)


def test_virtual_cell_follows_the_clients_filter_code(profile):
    with virtual_cell(profile) as cell:
        p = cell.ports
        assert cell.cell.sensor.config.filter_cutoff_hz == 15.0
        with NetFTClient(p.host, p.sensor, timeout_s=0.5) as ft:
            ft.set_filter(6)  # 1.5 Hz
            assert _wait_until(lambda: cell.cell.sensor.config.filter_cutoff_hz == 1.5)
            ft.set_filter(0)
            assert _wait_until(lambda: cell.cell.sensor.config.filter_cutoff_hz is None)


def _one_session_that_moves_the_arm(cell) -> None:
    """Connect, move joint 1 by 4 mrad, wait until the arm is there, disconnect."""
    p = cell.ports
    with SimpleMessageRobotLink(p.host, p.motion, p.state, timeout_s=0.5) as link:
        q = link.read_joint_state().q_rad.copy()
        q[0] += 0.004
        link.send_joint_target(q, 0.3, 0.01)
        assert _wait_until(lambda: abs(cell.robot.get_joint_positions()[0] - q[0]) < 2e-4)


def test_virtual_cell_resets_after_a_session(profile):
    with virtual_cell(profile, reset_on_disconnect=True) as cell:
        _one_session_that_moves_the_arm(cell)
        assert _wait_until(lambda: cell.resets >= 1)
        assert _wait_until(
            lambda: np.allclose(cell.robot.get_joint_positions(), cell.q_start, atol=1e-4)
        )


def test_virtual_cell_next_session_starts_at_the_start_pose(profile):
    """A client that reconnects at once after a session ended (as the soak's next run does)
    is not served until the world is back at the start pose: its first state is the start."""
    with virtual_cell(profile, reset_on_disconnect=True) as cell:
        _one_session_that_moves_the_arm(cell)
        p = cell.ports
        with SimpleMessageRobotLink(p.host, p.motion, p.state, timeout_s=0.5) as link:
            first = link.read_joint_state().q_rad
        assert cell.resets == 1
        np.testing.assert_allclose(first, cell.q_start, atol=1e-4)


def test_public_pynetft_client_reads_the_virtual_cell(profile):
    pynetft = pytest.importorskip("pynetft")
    cal = pynetft.Calibration(
        counts_per_force_unit=10_000.0,
        counts_per_torque_unit=100_000.0,
        force_unit=pynetft.ForceUnit.NEWTON,
        torque_unit=pynetft.TorqueUnit.NEWTON_METER,
    )
    with virtual_cell(profile) as cell:
        p = cell.ports
        config = pynetft.Config(
            sensor_host=p.host, rdt_port=p.sensor, calibration_override=cal, receive_timeout=0.5
        )
        with pynetft.Client(config) as client:
            samples = client.samples(timeout=1.0)
            got = [next(samples) for _ in range(20)]
        want = cell.latest.wrench_meas_S
    seqs = [s.rdt_sequence for s in got]
    assert seqs == sorted(seqs) and seqs[-1] - seqs[0] >= 15
    f = np.array(got[-1].force)
    # the free tool at rest: what the simulated sensor reads (weight + offset), to its 0.1 N
    # resolution and a little drift
    assert np.allclose(f, want[:3], atol=0.25), (f, want[:3])
    assert got[-1].status == 0


def test_virtual_cell_cli_prints_ports_and_serves(profile, tmp_path):
    csv = tmp_path / "short.csv"
    profile.to_csv(csv)
    ports_file = tmp_path / "ports.json"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "surftrack_env.devices.virtual_cell",
            "--profile",
            str(csv),
            "--duration",
            "20",
            "--free-ports",
            "--ports-file",
            str(ports_file),
            "--log-level",
            "WARNING",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stdout.readline()
        info = json.loads(line)
        assert json.loads(ports_file.read_text()) == info
        assert info["host"] == "127.0.0.1" and all(
            info[k] > 0 for k in ("sensor", "motion", "state")
        )
        with NetFTClient(info["host"], info["sensor"], timeout_s=1.0) as ft:
            ft.start_streaming()
            assert len(ft.read(2.0).force_n) == 3
        with SimpleMessageRobotLink(
            info["host"], info["motion"], info["state"], timeout_s=1.0
        ) as link:
            assert np.allclose(link.read_joint_state().q_rad, info["q_start_rad"], atol=1e-4)
            assert link.read_status().motion_allowed
        proc.send_signal(2)  # SIGINT: a clean stop
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=5)
    assert proc.returncode == 0, err
    assert json.loads(out.strip().splitlines()[-1])["stopped"] is True


def test_virtual_cell_matches_the_cell_latency_settings(profile):
    cell_cfg = CellConfig()
    from surftrack_env.devices.virtual_cell import VirtualCell

    vc = VirtualCell(profile, cell_cfg)
    try:
        # one cycle of command latency comes from the tick boundary, the rest from the servo queue
        assert vc.cell.config.robot.cmd_latency_cycles == cell_cfg.robot.cmd_latency_cycles - 1
        assert vc.sensor_latency_cycles == cell_cfg.sensor_latency_cycles
        assert vc.sensor_server.filtering == "source" and vc.sensor_server.clock == "external"
    finally:
        vc.close()
    assert math.isclose(cell_cfg.dt_s, 0.01)
    assert sm.MOTION_PORT == 11000  # what a real VAL3 server uses (ours binds port 0 in tests)
