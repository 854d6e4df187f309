"""The real driver (surftrack-drive): safety monitor rules, and the loop end to end through the
virtual cell on loopback — tracking against the in-process simulator, faults, dry run, CLI.

Real-time tests run a few seconds each on a short profile; the exp1 comparison is ``slow``.
"""

from __future__ import annotations

import itertools
import math
import re
import subprocess
import sys
import threading
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pytest
from _driver_fixtures import (
    GAINS,
    check_commands,
    check_log,
    check_transition_labels,
    make_driver,
    make_schedule,
    run_driver,
    short_profile,
    sim_log,
    sim_track_stats,
    virtual_cell,
    workspace_limits,
    write_dummy_policy,
)
from conftest import REPO

from agents.evaluation.metrics import track_mask
from agents.evaluation.rows import tuned_track_mask
from surftrack_env.controller import ControllerGains
from surftrack_env.devices import RobotFaults, SensorFaults
from surftrack_env.driver.errors import DriverConfigError, SafetyStop
from surftrack_env.driver.gains import FixedGains, PolicyGains, ScheduleGains
from surftrack_env.driver.log import drive_log_columns
from surftrack_env.driver.loop import (
    DEFAULT_P_B_WORKPIECE_M,
    LOG_COLUMNS,
    DriveConfig,
    DriveLog,
    TimingReport,
    read_drive_log,
)
from surftrack_env.driver.safety import (
    CycleFlag,
    SafetyLimits,
    SafetyMonitor,
    SafetyViolation,
    StopReason,
    WorkspaceBox,
)
from surftrack_env.episode import EpisodeRules
from surftrack_env.kinematics import TX90Kinematics

#: the virtual cell's force variance may differ from the in-process simulator's by this factor on
#: the short profile (few hundred samples, a real-time loop on a shared 2-core box); the exp1
#: benchmark checks the issue's 20 %.
VAR_FACTOR_SHORT = 1.6


@pytest.fixture(scope="module")
def kin():
    return TX90Kinematics()


@pytest.fixture(scope="module")
def profile():
    return short_profile(4.0)


@pytest.fixture(scope="module")
def q_start(profile):
    """The simulated cell's start pose (ball 0.1 mm over the contact start, tool vertical)."""
    from surftrack_env.sim.cell import PolishingCell

    cell = PolishingCell(profile)
    try:
        return cell.q_start.copy()
    finally:
        cell.close()


def _monitor(kin, profile, **kw):
    limits = SafetyLimits(
        **{"max_force_n": 37.5, "workspace": WorkspaceBox.around_profile(profile), **kw}
    )
    return SafetyMonitor(limits, kin, DEFAULT_P_B_WORKPIECE_M, 0.01)


# =============================================================================================
# safety monitor (no I/O)


def test_default_workpiece_placement_is_the_simulated_cells():
    from surftrack_env.sim.cell import CellConfig

    assert tuple(CellConfig().p_B_workpiece_m) == DEFAULT_P_B_WORKPIECE_M


def test_force_limit_asks_for_a_retract(kin, profile):
    mon = _monitor(kin, profile)
    assert mon.force_exceeded((0.0, 0.0, 20.0)) is None
    assert mon.force_exceeded((30.0, 0.0, 30.0)) == pytest.approx(math.hypot(30, 30))  # |F|


def test_nan_force_stops(kin, profile):
    mon = _monitor(kin, profile)
    with pytest.raises(SafetyViolation) as e:
        mon.check_sensor(True, (0.0, math.nan, 1.0), 0, cycle=7)
    assert e.value.reason is StopReason.SENSOR_INVALID and e.value.cycle == 7
    assert isinstance(e.value, SafetyStop)  # the driver family's safety exception


def test_nonzero_sensor_status_stops(kin, profile):
    mon = _monitor(kin, profile)
    with pytest.raises(SafetyViolation, match="status 0x80010000") as e:
        mon.check_sensor(True, (0.0, 0.0, 1.0), 0x8001_0000, cycle=1)
    assert e.value.reason is StopReason.SENSOR_STATUS


def test_stale_sensor_stops_after_n_cycles(kin, profile):
    mon = _monitor(kin, profile, sensor_stale_cycles=3)
    f = (0.0, 0.0, 1.0)
    assert mon.check_sensor(False, f, 0, 1) & CycleFlag.SENSOR_STALE
    mon.check_sensor(False, f, 0, 2)
    assert mon.check_sensor(True, f, 0, 3) == CycleFlag.NONE  # a fresh record resets the count
    mon.check_sensor(False, f, 0, 4)
    mon.check_sensor(False, f, 0, 5)
    with pytest.raises(SafetyViolation) as e:
        mon.check_sensor(False, f, 0, 6)
    assert e.value.reason is StopReason.SENSOR_STALE


