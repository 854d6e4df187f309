"""The servo plant: the servo law, its link, bad input, and that it is the PyBullet plant's cell."""

from __future__ import annotations

import numpy as np
import pytest

from agents.plant_option import with_plant
from surftrack_env.common.config_text import ConfigValueError
from surftrack_env.controller import ControllerGains
from surftrack_env.env import EnvError, SurfTrackEnv
from surftrack_env.kernels.servo import servo_steps
from surftrack_env.kinematics import TX90Kinematics
from surftrack_env.profiles import SegmentBuilder
from surftrack_env.sim.cell import CellConfig, Phase, PolishingCell
from surftrack_env.sim.external import ExternallyDrivenCell
from surftrack_env.sim.robot import RobotConfig
from surftrack_env.sim.servo import ServoRobot
from surftrack_env.sim.world import SimConfigError


def _curved():
    """A 32 mm part with a rise and a crest, so the force loop has something to track."""
    return (
        SegmentBuilder()
        .flat(4.0)
        .arc(0.15, radius_mm=40.0)
        .arc(-0.15, radius_mm=40.0)
        .arc(0.0, radius_mm=40.0)
        .flat(4.0)
        .build("servo_test", contact_start_mm=3.0, contact_end_mm=26.0, trim_windows_mm=())
    )


def test_unsaturated_servo_is_the_first_order_lag():
    """Each step removes the fraction g of the error: q_n = q_t + (1 − g)^n (q_0 − q_t)."""
    q0 = np.array([0.1, -0.2, 0.3, 0.0, 0.5, -0.4])
    qt = q0 + np.array([1e-4, -2e-4, 3e-4, 0.0, 5e-5, -1e-4])
    q, v = q0.copy(), np.zeros(6)
    n = servo_steps(q, v, np.tile(qt, (10, 1)), 1e-3, 0.2, 1.0, np.full(6, 1e3), np.zeros(6))
    assert n == 0
    np.testing.assert_allclose(q, qt + 0.8**10 * (q0 - qt), rtol=0, atol=1e-15)
    q_prev = qt + 0.8**9 * (q0 - qt)
    np.testing.assert_allclose(v, 0.2 * (qt - q_prev) / 1e-3, rtol=1e-9)


def test_gravity_does_not_move_an_unsaturated_joint():
    """The motor cancels gravity's pull (the joint holds its target exactly)."""
    q0 = np.full(6, 0.3)
    q, v = q0.copy(), np.zeros(6)
    servo_steps(q, v, np.tile(q0, (10, 1)), 1e-3, 0.2, 1.0, np.full(6, 1.0), np.full(6, -9.0))
    np.testing.assert_array_equal(q, q0)


def test_a_saturated_step_is_limited_by_the_torque_limit():
    """A 0.1 rad step asks for 20 rad/s in one step; the limit gives dv_max a step."""
    q, v = np.zeros(6), np.zeros(6)
    qt = np.full(6, 0.1)
    dv_max = np.full(6, 0.5)
    n = servo_steps(q, v, np.tile(qt, (4, 1)), 1e-3, 0.2, 1.0, dv_max, np.zeros(6))
    assert n == 24  # every joint, every step
    np.testing.assert_allclose(v, 4 * 0.5)
    np.testing.assert_allclose(q, (0.5 + 1.0 + 1.5 + 2.0) * 1e-3)


def test_servo_robot_keeps_the_links_latencies():
    """A target reaches the servo cmd_latency cycles after it is sent; the reading is
    state_latency cycles old — the PyBullet robot's link (RobotLink) on the servo plant."""
    cfg = RobotConfig(cmd_latency_cycles=2, state_latency_cycles=1)
    robot = ServoRobot(cfg, TX90Kinematics(), physics_dt_s=1e-3, substeps=10)
    q0 = np.array([0.0, 0.4, 1.8, 0.0, 1.0, np.pi])
    robot.reset(q0)
    step = q0 + np.array([0.0, 1e-3, 0.0, 0.0, 0.0, 0.0])
    moved = []
    for _ in range(5):
        robot.send(step)
        robot.step_period()
        robot.sample_state()
        moved.append(bool(np.any(robot.latest_q != q0)))
    assert moved == [False, False, True, True, True]
    robot.send(step)
    robot.step_period()
    robot.sample_state()
    assert np.any(robot.read_q() != robot.latest_q)  # one cycle old while still moving


