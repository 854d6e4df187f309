"""The curvature rule: its file and formula (surftrack_env/tuners/rule.py), its optimisation over training
profiles (train/optimize_rule.py, agents/searches/rule_opt.py) with a tiny budget on short generated
parts, and the rule as a controller in evaluate.py and in the real driver (virtual cell).

Episodes run at Δx = 0.048 mm per cycle (``FAST_ENV``) on 40–45 mm parts; the numbers are not
results.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from conftest import FAST_ENV, episode_var, result_rows, short_flat_profile

import surftrack_env  # noqa: F401  (registers SurfTrack-v0)
from agents.evaluation.controllers import ModelLoadError, parse_controller, preflight
from agents.evaluation.rollout import make_env_kwargs
from agents.searches.cma_search import CmaSettings
from agents.searches.rule_opt import RuleOptConfig, RuleSpace, optimize_rule, training_profiles
from surftrack_env.controller import ControllerGains
from surftrack_env.episode import EpisodeRules
from surftrack_env.observation import OBS_DIM
from surftrack_env.profiles import GeneratorConfig, committed_checksums
from surftrack_env.tuners.rule import (
    FEATURES,
    GainRule,
    OutputLaw,
    RuleError,
    RulePolicy,
    RuleTuner,
)
from surftrack_env.tuning import TuningLimits, TuningSpace

FAST = FAST_ENV
SHORT_GEN = GeneratorConfig(length_mm=(40.0, 45.0))


def make_rule(**kw) -> GainRule:
    args = {
        "features": ("abs_kappa", "abs_kappa_ahead"),
        "outputs": {
            "eps": OutputLaw(0.1, (0.4, 0.0)),
            "kp_scale": OutputLaw(1.0, (0.0, -0.5)),
            "ki_scale": OutputLaw(1.0, (0.0, 0.0)),
            "kd_scale": OutputLaw(1.0, (0.0, 0.0)),
        },
        "limits": TuningLimits(),
        "decision_interval": 25,
    }
    args.update(kw)
    return GainRule(**args)


def obs_with(kappa_r: float = 0.0, ahead: tuple = (0.0, 0.0, 0.0), noise: float = 0.0):
    o = np.zeros(OBS_DIM, dtype=np.float32)
    o[8] = kappa_r
    o[12:15] = ahead
    if noise:
        rng = np.random.default_rng(0)
        o[:7] = rng.normal(0, noise, 7)
        o[15:21] = rng.normal(0, noise, 6)
    return o


def test_a_rule_may_read_the_print_layer_height():
    r = make_rule(
        features=("layer_height",),
        outputs={
            "eps": OutputLaw(0.55, (-0.5,)),
            **{k: OutputLaw(1.0, (0.0,)) for k in ("kp_scale", "ki_scale", "kd_scale")},
        },
    )
    side, layered = obs_with(), obs_with()
    layered[21] = 0.2 / 0.3  # a 0.2 mm layer
    assert r.values(side)[0] == pytest.approx(0.55)
    assert r.values(layered)[0] == pytest.approx(0.55 - 0.5 * 0.2 / 0.3)
    with pytest.raises(RuleError, match="observation version 2"):
        r.values(side[:21])  # a version-1 observation has no layer height
    with pytest.raises(RuleError, match="SurfTrack observation"):
        r.values(side[:20])


def test_rule_follows_its_formula_and_only_the_cad_features():
    r = make_rule()
    v = r.values(obs_with(0.25, (0.0, -0.5, 0.1)))  # |κr|/0.5 = 0.5; max |ahead|/0.5 = 1
    assert v == pytest.approx([0.1 + 0.4 * 0.5, 1.0 - 0.5, 1.0, 1.0])
    assert r.values(obs_with(1.0))[0] == pytest.approx(0.6)  # clipped at the ε limit
    base = ControllerGains.paper_exp1()
    space = TuningSpace("eps_gains", base, r.limits)
    o = obs_with(0.2, (0.1, 0.2, 0.3))
    np.testing.assert_allclose(space.values(r.action(o)), r.values(o), atol=1e-12)
    # forces, progress, height, actions and set-points do not enter
    np.testing.assert_array_equal(r.action(obs_with(0.2, (0.1, 0.2, 0.3), noise=0.5)), r.action(o))
    assert set(FEATURES) >= set(r.features)
    # the driver's policy: same action, gains through the experiment's base gains
    pol = RulePolicy(r, base)
    a, g = pol(o)
    np.testing.assert_array_equal(a, r.action(o))
    assert g == space.gains(a) and pol.tuner_env_kwargs["decision_interval"] == 25
    from surftrack_env.driver.gains import PolicyGains

    src = PolicyGains(pol)
    assert src.decision_interval == 25 and src.decide(o) == g


def test_rule_file_round_trip_and_errors(tmp_path: Path):
    r = make_rule(source={"command": "x"})
    p = r.save(tmp_path / "rule.json")
    q = GainRule.load(p)
    o = obs_with(-0.3, (0.2, -0.1, 0.0))
    np.testing.assert_array_equal(q.values(o), r.values(o))
    assert q.features == r.features and q.source == {"command": "x"}
    doc = json.loads(p.read_text())

    def bad(edit, field):
        d = json.loads(json.dumps(doc))
        edit(d)
        f = tmp_path / "bad.json"
        f.write_text(json.dumps(d))
        with pytest.raises(RuleError) as ei:
            GainRule.load(f)
        assert ei.value.field.startswith(field), ei.value
        return ei.value

    bad(lambda d: d.update(schema="surftrack-gain-rule/0"), "schema")
    e = bad(lambda d: d["features"].update(curl="x"), "features")
    assert "valid:" in str(e)
    bad(lambda d: d["outputs"]["eps"]["coef"].update(abs_sin_phi=1.0), "outputs.eps.coef")
    bad(lambda d: d["outputs"].pop("kd_scale"), "outputs")
    bad(lambda d: d["outputs"]["eps"].update(bias=float("nan")), "outputs.eps.bias")
    bad(lambda d: d["outputs"].update(gain=d["outputs"]["eps"]), "outputs.gain")
    bad(lambda d: d.update(tuning_limits={"eps": [0.5, 0.1]}), "tuning_limits")
    bad(lambda d: d.update(decision_interval=0), "decision_interval")
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(RuleError, match="not valid JSON"):
        GainRule.load(tmp_path / "junk.json")
    # mode "eps": only the ε output
    eps_rule = GainRule(("abs_kappa",), {"eps": OutputLaw(0.2, (0.1,))}, action_mode="eps")
    assert eps_rule.action(obs_with(0.1)).shape == (1,)
    with pytest.raises(RuleError, match="outputs"):
        GainRule(("abs_kappa",), {"eps": OutputLaw(0.2, (0.1,))})
    # evaluate.py's controller spec, checked before simulating
    assert parse_controller("rule:" + str(p)).kind == "rule"
    (spec,) = preflight([parse_controller(f"rule:{p}")])
    assert spec.label == f"rule:{p}" and spec.env_kwargs["decision_interval"] == 25
    with pytest.raises(ModelLoadError, match="outputs"):
        f = tmp_path / "bad2.json"
        f.write_text(json.dumps({**doc, "outputs": {}}))
        preflight([parse_controller(f"rule:{f}")])


def test_rule_tuner_runs_in_the_env():
    prof = short_flat_profile()
    tuner = RuleTuner(make_rule())
    env = gym.make("SurfTrack-v0", **make_env_kwargs(FAST, tuner, prof))
    obs, _ = env.reset(seed=0)
    tuner.reset(env.unwrapped)
    done = False
    while not done:
        want = tuner.rule.values(obs)
        obs, _, term, trunc, info = env.step(tuner.act(obs))
        got = [info["eps"], info["kp"] / 1.88, info["ki"] / 0.06, info["kd"] / 0.0022]
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
        done = term or trunc
    other = gym.make("SurfTrack-v0", profile=prof, tuning_limits={"eps": [0, 1]}, **FAST)
    other.reset(seed=0)
    with pytest.raises(RuleError, match="limits"):
        tuner.reset(other.unwrapped)
    env.close()
    other.close()


def test_rule_space_round_trip():
    sp = RuleSpace(("abs_kappa", "kappa_ahead"), ("eps", "kp_scale"), TuningLimits())
    assert sp.dim == 6
    x = np.array([1.0, -1.0, 0.5, -1.0, 0.0, 1.0])
    r = sp.rule(x)
    assert r.outputs["eps"].bias == 0.6 and r.outputs["eps"].coef == (-0.6, 0.3)
    assert r.outputs["kp_scale"].bias == 0.4 and r.outputs["ki_scale"] == OutputLaw(1.0, (0, 0))
    c = sp.params({"eps": 0.3})
    assert sp.rule(c).outputs["eps"] == OutputLaw(pytest.approx(0.3), (0.0, 0.0))
    with pytest.raises(RuleError, match="unknown feature"):
        RuleSpace(("curl",), ("eps",), TuningLimits())
    with pytest.raises(RuleError, match="free outputs"):
        RuleSpace(("abs_kappa",), ("kq",), TuningLimits())


@pytest.fixture(scope="module")
def rule_run(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("cma_rule")
    cfg = RuleOptConfig(
        n_profiles=2,
        n_test_profiles=1,
        seeds=(0,),
        test_seeds=(1000,),
        start_grid=(0.2, 0.4),
        settings=CmaSettings(budget=4, popsize=4, seed=1),
        env_kwargs=dict(FAST),
        generator=SHORT_GEN,
    )
    return out, optimize_rule(cfg, out, progress=False, command="pytest")


def test_optimize_rule_trains_on_training_draws_only(rule_run):
    out, res = rule_run
    assert res["status"] == "finished" and res["cma"]["generations"] == 1
    reserved = committed_checksums()
    names = [p["name"] for p in res["training_profiles"]] + [
        p["name"] for p in res["test_profiles"]
    ]
    assert all(n.startswith("train:") and "wave" not in n for n in names)
    shas = [p["sha256"] for p in res["training_profiles"] + res["test_profiles"]]
    assert not set(shas) & reserved and len(set(shas)) == len(shas)
    train = training_profiles(2, res["config"]["families"], 0, generator=SHORT_GEN)
    assert [p.sha256 for p in train] == shas[:2]
    rule = GainRule.load(out / "rule.json")
    assert rule.source["mean_log_cost"] == pytest.approx(res["cma"]["best_mean_log_cost"])
    assert rule.decision_interval == 25
    # the score is the mean ln(var/F_d²) of the saved rule over the training episodes
    tuner = RuleTuner(rule)
    logs = [math.log(episode_var(tuner, p, 0) / 15.0**2) for p in train]
    assert float(np.mean(logs)) == pytest.approx(res["cma"]["best_mean_log_cost"], rel=1e-9)
    t = res["test"]
    assert t["rule"]["geo_mean_ratio_to_best_fixed_eps"] == pytest.approx(
        math.exp(t["rule"]["mean_log_cost"] - t["best_fixed_eps"]["mean_log_cost"])
    )


def test_rule_config_refuses_heldout_family():
    from surftrack_env.profiles import ProfileError

    with pytest.raises(ProfileError, match="held out"):
        RuleOptConfig(families=("segments", "wave")).check()
    with pytest.raises(RuleError, match="env-kwargs"):
        RuleOptConfig(env_kwargs={"profile": "exp1"}).check()


def test_evaluate_runs_the_rule(rule_run, tmp_path):
    from train import evaluate

    out, _ = rule_run
    csv = tmp_path / "short22.csv"
    prof = short_flat_profile()
    prof.to_csv(csv)
    argv = [
        *("--profiles", str(csv), "--eps", "0.3", "--seeds", "1", "--seed-offset", "1000"),
        *("--rule", str(out / "rule.json"), "--env-kwargs", "dx_mm:0.048", "--jobs", "1"),
        *("--no-progress", "--out", str(tmp_path / "eval")),
    ]
    assert evaluate.main(argv) == 0
    rows = {r["controller"]: r for r in result_rows(tmp_path / "eval")}
    row = rows[f"rule:{out / 'rule.json'}"]
    assert row["var_n2"] == pytest.approx(
        episode_var(RuleTuner.load(out / "rule.json"), prof, 1000), rel=1e-9
    )
    assert not row["terminated"]


# the rule on the (virtual) cell


def test_drive_cli_runs_a_rule_against_the_virtual_cell(tmp_path):
    from _driver_fixtures import dry_run_tuner_file

    rule_path = make_rule().save(tmp_path / "rule.json")
    (tmp_path / "bad.json").write_text(json.dumps({**make_rule().to_dict(), "outputs": {}}))
    out, header, summary = dry_run_tuner_file(tmp_path, "--rule", rule_path, tmp_path / "bad.json")
    assert out.returncode == 2 and "outputs" in out.stderr
    assert summary["reason"] == "completed" and header["gains"]["name"].startswith("rule")
    assert header["gains"]["decision_interval"] == 25


def test_driver_decides_with_the_rule_on_the_virtual_cell(tmp_path):
    """The real driver's loop (virtual cell, real time ≈ 5 s) takes the rule's decisions."""
    import itertools

    from _driver_fixtures import check_log, make_driver, run_driver, short_profile, virtual_cell

    from surftrack_env.driver.gains import PolicyGains
    from surftrack_env.driver.loop import CycleFlag

    profile = short_profile(3.0)
    rule = make_rule()
    src = PolicyGains(RulePolicy(rule, ControllerGains.paper_exp1()))
    log_path = tmp_path / "drive.csv"
    with virtual_cell(profile) as cell:
        driver = make_driver(profile, cell, src, log_path, episode=EpisodeRules(settle_s=0.2))
        res = run_driver(driver)
    assert res.completed, (res.reason, res.detail)
    rows = check_log(log_path, res)
    decisions = [r["cycle"] for r in rows if r["flags"] & CycleFlag.DECISION]
    assert len(decisions) >= 3 and all(b - a == 25 for a, b in itertools.pairwise(decisions))
    # ε = 0.1 + 0.4·|κ·r|/0.5: 0.1 on the straights, up to κ·r = 7/30 on the 30 mm arcs (the
    # chord curvature of eq. (1) takes values in between where an arc ends mid-chord)
    # (the first TRACK cycle is the one the feed starts on: it still ran with the approach's gains)
    track = [r["eps"] for r in rows if r["phase"] == "track"][1:]
    assert min(track) == pytest.approx(0.1, abs=1e-6)
    assert max(track) == pytest.approx(0.1 + 0.4 * (7 / 30) / 0.5, abs=2e-3)
    assert abs(res.track["mean_n"] - 15.0) < 0.5
