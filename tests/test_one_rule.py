"""One rule in one place: the episode defaults, the flat cell options, the per-phase command and
the one validation mechanism (issue 26, item 3)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from surftrack_env.cells import CellRangeError, draw_cells
from surftrack_env.common.limits import NON_NEGATIVE, Choice, Interval, LimitedConfig, Span
from surftrack_env.controller import ControllerConfig, ControllerGains
from surftrack_env.devices.netft import SensorFaults
from surftrack_env.devices.val3 import RobotFaults
from surftrack_env.driver.config import DriveConfig
from surftrack_env.driver.errors import DriverConfigError
from surftrack_env.driver.rdt import wrench_to_counts
from surftrack_env.driver.robot_client import SimpleMessageRobotLink
from surftrack_env.env import EnvError, SurfTrackEnv
from surftrack_env.episode import EpisodeConfig, EpisodeError, EpisodeRules, Phase
from surftrack_env.episode_runner import EpisodeRunner
from surftrack_env.profiles import GeneratorConfig, ProfileError, get_profile
from surftrack_env.reward import RewardConfig
from surftrack_env.sim.plant import (
    CELL_CONTROLLER_OPTIONS,
    CELL_OPTIONS,
    CellConfig,
    split_cell_options,
)
from surftrack_env.sim.world import SimConfigError


def test_the_episode_rules_are_one_type() -> None:
    """The simulated cell and the driver hold the episode's rules as one type, with one set of
    defaults and ranges; a run's sequencer config is those rules plus F_d and the contact end."""
    cell, drive = CellConfig(), DriveConfig()
    assert cell.episode == drive.episode == EpisodeRules()
    rules = EpisodeRules(settle_band_fraction=0.1, touchdown_fraction=0.3)
    run = DriveConfig(episode=rules).episode_config(get_profile("exp1"))
    assert (run.settle_band_fraction, run.touchdown_fraction) == (0.1, 0.3)
    ep = CellConfig(episode=rules).episode_config(15.0, 40.0)
    assert dataclasses.replace(ep, force_d_n=1.0, contact_end_mm=0.0) == EpisodeConfig.for_run(
        rules, force_d_n=1.0, contact_end_mm=0.0
    )
    assert CellConfig().with_overrides(settle_s=0.2).episode.settle_s == 0.2  # a flat option
    with pytest.raises(EpisodeError, match=r"EpisodeRules.settle_s must be in \[0, 30\]"):
        EpisodeRules(settle_s=120.0)
    with pytest.raises(DriverConfigError, match="episode must be an EpisodeRules"):
        DriveConfig(episode={"settle_s": 0.2})


def test_cell_options_go_to_the_config_that_owns_them() -> None:
    base = CellConfig()
    cfg = base.with_overrides(
        stiffness_n_mm=18,
        cmd_latency_cycles=2,
        stale_read="commanded",
        physics_hz=2000,
        noise_at_output=True,
        sensor_noise_scale=2.0,
        roughness_scale=0.5,
        sensor_latency_cycles=0,
        p_B_workpiece_m=[0.5, 0.0, 0.3],
        part_seed=3,
    )
    assert cfg.contact.stiffness_n_mm == 18.0
    assert cfg.robot.cmd_latency_cycles == 2 and cfg.robot.stale_read == "commanded"
    assert cfg.world.physics_hz == 2000.0
    assert cfg.sensor.noise_at_output
    assert cfg.sensor.noise_force_z_n == pytest.approx(2 * base.sensor.noise_force_z_n)
    assert cfg.part.waviness_rms_mm == tuple(0.5 * x for x in base.part.waviness_rms_mm)
    assert (cfg.sensor_latency_cycles, cfg.p_B_workpiece_m, cfg.part_seed) == (
        0,
        (0.5, 0.0, 0.3),
        3,
    )
    assert base.with_overrides() is base