def test_sensor_loss_fraction_stops(kin, profile):
    mon = _monitor(kin, profile, sensor_loss_window=20, sensor_loss_fraction=0.2)
    f = (0.0, 0.0, 1.0)
    with pytest.raises(SafetyViolation) as e:
        for i in range(100):  # every other record lost: 50 % > 20 %
            mon.check_sensor(i % 2 == 0, f, 0, i)
    assert e.value.reason is StopReason.SENSOR_LOSS
    mon.reset()
    for i in range(200):  # 1 in 10 lost: tolerated
        mon.check_sensor(i % 10 != 0, f, 0, i)


def test_workspace_box(kin, profile, q_start):
    mon = _monitor(kin, profile)
    p = mon.check_command(q_start, q_start, 1)
    assert p[0] == pytest.approx(profile.contact_start_mm, abs=1e-3)
    box = WorkspaceBox((0, 10), (-5, 5), (0, 20))
    assert box.violation((5, 0, 10)) is None
    assert "tool z" in box.violation((5, 0, -1))
    assert box.violation((math.nan, 0, 1)) is not None
    # a target 30 mm below the start leaves the default box (3 mm under the surface)
    down = mon.tool_position_mm(q_start)
    p_B = np.array(DEFAULT_P_B_WORKPIECE_M) + np.array([down[0], 0.0, down[2] - 30.0]) * 1e-3
    q_low = kin.inverse_kinematics(p_B, np.diag([1.0, -1.0, -1.0]), q_start)
    big = SafetyMonitor(
        SafetyLimits(
            max_force_n=37.5,
            max_joint_speed_fraction=1.0,
            workspace=WorkspaceBox.around_profile(profile),
        ),
        kin,
        DEFAULT_P_B_WORKPIECE_M,
        1.0,  # a long period so the speed rule does not fire first
    )
    with pytest.raises(SafetyViolation) as e:
        big.check_command(q_low, q_start, 2)
    assert e.value.reason is StopReason.WORKSPACE
    with pytest.raises(DriverConfigError):
        WorkspaceBox((1, 0), (0, 1), (0, 1))


def test_joint_limits_are_refused_not_clamped(kin, profile, q_start):
    mon = _monitor(kin, profile)
    q = q_start.copy()
    q[4] = kin.q_max_rad[4] - 0.001  # inside the URDF limit, inside the 0.01 rad margin
    with pytest.raises(SafetyViolation) as e:
        mon.check_command(q, q, 1)
    assert e.value.reason is StopReason.JOINT_LIMIT
    q[4] = math.nan
    with pytest.raises(SafetyViolation):
        mon.check_command(q, q_start, 1)


def test_joint_velocity_is_refused(kin, profile, q_start):
    mon = _monitor(kin, profile, max_joint_speed_fraction=0.3, workspace=None)
    dq_ok = 0.29 * kin.v_max_rad_s[0] * 0.01
    q = q_start.copy()
    q[0] += dq_ok
    mon.check_command(q, q_start, 1)  # 29 % of the max speed over one cycle: fine
    q[0] = q_start[0] + 0.31 * kin.v_max_rad_s[0] * 0.01
    with pytest.raises(SafetyViolation) as e:
        mon.check_command(q, q_start, 1)
    assert e.value.reason is StopReason.JOINT_VELOCITY


def test_tracking_error(kin, profile, q_start):
    mon = _monitor(kin, profile, max_tracking_error_mm=1.0)
    assert mon.check_tracking(q_start, q_start, 1) == pytest.approx(0.0)
    q = q_start.copy()
    q[1] += 0.01  # ~5 mm at the tool
    with pytest.raises(SafetyViolation) as e:
        mon.check_tracking(q, q_start, 2)
    assert e.value.reason is StopReason.TRACKING_ERROR
    off = SafetyMonitor(mon.limits, kin, DEFAULT_P_B_WORKPIECE_M, 0.01, enforce_tracking=False)
    assert off.check_tracking(q, q_start, 2) > 1.0  # dry run: reported, not enforced


def test_a_burst_of_late_cycles_is_absorbed_a_lasting_rate_loss_stops(kin, profile):
    """The overrun rule counts late cycles over a window, not in a row: the late cycles after
    one stall pass, 3 of every 10 late for long enough stops, and the window forgets."""
    mon = _monitor(kin, profile, overrun_window=20, max_overrun_fraction=0.2)  # 5th in 20 stops
    for n in range(1, 5):  # a burst of 4 in a row (a stall and the 3 cycles after it)
        mon.check_deadline(True, n)
    for n in range(5, 60):  # the window slides past the burst
        mon.check_deadline(False, n)
    for n in range(60, 64):
        mon.check_deadline(True, n)  # another burst, counted afresh
    mon.reset()
    late = [n for n in range(1, 100) if n % 10 in (0, 3, 6)]  # 30 % of cycles late
    with pytest.raises(SafetyViolation) as e:
        for n in late:
            mon.check_deadline(True, n)
    assert e.value.reason is StopReason.OVERRUN
    assert e.value.cycle == late[4]  # the 5th overrun within 20 cycles
    assert "5 of the last 20 cycles" in str(e.value)


