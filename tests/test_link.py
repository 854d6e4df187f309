"""The robot link's options: a polled joint read, stale reads, the CS8's interpolator, and where
θ_c comes from in each of its uses."""

from __future__ import annotations

import numpy as np
import pytest

from surftrack_env.controller import ControllerConfig, ControllerError, ControllerGains
from surftrack_env.env import EnvError, SurfTrackEnv
from surftrack_env.kinematics import TX90Kinematics
from surftrack_env.profiles import SegmentBuilder
from surftrack_env.sim.cell import CellConfig, PolishingCell
from surftrack_env.sim.robot import RobotConfig
from surftrack_env.sim.servo import ServoRobot
from surftrack_env.sim.world import SimConfigError

Q0 = np.array([0.0, 0.4, 1.8, 0.0, 1.0, np.pi])


def _robot(**kw) -> ServoRobot:
    return ServoRobot(RobotConfig(**kw), TX90Kinematics(), physics_dt_s=1e-3, substeps=10)


def _ramp(robot: ServoRobot, cycles: int) -> tuple[list[np.ndarray], list[bool]]:
    reads, fresh = [], []
    q = Q0.copy()
    for _ in range(cycles):
        q[1] += 1e-4
        robot.send(q)
        robot.step_period()
        robot.sample_state()
        reads.append(robot.read_q().copy())
        fresh.append(robot.read_fresh)
    return reads, fresh


def test_a_polled_read_refreshes_every_n_cycles_and_holds_between():
    robot = _robot(state_refresh_cycles=5, state_latency_cycles=0)
    robot.reset(Q0, seed=1)
    reads, fresh = _ramp(robot, 20)
    assert fresh == [(i + 1) % 5 == 0 for i in range(20)]
    for i in range(20):
        if not fresh[i] and i > 0:
            np.testing.assert_array_equal(reads[i], reads[i - 1])
    assert len({r.tobytes() for r in reads}) == 5  # the start pose and four refreshes


def test_the_polls_jitter_is_seeded_and_bounded():
    def intervals(seed: int) -> list[int]:
        robot = _robot(state_refresh_cycles=5, state_refresh_jitter_cycles=1)
        robot.reset(Q0, seed=seed)
        _, fresh = _ramp(robot, 200)
        idx = [i for i, f in enumerate(fresh) if f]
        return list(np.diff(idx))

    a, b, c = intervals(3), intervals(3), intervals(4)
    assert a == b and a != c
    assert set(a) <= {4, 5, 6} and len(set(a)) == 3


def test_the_cs8_interpolator_ramps_the_target_continuously():
    """Under the 4 ms interpolator the servo's targets are a continuous ramp between commands,
    stepping at 4 ms ticks, and the compiled servo follows the same targets as the reference."""
    robot = _robot(cmd_interpolation="cs8_4ms", cmd_latency_cycles=0)
    ref = _robot(cmd_latency_cycles=0)
    robot.reset(Q0)
    ref.reset(Q0)
    q = Q0.copy()
    all_targets = []
    for n in range(6):
        q[2] += 1e-5 * (n + 1)  # slow enough that no motor saturates
        robot.send(q)
        targets = robot.servo_targets(10, 1e-3)
        assert targets is not None
        all_targets.append(targets)
        robot.step_period()
        # the reference: the same targets through the held-target servo, one step at a time
        ref.send(q)
        for t in targets:
            ref._target = t  # a reference integration of the same law, step by step
            ref.substeps = 1
            ref.step_period()
        np.testing.assert_allclose(robot.true_q(), ref.true_q(), atol=1e-15)
    joint2 = np.concatenate(all_targets)[:, 2]
    assert np.all(np.diff(joint2) >= 0)  # a ramp, no jump back
    assert len(np.unique(joint2[10:20])) == 3  # ticks at 12, 16 (and the 8 ms one) in 10–20 ms
    assert _robot().servo_targets(10, 1e-3) is None  # "hold": no per-step targets


def test_bad_link_options_are_refused():
    with pytest.raises(SimConfigError, match="stale_read"):
        RobotConfig(stale_read="latest")
    with pytest.raises(SimConfigError, match="cmd_interpolation"):
        RobotConfig(cmd_interpolation="spline")
    with pytest.raises(SimConfigError, match="less than state_refresh_cycles"):
        RobotConfig(state_refresh_cycles=2, state_refresh_jitter_cycles=2)
    with pytest.raises(SimConfigError, match="state_refresh_cycles"):
        RobotConfig(state_refresh_cycles=0)
    with pytest.raises(ControllerError, match="three weights"):
        ControllerConfig(p_B_workpiece_m=np.zeros(3), state_feedback=(0.5, 1.2, 0.0))
    with pytest.raises(ControllerError, match="one of"):
        ControllerConfig(p_B_workpiece_m=np.zeros(3), state_feedback="sensed")
    with pytest.raises(EnvError, match="roughness"):
        SurfTrackEnv(cell={"roughness_scale": -1})


def _flat():
    return (
        SegmentBuilder()
        .flat(4.0)
        .arc(0.1, radius_mm=40.0)
        .arc(0.0, radius_mm=40.0)
        .flat(4.0)
        .build("link_test", contact_start_mm=3.0, contact_end_mm=12.0, trim_windows_mm=())
    )


def _forces(state_feedback, **robot) -> np.ndarray:
    cfg = CellConfig(plant="servo", robot=RobotConfig(**robot))
    cell = PolishingCell(
        _flat(), cfg, ControllerGains.paper_exp1(), controller={"state_feedback": state_feedback}
    )
    cell.reset(seed=0)
    log = cell.run()
    cell.close()
    return log["force_meas_n"]


def test_the_presets_are_their_weights():
    for name, w in (("commanded", (0, 0, 0)), ("measured", (1, 1, 1)), ("mixed", (1, 1, 0))):
        np.testing.assert_array_equal(_forces(name), _forces(w))


def test_a_blend_and_a_stale_read_change_the_loop():
    measured = _forces("measured", state_refresh_cycles=3)
    blend = _forces((1.0, 0.5, 1.0), state_refresh_cycles=3)
    stale_cmd = _forces("measured", state_refresh_cycles=3, stale_read="commanded")
    assert not np.array_equal(measured, blend)
    assert not np.array_equal(measured, stale_cmd)
    for f in (measured, blend, stale_cmd):
        assert np.all(np.isfinite(f))