def test_bad_plant_settings_are_refused_with_the_fix():
    with pytest.raises(SimConfigError, match="plant must be one of"):
        CellConfig(plant="mujoco")
    with pytest.raises(SimConfigError, match="needs realism='as_printed'"):
        CellConfig.ideal(plant="servo")
    with pytest.raises(EnvError, match="plant must be one of"):
        SurfTrackEnv(plant="bullet")
    with pytest.raises(EnvError, match="as_printed"):
        SurfTrackEnv(plant="servo", realism="ideal")
    with pytest.raises(ConfigValueError, match="contradicts --plant"):
        with_plant({"plant": "pybullet"}, "servo")
    with pytest.raises(ConfigValueError, match="as-printed"):
        with_plant({"realism": "ideal"}, "servo")
    assert with_plant({"realism": "ideal"}, "pybullet")["plant"] == "pybullet"
    assert with_plant({"a": 1}, None) == {"a": 1}


def _episode(plant: str, eps: float, seed: int) -> tuple[dict[str, np.ndarray], list, int]:
    cfg = CellConfig(plant=plant)
    gains = ControllerGains.paper_exp1()
    cell = PolishingCell(_curved(), cfg, ControllerGains(eps, gains.kp, gains.ki, gains.kd))
    cell.reset(seed=seed)
    qs = []
    saturated_in_contact = 0
    while not cell.done:
        before = getattr(cell.robot, "saturated_steps", 0)
        rec = cell.step_cycle()
        qs.append(cell.q_true_rad)
        if rec.phase is Phase.TRACK:
            saturated_in_contact += getattr(cell.robot, "saturated_steps", 0) - before
    log = cell.log_columns()
    cell.close()
    return log, qs, saturated_in_contact


@pytest.mark.parametrize("eps", [0.15, 0.5])
def test_the_servo_plant_is_the_pybullet_plants_cell(eps):
    """The same short episode on both plants: the same phases, force statistics within 2 %,
    means within 1e-3 N, joints within 10 µrad in the approach (the engine's cold-start sag) and
    the ball within 10 µm in tracking; no motor saturates once in contact."""
    a, qa, _ = _episode("pybullet", eps, seed=3)
    b, qb, sat = _episode("servo", eps, seed=3)
    assert len(a["t_s"]) == len(b["t_s"])
    np.testing.assert_array_equal(a["phase"], b["phase"])
    track = a["phase"] == int(Phase.TRACK)
    fa, fb = a["force_meas_n"][track], b["force_meas_n"][track]
    assert abs(fb.var() / fa.var() - 1.0) < 0.02
    assert abs(fb.mean() - fa.mean()) < 1e-3
    dq = np.abs(np.array(qa) - np.array(qb)).max(axis=1)
    approach = a["phase"] == int(Phase.APPROACH)
    assert dq[approach].max() < 10e-6
    assert np.median(dq[track]) < 5e-6
    assert np.abs(a["x_c_mm"][track] - b["x_c_mm"][track]).max() < 0.01
    assert sat == 0  # tracking never reaches a torque limit (the approach's first steps may)


def test_the_servo_plant_drives_the_env_and_renders():
    env = SurfTrackEnv(profile=_curved(), plant="servo", action_mode="eps")
    try:
        env.reset(seed=0)
        for _ in range(3):
            _, _, term, trunc, _ = env.step(np.zeros(1, dtype=np.float32))
            assert not (term or trunc)
        assert env.unwrapped.cell.world is None  # no engine
        img = env.unwrapped.cell.render_rgb()
        assert img.shape == (360, 480, 3) and img.dtype == np.uint8 and img.std() > 0
    finally:
        env.close()


def test_the_servo_plant_serves_an_externally_driven_cell():
    """The virtual cell's plant (targets from outside) runs on the servo plant unchanged, and
    follows the same targets as the PyBullet plant to within a few µrad."""
    out = {}
    for plant in ("pybullet", "servo"):
        cell = ExternallyDrivenCell(_curved(), CellConfig(plant=plant))
        try:
            cell.reset(seed=0)
            q = cell.q_start.copy()
            for _ in range(30):
                q[2] += 2e-5  # lower the ball toward the part
                s = cell.step_physics(q)
            assert np.all(np.isfinite(s.q_rad)) and np.all(np.isfinite(s.wrench_meas_S))
            out[plant] = s.q_rad
        finally:
            cell.close()
    assert np.abs(out["servo"] - out["pybullet"]).max() < 5e-6


def test_the_real_driver_runs_end_to_end_on_a_servo_plant_virtual_cell(tmp_path):
    """The unchanged driver over both protocols against the virtual cell on the servo plant."""
    from _driver_fixtures import GAINS, make_driver, run_driver, short_profile, virtual_cell

    from surftrack_env.driver.gains import FixedGains

    profile = short_profile()
    with virtual_cell(profile, config=CellConfig(plant="servo")) as cell:
        assert cell.cell.world is None  # the servo plant: no engine behind the protocols
        driver = make_driver(profile, cell, FixedGains(GAINS), tmp_path / "drive.csv")
        res = run_driver(driver)
    assert res.completed, (res.reason, res.detail)
    assert abs(res.track["mean_n"] - 15.0) < 0.3