def test_limits_and_config_validation():
    with pytest.raises(DriverConfigError):
        SafetyLimits(max_force_n=-1.0)
    with pytest.raises(DriverConfigError):
        SafetyLimits(max_force_n=10.0, sensor_loss_fraction=1.5)
    with pytest.raises(DriverConfigError):
        DriveConfig(dx_mm=0.0)
    with pytest.raises(DriverConfigError, match="commanded"):
        DriveConfig(controller_overrides={"state_feedback": "measured"})
    with pytest.raises(DriverConfigError):
        DriveConfig(sensor_grace_s=0.02)


def test_drive_log_round_trip(tmp_path):
    for name in ("a.csv", "a.jsonl"):
        lg = DriveLog(tmp_path / name)
        lg.header({"schema": "surftrack-drive-log/1"})
        lg.row({"cycle": 1, "t_s": 0.01, "phase": "approach", "force_n": 1.5, "flags": 0})
        lg.row({"cycle": 2, "t_s": 0.02, "phase": "track", "force_n": math.nan, "flags": 5})
        lg.row({"cycle": 3, "phase": "track", "event": 'stop: "a", b', "flags": 1})
        # no summary: a crash leaves the rows readable
        header, rows, summary = read_drive_log(tmp_path / name)
        assert header["schema"] == "surftrack-drive-log/1" and summary is None
        assert [r["cycle"] for r in rows] == [1, 2, 3] and rows[0]["force_n"] == 1.5
        assert rows[1]["force_n"] is None and rows[1]["flags"] == 5
        assert rows[2]["event"] == 'stop: "a", b'  # quoted by csv, not mangled
        lg.summary({"reason": "completed"})
        lg.close()
        # the summary counts the rows (the pass log's end: surftrack_env.pass_log)
        assert read_drive_log(tmp_path / name)[2] == {"reason": "completed", "rows": 3}
    assert "q_cmd_6" in LOG_COLUMNS and "flags" in LOG_COLUMNS


def test_timing_report_percentiles():
    rep = TimingReport.from_samples(
        0.01, {"period": [10.0, 10.2, 9.8, 14.0], "busy": [0.5, 0.6, 0.7, 12.0]}, 1, 0
    )
    assert rep.stats["jitter"]["max"] == pytest.approx(4.0)
    assert rep.stats["busy"]["p50"] == pytest.approx(0.65)
    assert "missed deadlines" in rep.format()


def test_policy_gains_follow_the_env_conventions(tmp_path):
    pytest.importorskip("onnxruntime")
    from surftrack_env.observation import OBS_DIM
    from surftrack_env.tuners.onnx_policy import OnnxPolicy

    a = np.array([-0.6, 0.0, -0.5, -0.5])  # ε 0.12, K_p 0.8×, K_i 0.5×, K_d 0.5×
    policy = OnnxPolicy.load(write_dummy_policy(tmp_path, a, weight_scale=0.0))
    src = PolicyGains(policy)
    assert src.decision_interval == 25
    g0 = src.initial(0.0)  # before the first decision: ε = initial_eps 0, base PID gains
    assert g0.eps == 0.0 and g0.kp == pytest.approx(ControllerGains.paper_exp1().kp)
    g = src.decide(np.zeros(OBS_DIM, dtype=np.float32))
    assert g.eps == pytest.approx(0.12, abs=1e-4) and g.kp == pytest.approx(0.8 * 1.88, rel=1e-4)
    assert np.allclose(src.action, a, atol=1e-4)
    assert src.observation_version == 2 and src.describe()["observation_version"] == 2
    old = OnnxPolicy.load(write_dummy_policy(tmp_path / "v1", a, observation_version=1))
    assert PolicyGains(old).observation_version == 1  # the driver builds what it was trained on
    with pytest.raises(DriverConfigError):
        PolicyGains(object())


# =============================================================================================
# end to end through the virtual cell (real time, loopback)


