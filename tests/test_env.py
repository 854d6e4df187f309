"""SurfTrack-v0: Gymnasium contract, determinism, observations, termination and bad input."""

from __future__ import annotations

import math
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import surftrack_env  # noqa: F401  (registers SurfTrack-v0)
from surftrack_env.env import OBS_DIM, EnvError, SurfTrackEnv
from surftrack_env.episode import Phase
from surftrack_env.profiles import SegmentBuilder
from surftrack_env.reward import LOG_TOTAL_PRIOR, EpisodeReward, RewardConfig
from surftrack_env.sim.cell import LOG_FIELDS, PHASES


def _short(length_mm: float = 16.0):
    """A short bumpy profile: flat, a gentle crest, flat — episodes of ~8 s of travel."""
    turn = np.radians(4.0)
    b = SegmentBuilder().flat(4.0).convex_arc(-turn, radius_mm=30.0)
    b = b.concave_arc(0.0, radius_mm=30.0).flat(length_mm - 8.2)
    return b.build(
        "short", contact_start_mm=2.5, contact_end_mm=length_mm - 1.5, trim_windows_mm=((2.5, 2.8),)
    )


@pytest.fixture(scope="module")
def short_profile():
    return _short()


def test_registered_by_string_entry_point_without_importing_pybullet():
    code = (
        "import sys, gymnasium as gym, surftrack_env; "
        "spec = gym.spec('SurfTrack-v0'); "
        "assert spec.entry_point == 'surftrack_env.env:SurfTrackEnv', spec.entry_point; "
        "assert 'pybullet' not in sys.modules, 'importing surftrack_env started pybullet'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_check_env_passes(short_profile):
    env = SurfTrackEnv(profile=short_profile)
    # the GUI render mode needs a display; rgb_array is checked below
    check_env(env, skip_render_check=True)
    env.close()


def test_same_seed_gives_identical_trajectories(short_profile):
    def rollout(seed):
        env = gym.make("SurfTrack-v0", profile=short_profile, action_mode="eps_gains")
        obs, _ = env.reset(seed=seed)
        out = [obs]
        rng = np.random.default_rng(0)
        for _ in range(12):
            obs, r, term, trunc, _ = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
            out.append(np.append(obs, r))
            if term or trunc:
                break
        env.close()
        return np.concatenate(out)

    a, b, c = rollout(5), rollout(5), rollout(6)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_episode_runs_to_truncation_with_a_complete_log(short_profile):
    env = SurfTrackEnv(profile=short_profile, action_mode="eps")
    obs, info = env.reset(seed=0)
    assert obs.shape == (OBS_DIM,) and env.observation_space.contains(obs)
    assert info["force_d_n"] == 15.0
    a = env.tuning.action_for(env.tuning.base.__class__(eps=0.12, kp=1.88, ki=0.06, kd=0.0022))
    steps, terms = 0, []
    while True:
        obs, _, term, trunc, info = env.step(a.astype(np.float32))
        steps += 1
        terms.append(info["reward_terms"])
        assert set(info["reward_terms"]) == {"force", "smooth", "termination"}
        if term or trunc:
            break
    assert trunc and not term
    assert info["eps"] == pytest.approx(0.12)
    log = env.episode_log()
    assert set(LOG_FIELDS) <= set(log)
    track = log["phase"] == PHASES.index("track")
    assert log["force_meas_n"][track].mean() == pytest.approx(15.0, abs=0.15)
    assert log["phase"][-1] == 3  # lifted off: the log holds the whole run
    # the distance since touchdown saturated (10 mm of a 12 mm track)
    assert obs[5] == pytest.approx(1.0)
    env.close()


def test_actions_map_to_declared_gain_limits(short_profile):
    env = SurfTrackEnv(profile=short_profile, action_mode="eps_gains")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([1.0, -1.0, 1.0, -1.0], dtype=np.float32))
    lim = env.tuning_limits
    assert info["eps"] == pytest.approx(lim.eps[1])
    assert info["kp"] == pytest.approx(1.88 * lim.kp_scale[0])
    assert info["ki"] == pytest.approx(0.06 * lim.ki_scale[1])
    assert info["kd"] == pytest.approx(0.0022 * lim.kd_scale[0])
    env.close()


