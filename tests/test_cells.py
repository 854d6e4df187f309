"""Tuners across cells: the cell draws, observation version 3 (ripple and history), the back-off
rule (env, files, driver) and ``evaluate.py --cells``."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from _driver_fixtures import (
    check_commands,
    check_log,
    make_driver,
    run_driver,
    short_profile,
    virtual_cell,
    write_dummy_policy,
)

from surftrack_env.cells import (
    DEFAULT_RANDOMIZATION,
    NOMINAL_CELL,
    CellRangeError,
    cell_ranges,
    draw_cells,
)
from surftrack_env.controller import ControllerGains
from surftrack_env.driver.gains import PolicyGains, gain_source
from surftrack_env.env import DEFAULT_RANDOMIZATION as ENV_RANGES
from surftrack_env.env import SurfTrackEnv
from surftrack_env.experiments import EXPERIMENTS
from surftrack_env.observation import HISTORY_FIELDS, ObservationBuilder, force_ripple
from surftrack_env.profiles import get_profile
from surftrack_env.tuners import BackoffError, BackoffRule, BackoffTuner, GainPoint, load_tuner

# ------------------------------------------------------------------------------------ draws


def test_draws_are_seeded_in_range_and_prefix_stable():
    a, b = draw_cells(8), draw_cells(8)
    assert a == b and draw_cells(3) == a[:3]
    assert draw_cells(3, seed=1) != a[:3]
    r = cell_ranges()
    assert r["stiffness_scale"] == pytest.approx((14 / 19, 20 / 19))
    for c in a:
        for k, (lo, hi) in r.items():
            assert lo <= getattr(c, k) <= hi, k
        assert isinstance(c.cmd_latency_cycles, int)
    assert {c.cmd_latency_cycles for c in draw_cells(20)} == {1, 2}


def test_a_draw_scales_the_stiffness_to_the_settings():
    c = draw_cells(1)[0]
    o1, o2 = c.options("exp1"), c.options("exp2")
    assert o1["stiffness_n_mm"] / o2["stiffness_n_mm"] == pytest.approx(
        EXPERIMENTS["exp1"].series_stiffness_n_mm / EXPERIMENTS["exp2"].series_stiffness_n_mm
    )
    assert o1["cmd_latency_cycles"] == c.cmd_latency_cycles and NOMINAL_CELL.options("exp1") == {}
    assert ENV_RANGES is DEFAULT_RANDOMIZATION  # training draws from the same table


@pytest.mark.parametrize(
    "n, ranges",
    [(-1, None), (1.5, None), (2, {"friction": (0.5, 0.1)}), (2, {"friction": (0.1, 0.2)})],
)
def test_bad_draws_are_refused(n, ranges):
    with pytest.raises(CellRangeError):
        draw_cells(n, ranges=ranges)
    with pytest.raises(CellRangeError, match="unknown cell range"):
        cell_ranges({"stifness": (1, 2)})


# ------------------------------------------------------------------------------ observation


def test_force_ripple_ignores_the_trend():
    t = np.arange(25.0)
    assert force_ripple(15.0 + 0.1 * t) == pytest.approx(0.0, abs=1e-12)
    ring = 15.0 + 0.1 * t + 2.0 * np.sin(2 * np.pi * t / 20)
    assert force_ripple(ring) == pytest.approx(2.0 / math.sqrt(2), rel=0.15)
    assert force_ripple([15.0, 16.0]) == 0.0


def test_observation_v3_stacks_three_decisions():
    prof = get_profile("exp1")
    ob = ObservationBuilder(3)
    rng = np.random.default_rng(0)
    seen = []
    for i in range(5):
        f = 15 + rng.normal(0, 0.2 * (i + 1), 25)
        a = np.array([0.1 * i, -0.1 * i, 0.0, 0.0])
        seen.append(ob(f, 30.0 + i, 0.0, prof, a, 15.0, 0.012))
    assert all(o.shape == (38,) for o in seen)
    assert np.all(seen[0][23:] == 0) and np.all(seen[1][28:] == 0)
    last = seen[4]
    for k in range(3):  # newest first
        assert np.allclose(last[23 + 5 * k : 28 + 5 * k], seen[3 - k][list(HISTORY_FIELDS)])
    ob.reset()
    again = ob(15 + np.zeros(25), 30.0, 0.0, prof, np.zeros(4), 15.0, 0.012)
    assert np.all(again[23:] == 0)


# ------------------------------------------------------------------------------- back-off


def _obs(ripple: float) -> np.ndarray:
    o = np.zeros(38, dtype=np.float32)
    o[22] = ripple
    return o


def test_backoff_backs_off_on_ripple_and_creeps_back():
    rule = BackoffRule(GainPoint(0.2, 1.0), ripple_threshold=0.03, back_off=0.7, floor=0.5)
    g = rule.step(1.0, _obs(0.1))
    assert g == pytest.approx(0.7)
    g = rule.step(g, _obs(0.1))
    assert g == pytest.approx(0.5)  # the floor
    assert rule.step(0.5, _obs(0.01)) == pytest.approx(0.51)
    assert rule.step(1.0, _obs(0.0)) == 1.0  # never above the guarded setting
    p = rule.gains_at(0.5)
    assert (p.eps, p.kp_scale, p.ki_scale) == pytest.approx((0.2, 0.5, 0.5))
    with pytest.raises(BackoffError, match="observation version 3"):
        rule.step(1.0, np.zeros(22))


def test_backoff_file_round_trip_and_errors(tmp_path):
    rule = BackoffRule(GainPoint(0.3, 0.8), ripple_threshold=0.05, decision_interval=20)
    path = rule.save(tmp_path / "b.json")
    t = load_tuner(path)
    assert (
        isinstance(t, BackoffTuner) and t.rule == rule and t.env_kwargs["decision_interval"] == 20
    )
    doc = json.loads(path.read_text())
    for field, edit in [
        ("back_off", {"back_off": 1.5}),
        ("base.kp_scale", {"base": {"eps": 0.3, "kp_scale": 5.0}}),
        ("nonsense", {"nonsense": 1}),
        ("schema", {"schema": "x"}),
    ]:
        bad = tmp_path / f"{field}.json"
        bad.write_text(json.dumps({**doc, **edit}))
        with pytest.raises(BackoffError) as ei:
            BackoffRule.load(bad)
        assert ei.value.field == field


def _episode_var(tuner, cell) -> tuple[float, float]:
    env = SurfTrackEnv(
        "exp1", plant="servo", cell=cell, action_mode=tuner.action_mode, **tuner.env_kwargs
    )
    obs, _ = env.reset(seed=1000)
    tuner.reset(env)
    done = False
    gs = []
    while not done:
        obs, _, term, trunc, _ = env.step(tuner.act(obs))
        done = term or trunc
        gs.append(getattr(tuner, "g", 1.0))
    log = env.episode_log()
    env.close()
    return float(np.var(log["force_meas_n"][log["phase"] == 1])), min(gs)


def test_backoff_calms_a_ringing_cell_and_costs_nothing_on_the_nominal():
    """The paper's exp1 gains ring on a 2-cycle command latency (docs/physics.md); the rule
    guarding the same setting backs off, and on the nominal cell it changes almost nothing."""
    point = GainPoint(0.12, 1.0)
    fixed = load_tuner(point)
    ring = {"cmd_latency_cycles": 2}
    v_fixed, _ = _episode_var(fixed, ring)
    v_back, g_min = _episode_var(load_tuner(BackoffRule(point)), ring)
    assert v_fixed > 10 * v_back and g_min < 1.0
    v_nom_fixed, _ = _episode_var(load_tuner(point), {})
    v_nom_back, _ = _episode_var(load_tuner(BackoffRule(point)), {})
    assert v_nom_back < 1.2 * v_nom_fixed


def test_backoff_runs_in_the_driver_on_observation_v3(tmp_path):
    tuner = load_tuner(BackoffRule(GainPoint(0.12, 1.0)))
    source = gain_source(tuner, ControllerGains.paper_exp1())
    assert isinstance(source, PolicyGains) and source.observation_version == 3
    seen: list[np.ndarray] = []
    policy = source.policy

    class _Recording:
        tuning = policy.tuning
        tuner_env_kwargs = policy.tuner_env_kwargs

        def __call__(self, obs):
            seen.append(np.array(obs))
            return policy(obs)

    prof = short_profile(3.0)
    with virtual_cell(prof) as cell:
        driver = make_driver(prof, cell, PolicyGains(_Recording()), tmp_path / "d.csv")
        res = run_driver(driver)
        check_commands(cell, driver.limits)
    assert res.completed, (res.reason, res.detail)
    check_log(tmp_path / "d.csv", res)
    assert len(seen) >= 3 and all(o.shape == (38,) for o in seen)
    # the driver's history is its own previous observations, as in the env
    assert np.allclose(seen[2][23:28], seen[1][list(HISTORY_FIELDS)])


def test_a_v3_onnx_policy_runs_in_the_driver(tmp_path):
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnx")
    from surftrack_env.tuners.onnx_policy import OnnxPolicy

    path = write_dummy_policy(tmp_path, np.array([-0.6, 0.0, 0.0, 0.0]), observation_version=3)
    source = PolicyGains(OnnxPolicy.load(path))
    assert source.observation_version == 3
    prof = short_profile(3.0)
    with virtual_cell(prof) as cell:
        driver = make_driver(prof, cell, source, tmp_path / "d.csv")
        res = run_driver(driver)
    assert res.completed, (res.reason, res.detail) and source.decisions >= 3


# ----------------------------------------------------------------------- evaluate --cells


def test_evaluate_across_cells(tmp_path):
    from train.evaluate import main

    out = tmp_path / "cells"
    rc = main(
        [
            "--profiles",
            "heldout:3",
            "--eps",
            "0.15",
            "--grid",
            "0.15,0.45",
            "--cells",
            "2",
            "--seeds",
            "1",
            "--plant",
            "servo",
            "--jobs",
            "1",
            "--no-progress",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    doc = json.loads((out / "results.json").read_text())
    assert [c["label"] for c in doc["meta"]["cells"]] == ["cell0", "cell1"]
    assert doc["meta"]["cells"][0] == {**draw_cells(2)[0].to_dict(), "label": "cell0"}
    cells = {r["cell"] for r in doc["rows"]}
    assert cells == {"nominal", "cell0", "cell1"}
    summ = doc["meta"]["summary"]
    assert summ["engineer's choice"]["geo_vs_engineer"] == pytest.approx(1.0)
    assert summ["oracle[part,cell]"]["geo_vs_engineer"] <= 1.0 + 1e-9
    assert summ["backoff[engineer's choice]"]["n_pairs"] == 2
    # the engineer's choice is the nominal cell's best grid point, run unchanged on the cells
    eng = doc["meta"]["selections"]["engineer's choice"]["heldout_03"]
    nominal = {
        r["controller"]: r["var_n2"]
        for r in doc["rows"]
        if r["cell"] == "nominal" and r["role"] == "grid"
    }
    assert nominal[f"grid:{eng}"] == min(nominal.values())
    report = (out / "report.md").read_text()
    assert "engineer's choice" in report and "domain-randomisation" in report
    assert (out / "plots" / "variance_vs_stiffness.png").is_file()


def test_evaluate_across_cells_needs_a_grid(tmp_path, capsys):
    from train.evaluate import main

    rc = main(["--profiles", "exp1", "--eps", "0", "--cells", "2", "--out", str(tmp_path)])
    assert rc == 2 and "grid" in capsys.readouterr().err
    rc = main(
        ["--profiles", "exp1", "--grid", "0,0.2", "--cells", "2", "--cell-ranges",
         "friction:[0.5, 0.1]", "--out", str(tmp_path)]
    )  # fmt: skip
    assert rc == 2 and "friction" in capsys.readouterr().err


def test_surftrack_drive_runs_a_backoff_file_dry(tmp_path):
    from _driver_fixtures import dry_run_tuner_file

    path = BackoffRule(GainPoint(0.12, 1.0)).save(tmp_path / "backoff.json")
    (tmp_path / "bad.json").write_text(json.dumps({**json.loads(path.read_text()), "floor": 0}))
    out, header, summary = dry_run_tuner_file(tmp_path, "--backoff", path, tmp_path / "bad.json")
    assert out.returncode == 2 and "floor" in out.stderr
    assert summary["reason"] == "completed" and header["gains"]["name"].startswith("backoff")
    assert header["gains"]["observation_version"] == 3


def test_a_schedule_share_is_measured_against_its_own_policy(tmp_path):
    from agents.evaluation.cells import ENGINEER, schedule_shares
    from agents.evaluation.controllers import ControllerSpec
    from agents.evaluation.rows import ResultRow

    run = tmp_path / "ppo_1"
    sched = tmp_path / "schedule_exp1.json"
    sched.write_text(json.dumps({"source": {"model_path": str(run / "best_model.zip")}}))
    policy = ControllerSpec(kind="sb3", path=str(run), role="learned", label="ppo")
    other = ControllerSpec(kind="sb3", path=str(tmp_path / "other"), role="learned", label="x")
    spec = ControllerSpec(kind="schedule", path=str(sched), role="learned", label="sched")
    var = {ENGINEER: 0.1, "ppo": 0.05, "sched": 0.1 * 0.5**0.5, "x": 0.01}
    rows = [
        ResultRow(profile="exp1", controller=lab, seed=0, cell=c, var_n2=v)
        for c in ("nominal", "cell0")
        for lab, v in var.items()
    ]
    (e,) = schedule_shares(rows, [other, policy, spec], ["cell0"])
    assert e["policy"] == "ppo" and e["parts"] == ["exp1"]
    assert e["drawn"]["share"] == pytest.approx(0.5)
    assert e["drawn"]["policy_vs_engineer"] == pytest.approx(0.5)
