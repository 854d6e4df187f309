"""Tuners across cells: the cell draws, observation version 3 (ripple and history), the back-off
rule (env, files, driver) and ``evaluate.py --cells``."""

from __future__ import annotations

import dataclasses
import json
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
    write_dummy_policy,
)

from surftrack_env.cells import (
    CELL_DRAW_SEED,
    DEFAULT_RANDOMIZATION,
    NOMINAL_CELL,
    PLAUSIBLE,
    TRAINING_V1,
    UNKNOWNS,
    CellDraw,
    CellRangeError,
    cell_ranges,
    draw_cells,
)
from surftrack_env.controller import ControllerGains
from surftrack_env.driver.gains import PolicyGains, gain_source
from surftrack_env.env import DEFAULT_RANDOMIZATION as ENV_RANGES
from surftrack_env.env import EnvError, SurfTrackEnv
from surftrack_env.experiments import EXPERIMENTS
from surftrack_env.observation import HISTORY_FIELDS, ObservationBuilder, force_ripple
from surftrack_env.profiles import get_profile
from surftrack_env.tuners import BackoffError, BackoffRule, BackoffTuner, GainPoint, load_tuner

# ------------------------------------------------------------------------------------ draws


def test_draws_are_seeded_in_range_and_prefix_stable():
    a, b = draw_cells(8), draw_cells(8)
    assert a == b and draw_cells(3) == a[:3]
    assert draw_cells(3, seed=1) != a[:3]
    for name, lat in (("training_v1", {1, 2}), ("plausible", {1, 2, 3})):
        r = cell_ranges(base=name)
        cells = draw_cells(40, ranges=r)
        for c in cells:
            for k, v in r.items():
                if isinstance(v[0], (bool, str)):
                    assert getattr(c, k) in v, k
                else:
                    assert v[0] <= getattr(c, k) <= v[1], k
            assert isinstance(c.cmd_latency_cycles, int)
        assert {c.cmd_latency_cycles for c in cells} == lat
    assert cell_ranges(base="training_v1")["stiffness_scale"] == pytest.approx((14 / 19, 20 / 19))
    plausible = draw_cells(40)
    assert {c.cmd_interpolation for c in plausible} == {"hold", "cs8_4ms"}
    assert {c.noise_at_output for c in plausible} == {False, True}


def test_training_v1_reproduces_the_earlier_draws_and_ranges():
    """Old runs reproduce: training_v1's draw is the earlier draw to the bit (values taken from
    the code before the table, CELL_DRAW_SEED, cell 0), and the env's default ranges are the
    earlier ones."""
    c = TRAINING_V1.draw(1, CELL_DRAW_SEED)[0]
    assert (c.stiffness_scale, c.damping_n_s_mm, c.friction) == (
        1.0020252593062424,
        0.03347133732358855,
        0.3548315716384471,
    )
    assert (c.cmd_latency_cycles, c.sensor_noise_scale) == (2, 0.5958768404101578)
    assert (c.cmd_interpolation, c.noise_at_output, c.roughness_scale) == (None, None, None)
    assert DEFAULT_RANDOMIZATION == {
        "stiffness_n_mm": (14.0, 20.0),
        "damping_n_s_mm": (0.02, 0.1),
        "friction": (0.2, 0.4),
        "cmd_latency_cycles": (1, 2),
        "sensor_noise_scale": (0.5, 2.0),
        "force_d_n": (6.0, 15.0),
        "dx_mm": (0.008, 0.016),
    }


def test_the_table_has_a_source_or_an_assumption_for_every_unknown():
    names = [u.name for u in UNKNOWNS]
    assert names[:5] == [
        "stiffness_scale",
        "damping_n_s_mm",
        "friction",
        "cmd_latency_cycles",
        "sensor_noise_scale",
    ]
    assert set(names) == set(PLAUSIBLE.ranges)
    for u in UNKNOWNS:
        assert u.source and u.enters and u.unit, u.name
        assert u.categorical or u.low <= u.high, u.name
    by = {u.name: u for u in UNKNOWNS}
    assert by["damping_n_s_mm"].assumption and by["sensor_noise_scale"].assumption
    # θ_c and the joint poll are controller/link options, not unknowns of the cell
    assert not {"state_feedback", "state_refresh_cycles", "stale_read"} & set(names)
    # training_v1 lies within the plausible set
    for k, v in TRAINING_V1.ranges.items():
        lo, hi = PLAUSIBLE.ranges[k]
        assert lo <= v[0] <= v[1] <= hi, k
    s = PLAUSIBLE.stiffest()
    assert (s.stiffness_scale, s.cmd_latency_cycles) == (2.0, 3) and s.friction is None
    h = PLAUSIBLE.hardest()
    assert (h.friction, h.cmd_interpolation) == (0.76, "cs8_4ms")
    # every cell the table can draw is a cell the env builds (its corners)
    for c in (s, h, NOMINAL_CELL):
        SurfTrackEnv(profile="exp2", plant="servo", cell=c.options("exp2")).close()