def test_unstable_cell_terminates_on_the_force_limit(short_profile):
    # the guard off: the termination rule, not the guard, is under test (tests/test_guard.py)
    env = SurfTrackEnv(
        profile=short_profile, action_mode="eps", cell={"stiffness_n_mm": 45.0}, guard=False
    )
    env.reset(seed=0)
    term = False
    for _ in range(60):
        _, _, term, trunc, info = env.step(np.array([-1.0], dtype=np.float32))
        if term or trunc:
            break
    assert term
    assert "limit" in info["termination_reason"] or "contact" in info["termination_reason"]
    # ending early is never cheaper than finishing at the worst force cost
    left = (env.profile.contact_end_mm - info["x_mm"]) / (0.012 * env.decision_interval)
    assert (
        info["reward_terms"]["termination"]
        <= -(env.reward_config.termination_penalty + env.reward_config.force_cost_cap * left) + 1e-9
    )
    assert info["reward_terms"]["force"] >= -env.reward_config.force_cost_cap
    env.close()


def test_log_total_termination_costs_the_rest_of_the_episode_at_the_cap(short_profile):
    """Under ``log_total`` a termination costs what finishing every decision left at the cap
    would: the log of the cost sum grown by cap per decision left."""
    env = SurfTrackEnv(
        profile=short_profile,
        action_mode="eps",
        force_cost="log_total",
        cell={"stiffness_n_mm": 45.0},
        guard=False,
    )
    env.reset(seed=0)
    force_sum = 0.0
    for _ in range(60):
        _, _, term, trunc, info = env.step(np.array([-1.0], dtype=np.float32))
        force_sum += info["reward_terms"]["force"]
        if term or trunc:
            break
    assert term
    cost_sum = LOG_TOTAL_PRIOR * math.exp(-force_sum)  # S₀ + the costs so far
    left = (env.profile.contact_end_mm - info["x_mm"]) / (0.012 * env.decision_interval)
    expected = -(
        env.reward_config.termination_penalty
        + math.log1p(env.reward_config.force_cost_cap * left / cost_sum)
    )
    assert info["reward_terms"]["termination"] == pytest.approx(expected, rel=1e-6)
    env.close()


def test_touchdown_uses_conservative_gains_then_the_initial_action(short_profile):
    env = SurfTrackEnv(profile=short_profile, initial_eps=0.12, approach_kp_scale=0.5)
    env.reset(seed=0)
    log = env.episode_log()
    approach = log["phase"] == Phase.APPROACH
    assert np.allclose(log["kp"][approach], 1.88 * 0.5)
    assert np.allclose(log["eps"][approach], 0.0)
    g = env.cell.gains
    assert g.kp == pytest.approx(1.88) and g.eps == pytest.approx(0.12)
    env.close()


def test_the_first_track_cycle_ran_as_the_approach_did(short_profile):
    """The labelling convention (the phase after the cycle's update): the cycle on which the feed
    starts is the first TRACK one, with the approach's gains and Δx = 0; a gain schedule
    tabulates only the cycles after it (agents.evaluation.rows.tuned_track_mask)."""
    from agents.evaluation.rows import tuned_track_mask

    env = SurfTrackEnv(profile=short_profile, initial_eps=0.12, approach_kp_scale=0.5)
    env.reset(seed=0)
    env.step(np.full(env.action_space.shape, -0.2, dtype=np.float32))
    log = env.episode_log()
    track = np.flatnonzero(log["phase"] == Phase.TRACK)
    first = track[0]
    assert log["kp"][first] == pytest.approx(1.88 * 0.5) and log["eps"][first] == 0.0
    assert log["x_d_mm"][first] == log["x_d_mm"][first - 1]  # no feed in that cycle
    tuned = tuned_track_mask(log["phase"])
    assert np.array_equal(np.flatnonzero(tuned), track[1:])
    g = env.cell.gains
    assert np.allclose(log["eps"][tuned], g.eps) and np.allclose(log["kp"][tuned], g.kp)
    env.close()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"bogus": 1}, "bogus"),
        ({"action_mode": "gains"}, "action_mode"),
        ({"decision_interval": 0}, "decision_interval"),
        ({"force_d_n": -3.0}, "force_d_n"),
        ({"cell": {"stiffnes_n_mm": 10}}, "stiffnes_n_mm"),
        ({"cell": {"stiffness_n_mm": -10}}, "stiffness_n_mm"),
        ({"randomization": {"latency": (0, 1)}}, "latency"),
        ({"profile": "exp9"}, "exp9"),
        ({"render_mode": "video"}, "render_mode"),
        ({"observation_version": 4}, "observation version 4"),
        ({"force_cost": "abs"}, "force_cost"),
        ({"observation_version": "2"}, "observation_version"),
        # a wrong type is the same clear error, not a TypeError from a comparison
        ({"smooth_weight": "0.1"}, "smooth_weight must be a real number in"),
        ({"force_limit_factor": None}, "force_limit_factor"),
        ({"decision_interval": True}, "decision_interval must be an integer"),
        ({"initial_eps": 1.5}, r"initial_eps must be in \[0, 1\]"),
        ({"force_cost_cap": 0.5}, "force_cost_cap"),
    ],
)
def test_bad_arguments_name_the_parameter(kwargs, match):
    expected = TypeError if "bogus" in kwargs else EnvError  # Python's own unknown-keyword error
    with pytest.raises(expected, match=match):
        SurfTrackEnv(**kwargs)


