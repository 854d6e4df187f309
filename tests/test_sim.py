"""The simulated cell: contact physics, friction, latency, sensor, determinism and bad input."""

from __future__ import annotations

import numpy as np
import pytest

from surftrack_env.controller import ControllerGains
from surftrack_env.profiles import SegmentBuilder, get_profile
from surftrack_env.sensor import STATUS_SATURATED, ForceSensorModel, SensorConfig, SensorConfigError
from surftrack_env.sim.cell import LOG_FIELDS, CellConfig, Phase, PolishingCell, ReachError
from surftrack_env.sim.contact import ContactConfig, ContactConfigError, PolylineSurface
from surftrack_env.sim.robot import RobotConfig
from surftrack_env.sim.world import SimConfigError, WorldConfig


def _flat(length_mm: float = 30.0):
    return (
        SegmentBuilder()
        .flat(length_mm)
        .build("flat", contact_start_mm=5.0, contact_end_mm=length_mm - 5.0, trim_windows_mm=())
    )


@pytest.fixture(scope="module")
def flat_cell():
    # PyBullet's contact planes: the ideal cell's contact (the as-printed one: test_part.py)
    cell = PolishingCell(_flat(), CellConfig.ideal(), ControllerGains.paper_exp1())
    yield cell
    cell.close()


def _hold(cell: PolishingCell, p_B: np.ndarray, q: np.ndarray, cycles: int = 60) -> np.ndarray:
    """Servo the ball centre to `p_B` (tool vertical) and wait; returns the joint target."""
    from surftrack_env.sim.cell import _R_DOWN

    q = cell.kin.inverse_kinematics(p_B, _R_DOWN, q)
    for _ in range(cycles):
        cell.robot.send(q)
        p_ball, _ = cell.kin.tool_pose(cell.robot.true_q())
        cell.workpiece.update_contacts(p_ball, 7.0)
        cell.world.step(cell.config.substeps)
    return q


def test_press_slope_equals_configured_stiffness(flat_cell):
    """Quasi-static press: force–penetration slope = contact stiffness (±2 %)."""
    cell = flat_cell
    cell.reset(seed=0)
    cell._q_true = cell.robot.true_q()
    x = 15.0
    q = cell.q_start
    forces, pens = [], []
    for pen_mm in (0.2, 0.4, 0.6, 0.8, 1.0):
        target = cell.profile_point_B_m(x, -pen_mm)
        q = _hold(cell, target, q)
        cell._q_true = cell.robot.true_q()
        _, fn, n = cell.true_wrench_S()
        p_ball, _ = cell.kin.tool_pose(cell._q_true)
        actual_pen = (cell.profile_point_B_m(x, 0.0)[2] - p_ball[2]) * 1e3
        assert n == 1
        forces.append(fn)
        pens.append(actual_pen)
    slope = np.polyfit(pens, forces, 1)[0]
    k = cell.config.contact.stiffness_n_mm
    assert slope == pytest.approx(k, rel=0.02)


def test_sensor_sees_contact_and_friction_opposes_motion(flat_cell):
    """Drag the pressed ball along +x: the tangential force on the tool points −x, ≈ μ·F_n."""
    cell = flat_cell
    cell.reset(seed=0)
    q = cell.q_start
    x0 = 10.0
    q = _hold(cell, cell.profile_point_B_m(x0, -0.8), q)
    from surftrack_env.sim.cell import _R_DOWN

    for i in range(150):  # 3 mm/s along +x: sliding
        x = x0 + 0.03 * (i + 1)
        q = cell.kin.inverse_kinematics(cell.profile_point_B_m(x, -0.8), _R_DOWN, q)
        cell.robot.send(q)
        p_ball, _ = cell.kin.tool_pose(cell.robot.true_q())
        cell.workpiece.update_contacts(p_ball, 7.0)
        cell.world.step(cell.config.substeps)
    cell._q_true = cell.robot.true_q()
    wrench_S, fn, _ = cell.true_wrench_S()
    # sensor frame = tool frame (z down, x = base x): weight and contact push along −z_S
    mu = cell.config.contact.friction
    g = cell._tool_mass_kg * 9.81
    assert wrench_S[2] == pytest.approx(-(fn - g), rel=0.02)  # weight pulls +z_S (down)
    # friction against the +x motion, Coulomb-bounded (Bullet's pyramid cone keeps part of the
    # approach's static friction across y, so |f_x| is below μ·F_n)
    assert -mu * fn * 1.02 < wrench_S[0] < -0.7 * mu * fn
    assert np.hypot(wrench_S[0], wrench_S[1]) <= 1.05 * mu * fn
    assert fn == pytest.approx(cell.config.contact.stiffness_n_mm * 0.8, rel=0.05)