def test_the_identification_searches_the_table():
    from agents.identification import SEARCH_SPACE

    assert SEARCH_SPACE["friction"].high == PLAUSIBLE.ranges["friction"][1]
    assert SEARCH_SPACE["cmd_latency_cycles"].high == 3
    assert SEARCH_SPACE["k1_n_mm"].high == pytest.approx(2.0 * 19.0)
    assert SEARCH_SPACE["noise_at_output"].choices == (False, True)


def test_the_env_randomizes_from_a_named_set():
    env = SurfTrackEnv(profile="exp2", plant="servo", randomize=True, randomization="plausible")
    assert "stiffness_scale" in env.randomization and "stiffness_n_mm" not in env.randomization
    ks = set()
    for seed in range(4):
        env.reset(seed=seed)
        o = env._draw_randomized(np.random.default_rng(seed), "exp2")[0]
        assert 0.5 * 39.0 <= o["stiffness_n_mm"] <= 2.0 * 39.0  # the ratio × exp2's nominal
        assert o["cmd_interpolation"] in ("hold", "cs8_4ms") and "roughness_scale" in o
        ks.add(o["stiffness_n_mm"])
    env.close()
    assert len(ks) == 4
    assert SurfTrackEnv(randomization="training_v1").randomization == DEFAULT_RANDOMIZATION
    for bad, match in (
        ("nonesuch", "unknown cell set"),
        ("paper_consistent", "simulated"),
        ({"cmd_interpolation": ["linear"]}, "cmd_interpolation"),
        ({"noise_at_output": [1]}, "noise_at_output"),
    ):
        with pytest.raises(EnvError, match=match):
            SurfTrackEnv(randomization=bad)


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
    # the rule against the bare setting: the force guard off (it would calm the ring itself,
    # tests/test_guard.py)
    env = SurfTrackEnv(
        "exp1",
        plant="servo",
        cell=cell,
        action_mode=tuner.action_mode,
        guard=False,
        **tuner.env_kwargs,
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
            "--robust-cells",
            "1",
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
    # the fair robust choice: made on a cell drawn with the next seed, scored on the drawn ones
    (sel,) = doc["meta"]["robust_cells"]
    assert sel["label"] == "select:cell0"
    assert sel["stiffness_scale"] == draw_cells(1, seed=CELL_DRAW_SEED + 1)[0].stiffness_scale
    cells = {r["cell"] for r in doc["rows"]}
    assert cells == {"nominal", "cell0", "cell1", "select:cell0"}
    fair = [r for r in doc["rows"] if r["controller"] == "robust fixed[other cells]"]
    assert {r["cell"] for r in fair} == {"nominal", "cell0", "cell1"}
    assert doc["meta"]["selections"]["robust fixed[other cells]"]["heldout_03"]
    ns = doc["meta"]["no_survivor"]
    assert ns["n_pairs_total"] == 2 and ns["n_cells"] == 2 and 0 <= ns["n_pairs"] <= 2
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
    assert "engineer's choice" in report and "plausible" in report
    assert "no fixed setting survives" in report and "robust fixed[other cells]" in report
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
    for extra, words in (
        (["--cell-ranges", "cmd_interpolation:[linear]"], ("--cell-ranges", "cmd_interpolation")),
        (["--cell-set", "training_v1", "--cell-ranges", "roughnes:[1, 2]"], ("roughnes",)),
        (["--robust-cells", "-1"], ("--robust-cells",)),
    ):
        rc = main(
            ["--profiles", "exp1", "--grid", "0,0.2", "--cells", "2", *extra, "--out",
             str(tmp_path)]
        )  # fmt: skip
        err = capsys.readouterr().err
        assert rc == 2 and all(w in err for w in words), err


def _grid_rows(table):
    """ResultRows of grid points from {(part, cell, eps): [var or None (a stop)] per seed}."""
    from agents.evaluation.rows import ResultRow

    return [
        ResultRow(
            profile=p, controller=f"grid:{GainPoint(e).label}", seed=i, cell=c, var_n2=v,
            terminated=v is None,
        )
        for (p, c, e), vs in table.items()
        for i, v in enumerate(vs)
    ]  # fmt: skip


def test_the_fair_robust_choice_survives_first_then_minimises_the_worst_case():
    from agents.evaluation.cells import _index, no_survivor, robust_choice

    pts = [GainPoint(0.0), GainPoint(0.3), GainPoint(0.6)]
    by = _index(
        _grid_rows(
            {
                # ε 0: the lowest variance where it survives, but one stop: never chosen
                ("a", "s0", 0.0): [0.01, None],
                ("a", "s1", 0.0): [0.01, 0.01],
                # ε 0.3 survives both, worst 0.5; ε 0.6 survives both, worst 0.2 → ε 0.6
                ("a", "s0", 0.3): [0.1, 0.1],
                ("a", "s1", 0.3): [0.5, 0.5],
                ("a", "s0", 0.6): [0.2, 0.2],
                ("a", "s1", 0.6): [0.15, 0.15],
            }
        )
    )
    assert robust_choice(by, "a", pts, ["s0", "s1"]) == GainPoint(0.6)
    assert robust_choice(by, "a", pts, ["s1"]) == GainPoint(0.0)  # scored only where chosen
    assert robust_choice(by, "a", pts, []) is None
    # no survivor: a pair where every point stops somewhere
    by2 = _index(
        _grid_rows(
            {
                ("a", "c0", 0.0): [None],
                ("a", "c0", 0.6): [0.1],
                ("b", "c0", 0.0): [None],
                ("b", "c0", 0.6): [None],
                ("a", "c1", 0.0): [None],
                ("b", "c1", 0.6): [None],
            }
        )
    )
    ns = no_survivor(by2, ["a", "b"], [GainPoint(0.0), GainPoint(0.6)], ["c0", "c1"])
    assert ns["pairs"] == [["b", "c0"], ["a", "c1"], ["b", "c1"]]
    assert ns["cells_all_parts"] == ["c1"] and ns["cells_some_part"] == ["c0", "c1"]


def test_paper_consistent_keeps_the_cells_the_paper_could_run_on():
    from agents.evaluation.cells import paper_consistent, paper_runs

    assert paper_runs() == [
        ("exp1", 0.0), ("exp1", 0.12), ("exp2", 0.0), ("exp2", 0.15), ("exp2", 0.5)
    ]  # fmt: skip
    # twice the plausible set's stiffest: the paper's ε 0 (K_p·k·Δt ≈ 1.4) cannot hold it
    stiff = dataclasses.replace(PLAUSIBLE.stiffest(), index=0, stiffness_scale=4.0)
    soft = CellDraw(index=1, stiffness_scale=0.8)
    chk = paper_consistent([stiff, soft])
    assert chk.kept == [soft] and list(chk.stops) == ["cell0"]
    (stop,) = chk.stops["cell0"]  # the first run that stopped ends the cell's runs
    assert stop in {f"{e}@{x:g}" for e, x in paper_runs()}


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


# ----------------------------------------------------------------------------- gain limits


def test_a_record_without_limits_keeps_the_legacy_meaning():
    """A model, sidecar, schedule or rule that recorded no (or only some) limits is read with
    LEGACY_LIMITS — the limits the first models were trained with — not the default of the day."""
    from agents.training.sb3_envs import with_legacy_defaults
    from surftrack_env.tuning import LEGACY_LIMITS, TuningError, TuningLimits, recorded_limits

    assert (
        TuningLimits(eps=(0.0, 0.6), kp_scale=(0.4, 1.2), ki_scale=(0.0, 2.0), kd_scale=(0.0, 2.0))
        == LEGACY_LIMITS
    )
    assert recorded_limits(None) is LEGACY_LIMITS
    part = recorded_limits({"eps": [0.0, 0.5]})
    assert part.eps == (0.0, 0.5) and part.kp_scale == LEGACY_LIMITS.kp_scale
    with pytest.raises(TuningError, match="kp_scal"):
        recorded_limits({"kp_scal": [0.1, 1.0]})
    kw = with_legacy_defaults({"action_mode": "eps_gains"})
    assert TuningLimits(**{k: tuple(v) for k, v in kw["tuning_limits"].items()}) == LEGACY_LIMITS
    kw = with_legacy_defaults({"tuning_limits": {"kp_scale": [0.2, 1.2]}})
    assert kw["tuning_limits"]["kp_scale"] == [0.2, 1.2] and kw["tuning_limits"]["eps"] == [
        0.0,
        0.6,
    ]


def test_the_reference_schedules_load_with_their_recorded_limits(tmp_path, monkeypatch):
    """The CMA reference schedules and rule (assets/references) read as recorded; a schedule whose
    record lacks a limit reads the legacy one, so its actions mean what they meant — also once
    the default limits are wider (patched here to K_p × 0.1–1.2)."""
    from surftrack_env.tuners import GainSchedule
    from surftrack_env.tuners.rule import GainRule
    from surftrack_env.tuning import LEGACY_LIMITS, TuningLimits

    wider = ((0.0, 0.6), (0.1, 1.2), (0.0, 2.0), (0.0, 2.0))
    monkeypatch.setattr(TuningLimits.__init__, "__defaults__", wider)
    assert TuningLimits().kp_scale == (0.1, 1.2)  # the default of the day moved

    ref = Path(__file__).resolve().parents[1] / "assets" / "references"
    for name in ("schedule_exp1.json", "schedule_exp2.json"):
        s = GainSchedule.load(ref / name)
        doc = json.loads((ref / name).read_text())
        rec = doc["controller"]["tuning_limits"]
        assert {k: list(v) for k, v in dataclasses.asdict(s.limits).items()} == rec
        assert s.limits == LEGACY_LIMITS
        del doc["controller"]["tuning_limits"]["kp_scale"]
        (tmp_path / name).write_text(json.dumps(doc))
        (tmp_path / name.replace(".json", ".csv")).write_bytes(
            (ref / name.replace(".json", ".csv")).read_bytes()
        )
        s2 = GainSchedule.load(tmp_path / name)
        assert s2.limits == s.limits and np.array_equal(s2.kp, s.kp)
    assert GainRule.load(ref / "rule.json").limits == LEGACY_LIMITS