def test_cell_options_refuse_unknown_controller_and_out_of_range() -> None:
    with pytest.raises(SimConfigError, match=r"unknown cell option\(s\) \['stiffness'\]"):
        CellConfig().with_overrides(stiffness=1.0)
    with pytest.raises(SimConfigError, match="configure the controller"):
        CellConfig().with_overrides(state_feedback="measured")
    with pytest.raises(SimConfigError, match=r"sensor_noise_scale must be in \[0, 20\]"):
        CellConfig().with_overrides(sensor_noise_scale=30.0)
    with pytest.raises(SimConfigError, match="cmd_latency_cycles='x'"):
        CellConfig().with_overrides(cmd_latency_cycles="x")
    # a value is taken as it is, never coerced: 2.5 cycles is not 2, "false" is not True
    for option, value, kind in [
        ("cmd_latency_cycles", 2.5, "a whole number"),
        ("batch_substeps", "false", "true or false"),
        ("friction", True, "a real number"),
        ("stiffness_n_mm", "18", "a real number"),
        ("p_B_workpiece_m", "abc", "a sequence of real numbers"),
    ]:
        with pytest.raises(SimConfigError, match=f"cell option {option}=.*: expected {kind}"):
            CellConfig().with_overrides(**{option: value})
    assert CellConfig().with_overrides(cmd_latency_cycles=2.0).robot.cmd_latency_cycles == 2
    cell, ctrl = split_cell_options({"friction": 0.2, "contact_point": "tool_centre"})
    assert cell == {"friction": 0.2} and ctrl == {"contact_point": "tool_centre"}
    assert CELL_CONTROLLER_OPTIONS <= CELL_OPTIONS


def test_limits_one_mechanism() -> None:
    assert str(Interval(0.0, math.inf, hi_open=True)) == "[0, inf)"
    assert Interval(0.0, 1.0).check("a", 1) == 1.0
    with pytest.raises(ValueError, match=r"a must be finite in \[0, 1\]"):
        Interval(0.0, 1.0).check("a", math.nan)
    with pytest.raises(ValueError, match=r"a must be a real number in"):
        Interval(0.0, 1.0).check("a", "x")
    assert Interval(0.0, 1.0, optional=True).check("a", None) is None
    with pytest.raises(ValueError, match=r"n must be an integer in \[1, 10\], got True"):
        Interval(1, 10, integer=True).check("n", True)  # a bool is no count
    assert not Interval(0.0, 1.0).contains(np.bool_(True))
    with pytest.raises(ValueError, match=r"b must be one of \('p', 'q'\), got 'r'"):
        Choice(("p", "q")).check("b", "r")
    for cls in (
        ControllerGains,
        ControllerConfig,
        CellConfig,
        DriveConfig,
        EpisodeConfig,
        RewardConfig,
    ):
        assert issubclass(cls, LimitedConfig)
    assert isinstance(ControllerGains(eps=0, kp=1, ki=0, kd=0).kp, float)


@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda: SensorFaults(drop_every=-1), r"SensorFaults.drop_every must be an integer in"),
        (lambda: SensorFaults(swap_every=True), r"SensorFaults.swap_every must be an integer"),
        (lambda: SensorFaults(status_word=2**32), r"SensorFaults.status_word must be"),
        (lambda: RobotFaults(reply_delay_s=math.nan), r"RobotFaults.reply_delay_s must be finite"),
        (lambda: SimpleMessageRobotLink("127.0.0.1", timeout_s="1"), r"timeout_s must be a real"),
        (lambda: SimpleMessageRobotLink("127.0.0.1", stall_grace_s=2.0), r"stall_grace_s must be"),
        (lambda: wrench_to_counts([0.0] * 6, counts_per_n="1e6"), r"counts_per_n .*OptoForce"),
    ],
)
def test_driver_and_device_settings_are_checked_the_one_way(build, match) -> None:
    """The link's, the RDT scale's and the virtual devices' fault settings are checked by the
    same limits as every config: a wrong type or range is a DriverConfigError naming it."""
    with pytest.raises(DriverConfigError, match=match):
        build()


@pytest.mark.parametrize(
    ("build", "error", "match"),
    [
        (lambda: GeneratorConfig.from_dict({"length_mm": 100.0}), ProfileError, "must be a pair"),
        (lambda: GeneratorConfig(spacing_mm="0.1"), ProfileError, r"spacing_mm must be a real"),
        (lambda: GeneratorConfig(p_level=None), ProfileError, r"GeneratorConfig.p_level must be"),
        (lambda: GeneratorConfig(layer_heights_mm=("x",)), ProfileError, "layer_heights_mm"),
        (lambda: SurfTrackEnv(randomization={"friction": 0.3}), EnvError, "'friction' must be a"),
        (lambda: SurfTrackEnv(randomization={"friction": ("a", "b")}), EnvError, "friction"),
        (lambda: draw_cells(2, ranges={"friction": (0.5, 0.1)}), CellRangeError, "low ≤ high"),
        (lambda: draw_cells(True), CellRangeError, "number of cells must be an integer"),
    ],
)
def test_ranges_are_checked_the_one_way(build, error, match) -> None:
    """A (low, high) range — the generator's, the env's randomisation, the cell draws' — is a
    :class:`Span` of the one mechanism: not a pair, not numbers or low > high is the caller's
    error naming it, not a TypeError (or a range of strings accepted) later."""
    with pytest.raises(error, match=match):
        build()
    span = Span(NON_NEGATIVE)
    assert span.check("r", [1, 2]) == (1.0, 2.0)
    with pytest.raises(ValueError, match=r"r must be a pair \(low, high\), low ≤ high, each in"):
        span.check("r", "ab")