def test_contact_geometry_on_a_layer_step():
    """A ball over the foot of a riser touches tread and edge: two distinct features."""
    x = np.array([0.0, 10.0, 10.0, 20.0])
    z = np.array([0.0, 0.0, 0.2, 0.2])
    surf = PolylineSurface(x, z)
    cfg = ContactConfig()
    # centre left of the riser where both the tread (below) and the edge (10, 0.2) are in reach
    r = 7.0
    cx = 10.0 - np.sqrt(r**2 - (r - 0.2 + 0.05) ** 2)
    feats = surf.features(cx, r - 0.05, r, cfg)
    assert len(feats) == 2
    pts = sorted((round(f.px_mm, 3), round(f.pz_mm, 3)) for f in feats)
    assert pts[0] == (round(cx, 3), 0.0)
    assert pts[1] == (10.0, 0.2)
    # far above: nothing
    assert surf.features(5.0, 20.0, r, cfg) == []


def test_smooth_curve_gives_a_single_contact():
    """A polyline discretisation of an arc must not double the contact (merge)."""
    t = np.linspace(-0.5, 0.5, 201)
    R = 20.0
    x, z = R * np.sin(t), -R * (1 - np.cos(t))  # crest
    surf = PolylineSurface(x, -z[::-1] * 0 + z)
    for cx in np.linspace(-3, 3, 13):
        feats = surf.features(cx, 6.9, 7.0, ContactConfig())
        assert len(feats) == 1


def test_command_latency_delays_the_arm():
    """A joint target sent at cycle n starts moving the arm only at cycle n + latency."""
    prof = _flat()
    for lat in (0, 2):
        cell = PolishingCell(prof, CellConfig(robot=RobotConfig(cmd_latency_cycles=lat)))
        cell.reset(seed=0)
        q0 = cell.q_start.copy()
        q1 = q0.copy()
        q1[0] += 0.01
        moved = []
        for _ in range(6):
            cell.robot.send(q1)
            cell.world.step(cell.config.substeps)
            moved.append(abs(cell.robot.true_q()[0] - q0[0]) > 1e-4)
        assert moved.index(True) == lat
        cell.close()


def test_state_latency_delays_the_reading():
    cell = PolishingCell(_flat(), CellConfig(robot=RobotConfig(state_latency_cycles=2)))
    cell.reset(seed=0)
    q0 = cell.q_start.copy()
    q1 = q0.copy()
    q1[0] += 0.01
    seen = []
    for _ in range(8):
        cell.robot.send(q1)
        cell.world.step(cell.config.substeps)
        cell.robot.sample_state()
        seen.append(abs(cell.robot.read_q()[0] - q0[0]) > 1e-4)
    # true motion starts after 1 cycle of command latency, the reading 2 cycles later
    assert seen.index(True) == 1 + 2
    cell.close()


def test_same_seed_same_trajectory_and_different_seed_differs():
    prof = _flat(20.0)
    logs = []
    for seed in (3, 3, 4):
        cell = PolishingCell(prof, CellConfig())
        cell.reset(seed=seed)
        logs.append(cell.run(max_cycles=400))
        cell.close()
    for k in ("force_meas_n", "force_true_n", "x_c_mm"):
        np.testing.assert_array_equal(logs[0][k], logs[1][k])
    assert not np.array_equal(logs[0]["force_meas_n"], logs[2]["force_meas_n"])


def test_episode_phases_and_force_regulation():
    """A short flat run: approach, track at F_d, retract; the measured mean is F_d."""
    cell = PolishingCell(_flat(14.0), CellConfig(), ControllerGains.paper_exp1(eps=0.12))
    cell.reset(seed=1)
    first = cell.step_cycle()
    assert first.phase is Phase.APPROACH and cell.last_record is first
    assert first.as_row() == tuple(v[-1] for v in cell.log_columns().values())
    log = cell.run()
    assert cell.last_record.phase is Phase.DONE and cell.last_record.t_s == log["t_s"][-1]
    assert list(log) == list(LOG_FIELDS)
    phases = set(log["phase"].astype(int))
    assert phases == {0, 1, 2, 3} or phases == {0, 1, 2}
    assert cell.done
    track = log["phase"] == Phase.TRACK
    assert log["force_meas_n"][track][50:].mean() == pytest.approx(15.0, abs=0.1)
    assert log["force_true_n"][track][50:].mean() == pytest.approx(15.0, abs=0.3)
    # lift-off at the end: contact gone
    assert log["n_contacts"][-1] == 0
    cell.close()


