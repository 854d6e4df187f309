"""The force guard under every tuner and the guarded approach (surftrack_env/guard.py,
episode_runner.approach_gains): synthetic force traces, the env (guard off = unguarded, a stiff
cell saved, the approach's stop counted) and the driver through the virtual cell."""

from __future__ import annotations

import math

import numpy as np
import pytest
from _driver_fixtures import (
    check_log,
    make_driver,
    run_driver,
    short_profile,
    virtual_cell,
    workspace_limits,
)

from surftrack_env.cells import PLAUSIBLE
from surftrack_env.controller import ControllerGains
from surftrack_env.episode import EpisodeRules, Phase
from surftrack_env.episode_runner import approach_gains
from surftrack_env.guard import (
    ForceGuard,
    GuardConfig,
    GuardError,
    approach_kp_scale_bound,
    loop_gain_bound,
)

FD = 15.0
STIFF = {"stiffness_n_mm": 45.0}  # 2.4 × exp1's 19 N/mm: the paper's gains at ε 0 ring up


# ------------------------------------------------------------------ synthetic traces


def _run(guard: ForceGuard, trace: np.ndarray) -> np.ndarray:
    return np.array([guard.update(float(f)) for f in trace])


def test_calm_traces_never_trip():
    """Noise, a slow drift along a curved part, layer-step bursts that decay, and the paper's
    exp2 ε = 0 kind of burst (to 1.78 F_d, not growing twice in a row): factor 1 throughout."""
    rng = np.random.default_rng(0)
    t = np.arange(3000) * 0.01
    calm = FD + 0.1 * rng.standard_normal(t.size) + 0.5 * np.sin(2 * np.pi * 0.2 * t)
    for k in range(0, 3000, 300):  # a burst every 3 s: a step kick, decaying at 5 Hz
        n = np.arange(3000 - k)
        calm[k:] += 0.78 * FD * np.exp(-n / 15.0) * np.sin(2 * np.pi * 5 * n * 0.01)
    g = ForceGuard(GuardConfig(), FD)
    f = _run(g, calm)
    assert g.interventions == 0 and np.all(f == 1.0)


def test_a_growing_oscillation_trips_before_the_limit():
    """A loop past its margin: ×2.4 per half-cycle at 5 Hz from a 2 % ripple (the measured
    shape, guard.py's docstring); the guard cuts while the force is still far below 2.5 F_d."""
    n = np.arange(120)
    amp = 0.02 * FD * 2.4 ** (n / 10.0)  # half a period = 10 cycles at 5 Hz
    trace = FD + amp * np.sin(2 * np.pi * 5 * n * 0.01)
    g = ForceGuard(GuardConfig(), FD)
    f = _run(g, trace)
    first = int(np.argmax(f < 1.0))
    assert g.interventions >= 1 and f[first] == pytest.approx(0.5)
    assert trace[: first + 1].max() < 1.8 * FD  # the cut came before any peak near the stop
    assert trace[: first + 1].max() < 2.5 * FD


def test_a_single_peak_above_the_trip_level_cuts_once_then_recovers_to_the_ceiling():
    cfg = GuardConfig()
    g = ForceGuard(cfg, FD)
    assert g.trip_n == pytest.approx(1.9 * FD)
    trace = np.full(2000, FD)
    trace[100:105] = 2.0 * FD  # one peak (one trip: one per half-cycle)
    f = _run(g, trace)
    assert g.interventions == 1 and f[104] == pytest.approx(cfg.cut)
    assert np.all(np.diff(f[105:]) >= 0)  # recovers, slowly, never above the ceiling
    assert f[105 + cfg.hold_cycles] == pytest.approx(cfg.cut)  # held first
    assert f[-1] == pytest.approx(cfg.ceiling)
    g.reset()
    assert g.factor == 1.0 and g.interventions == 0


def test_the_factor_stops_at_the_floor():
    g = ForceGuard(GuardConfig(floor=0.2), FD)
    trace = np.tile(np.r_[np.full(5, 2.2 * FD), np.full(5, 0.5 * FD)], 10)
    f = _run(g, trace)
    assert f.min() == pytest.approx(0.2) and g.min_factor == pytest.approx(0.2)


def test_bad_guard_settings_name_the_field():
    with pytest.raises(GuardError, match="cut"):
        GuardConfig(cut=1.5)
    with pytest.raises(GuardError, match="force_d_n"):
        ForceGuard(GuardConfig(), 0.0)


# ------------------------------------------------------------------ the guarded approach


def test_the_approach_scale_keeps_a_gain_margin_on_the_stiffest_plausible_cell():
    """K_p·s·k_max·Δt a margin of 2 inside the stability bound at the longest plausible latency
    (the table of the cell's unknowns, surftrack_env/cells.py)."""
    k_max = PLAUSIBLE.ranges["stiffness_scale"][1]
    lat_max = int(PLAUSIBLE.ranges["cmd_latency_cycles"][1])
    assert EpisodeRules().approach_kp_scale <= approach_kp_scale_bound(k_max, lat_max)
    assert loop_gain_bound(1) == pytest.approx(0.38)
    assert loop_gain_bound(3) < loop_gain_bound(2) < loop_gain_bound(1)


