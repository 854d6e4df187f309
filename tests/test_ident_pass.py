"""The guarded identification pass (issue 33 item 2): the program (pure), the controller's relay,
the simulated pass (servo plant) and ``surftrack-drive --identify`` through the virtual cell.

Measured on the 2-core test box (``simulate_identification_pass()`` on the servo plant, the
nominal exp1 cell, 2478 cycles ≈ 24.8 s of robot time): ≈ 0.15 s a pass once the cell is built
(≈ 0.07 s with ``file_precision=False``), ≈ 0.5 s for the first call of a configuration.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from _driver_fixtures import (
    check_commands,
    check_log,
    make_driver,
    run_driver,
    short_profile,
    virtual_cell,
    workspace_limits,
)

from surftrack_env.cells import PLAUSIBLE
from surftrack_env.controller import ControllerConfig, ControllerError, ControllerGains
from surftrack_env.controller import PriorVelocityController as Controller
from surftrack_env.driver.errors import DriverConfigError
from surftrack_env.driver.gains import FixedGains
from surftrack_env.driver.loop import DriveConfig
from surftrack_env.driver.safety import StopReason
from surftrack_env.episode import EpisodeRules, Phase
from surftrack_env.experiments import experiment
from surftrack_env.ident_pass import (
    MAX_PASS_S,
    SEGMENTS,
    IdentPassConfig,
    IdentPassError,
    IdentProgram,
    Segment,
    default_track_gains,
)
from surftrack_env.kinematics import TX90Kinematics
from surftrack_env.pass_log import read_pass_log
from surftrack_env.profiles import Profile
from surftrack_env.setpoint import force_stop_n
from surftrack_env.sim.ident import simulate_identification_pass

FD = 15.0
#: a short pass for the real-time driver tests (≈ 5.6 s of program)
SHORT = IdentPassConfig(
    settle_s=0.5,
    step_hold_s=0.8,
    step_back_s=0.4,
    relay_n_levels=3,
    relay_level_s=0.6,
    recover_s=0.3,
    track_s=1.0,
)


# ============================================================================ the program (pure)


def _run_program(cfg: IdentPassConfig, force=lambda t, cmd: cmd.force_d_n, dt: float = 0.01):
    """The program on a fake cell whose force is ``force(t, command)``; the per-cycle commands."""
    prog = IdentProgram(cfg, FD)
    t = 1.0
    prog.begin(t)
    cmds = []
    while not prog.done and len(cmds) < 100_000:
        cmd = prog.command()
        cmds.append(cmd)
        t += dt
        prog.update(t, force(t, cmd))
    return prog, cmds


def test_the_program_runs_its_segments_in_order_for_their_durations():
    cfg = IdentPassConfig()
    prog, cmds = _run_program(cfg)
    segs = [c.segment for c in cmds]
    order = [s for i, s in enumerate(segs) if i == 0 or s is not segs[i - 1]]
    assert order == [s for s, _ in cfg.plan()]
    for seg, dur in cfg.plan():
        assert segs.count(seg) == round(dur / 0.01), seg
    by = {c.segment: c for c in cmds}
    assert by[Segment.STEP_UP].force_d_n == pytest.approx(FD * 1.2)
    assert by[Segment.STEP_DOWN].force_d_n == pytest.approx(FD * 0.8)
    assert {c.force_d_n for c in cmds if c.segment is not Segment.STEP_UP} - {FD, FD * 0.8} == set()
    # the feed only in the tracking stretch, the tracking gains only there
    assert all(c.feed_on == (c.segment is Segment.TRACK) for c in cmds)
    assert all((c.closed_loop == "track") == (c.segment is Segment.TRACK) for c in cmds)
    # the relay's amplitude ramps through its levels, each for its time, the relay only there
    relay = [c.relay_mm_s for c in cmds if c.segment is Segment.RELAY]
    levels = [u for i, u in enumerate(relay) if i == 0 or u != relay[i - 1]]
    assert levels == pytest.approx(list(cfg.relay_amplitudes_mm_s))
    assert levels == pytest.approx([0.25, 0.5, 1.0, 2.0, 4.0])
    assert all(c.relay_mm_s == 0.0 for c in cmds if c.segment is not Segment.RELAY)
    assert prog.relay_stopped_level is None and prog.segment is Segment.NONE
    assert len(cmds) * 0.01 == pytest.approx(cfg.program_s)


def test_the_relay_ends_when_the_force_leaves_its_band_or_the_next_level_would():
    cfg = IdentPassConfig()
    band = cfg.relay_band_fraction * FD

    def big_swing(t, cmd):  # the relay's force error grows with u: 4 N per mm/s
        return FD + (4.0 * cmd.relay_mm_s * math.sin(40.0 * t) if cmd.relay_mm_s else 0.0)

    prog, cmds = _run_program(cfg, big_swing)
    relay = [c for c in cmds if c.segment is Segment.RELAY]
    # A(u) = 4u: 1, 2, 4 N at the first three levels; the 4th (8 N) would leave the 6 N band:
    # predicted from the 3rd (h + (4 − h)·2 = 7.5 N > 6 N), the relay ends after it
    assert max(c.relay_mm_s for c in relay) == pytest.approx(1.0)
    assert prog.relay_stop == "predicted" and prog.relay_stopped_level == 2
    assert prog.peak_error_n < band
    assert [c.segment for c in cmds][-1] is Segment.TRACK  # the pass goes on: recover, track

    def jump(t, cmd):  # a force far out of the band at once
        return FD + 2.0 * band if cmd.segment is Segment.RELAY else cmd.force_d_n

    prog, cmds = _run_program(cfg, jump)
    assert sum(c.segment is Segment.RELAY for c in cmds) == 1
    assert prog.relay_stop == "band" and prog.relay_stopped_level == 0


def test_the_pass_is_refused_over_sixty_seconds():
    assert IdentPassConfig().bound_s(3.0, 5.0, 0.3) < MAX_PASS_S
    with pytest.raises(IdentPassError, match="program alone"):
        IdentPassConfig(track_s=30.0, relay_level_s=10.0)
    with pytest.raises(IdentPassError, match="more than 60 s"):
        IdentPassConfig().check_bound(EpisodeRules(approach_timeout_s=40.0))
    with pytest.raises(IdentPassError, match="step_fraction"):
        IdentPassConfig(step_fraction=0.8)
    with pytest.raises(IdentPassError, match="20 mm/s"):
        IdentPassConfig(relay_u0_mm_s=5.0, relay_growth=4.0, relay_n_levels=3)
    # the driver: a start gap whose approach timeout takes the pass past 60 s
    drive = DriveConfig(identify=IdentPassConfig(), force_d_n=6.0, max_start_gap_mm=20.0)
    with pytest.raises(DriverConfigError, match="more than 60 s"):
        drive.identification_bound_s(experiment("exp2").gains.kp)
    assert DriveConfig(identify=IdentPassConfig()).identification_bound_s(1.88) <= MAX_PASS_S


def test_the_default_tracking_gains_keep_a_margin_on_the_stiffest_plausible_cell():
    from surftrack_env.guard import NOMINAL_LOOP_GAIN, loop_gain_bound

    for settings in ("exp1", "exp2"):
        g, paper = default_track_gains(settings), experiment(settings).gains
        scale = g.kp / paper.kp
        assert 0.1 < scale < 1.0
        corner = PLAUSIBLE.stiffest()
        loop = scale * NOMINAL_LOOP_GAIN * corner.stiffness_scale
        assert loop * 1.49 < loop_gain_bound(corner.cmd_latency_cycles)
        assert g.eps == experiment(settings).eps_paper


# ==================================================================== the controller's relay


@pytest.fixture(scope="module")
def kin() -> TX90Kinematics:
    return TX90Kinematics()


def _flat() -> Profile:
    x = np.arange(-100.0, 300.5, 0.5)
    return Profile("line", x, 0.0 * x, -100.0, 300.0, (), ())


@pytest.fixture(scope="module")
def q0(kin) -> np.ndarray:
    r_down = np.diag([1.0, -1.0, -1.0])
    q = kin.inverse_kinematics(
        np.array([0.60, 0.05, 0.30]), r_down, np.array([0.0, 0.4, 1.8, 0.0, 1.0, math.pi])
    )
    q.setflags(write=False)
    return q


def _controller(kin, gains):
    cfg = ControllerConfig(p_B_workpiece_m=np.array([0.55, 0.05, 0.293]), force_d_n=FD)
    return Controller(kin, _flat(), gains, cfg)


def test_the_relay_switches_on_the_force_error_with_hysteresis(kin, q0):
    gains = ControllerGains(eps=0.0, kp=0.5, ki=0.01, kd=0.001)
    ctrl = _controller(kin, gains)
    ctrl.reset(q0)
    assert ctrl.relay is None and ctrl.relay_sign == 0
    ctrl.set_relay(2.0, 0.5)
    assert ctrl.relay == (2.0, 0.5)
    # F_n → ΔF = F_d − F_n: inside ±h the relay holds, beyond it switches
    # (the first relay cycle takes the sign of ΔF: +0.2 N → push in)
    seq = [(14.8, 2.0), (14.6, 2.0), (15.3, 2.0), (15.6, -2.0), (14.7, -2.0), (14.4, 2.0)]
    for f_n, v in seq:
        res = ctrl.step(ctrl.q_cmd_rad, np.array([0.0, 0.0, -f_n]))
        assert res.v_pid == v, (f_n, res.v_pid)
    assert ctrl.relay_sign == 1
    ctrl.set_relay(4.0, 0.5)  # a new level keeps the switching state (the ramp)
    assert ctrl.step(ctrl.q_cmd_rad, np.array([0.0, 0.0, -15.3])).v_pid == 4.0
    for bad in ((0.0, 0.5), (-1.0, 0.5), (60.0, 0.5), (1.0, -0.1), (1.0, math.nan)):
        with pytest.raises(ControllerError, match="relay"):
            ctrl.set_relay(*bad)
    ctrl.relay_off()
    assert ctrl.relay is None and ctrl.relay_sign == 0


def test_the_relay_off_is_eq13_to_the_bit(kin, q0):
    """A controller whose relay was switched on and off again steps as one that never had it."""
    gains = ControllerGains(eps=0.1, kp=1.88, ki=0.06, kd=0.0022)
    a, b = _controller(kin, gains), _controller(kin, gains)
    a.reset(q0)
    b.reset(q0)
    a.set_relay(3.0, 0.2)
    a.relay_off()
    rng = np.random.default_rng(0)
    for _ in range(50):
        f = np.array([0.1, 0.0, -15.0]) + rng.normal(0.0, 0.5, 3)
        ra, rb = a.step(a.q_cmd_rad, f), b.step(b.q_cmd_rad, f)
        assert np.array_equal(ra.q_cmd_rad, rb.q_cmd_rad) and ra.v_pid == rb.v_pid
    # reset starts on eq. (13) again
    a.set_relay(3.0, 0.2)
    a.reset(q0)
    assert a.relay is None


# ======================================================================== the simulated pass


@pytest.mark.parametrize("which", ["nominal", "stiffest"])
def test_the_simulated_pass_finishes_without_a_stop_within_sixty_seconds(which):
    cell = None if which == "nominal" else PLAUSIBLE.stiffest().options("exp1")
    lg = simulate_identification_pass(cell)
    s = lg.summary
    assert s["reason"] == "completed" and s["done"] and s["program_done"], s
    c = lg.columns
    assert c["t_s"][-1] <= MAX_PASS_S
    assert s["peak_force_n"] < force_stop_n(FD)
    assert np.nanmax(c["force_n"]) < 2.5 * FD
    # every segment in order, labelled TRACK; the approach and the retract are NONE
    seg = lg.segment
    order = [int(v) for i, v in enumerate(seg) if i == 0 or v != seg[i - 1]]
    assert order == [0, *range(1, len(SEGMENTS)), 0]
    # (the program's last cycle is the first RETRACT one: labelled after its update)
    prog_phase = c["phase"][seg > 0]
    assert np.all(prog_phase[:-1] == Phase.TRACK) and prog_phase[-1] == Phase.RETRACT
    assert c["phase"][-1] == Phase.DONE
    # the set-point per cycle is the program's; the feed only in the tracking stretch
    assert np.allclose(c["force_d_n"][seg == Segment.STEP_UP], 1.2 * FD)
    assert np.allclose(c["force_d_n"][seg == Segment.STEP_DOWN], 0.8 * FD)
    x = c["x_d_mm"]
    still = (seg > 0) & (seg < Segment.TRACK)
    assert np.ptp(x[still]) == 0.0 and np.ptp(x[seg == Segment.TRACK]) > 5.0
    relay = c["relay_mm_s"]
    assert np.all(relay[seg != Segment.RELAY] == 0.0)
    assert set(np.unique(np.abs(relay[seg == Segment.RELAY]))) <= {0.25, 0.5, 1.0, 2.0, 4.0}
    assert lg.identification is not None and lg.identification["relay_n_levels"] == 5


def test_the_in_memory_pass_log_is_the_file_read_back(tmp_path):
    path = tmp_path / "pass.csv"
    mem = simulate_identification_pass(seed=3, path=path)
    disk = read_pass_log(path)
    assert mem.names == disk.names and mem.header == disk.header
    assert mem.summary == disk.summary and mem.path is None
    for k in disk.names:
        a, b = mem.columns[k], disk.columns[k]
        assert a.dtype == b.dtype, k
        assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), k


def _relay_levels(lg) -> dict[float, tuple[float, float]]:
    """Per relay level u [mm/s]: (the limit cycle's mean period [s], the force's peak-to-peak
    after its first switch [N])."""
    c, seg = lg.columns, lg.segment
    r, f, t = c["relay_mm_s"], c["force_n"], c["t_s"]
    out = {}
    for u in np.unique(np.abs(r[seg == Segment.RELAY])):
        idx = np.flatnonzero((seg == Segment.RELAY) & (np.abs(r) == u))
        switches = idx[1:][np.diff(np.sign(r[idx])) != 0]
        if len(switches) < 3:
            continue
        period = 2.0 * float(np.mean(np.diff(t[switches])))
        out[float(u)] = (period, float(np.ptp(f[switches[0] : idx[-1] + 1])))
    return out


def test_the_relay_shows_the_loop_delay_and_the_stiffness():
    """The physics the identification needs: the limit cycle's period grows with the command
    latency (its half-period is 2 D + 2 h/(k u)), the force's swing with the series stiffness
    (± (h + k u D))."""
    k1 = experiment("exp1").series_stiffness_n_mm
    fast = _relay_levels(simulate_identification_pass({"cmd_latency_cycles": 1}))
    slow = _relay_levels(simulate_identification_pass({"cmd_latency_cycles": 3}))
    for u in (1.0, 2.0):
        assert slow[u][0] > 1.1 * fast[u][0], (u, slow[u], fast[u])
    soft = _relay_levels(simulate_identification_pass({"stiffness_n_mm": 0.5 * k1}))
    stiff = _relay_levels(simulate_identification_pass({"stiffness_n_mm": 2.0 * k1}))
    for u in (1.0, 2.0):
        assert stiff[u][1] > 1.3 * soft[u][1], (u, stiff[u], soft[u])
    # the swing grows with the amplitude on any cell (the ramp's premise)
    assert fast[2.0][1] > fast[0.5][1]


def test_the_simulated_force_limit_retracts():
    """A relay whose swing passes a force limit set just above the step's 1.2 F_d (the band
    widened past it): the force limit ends the pass with the retract."""
    wild = IdentPassConfig(
        relay_u0_mm_s=4.0, relay_growth=2.0, relay_n_levels=2, relay_band_fraction=1.5
    )
    lg = simulate_identification_pass(config=wild, max_force_n=1.3 * FD)
    s = lg.summary
    assert s["reason"] == "force_limit" and not s["program_done"], s
    seg, phase = lg.segment, lg.columns["phase"]
    assert seg[-1] == Segment.NONE and phase[-1] == Phase.DONE
    last_relay = np.flatnonzero(seg == Segment.RELAY)[-1]
    assert np.all(phase[last_relay + 1 :] >= Phase.RETRACT)


def test_the_simulated_pass_refuses_bad_input():
    from surftrack_env.sim.world import SimConfigError

    with pytest.raises(SimConfigError, match="plant"):
        simulate_identification_pass(plant="nope")
    with pytest.raises(SimConfigError):
        simulate_identification_pass({"no_such_option": 1.0})
    with pytest.raises(SimConfigError, match="experiment"):
        simulate_identification_pass(settings="exp9")
    with pytest.raises(SimConfigError, match="not both"):
        simulate_identification_pass({"stiffness_scale": 1.0, "stiffness_n_mm": 19.0})
    # the table's ratio is the settings' N/mm
    by_scale = simulate_identification_pass({"stiffness_scale": 2.0}, file_precision=False)
    by_n_mm = simulate_identification_pass({"stiffness_n_mm": 38.0}, file_precision=False)
    assert np.array_equal(by_scale.columns["force_n"], by_n_mm.columns["force_n"])


# ======================================================== the driver through the virtual cell


def _gains() -> FixedGains:
    return FixedGains(default_track_gains("exp1"), base=experiment("exp1").gains)


def test_drive_identify_through_the_virtual_cell(tmp_path):
    profile = short_profile(6.0)
    log_path = tmp_path / "identify.csv"
    limits = workspace_limits(profile, max_force_n=2.5 * FD)
    with virtual_cell(profile) as cell:
        driver = make_driver(
            profile, cell, _gains(), log_path, limits=limits, identify=SHORT, max_duration_s=None
        )
        res = run_driver(driver, timeout_s=60.0)
        n_points = check_commands(cell, limits)
    assert res.completed, res.detail
    assert res.identification is not None and res.identification["program_done"]
    assert n_points > 300
    check_log(log_path, res)
    lg = read_pass_log(log_path)
    assert lg.source == "driver" and lg.identification["track_s"] == SHORT.track_s
    seg, c = lg.segment, lg.columns
    order = [int(v) for i, v in enumerate(seg) if i == 0 or v != seg[i - 1]]
    assert order == [0, *range(1, len(SEGMENTS)), 0]
    assert np.allclose(c["force_d_n"][seg == Segment.STEP_UP], 1.2 * FD)
    relay = c["relay_mm_s"][seg == Segment.RELAY]
    assert set(np.unique(np.abs(relay))) <= set(SHORT.relay_amplitudes_mm_s)
    assert np.any(relay > 0) and np.any(relay < 0)  # it switched
    assert np.nanmax(c["force_n"]) < 2.5 * FD
    # the run's time stays inside the pass's bound
    assert c["t_s"][-1] <= DriveConfig(identify=SHORT).identification_bound_s(1.88)


def test_drive_identify_force_limit_in_the_relay_retracts_and_stops(tmp_path):
    """A force stop just above the step's 1.2 F_d and a relay whose swing passes it: the force
    limit in the relay ends the pass with a retract and the stop."""
    profile = short_profile(6.0)
    log_path = tmp_path / "fault.csv"
    wild = IdentPassConfig(
        settle_s=0.3,
        step_hold_s=0.6,
        step_back_s=0.3,
        relay_u0_mm_s=4.0,
        relay_growth=2.5,
        relay_n_levels=2,
        relay_level_s=1.0,
        relay_band_fraction=1.0,
        recover_s=0.2,
        track_s=0.5,
    )
    limits = workspace_limits(profile, max_force_n=1.3 * FD)
    with virtual_cell(profile) as cell:
        driver = make_driver(
            profile, cell, _gains(), log_path, limits=limits, identify=wild, max_duration_s=None
        )
        res = run_driver(driver, timeout_s=60.0)
    assert res.reason is StopReason.FORCE_LIMIT, res.detail
    assert res.stop_sent and not res.identification["program_done"]
    rows = check_log(log_path, res)
    trip = next(i for i, r in enumerate(rows) if (r.get("event") or "").startswith("retract:"))
    assert rows[trip - 1]["segment"] == "relay"
    assert {r["phase"] for r in rows[trip:]} <= {"retract", "done"}
    assert abs(rows[-1]["fz_n"]) < 1.0  # the tool came free


def test_cli_identify_dry_run_and_refusals(tmp_path, capsys):
    from surftrack_env.driver import cli

    profile = short_profile(6.0)
    csv = tmp_path / "short.csv"
    profile.to_csv(csv)
    log_path = tmp_path / "dry.csv"
    with virtual_cell(profile) as cell:
        p = cell.ports
        argv = [
            "--profile", str(csv), "--host", p.host, "--sensor-port", str(p.sensor),
            "--motion-port", str(p.motion), "--state-port", str(p.state),
            "--identify", "--dry-run", "--max-duration", "1.0", "--reply-timeout", "0.1",
            "--log", str(log_path),
        ]  # fmt: skip
        rc = cli.main(argv)
        assert cell.robot_server.counters["requests"] == 0  # no motion
    out = capsys.readouterr().out
    assert rc == 0 and "IDENTIFICATION PASS" in out and "DRY RUN" in out
    lg = read_pass_log(log_path)
    assert lg.identification is not None and "segment" in lg.names
    assert np.all(lg.segment == Segment.NONE)  # the arm did not move: no contact, no program
    # a tuner is refused, before anything connects
    sched = tmp_path / "s.json"
    sched.write_text("{}", encoding="utf-8")
    rc = cli.main(
        ["--profile", "exp1", "--host", "127.0.0.1", "--identify", "--schedule", str(sched)]
    )
    assert rc == 2 and "--identify" in capsys.readouterr().err
    # the default log's name
    name = cli.default_log(profile, identify=True).name
    assert name.startswith("identify_short_") and name.endswith(".csv")
    assert Path(cli.default_log(profile).name).name.startswith("short_")