def test_e2e_fixed_gains_tracks_like_the_simulator(profile, tmp_path):
    log_path = tmp_path / "drive.csv"
    with virtual_cell(profile) as cell:
        driver = make_driver(profile, cell, FixedGains(GAINS), log_path)
        res = run_driver(driver)
        n_points = check_commands(cell, driver.limits)
    assert res.completed, (res.reason, res.detail)
    assert res.stop_sent and n_points == res.cycles
    sim = sim_log(profile, GAINS)
    sim_f = sim["force_meas_n"][track_mask(sim, profile)]
    t = res.track
    assert t["n"] == pytest.approx(sim_f.size, abs=3)
    assert abs(t["mean_n"] - 15.0) < 0.3
    ratio = t["var_n2"] / float(np.var(sim_f))
    print(
        f"\nvirtual cell var {t['var_n2']:.5f} N², simulator {np.var(sim_f):.5f} N², ratio {ratio:.2f}"
    )
    print(res.timing.format())
    assert 1 / VAR_FACTOR_SHORT <= ratio <= VAR_FACTOR_SHORT
    rows = check_log(log_path, res)
    assert {r["phase"] for r in rows} == {"approach", "track", "retract", "done"}
    # one labelling convention: the drive log and the simulated cell's log of the same run label
    # the transition cycles alike, and agents.evaluation.metrics counts in the drive log what the driver did
    drive = drive_log_columns(rows)
    check_transition_labels(drive["phase"], drive["x_d_mm"], profile)
    check_transition_labels(sim["phase"], sim["x_d_mm"], profile)
    counted = track_mask(drive, profile)
    assert np.count_nonzero(counted) == t["n"]
    assert drive["force_n"][counted].mean() == pytest.approx(t["mean_n"], abs=1e-6)
    z = [r["tool_z_mm"] for r in rows if r["phase"] == "retract"]
    assert z[-1] - z[0] == pytest.approx(10.0 * 0.3, abs=0.3)  # straight up at 10 mm/s, 0.3 s
    # cycle timing is reported (benchmarks/driver_cycle.py measures it), not asserted here
    assert {"compute", "period"} <= set(res.timing.stats)