def test_the_set_point_is_limited_by_the_sensors_rated_range():
    from surftrack_env.env import KEYWORD_LIMITS
    from surftrack_env.sensor import SensorConfig
    from surftrack_env.setpoint import FORCE_D_N

    limit = KEYWORD_LIMITS["force_d_n"]
    assert (limit.lo, limit.hi, limit.optional) == (FORCE_D_N.lo, FORCE_D_N.hi, True)
    # the force stop at its factor × F_d inside the HEX-70's rated range: 2.5 × 80 N = 200 N
    assert RewardConfig().force_limit_factor * limit.hi == SensorConfig().range_force_n
    assert SurfTrackEnv(force_d_n=80.0).force_d_override == 80.0
    with pytest.raises(EnvError, match=r"force_d_n must be in \[0\.5, 80\] or None, got 100"):
        SurfTrackEnv(force_d_n=100.0)  # accepted before: its 250 N stop beyond the sensor's range
    # a larger stop factor narrows the set-point: 10 × 30 N = 300 N is beyond ±200 N
    with pytest.raises(EnvError, match=r"force_d_n must be in \[0\.5, 20\].*10 × F_d.*±200 N"):
        SurfTrackEnv(force_d_n=30.0, force_limit_factor=10.0)
    assert SurfTrackEnv(force_d_n=20.0, force_limit_factor=10.0).force_d_override == 20.0


def test_the_log_force_cost_is_the_log_of_the_squared_one(short_profile):
    terms = {}
    for cost in ("squared", "log", "log_total"):
        env = SurfTrackEnv(profile=short_profile, action_mode="eps", force_cost=cost)
        env.reset(seed=3)
        terms[cost] = [env.step(np.array([0.2], np.float32))[4]["reward_terms"] for _ in range(8)]
        env.close()
    sq = np.array([t["force"] for t in terms["squared"]])
    lg = np.array([t["force"] for t in terms["log"]])
    assert np.all(sq < 0)  # the same physics: the same intervals, costed two ways
    np.testing.assert_allclose(lg, -np.log(np.maximum(-sq, 1e-3)), rtol=1e-9)
    assert [t["smooth"] for t in terms["log"]] == [t["smooth"] for t in terms["squared"]]
    # log_total: the change of ln(S₀ + the cost so far); the sum telescopes to the total
    el = np.array([t["force"] for t in terms["log_total"]])
    s_k = LOG_TOTAL_PRIOR + np.cumsum(-sq)
    np.testing.assert_allclose(el, -np.log(s_k / np.r_[LOG_TOTAL_PRIOR, s_k[:-1]]), rtol=1e-9)
    assert el.sum() == pytest.approx(-math.log(s_k[-1] / LOG_TOTAL_PRIOR))


def test_bad_actions_are_refused(short_profile):
    env = SurfTrackEnv(profile=short_profile, action_mode="eps_gains")
    env.reset(seed=0)
    with pytest.raises(EnvError, match="NaN"):
        env.step(np.array([0.0, np.nan, 0.0, 0.0], dtype=np.float32))
    with pytest.raises(EnvError, match=r"\[-1, 1\]"):
        env.step(np.array([0.0, 3.0, 0.0, 0.0], dtype=np.float32))
    with pytest.raises(EnvError, match="shape"):
        env.step(np.array([0.0], dtype=np.float32))
    env.close()


