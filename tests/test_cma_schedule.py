"""CMA-ES over a per-profile knot schedule (train/optimize_schedule.py, agents/searches/schedule_opt.py)
and the shared loop (agents/searches/cma_search.py), with tiny budgets on a 22 mm flat profile.

Episodes run at Δx = 0.048 mm per cycle (4× the paper's feed, ``FAST_ENV``) so that a whole
search takes seconds; the numbers are not results.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import FAST_ENV, episode_var, result_rows, short_flat_profile

from agents.searches.cma_search import (
    CmaError,
    CmaSettings,
    EpisodeScore,
    EpisodeTask,
    penalised_variance,
    run_cma,
    score_episode,
)
from agents.searches.schedule_opt import (
    CellInfo,
    KnotSpace,
    ScheduleOptConfig,
    ScheduleOptError,
    optimize_schedule,
)
from surftrack_env.controller import ControllerGains
from surftrack_env.profiles import get_profile
from surftrack_env.tuners.fixed import FixedGainsTuner
from surftrack_env.tuners.schedule import GainSchedule, ScheduleTuner
from surftrack_env.tuning import TuningLimits

FAST = FAST_ENV


@pytest.fixture(scope="module")
def short_csv(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("prof") / "short22.csv"
    short_flat_profile().to_csv(path)
    return path


def cell_info(dx_mm: float = 0.012) -> CellInfo:
    return CellInfo(ControllerGains.paper_exp1(), 15.0, dx_mm, 0.01, 25)


# ---------------------------------------------------------------------------------------------
# CMA-ES loop (synthetic objective, no simulation)
# ---------------------------------------------------------------------------------------------


def test_run_cma_minimises_and_resumes(tmp_path: Path):
    c = np.array([0.3, -0.5, 0.8])

    def f(xs):
        return [float(np.sum((x - c) ** 2)) for x in xs]

    x0 = np.zeros(3)
    key = {"what": "quadratic"}
    full = run_cma(
        f, x0, CmaSettings(budget=120, popsize=6, seed=3), tmp_path / "a.pkl", key, progress=False
    )
    assert full.best_f < 0.1 * f([x0])[0]
    assert np.all(np.abs(full.best_x) <= 1.0)
    bests = [h["best_f"] for h in full.history]
    assert bests == sorted(bests, reverse=True) and full.evals == 120
    # Ctrl-C in generation 4: the checkpoint holds generation 3; resuming gives the same search
    calls = {"n": 0}

    def f_interrupted(xs):
        calls["n"] += 1
        if calls["n"] == 4:
            raise KeyboardInterrupt
        return f(xs)

    ck = tmp_path / "b.pkl"
    seen = []
    with pytest.raises(KeyboardInterrupt):
        run_cma(
            f_interrupted,
            x0,
            CmaSettings(budget=120, popsize=6, seed=3),
            ck,
            key,
            progress=False,
            on_generation=lambda s, imp: seen.append(s.generation),
        )
    assert seen == [1, 2, 3]
    resumed = run_cma(
        f, x0, CmaSettings(budget=120, popsize=6, seed=3), ck, key, resume=True, progress=False
    )
    assert [h["best_f"] for h in resumed.history] == bests
    with pytest.raises(CmaError, match="another search"):
        run_cma(
            f,
            x0,
            CmaSettings(budget=130, popsize=6, seed=3),
            ck,
            {"what": "other"},
            resume=True,
            progress=False,
        )
    # a start that no candidate beats stays the best (the result is never worse than the start)
    kept = run_cma(
        f,
        x0,
        CmaSettings(budget=12, popsize=6, seed=3),
        tmp_path / "c.pkl",
        key,
        progress=False,
        f0=-1.0,
    )
    assert kept.best_f == -1.0 and kept.best_generation == 0
    np.testing.assert_array_equal(kept.best_x, x0)
    for bad in ({"budget": 0}, {"budget": 5, "popsize": 1}, {"budget": 5, "seed": 0}):
        with pytest.raises(CmaError):
            CmaSettings(**bad)


def test_penalised_variance():
    ok = EpisodeScore(0.02, 15.0, False, 1.0, 15.0, 0)
    assert penalised_variance(ok) == 0.02
    early = EpisodeScore(5.0, 15.0, True, 0.25, 15.0, 0)
    late = EpisodeScore(5.0, 15.0, True, 0.75, 15.0, 0)
    assert penalised_variance(early) > penalised_variance(late) > 15.0**2 * 0.9
    assert penalised_variance(EpisodeScore(None, None, False, 0.0, 6.0, 0)) == 2 * 36.0


# ---------------------------------------------------------------------------------------------
# the knot schedule
# ---------------------------------------------------------------------------------------------


def test_knot_space_maps_parameters_to_a_schedule():
    prof = short_flat_profile()
    sp = KnotSpace(prof, 5, ("eps", "kp"), TuningLimits(), cell_info())
    assert sp.dim == 10 and sp.action_mode == "eps_gains"
    x = np.linspace(-1, 1, sp.dim)
    v = sp.values(x)
    assert v["eps"][0] == 0.0 and v["kp"][-1] == pytest.approx(1.2)
    assert np.all(v["ki"] == 1.0) and np.all(v["kd"] == 1.0)
    np.testing.assert_allclose(sp.params(v), x, atol=1e-12)
    s = sp.schedule(x, command="test")
    np.testing.assert_allclose(s.x_mm, np.linspace(prof.contact_start_mm, prof.contact_end_mm, 5))
    np.testing.assert_allclose(s.kp, 1.88 * v["kp"])
    assert s.profile_sha256 == prof.sha256 and s.export_command == "test"
    t = GainSchedule.from_dict(json.loads(json.dumps(s.to_dict())))
    assert t.at(10.0) == s.at(10.0)
    # ε only, unit multipliers: the schedule runs in mode "eps" (the base PID gains)
    e_only = KnotSpace(prof, 3, ("eps",), TuningLimits(), cell_info())
    assert e_only.action_mode == "eps" and e_only.schedule(np.zeros(3)).action_mode == "eps"
    # bad input, with what to do about it
    for n in (1, 51, 2.5):
        with pytest.raises(ScheduleOptError, match="knots"):
            KnotSpace(prof, n, ("eps",), TuningLimits(), cell_info())
    with pytest.raises(ScheduleOptError, match="at most"):
        # 20 knots over 17.5 mm are 0.92 mm apart, less than a decision's 25 × 0.048 mm
        KnotSpace(prof, 20, ("eps",), TuningLimits(), cell_info(0.048))
    with pytest.raises(ScheduleOptError, match="free gains"):
        KnotSpace(prof, 4, ("eps", "kq"), TuningLimits(), cell_info())
    with pytest.raises(ScheduleOptError, match="outside its limit"):
        KnotSpace(prof, 4, ("eps",), TuningLimits(), cell_info(), fixed={"kp": 2.0})


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"profile": "nope"}, "unknown profile"),
        ({"n_knots": 0}, "knots"),
        ({"free": ("eps", "kz")}, "--free"),
        ({"test_seeds": (0, 5)}, "also optimisation seeds"),
        ({"env_kwargs": {"randomize": True}}, "randomize"),
        ({"start_grid": (0.0, 0.9)}, "outside the ε limit"),
    ],
)
def test_schedule_config_errors(kw, match):
    cfg = ScheduleOptConfig(**{"profile": "exp1", **kw})
    with pytest.raises(ScheduleOptError, match=match):
        cfg.check()


def test_schedule_cli_bad_input(capsys, tmp_path):
    from train import optimize_schedule as cli

    assert cli.main(["--profile", "exp1", "--knots", "1", "--out", str(tmp_path)]) == 2
    assert "--knots must be" in capsys.readouterr().err
    assert cli.main(["--profile", "nowhere", "--out", str(tmp_path)]) == 2
    assert "valid:" in capsys.readouterr().err


@pytest.fixture(scope="module")
def sched_run(tmp_path_factory, short_csv) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("cma_sched")
    cfg = ScheduleOptConfig(
        profile=str(short_csv),
        n_knots=4,
        seeds=(0,),
        test_seeds=(1000,),
        start_grid=(0.1, 0.4),
        settings=CmaSettings(budget=8, popsize=4, seed=2),
        env_kwargs=dict(FAST),
    )
    return out, optimize_schedule(cfg, out, progress=False, command="pytest")


def test_optimize_schedule_writes_a_schedule_that_replays_its_score(sched_run, short_csv):
    out, res = sched_run
    assert res["status"] == "finished" and res["cma"]["generations"] == 2
    lines = (out / "progress.jsonl").read_text().splitlines()
    assert len(lines) == 2
    assert json.loads((out / "result.json").read_text())["status"] == "finished"
    # the start is the best of the fixed-ε grid, measured as constant schedules
    grid = {g["eps"]: g["cost_n2"] for g in res["start"]["grid"]}
    assert res["start"]["eps"] == min(grid, key=grid.get)
    prof = get_profile(str(short_csv))
    sched = GainSchedule.load(out / "schedule.json", profile=prof)
    assert len(sched) == 4 and sched.action_mode == "eps_gains"
    assert sched.source["cost_n2"] == pytest.approx(res["cma"]["best_cost_n2"], rel=1e-12)
    assert res["cma"]["best_cost_n2"] <= res["start"]["cost_n2"]  # never worse than the start
    # the saved file is the very controller that was scored: its variance on the optimisation
    # seed is the search's best cost, and on the test seed the reported out-of-sample one
    tuner = ScheduleTuner(sched)
    assert episode_var(tuner, prof, 0) == pytest.approx(res["cma"]["best_cost_n2"], rel=1e-9)
    assert episode_var(tuner, prof, 1000) == pytest.approx(
        res["test"]["schedule"]["var_n2"][0], rel=1e-9
    )
    # the constant schedule at ε is the fixed-ε baseline evaluate.py runs
    e = res["start"]["eps"]
    assert episode_var(FixedGainsTuner(e), prof, 1000) == pytest.approx(
        res["test"]["best_fixed_eps"]["var_n2"][0], rel=1e-9
    )
    t = res["test"]
    assert t["seeds"] == [1000] and t["schedule"]["ratio_to_best_fixed_eps"] == pytest.approx(
        t["schedule"]["mean_cost_n2"] / t["best_fixed_eps"]["mean_cost_n2"]
    )


def test_optimize_schedule_resume_continues_the_search(sched_run, short_csv, tmp_path):
    _, full = sched_run
    cfg = ScheduleOptConfig(
        profile=str(short_csv),
        n_knots=4,
        seeds=(0,),
        test_seeds=(1000,),
        start_grid=(0.1, 0.4),
        settings=CmaSettings(budget=4, popsize=4, seed=2),
        env_kwargs=dict(FAST),
    )
    first = optimize_schedule(cfg, tmp_path, progress=False)
    assert first["cma"]["generations"] == 1
    cfg2 = ScheduleOptConfig(
        **{**cfg.__dict__, "settings": CmaSettings(budget=8, popsize=4, seed=2)}
    )
    second = optimize_schedule(cfg2, tmp_path, progress=False, resume=True)
    assert second["cma"]["generations"] == 2
    assert second["cma"]["best_cost_n2"] == full["cma"]["best_cost_n2"]
    assert len((tmp_path / "progress.jsonl").read_text().splitlines()) == 2


def test_evaluate_runs_the_optimised_schedule(sched_run, short_csv, tmp_path):
    from train import evaluate

    out, res = sched_run
    argv = [
        *("--profiles", str(short_csv), "--eps", "0.3", "--seeds", "1", "--seed-offset", "1000"),
        *("--schedule", str(out / "schedule.json"), "--env-kwargs", "dx_mm:0.048", "--jobs", "1"),
        *("--no-progress", "--out", str(tmp_path)),
    ]
    assert evaluate.main(argv) == 0
    rows = {r["controller"]: r for r in result_rows(tmp_path)}
    assert rows[f"schedule:{out / 'schedule.json'}"]["var_n2"] == pytest.approx(
        res["test"]["schedule"]["var_n2"][0], rel=1e-9
    )


def test_score_episode_matches_a_direct_rollout(short_csv):
    prof = get_profile(str(short_csv))
    sp = KnotSpace(prof, 3, ("eps", "kp"), TuningLimits(), cell_info(0.048))
    sched = sp.schedule(np.array([-0.5, 0.0, 0.5, 0.2, 0.0, -0.2]))
    s = score_episode(EpisodeTask(prof, FAST, "schedule", sched.to_dict(), 3))
    assert s.var_n2 == pytest.approx(episode_var(ScheduleTuner(sched), prof, 3), rel=1e-12)
    assert s.cost_n2 == s.var_n2 and not s.terminated and s.coverage == pytest.approx(1.0, abs=0.01)
    with pytest.raises(CmaError, match="unknown controller kind"):
        score_episode(EpisodeTask(prof, FAST, "pid", sched.to_dict(), 3))


def test_parallel_episodes_give_the_same_search(short_csv, tmp_path, sched_run):
    """Two worker processes (spawn) score exactly as one process (≈ 3 s)."""
    _, serial = sched_run
    cfg = ScheduleOptConfig(
        profile=str(short_csv),
        n_knots=4,
        seeds=(0,),
        test_seeds=(1000,),
        start_grid=(0.1, 0.4),
        settings=CmaSettings(budget=8, popsize=4, seed=2),
        env_kwargs=dict(FAST),
    )
    par = optimize_schedule(cfg, tmp_path, jobs=2, progress=False)
    assert par["start"] == serial["start"]
    assert par["cma"]["best_cost_n2"] == serial["cma"]["best_cost_n2"]
    assert par["test"]["schedule"] == serial["test"]["schedule"]


def test_ctrl_c_keeps_the_best_so_far_and_resumes(short_csv, tmp_path):
    import os
    import signal
    import subprocess
    import sys

    from conftest import REPO, wait_for

    out = tmp_path / "run"
    args = [
        *("--profile", str(short_csv), "--knots", "4", "--seeds", "1", "--test-seeds", "1"),
        *("--start-grid", "0.3", "--popsize", "4", "--env-kwargs", "dx_mm:0.048"),
        # the PyBullet plant's slower episodes keep the search running well past the interrupt
        # (on the servo plant it can converge first on a loaded machine)
        *("--out", str(out), "--no-progress", "--plant", "pybullet"),
    ]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, str(REPO / "train" / "optimize_schedule.py"), *args]
    proc = subprocess.Popen([*cmd, "--budget", "400"], env=env, stderr=subprocess.PIPE, text=True)
    try:
        progress = out / "progress.jsonl"
        wait_for(
            lambda: progress.exists() and progress.read_text().count("\n") >= 1, 60, "a generation"
        )
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "--resume" in err
    res = json.loads((out / "result.json").read_text())
    assert res["status"] == "interrupted"
    done = len(progress.read_text().splitlines())
    sched = GainSchedule.load(out / "schedule.json")
    assert sched.source["generation"] <= done
    r = subprocess.run(
        [*cmd, "--budget", str(4 * (done + 1)), "--resume"],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    res = json.loads((out / "result.json").read_text())
    assert res["status"] == "finished" and res["cma"]["generations"] == done + 1