def test_unreachable_profile_is_refused_with_a_reason():
    far = CellConfig(p_B_workpiece_m=(1.2, 0.05, 0.30))
    with pytest.raises(ReachError, match="cannot reach"):
        PolishingCell(_flat(), far)


@pytest.mark.parametrize(
    ("factory", "match"),
    [
        (lambda: WorldConfig(physics_hz=50.0), "physics_hz"),
        (lambda: CellConfig(world=WorldConfig(physics_hz=1050.0)), "integer multiple"),
        (lambda: ContactConfig(stiffness_n_mm=-1.0), "stiffness_n_mm"),
        (lambda: ContactConfig(friction=5.0), "friction"),
        (lambda: RobotConfig(cmd_latency_cycles=-1), "cmd_latency_cycles"),
        (lambda: RobotConfig(position_gain=0.0), "position_gain"),
        (lambda: SensorConfig(filter_cutoff_hz=80.0), "filter_cutoff_hz"),
        (lambda: CellConfig(approach_gap_mm=-1.0), "approach_gap_mm"),
    ],
)
def test_bad_configuration_names_the_parameter(factory, match):
    with pytest.raises((SimConfigError, ContactConfigError, SensorConfigError), match=match):
        factory()


def test_sensor_filter_resolution_saturation_and_tare():
    quiet = SensorConfig.ideal(
        noise_force_n=0.0,
        noise_force_z_n=0.0,
        noise_torque_nm=0.0,
        bias_force_n=0.0,
        bias_torque_nm=0.0,
        drift_force_n_per_sqrt_s=0.0,
    )
    s = ForceSensorModel(quiet, rng=np.random.default_rng(0))
    zero = np.zeros(6)
    s.sample(zero)
    step = np.array([0.0, 0.0, 10.0, 0.0, 0.0, 0.0])
    ys = np.array([s.sample(step)[2] for _ in range(40)])
    # 15 Hz 2nd-order low-pass at 100 Hz: not there after one sample, settled after 0.3 s
    assert ys[0] < 6.0
    assert ys[-1] == pytest.approx(10.0, abs=1e-9)
    # 0.1 N resolution
    assert np.allclose(ys / 0.1, np.round(ys / 0.1))
    # saturation at 200 N sets the status bit
    for _ in range(30):
        out = s.sample(np.array([0.0, 0.0, 500.0, 0, 0, 0]))
    assert out[2] == pytest.approx(200.0) and s.status == STATUS_SATURATED
    # tare removes a constant load (tool weight) and the bias
    s2 = ForceSensorModel(
        SensorConfig.ideal(noise_force_n=0.0, noise_force_z_n=0.0), rng=np.random.default_rng(1)
    )
    w = np.array([0.0, 0.0, 12.1, 0.0, 0.0, 0.0])
    s2.tare(w)
    assert np.allclose(s2.sample(w)[:3], 0.0, atol=0.1)


def test_sensor_noise_is_filtered_and_quantised():
    s = ForceSensorModel(
        SensorConfig.ideal(bias_force_n=0.0, drift_force_n_per_sqrt_s=0.0),
        rng=np.random.default_rng(0),
    )
    ys = np.array([s.sample(np.array([0, 0, 15.0, 0, 0, 0]))[2] for _ in range(2000)])
    # ideal sensor: raw noise std 0.03 N; the 15 Hz filter leaves ~0.013 N, which mostly rounds away on the
    # 0.1 N grid: the output dithers between neighbouring steps only now and then
    assert 0.0 < ys.std() < 0.03
    assert set(np.round(ys, 1)) <= {14.9, 15.0, 15.1}
    assert ys.mean() == pytest.approx(15.0, abs=0.02)


@pytest.mark.slow
def test_paper_exp1_calibration_effect():
    """The ideal cell's calibration: ε = 0.12 cuts exp1 variance to ≤ 0.6× of ε = 0."""
    prof = get_profile("exp1")
    var = {}
    for eps in (0.0, 0.12):
        cell = PolishingCell(prof, CellConfig.ideal(), ControllerGains.paper_exp1(eps=eps))
        cell.reset(seed=0)
        log = cell.run()
        m = log["phase"] == Phase.TRACK
        for a, b in prof.trim_windows_mm:
            m &= ~((log["x_d_mm"] >= a) & (log["x_d_mm"] <= b))
        var[eps] = log["force_meas_n"][m].var()
        assert log["force_meas_n"][m].mean() == pytest.approx(15.0, abs=0.1)
        cell.close()
    assert var[0.12] <= 0.6 * var[0.0]