def test_approach_gains_are_a_p_loop_on_the_base():
    base = ControllerGains.paper_exp1(eps=0.12)
    g = approach_gains(EpisodeRules(approach_kp_scale=0.1), base)
    assert g.eps == 0.0 and g.ki == 0.0
    assert g.kp == pytest.approx(0.188) and g.kd == pytest.approx(base.kd * 0.1)


# ------------------------------------------------------------------ the env


@pytest.fixture(scope="module")
def profile():
    return short_profile(4.0)


def _episode(profile, guard, cell=None, eps_action=-1.0, **kw):
    from surftrack_env.env import SurfTrackEnv

    env = SurfTrackEnv(
        profile=profile, plant="servo", action_mode="eps", cell=cell or {}, guard=guard, **kw
    )
    try:
        _, reset_info = env.reset(seed=0)
        term = trunc = False
        steps = 0
        info: dict = {}
        while not (term or trunc):
            _, _, term, trunc, info = env.step(np.array([eps_action], dtype=np.float32))
            steps += 1
        return env.episode_log(), term, info, steps, reset_info
    finally:
        env.close()


def test_guard_off_is_the_unguarded_run_and_a_calm_run_never_trips(profile):
    """The nominal cell with the paper's gains (ε 0 and 0.12): the guard never acts, and the
    run with it is bit for bit the run without it (deterministic seed)."""
    for a in (-1.0, -0.6):
        off, t_off, _, _, _ = _episode(profile, False, eps_action=a)
        on, t_on, info, _, _ = _episode(profile, True, eps_action=a)
        assert not t_off and not t_on
        assert info["guard_interventions"] == 0
        assert np.all(on["guard_kp_factor"] == 1.0) and np.all(off["guard_kp_factor"] == 1.0)
        for k in ("force_meas_n", "kp", "x_d_mm"):
            assert np.array_equal(on[k], off[k]), k
    again, _, _, _, _ = _episode(profile, False)
    first, _, _, _, _ = _episode(profile, False)
    assert np.array_equal(again["force_meas_n"], first["force_meas_n"])


def test_a_stiff_cell_that_stops_without_the_guard_finishes_with_it(profile):
    _, term_off, info_off, steps_off, _ = _episode(profile, False, STIFF)
    assert term_off and "limit" in info_off["termination_reason"]
    log_on, term_on, info_on, steps_on, _ = _episode(profile, True, STIFF)
    assert not term_on or steps_on > steps_off
    assert info_on["guard_interventions"] >= 1
    track = log_on["phase"] == Phase.TRACK
    cut = track & (log_on["guard_kp_factor"] < 1.0)
    assert cut.any()
    # the gains the cycles ran with are the tuner's × the factor
    assert np.allclose(log_on["kp"][cut], 1.88 * log_on["guard_kp_factor"][cut])


def test_an_approach_over_the_limit_is_a_safety_stop(profile):
    """An approach at the full K_p (not the guarded one) on the stiff cell overshoots the limit:
    reset lifts off and records it, the first step ends the episode as a stop, which the
    evaluation's roll-out counts as terminated."""
    from agents.evaluation.rollout import run_episode
    from surftrack_env.env import SurfTrackEnv

    log, term, info, steps, reset_info = _episode(profile, False, STIFF, approach_kp_scale=1.0)
    assert reset_info["approach_stop"].startswith("approach: force")
    assert term and steps == 1 and info["termination_reason"] == reset_info["approach_stop"]
    assert info["reward_terms"]["termination"] < -100
    assert Phase.TRACK not in set(log["phase"].tolist())
    assert log["phase"][-1] == Phase.DONE  # the lift-off ran

    class _Fixed:
        name, action_mode, env_kwargs = "fixed", "eps", {}

        def reset(self, env):
            pass

        def act(self, obs):
            return np.array([-1.0], dtype=np.float32)

    env = SurfTrackEnv(
        profile=profile, plant="servo", action_mode="eps", cell=STIFF, approach_kp_scale=1.0
    )
    try:
        res = run_episode(env, _Fixed(), seed=0)
    finally:
        env.close()
    assert res.terminated and res.reason.startswith("approach")