def test_runner_commands_each_phase() -> None:
    from surftrack_env.kinematics import TX90Kinematics
    from surftrack_env.profiles import Profile

    kin = TX90Kinematics()
    r_down = np.diag([1.0, -1.0, -1.0])
    p_tool = np.array([0.5, 0.05, 0.35])
    q0 = kin.inverse_kinematics(p_tool, r_down, np.array([0.0, 0.4, 1.8, 0.0, 1.0, math.pi]))
    x = np.arange(-100.0, 300.5, 0.5)
    profile = Profile("line", x, 0.0 * x, -100.0, 300.0, (), ())
    p_w = p_tool - np.array([0.0, 0.0, 0.007])
    cc = ControllerConfig(p_B_workpiece_m=p_w, force_d_n=10.0, dx_mm=0.012)
    ep = EpisodeConfig(force_d_n=10.0, contact_end_mm=0.05, settle_s=0.0, retract_s=0.02)
    runner = EpisodeRunner(kin, profile, ControllerGains.paper_exp1(), cc, ep, q0, 0.0)
    assert runner.phase is Phase.APPROACH and runner.controller.dx_mm == 0.0
    q_cmd, res = runner.command(q0, np.array([0.0, 0.0, 10.0]), q0)
    assert res is not None and np.array_equal(q_cmd, res.q_cmd_rad)
    assert runner.update(0.01, 10.0, res.x_d_mm) is Phase.TRACK
    assert runner.controller.dx_mm == 0.012  # the feed on at the first track cycle
    assert runner.update(0.02, 10.0, 0.06) is Phase.RETRACT
    q_up, res = runner.command(q0, np.zeros(3), q0)
    assert res is None
    assert kin.tool_pose(q_up)[0][2] == pytest.approx(kin.tool_pose(q0)[0][2] + 1e-4, abs=1e-6)
    assert runner.update(0.04, 0.0, 0.06) is Phase.DONE
    assert runner.command(q0, np.zeros(3), q0) == (None, None)


def test_the_papers_numbers_are_written_once() -> None:
    """What the paper published lives in surftrack_env/paper.py; the controller's gains and
    defaults, the built-in profiles, the experiments, the report, the identification, the
    calibration, the soak and the driver read it there."""
    from pathlib import Path

    from agents.identification import PAPER
    from surftrack_env import paper
    from surftrack_env.experiments import EXPERIMENTS

    rows = paper.published_rows()
    assert list(rows) == [
        ("exp1", 0.0),
        ("exp1", 0.12),
        ("exp2", 0.0),
        ("exp2", 0.15),
        ("exp2", 0.5),
    ]
    assert PAPER[("exp2", 0.15)] == (0.5184, 3.6, 9.6)
    assert {e.name: e.eps_paper for e in EXPERIMENTS.values()} == {"exp1": 0.12, "exp2": 0.15}
    assert (
        ControllerGains.paper("exp2")
        == EXPERIMENTS["exp2"].gains
        == ControllerGains(eps=0.0, kp=0.96, ki=0.015, kd=0.0022)
    )
    for name, exp in paper.PAPER_EXPERIMENTS.items():
        prof = get_profile(name)
        assert (prof.contact_start_mm, prof.contact_end_mm) == exp.contact_mm
        assert prof.trim_windows_mm == exp.trim_windows_mm
    ctrl, drive = ControllerConfig(force_d_n=15.0, p_B_workpiece_m=(0.5, 0.0, 0.3)), DriveConfig()
    assert ctrl.dx_mm == drive.dx_mm == paper.DX_MM and ctrl.dt_s == drive.dt_s == paper.DT_S
    assert ctrl.ball_radius_mm == drive.ball_radius_mm == paper.BALL_RADIUS_MM
    last = paper.TABLE_3[-1]
    assert last.rate_pct == pytest.approx(100 * last.band_n / last.force_d_n, abs=0.05)
    root = Path(__file__).resolve().parents[1]
    published = ("1.2098", "0.5184", "1.0213", "kp=1.88", "kp=0.96")
    holders = sorted(
        str(p.relative_to(root))
        for folder in ("surftrack_env", "agents", "benchmarks", "train")
        for p in (root / folder).rglob("*.py")
        if any(v in p.read_text(encoding="utf-8") for v in published)
    )
    assert holders == ["surftrack_env/paper.py"]