def test_unreachable_profile_fails_at_reset_with_a_reason(short_profile):
    env = SurfTrackEnv(profile=short_profile, cell={"p_B_workpiece_m": (1.3, 0.05, 0.3)})
    with pytest.raises(ValueError, match="cannot reach"):
        env.reset(seed=0)


def test_rgb_array_render(short_profile):
    env = SurfTrackEnv(profile=short_profile, render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert img.std() > 1.0  # not a blank frame
    env.close()


def test_generator_profiles_and_randomization_never_use_reserved_sets():
    env = SurfTrackEnv(profile="generator", randomize=True)
    reserved = env._generator.reserved_sha256()
    seen: set[str] = set()
    parts: set[int] = set()
    for seed in range(3):
        _, info = env.reset(seed=seed)
        assert env.profile.sha256 not in reserved
        seen.add(env.profile.sha256)
        assert 6.0 <= info["force_d_n"] <= 15.0
        assert 14.0 <= info["cell"]["stiffness_n_mm"] <= 20.0
        parts.add(info["cell"]["part_seed"])  # a new printed part every episode
        assert env.cell.part is not None and env.cell.part.spec.seed == info["cell"]["part_seed"]
    assert len(seen) == 3 and len(parts) == 3 and 0 not in parts
    env.close()


def test_realism_switch_and_the_experiments_stiffness(short_profile):
    """as_printed (default) serves the printed part and the experiment's series stiffness; ideal
    serves the CAD with the ideal cell's constant stiffness; a fixed part seed can be asked for."""
    env = SurfTrackEnv(profile=short_profile, action_mode="eps")
    env.reset(seed=0)
    assert env.cell.config.realism == "as_printed" and env.cell.part is not None
    assert env.cell.config.contact.stiffness_n_mm == 19.0  # exp1's (experiments.py)
    env.close()
    env = SurfTrackEnv(profile=short_profile, action_mode="eps", settings="exp2")
    env.reset(seed=0)
    assert env.cell.config.contact.stiffness_n_mm == 39.0
    env.close()
    env = SurfTrackEnv(profile=short_profile, action_mode="eps", realism="ideal")
    env.reset(seed=0)
    assert env.cell.part is None and env.cell.config.sensor.resolution_force_n == 0.1
    env.close()
    env = SurfTrackEnv(profile=short_profile, action_mode="eps", cell={"part_seed": 5})
    env.reset(seed=0)
    assert env.cell.part.spec.seed == 5
    env.close()
    with pytest.raises(EnvError, match="realism"):
        SurfTrackEnv(profile=short_profile, realism="cad")
    with pytest.raises(EnvError, match="part_seed"):
        SurfTrackEnv(profile=short_profile, cell={"part_seed": -3})


def test_episode_reward_prices_a_decision():
    """The reward's arithmetic on its own: a 2 % RMS force error costs 1, the cap bounds a
    decision, a termination charges every decision left at the cap, and ``log_total`` charges
    the change of ln(S₀ + S) (reset per episode)."""
    squared = EpisodeReward(RewardConfig())
    unit_n2 = (0.02 * 15.0) ** 2
    assert squared.force(unit_n2, 15.0) == pytest.approx(-1.0)
    assert squared.force(1e9, 15.0) == -squared.config.force_cost_cap
    assert squared.smooth(np.array([0.1, 0.2])) == pytest.approx(-0.05 * 0.05)
    assert squared.termination(3.0) == pytest.approx(-(200.0 + 3 * 100.0))
    total = EpisodeReward(RewardConfig(force_cost="log_total"))
    assert total.force(unit_n2, 15.0) == pytest.approx(
        -math.log((LOG_TOTAL_PRIOR + 1) / LOG_TOTAL_PRIOR)
    )
    assert total.cost_sum == pytest.approx(LOG_TOTAL_PRIOR + 1)
    total.reset()
    assert total.cost_sum == LOG_TOTAL_PRIOR
    with pytest.raises(ValueError, match="force_cost must be one of"):
        RewardConfig(force_cost="abs")
    env = SurfTrackEnv()  # the env's keyword defaults are the config's
    assert env.reward_config == RewardConfig()
    env.close()