def test_e2e_gain_schedule_is_looked_up_at_x(profile, tmp_path):
    sched = make_schedule(profile)
    log_path = tmp_path / "drive.jsonl"
    with virtual_cell(profile) as cell:
        driver = make_driver(profile, cell, ScheduleGains(sched), log_path)
        res = run_driver(driver)
        check_commands(cell, driver.limits)
    assert res.completed, (res.reason, res.detail)
    assert abs(res.track["mean_n"] - 15.0) < 0.3
    rows = check_log(log_path, res)
    track = [r for r in rows if r["phase"] == "track"]
    # the first track cycle ran as the approach did (the feed starts after it): the guarded
    # approach's gains, as in the simulator (tests/test_env.py)
    assert track[0]["eps"] == 0.0 and track[0]["kp"] == rows[0]["kp"]
    for r in track[1 :: max(1, len(track) // 20)]:
        # the gains of a cycle were looked up at x_d(n-1) = x_d(n) - Δx
        g = sched.at(r["x_d_mm"] - 0.012)
        assert r["eps"] == pytest.approx(g.eps, rel=1e-6) and r["kp"] == pytest.approx(
            g.kp, rel=1e-6
        )
    assert track[-1]["eps"] > track[1]["eps"] + 0.05  # it changed along the path


def test_e2e_onnx_policy_decides_every_interval(profile, tmp_path):
    pytest.importorskip("onnxruntime")
    from surftrack_env.tuners.onnx_policy import OnnxPolicy

    a = np.array([-0.6, 0.0, 0.0, 0.0])  # ≈ the paper's gains with ε 0.12
    policy = OnnxPolicy.load(write_dummy_policy(tmp_path, a, weight_scale=0.02))
    seen: list[np.ndarray] = []

    class _Recording:  # the policy, keeping every observation the driver built
        tuning = policy.tuning
        tuner_env_kwargs = policy.tuner_env_kwargs

        def __call__(self, obs):
            seen.append(np.array(obs))
            return policy(obs)

    log_path = tmp_path / "drive.csv"
    profile3 = short_profile(3.0)
    with virtual_cell(profile3) as cell:
        driver = make_driver(
            profile3, cell, PolicyGains(_Recording()), log_path, episode=EpisodeRules(settle_s=0.2)
        )
        res = run_driver(driver)
        check_commands(cell, driver.limits)
    assert res.completed, (res.reason, res.detail)
    rows = check_log(log_path, res)
    decisions = [r["cycle"] for r in rows if r["flags"] & CycleFlag.DECISION]
    n_track = sum(r["phase"] == "track" for r in rows)
    assert len(decisions) == 1 + n_track // 25
    assert all(b - a == 25 for a, b in itertools.pairwise(decisions))
    # the first decision is on the first track cycle (the feed starts after it, as in the env):
    # that cycle ran with the initial gains (ε = 0), every later one with the policy's
    tuned = tuned_track_mask(drive_log_columns(rows)["phase"])
    first = next(r for r in rows if r["phase"] == "track")
    assert first["cycle"] == decisions[0] and first["eps"] == 0.0 and not tuned[first["cycle"] - 1]
    eps = {round(r["eps"], 3) for r, t in zip(rows, tuned, strict=True) if t}
    assert all(0.08 < e < 0.16 for e in eps)  # the policy's ε, within the declared limits
    assert abs(res.track["mean_n"] - 15.0) < 0.5
    # observation version 2: obs[5] is the distance since touchdown over 10 mm (≤ 0.3 on this
    # 3 mm track; version 1's path progress would reach 1), growing with the path
    place = np.array([o[5] for o in seen])
    assert len(seen) == len(decisions) and 0.15 < place[-1] <= 0.31
    assert np.all(np.diff(place) > 0)


# =============================================================================================
# faults through the virtual cell: the driver stops safely each time


def _fault_run(profile, tmp_path, inject, *, limits=None, **config):
    log_path = tmp_path / "drive.csv"
    with virtual_cell(profile) as cell:
        limits = limits or workspace_limits(profile)
        driver = make_driver(
            profile,
            cell,
            FixedGains(GAINS),
            log_path,
            limits=limits,
            **{"episode": EpisodeRules(settle_s=0.1), **config},
        )
        res = run_driver(driver, lambda: inject(cell, driver))
        n = check_commands(cell, limits)
        received = list(cell.robot_server.points_received)
    rows = check_log(log_path, res)
    return res, rows, received, n


def _stop_was_sent(received) -> bool:
    return bool(received) and received[-1].sequence == -4


def test_fault_sensor_packet_loss_stops(profile, tmp_path):
    def inject(cell, driver):
        cell.sensor_server.faults = SensorFaults(drop_every=2)

    res, _, received, _ = _fault_run(profile, tmp_path, inject)
    assert res.reason is StopReason.SENSOR_LOSS, res.detail
    assert res.stop_sent and _stop_was_sent(received)
    assert res.sensor["lost"] > 10


def test_fault_garbage_and_out_of_order_packets_are_survived(profile, tmp_path):
    def inject(cell, driver):
        cell.sensor_server.faults = SensorFaults(garbage_every=2, swap_every=10, duplicate_every=3)
        threading.Timer(1.0, driver.request_stop).start()

    res, rows, received, _ = _fault_run(profile, tmp_path, inject)
    assert res.reason is StopReason.INTERRUPTED, res.detail  # ran on until asked to stop
    assert res.sensor["malformed"] > 20 and res.sensor["stale"] > 20
    assert res.stop_sent and _stop_was_sent(received)
    track = [r["force_n"] for r in rows if r["phase"] == "track"]
    assert np.all(np.abs(np.array(track[-50:]) - 15.0) < 1.0)  # still tracking
    assert rows[-1]["phase"] in ("retract", "done") or "retract" in {r["phase"] for r in rows}


def test_fault_stalled_sensor_stops(profile, tmp_path):
    def inject(cell, driver):
        cell.sensor_server.faults = SensorFaults(stalled=True)

    res, rows, received, _ = _fault_run(profile, tmp_path, inject)
    assert res.reason is StopReason.SENSOR_STALE, res.detail
    assert res.stop_sent and _stop_was_sent(received)
    assert sum(1 for r in rows[-6:] if r["flags"] & CycleFlag.SENSOR_STALE) >= 4


def test_fault_sensor_status_stops(profile, tmp_path):
    def inject(cell, driver):
        cell.sensor_server.faults = SensorFaults(status_word=0x8001_0000)

    res, _, received, _ = _fault_run(profile, tmp_path, inject)
    assert res.reason is StopReason.SENSOR_STATUS and res.stop_sent and _stop_was_sent(received)


def test_fault_failure_reply_stops(profile, tmp_path):
    def inject(cell, driver):
        cell.robot_server.faults = RobotFaults(failure_every=7)

    res, rows, received, _ = _fault_run(profile, tmp_path, inject)
    assert res.reason is StopReason.ROBOT_FAILURE, res.detail
    assert res.stop_sent and _stop_was_sent(received)  # the link was still up: −4 sent
    assert rows[-1]["flags"] & CycleFlag.NOT_SENT or rows[-1]["event"] == "robot_failure"


def test_fault_dropped_robot_socket_stops(profile, tmp_path):
    def inject(cell, driver):
        cell.robot_server.drop_connections()

    res, rows, received, _ = _fault_run(profile, tmp_path, inject)
    assert res.reason in (StopReason.ROBOT_LOST, StopReason.ROBOT_TIMEOUT), res.detail
    assert not res.stop_sent and not _stop_was_sent(received)  # no link left to send it on
    assert rows[-1]["flags"] & CycleFlag.STOP


def test_fault_stalled_robot_state_stops(profile, tmp_path):
    def inject(cell, driver):
        cell.robot_server.faults = RobotFaults(state_stalled=True)

    res, _, received, _ = _fault_run(profile, tmp_path, inject)
    assert res.reason in (StopReason.ROBOT_STATE_STALE, StopReason.ROBOT_TIMEOUT), res.detail
    assert res.stop_sent and _stop_was_sent(received)


def test_fault_late_replies_within_the_budget_are_absorbed(profile, tmp_path):
    """Every 20th reply 30 ms late (a loaded PC or a slow link): the run goes on, the late cycles
    drop their missed ticks instead of bursting, and no point is sent meanwhile (the next cycle
    waits for the late reply before it sends: one point in flight at most)."""

    def inject(cell, driver):
        cell.robot_server.faults = RobotFaults(reply_delay_s=0.03, delay_every=20)
        threading.Timer(1.5, driver.request_stop).start()

    res, rows, received, _ = _fault_run(profile, tmp_path, inject)
    assert res.reason is StopReason.INTERRUPTED, res.detail  # ran on until asked to stop
    assert res.stop_sent and _stop_was_sent(received)
    # the reply is collected by the next cycle, ~10 ms after the send: ≥ 15 ms of the 30 ms left
    late = [r for r in rows if r["send_ms"] is not None and r["send_ms"] >= 15.0]
    assert len(late) >= 3
    # ≥ 1 tick dropped per late reply, but for one in the last cycle: the run ends there, before
    # a next tick exists to drop (cycle 281 of a run of 281, every 20th late from cycle 121)
    before_last = [r for r in late if r["cycle"] != rows[-1]["cycle"]]
    assert res.timing.skipped_ticks >= len(before_last)
    track = [r["force_n"] for r in rows if r["phase"] == "track"]
    assert np.all(np.abs(np.array(track[-50:]) - 15.0) < 1.0)  # still tracking


def test_fault_reply_later_than_the_budget_stops(profile, tmp_path):
    """A reply later than the budget: the link is closed (the controller stops the arm on a lost
    socket), the loop stops on that point, and nothing is sent after it."""

    def inject(cell, driver):
        cell.robot_server.faults = RobotFaults(reply_delay_s=2.0)

    res, rows, received, _ = _fault_run(profile, tmp_path, inject, reply_timeout_s=None)
    assert res.reason is StopReason.ROBOT_TIMEOUT, res.detail
    assert not res.stop_sent and not _stop_was_sent(received)  # the link is closed
    last = rows[-1]
    assert last["flags"] & CycleFlag.STOP and last["event"] == "robot_timeout"
    # the 50 ms budget counts from that point's send, in the cycle before the stop (after its
    # wake-up): the stop came at least 50 ms after that wake-up, and long before the 2 s delay
    since_send_ms = (last["t_s"] - rows[-2]["t_s"]) * 1e3 + last["busy_ms"]
    assert 50.0 <= since_send_ms < 2000.0
    assert received[-1].sequence >= 0  # the late point was the last thing sent


def test_force_limit_retracts_then_stops(profile, tmp_path):
    """A limit just above F_d: an approach at the full K_p (not the guarded one, whose touchdown
    does not overshoot) trips it; the tool goes straight up."""
    limits = workspace_limits(profile, max_force_n=17.0)
    fast = EpisodeRules(settle_s=0.1, approach_kp_scale=1.0)
    res, rows, received, _ = _fault_run(
        profile, tmp_path, lambda c, d: None, limits=limits, episode=fast
    )
    assert res.reason is StopReason.FORCE_LIMIT, res.detail
    assert res.stop_sent and _stop_was_sent(received)
    trip = next(i for i, r in enumerate(rows) if r["flags"] & CycleFlag.FORCE_LIMIT)
    after = rows[trip:]
    assert {r["phase"] for r in after} <= {"retract", "approach", "track", "done"}
    z = [r["tool_z_mm"] for r in after if r["phase"] == "retract"]
    assert len(z) >= 25 and np.all(np.diff(z) > 0)  # up every cycle
    assert abs(rows[-1]["fz_n"]) < 1.0  # the tool came free


# =============================================================================================
# dry run and the CLI


def test_dry_run_sends_no_motion_command(profile, tmp_path):
    log_path = tmp_path / "dry.csv"
    with virtual_cell(profile) as cell:
        driver = make_driver(
            profile, cell, FixedGains(GAINS), log_path, dry_run=True, max_duration_s=1.0
        )
        res = run_driver(driver)
        assert len(cell.robot_server.points_received) == 0
        assert cell.robot_server.counters["requests"] == 0
    assert res.completed and res.dry_run and not res.stop_sent
    rows = check_log(log_path, res)
    assert len(rows) >= 80
    assert all(r["flags"] & CycleFlag.DRY_RUN and r["flags"] & CycleFlag.NOT_SENT for r in rows)
    # the logged command is the one the controller would send from the (static) pose: one
    # approach step down, the same every cycle
    z = [r["tool_z_mm"] for r in rows if r["tool_z_mm"] is not None]
    assert len(z) == len(rows) - 1  # every cycle but the last (which ends the run)
    assert max(z) - min(z) < 0.05


# =============================================================================================
# limits taken from the hardware, the default log


def test_the_set_point_and_the_force_stop_are_limited_by_the_sensors_rated_range():
    from surftrack_env.reward import RewardConfig
    from surftrack_env.sensor import SensorConfig
    from surftrack_env.setpoint import FORCE_D_N, FORCE_STOP_FACTOR, FORCE_STOP_N

    rated = SensorConfig().range_force_n
    assert rated == 200.0 and RewardConfig().force_limit_factor == FORCE_STOP_FACTOR == 2.5
    assert (FORCE_D_N.lo, FORCE_D_N.hi) == (0.5, rated / FORCE_STOP_FACTOR)  # derived: 80 N
    assert FORCE_STOP_N.hi == rated
    assert DriveConfig.LIMITS["force_d_n"] is FORCE_D_N
    assert DriveConfig(force_d_n=80.0).force_d_n == 80.0
    for bad in (80.5, 0.4, -3.0, 500.0):
        with pytest.raises(DriverConfigError, match=r"force_d_n must be in \[0.5, 80\]"):
            DriveConfig(force_d_n=bad)
    assert SafetyLimits(max_force_n=200.0).max_force_n == 200.0
    with pytest.raises(DriverConfigError, match=r"max_force_n must be in \(0, 200\]"):
        SafetyLimits(max_force_n=1250.0)


def _drive_args(*extra: str):
    from surftrack_env.driver import cli

    return cli._parser().parse_args(["--profile", "exp1", "--host", "127.0.0.1", *extra])


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--force-d-n", "500"], "--force-d-n must be in [0.5, 80], got 500.0"),
        (["--force-d-n", "-3"], "--force-d-n must be in [0.5, 80], got -3.0"),
        (["--force-d", "500"], "--force-d must be in [0.5, 80], got 500.0"),  # the old spelling
        (["--max-force", "250"], "--max-force must be in (0, 200], got 250.0"),
    ],
)
def test_cli_refuses_a_set_point_or_force_stop_outside_the_sensors_range(argv, message, capsys):
    from surftrack_env.driver import cli

    with pytest.raises(SystemExit) as exc:
        cli.main(["--profile", "exp1", "--host", "127.0.0.1", "--dry-run", *argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "±200 N (HEX-70, Fz)" in err and "DriveConfig" not in err


def test_cli_refuses_a_tuner_made_for_a_set_point_outside_the_sensors_range(tmp_path, capsys):
    import json

    from surftrack_env.driver import cli

    doc = json.loads((REPO / "assets/references/schedule_exp1.json").read_text())
    doc["controller"]["force_d_n"] = 90.0
    del doc["table_csv"]
    path = tmp_path / "schedule_90n.json"
    path.write_text(json.dumps(doc))
    assert (
        cli.main(["--profile", "exp1", "--host", "127.0.0.1", "--dry-run", "--schedule", str(path)])
        == 2
    )
    err = capsys.readouterr().err
    assert "F_d of schedule:" in err and "must be in [0.5, 80], got 90.0" in err and "±200 N" in err


def test_cli_arms_the_force_stop_at_the_factor_of_the_set_point():
    from surftrack_env.driver import cli

    driver = cli.build_driver(_drive_args("--force-d-n", "80", "--dry-run", "--log", "x.csv"))
    assert (driver.config.force_d_n, driver.limits.max_force_n) == (80.0, 200.0)


def test_the_default_log_goes_under_runs_drive(tmp_path, monkeypatch):
    from surftrack_env.driver import cli
    from surftrack_env.profiles import get_profile

    monkeypatch.chdir(tmp_path)
    when = datetime(2026, 12, 24, 2, 15, 0, tzinfo=timezone.utc)
    assert cli.default_log(get_profile("exp1"), when) == Path(
        "runs/drive/exp1_20261224T021500Z.csv"
    )
    assert cli.default_log(get_profile("heldout:3"), when).parent == Path("runs/drive")
    driver = cli.build_driver(_drive_args("--dry-run"))
    path = driver.log_path
    assert path.parent == Path("runs") / "drive" and not path.is_absolute()
    assert re.fullmatch(r"exp1_\d{8}T\d{6}Z\.csv", path.name)
    DriveLog(path).close()  # the run opens it so: the folder is created
    assert (tmp_path / path).is_file() and [p.name for p in tmp_path.iterdir()] == ["runs"]
    assert "runs/drive/<profile>_<UTC time>.csv" in " ".join(cli._parser().format_help().split())


def test_cli_reports_a_missing_onnx_file_as_such(tmp_path, capsys):
    from surftrack_env.driver import cli

    missing = tmp_path / "policy.onnx"
    (tmp_path / "policy.json").write_text("{}")  # a sidecar without its graph
    assert (
        cli.main(["--profile", "exp1", "--host", "127.0.0.1", "--dry-run", "--onnx", str(missing)])
        == 2
    )
    err = capsys.readouterr().err
    assert f"{missing} does not exist: no ONNX policy file" in err and "sidecar)" not in err


def test_cli_refuses_without_an_address():
    out = subprocess.run(
        [sys.executable, "-m", "surftrack_env.driver.cli", "--profile", "exp1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2
    assert "--host" in out.stderr and "--dry-run" in out.stderr


def test_cli_refuses_motion_without_confirmation(profile, tmp_path):
    csv = tmp_path / "short.csv"
    profile.to_csv(csv)
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "surftrack_env.driver.cli",
            "--profile",
            str(csv),
            "--host",
            "127.0.0.1",
            "--log",
            str(tmp_path / "x.csv"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        stdin=subprocess.DEVNULL,
    )
    assert out.returncode == 2 and "--yes" in out.stderr


@pytest.mark.parametrize("source", ["fixed", "schedule", "onnx"])
def test_cli_dry_run_against_the_virtual_cell(profile, tmp_path, source):
    csv = tmp_path / "short.csv"
    profile.to_csv(csv)
    extra: list[str] = []
    if source == "schedule":
        sched_path, _ = make_schedule(profile).save(tmp_path / "sched.json")
        extra = ["--schedule", str(sched_path)]
    elif source == "onnx":
        pytest.importorskip("onnxruntime")
        extra = ["--onnx", str(write_dummy_policy(tmp_path, np.array([-0.6, 0.0, 0.0, 0.0])))]
    log_path = tmp_path / "cli.jsonl"
    with virtual_cell(profile) as cell:
        p = cell.ports
        out = subprocess.run(
            [
                sys.executable,
                "-m",
                "surftrack_env.driver.cli",
                "--profile",
                str(csv),
                "--host",
                p.host,
                "--sensor-port",
                str(p.sensor),
                "--motion-port",
                str(p.motion),
                "--state-port",
                str(p.state),
                "--dry-run",
                "--max-duration",
                "1.0",
                "--log",
                str(log_path),
                "--reply-timeout",
                "0.05",
                *extra,
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert cell.robot_server.counters["requests"] == 0
    assert out.returncode == 0, out.stderr
    assert "DRY RUN" in out.stdout and "cycle timing" in out.stdout and "p99" in out.stdout
    header, rows, summary = read_drive_log(log_path)
    # 100 ticks in 1 s; a slow host skips late ticks (the loop drops them), so only ask that the
    # dry run ran to its time limit and logged cycles all along, not that it held every tick
    assert summary["reason"] == "completed" and len(rows) >= 10
    assert float(rows[-1]["t_s"]) >= 0.9
    assert header["gains"]["name"].startswith(source)


def test_cli_refuses_a_schedule_for_another_force(profile, tmp_path):
    csv = tmp_path / "short.csv"
    profile.to_csv(csv)
    sched_path, _ = make_schedule(profile).save(tmp_path / "sched.json")
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "surftrack_env.driver.cli",
            "--profile",
            str(csv),
            "--host",
            "127.0.0.1",
            "--schedule",
            str(sched_path),
            "--force-d-n",
            "6",
            "--dry-run",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2 and "F_d = 15" in out.stderr


# =============================================================================================
# the exp1 comparison (about 100 s of real time)


@pytest.mark.slow
def test_e2e_exp1_variance_within_20_percent_of_the_simulator(tmp_path):
    from surftrack_env.profiles import get_profile

    exp1 = get_profile("exp1")
    with virtual_cell(exp1, lifetime_s=300.0) as cell:
        driver = make_driver(
            exp1, cell, FixedGains(GAINS), tmp_path / "exp1.csv", max_duration_s=200.0
        )
        res = run_driver(driver, timeout_s=250.0)
        check_commands(cell, driver.limits)
    assert res.completed, res.detail
    sim = sim_track_stats(exp1, GAINS)
    ratio = res.track["var_n2"] / sim["var_n2"]
    print(
        f"\nexp1: virtual cell var {res.track['var_n2']:.4f}, simulator {sim['var_n2']:.4f}, ratio {ratio:.3f}"
    )
    assert abs(res.track["mean_n"] - 15.0) < 0.3
    assert 1 / 1.2 <= ratio <= 1.2


def test_the_approach_timeout_covers_the_largest_start_gap_at_the_guarded_approach_speed():
    """The guarded approach moves at K_p·s·F_d in free space; a start the pose check accepts
    (≤ max_start_gap_mm above the part) must not time out on the way down, on either paper's
    settings, and the run's limit makes room for it."""
    from surftrack_env.episode_runner import approach_gains
    from surftrack_env.experiments import EXPERIMENTS
    from surftrack_env.profiles import get_profile

    prof = get_profile("exp2")
    for name in ("exp1", "exp2"):
        exp = EXPERIMENTS[name]
        cfg = DriveConfig(force_d_n=exp.force_d_n)
        base = exp.gains
        v_mm_s = approach_gains(cfg.episode, base).kp * cfg.force_d_n
        t = cfg.episode_config(prof, base.kp).approach_timeout_s
        assert t * v_mm_s >= cfg.max_start_gap_mm
        assert t >= cfg.episode.approach_timeout_s
        assert cfg.run_limit_s(prof, base.kp) - cfg.run_limit_s(prof) == pytest.approx(
            t - cfg.episode.approach_timeout_s
        )
    # without the base gains the rules' timeout stands
    assert (
        DriveConfig().episode_config(prof).approach_timeout_s == EpisodeRules().approach_timeout_s
    )