def test_the_guarded_approach_is_safe_on_the_hardest_plausible_corner(profile):
    corner = {
        "stiffness_n_mm": PLAUSIBLE.ranges["stiffness_scale"][1] * 19.0,
        "cmd_latency_cycles": int(PLAUSIBLE.ranges["cmd_latency_cycles"][1]),
        "friction": PLAUSIBLE.ranges["friction"][1],
    }
    from surftrack_env.env import SurfTrackEnv

    env = SurfTrackEnv(profile=profile, plant="servo", action_mode="eps", cell=corner)
    try:
        _, info = env.reset(seed=0)
        log = env.episode_log()
    finally:
        env.close()
    assert info["approach_stop"] == ""
    approach = log["phase"] == Phase.APPROACH
    assert log["force_meas_n"][approach].max() < 1.2 * FD
    assert np.allclose(log["ki"][approach], 0.0) and np.allclose(log["eps"][approach], 0.0)


# ------------------------------------------------------------------ the driver


def _stiff_cell_config():
    from surftrack_env.sim.cell import CellConfig

    return CellConfig.for_experiment("exp1").with_overrides(**STIFF)


@pytest.mark.parametrize("guarded", [True, False])
def test_the_driver_logs_the_guards_interventions_on_a_stiff_virtual_cell(
    profile, tmp_path, guarded
):
    from surftrack_env.driver.gains import FixedGains
    from surftrack_env.driver.loop import read_drive_log
    from surftrack_env.driver.safety import StopReason

    log_path = tmp_path / "drive.csv"
    gains = FixedGains(ControllerGains.paper_exp1(eps=0.0))
    guard = GuardConfig() if guarded else None
    with virtual_cell(profile, config=_stiff_cell_config()) as cell:
        driver = make_driver(
            profile, cell, gains, log_path, limits=workspace_limits(profile), guard=guard
        )
        res = run_driver(driver)
    rows = check_log(log_path, res)
    _, _, summary = read_drive_log(log_path)
    factors = np.array([r["guard_kp_factor"] for r in rows if r["phase"] == "track"])
    if guarded:
        assert res.completed, (res.reason, res.detail)
        assert res.guard_interventions >= 1 and summary["guard_interventions"] >= 1
        assert factors.min() < 1.0
        cut = [r for r in rows if r["phase"] == "track" and r["guard_kp_factor"] < 1.0]
        assert all(math.isclose(r["kp"], 1.88 * r["guard_kp_factor"], rel_tol=1e-4) for r in cut)
    else:
        assert res.reason is StopReason.FORCE_LIMIT, (res.reason, res.detail)
        assert res.guard_interventions == 0 and np.all(factors == 1.0)


def test_the_driver_approaches_with_the_guarded_gains_and_stops_on_a_hot_approach(
    profile, tmp_path
):
    """The driver's approach runs the episode rules' gains (not the tuner's), and an approach
    over the force limit (here one at the full K_p on the stiff cell) is a force-limit stop
    during the approach."""
    from surftrack_env.driver.gains import FixedGains
    from surftrack_env.driver.safety import CycleFlag, StopReason

    gains = FixedGains(ControllerGains.paper_exp1(eps=0.12))
    hot = EpisodeRules(approach_kp_scale=1.0)
    for episode, stops in ((EpisodeRules(), False), (hot, True)):
        log_path = tmp_path / f"drive_{stops}.csv"
        with virtual_cell(profile, config=_stiff_cell_config()) as cell:
            driver = make_driver(
                profile,
                cell,
                gains,
                log_path,
                limits=workspace_limits(profile),
                episode=episode,
                max_duration_s=3.0 if stops else 30.0,
            )
            res = run_driver(driver)
        rows = check_log(log_path, res)
        approach = [r for r in rows if r["phase"] == "approach" and r["kp"] is not None]
        s = episode.approach_kp_scale
        assert all(r["eps"] == 0.0 and r["ki"] == 0.0 for r in approach)
        assert all(math.isclose(r["kp"], 1.88 * s, rel_tol=1e-4) for r in approach)
        if stops:
            assert res.reason is StopReason.FORCE_LIMIT
            trip = next(r for r in rows if int(r["flags"]) & CycleFlag.FORCE_LIMIT)
            assert trip["phase"] in ("approach", "retract")
            assert not any(r["phase"] == "track" for r in rows)
        else:
            assert res.completed, (res.reason, res.detail)


# ------------------------------------------------------------------ the flags


def test_the_flags_turn_the_guard_off():
    """``surftrack-drive --no-guard`` and ``train/evaluate.py --no-guard``; on by default."""
    from surftrack_env.driver.cli import _parser, build_driver
    from train import evaluate

    base = ["--profile", "exp1", "--host", "127.0.0.1", "--dry-run"]
    assert build_driver(_parser().parse_args(base)).config.guard == GuardConfig()
    assert build_driver(_parser().parse_args([*base, "--no-guard"])).config.guard is None
    argv = ["--profiles", "exp1", "--eps", "0.12", "--seeds", "1", "--plant", "servo"]
    cfg = evaluate.build_config(evaluate.build_parser().parse_args([*argv, "--no-guard"]))
    assert cfg.env_kwargs["guard"] is False
    cfg = evaluate.build_config(evaluate.build_parser().parse_args(argv))
    assert "guard" not in cfg.env_kwargs
