"""evaluate.py and its library (agents/metrics, baselines, sb3_tuner, controllers, evaluation).

Simulations here run on a 12 mm profile (≈ 1 s per episode)."""

from __future__ import annotations

import csv
import json
import math
import pickle
import sys
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml
from conftest import result_rows
from gymnasium import spaces

from agents.evaluation import controllers as ctl
from agents.evaluation.baselines import best_point, parse_values
from agents.evaluation.controllers import ControllerSpecError, parse_controller
from agents.evaluation.metrics import episode_metrics, mean_ci95, pct_change, track_mask
from agents.evaluation.rows import ROW_KEYS, ResultRow
from agents.training.sb3_tuner import ModelLoadError, load_sb3_tuner
from surftrack_env.profiles import Profile, SegmentBuilder
from surftrack_env.tuners.fixed import FixedGainsTuner, GainPoint, GridError
from train import evaluate


def _tiny_profile() -> Profile:
    b = SegmentBuilder()
    b.flat(3.0).convex_arc(math.radians(-15), dx_mm=3.0).ramp(2.0)
    b.concave_arc(math.radians(0), dx_mm=3.0).flat(3.0)
    return b.build(
        "tiny",
        contact_start_mm=1.0,
        contact_end_mm=12.0,
        trim_windows_mm=((1.0, 1.3), (11.7, 12.0)),
    )


@pytest.fixture(scope="module")
def tiny_csv(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("prof") / "tiny.csv"
    _tiny_profile().to_csv(path)
    return path


# ---------------------------------------------------------------------------------------------
# metrics on a synthetic log
# ---------------------------------------------------------------------------------------------


def _synthetic_log() -> tuple[dict[str, np.ndarray], Profile]:
    """Flat 0–4, convex 4–6 (R…), ramp, concave, flat; hand-made log of 12 cycles at 10 ms."""
    b = SegmentBuilder()
    b.flat(4.0).convex_arc(math.radians(-10), dx_mm=2.0).ramp(2.0)
    b.concave_arc(math.radians(0), dx_mm=2.0).flat(4.0)
    prof = b.build("synth", 1.0, 13.0, trim_windows_mm=((1.0, 1.5), (12.5, 13.0)))
    phase = np.array([0, 0, 1, 1, 1, 1, 1, 1, 1, 1, 2, 3])
    x_d = np.array([1.0, 1.0, 1.2, 2.0, 4.5, 5.0, 8.5, 9.0, 10.0, 12.8, 13.0, 13.0])
    m_x = x_d.copy()  # contact point = centre x here (the regions use m_x)
    force = np.array([0.0, 40.0, 99.0, 14.0, 15.0, 16.0, 13.0, 17.0, 15.0, 99.0, 5.0, 0.0])
    n_c = np.array([0, 1, 1, 1, 0, 1, 1, 1, 0, 1, 1, 0])
    log = {
        "t_s": 0.01 * np.arange(1, 13),
        "phase": phase.astype(float),
        "x_d_mm": x_d,
        "m_x_mm": m_x,
        "force_meas_n": force,
        "force_true_n": force + 0.5,
        "eps": np.full(12, 0.12),
        "kp": np.full(12, 1.88),
        "ki": np.full(12, 0.06),
        "kd": np.full(12, 0.0022),
        "n_contacts": n_c.astype(float),
    }
    return log, prof


def test_metrics_hand_values() -> None:
    log, prof = _synthetic_log()
    mask = track_mask(log, prof)
    # track samples at x = 1.2 (trim window 1.0–1.5) and 12.8 (window 12.5–13.0) are excluded
    assert mask.tolist() == [False, False, False, True, True, True, True, True, True] + [False] * 3
    m = episode_metrics(log, prof, force_d_n=15.0)
    f = np.array([14.0, 15.0, 16.0, 13.0, 17.0, 15.0])
    assert m.n_samples == 6
    assert m.track_s == pytest.approx(0.06)
    assert m.mean_n == pytest.approx(f.mean())
    assert m.min_n == 13.0 and m.max_n == 17.0
    assert m.var_n2 == pytest.approx(np.var(f))
    assert m.std_n == pytest.approx(np.std(f))
    assert m.band_n == pytest.approx(2.0)
    assert m.fluct_pct == pytest.approx(100 * 2.0 / 15.0)
    assert m.rms_err_n == pytest.approx(math.sqrt(np.mean((f - 15.0) ** 2)))
    # convex region 4–6 mm: samples at 4.5, 5.0 (15, 16); concave 8–10 mm: 8.5, 9.0, 10.0
    assert m.var_convex_n2 == pytest.approx(np.var([15.0, 16.0]))
    assert m.var_concave_n2 == pytest.approx(np.var([13.0, 17.0, 15.0]))
    # no contact at x = 4.5 and 10.0 among the counted samples
    assert m.contact_loss_s == pytest.approx(0.02)
    # the peak covers the whole episode, trimmed and approach samples included
    assert m.peak_force_n == 99.0
    assert m.peak_true_force_n == 99.5
    assert m.eps_mean == pytest.approx(0.12)
    assert m.eps_change_per_s == 0.0  # a fixed ε does not move
    assert m.coverage == pytest.approx(1.0)


def test_metrics_eps_change_counts_only_the_counted_samples() -> None:
    log, prof = _synthetic_log()
    eps = np.array([0.0, 0.0, 0.9, 0.1, 0.1, 0.4, 0.4, 0.1, 0.1, 0.9, 0.0, 0.0])
    m = episode_metrics(dict(log, eps=eps), prof, 15.0)
    # counted samples 3…8: up 0.3, down 0.3 over 0.06 s; the trimmed 0.9s do not count
    assert m.eps_change_per_s == pytest.approx(0.6 / 0.06)
    assert m.eps_mean == pytest.approx(0.2)


def test_metrics_without_counted_samples_and_region() -> None:
    log, prof = _synthetic_log()
    log = dict(log, phase=np.zeros(12))
    m = episode_metrics(log, prof, 15.0)
    assert m.n_samples == 0 and m.var_n2 is None and m.var_convex_n2 is None
    with pytest.raises(ValueError, match="force_d_n"):
        episode_metrics(log, prof, 0.0)


def test_ci_and_pct_change() -> None:
    m, s, h = mean_ci95([1.0, 2.0, 3.0])
    assert m == 2.0 and s == pytest.approx(1.0)
    assert h == pytest.approx(4.302653 / math.sqrt(3), rel=1e-5)
    assert mean_ci95([5.0]) == (5.0, None, None)
    assert pct_change(0.0255, 0.0637) == pytest.approx(-59.97, abs=0.01)
    assert pct_change(1.0, 0.0) is None


# ---------------------------------------------------------------------------------------------
# baselines and specs
# ---------------------------------------------------------------------------------------------


def test_parse_values_and_grid() -> None:
    assert parse_values("0:0.3:0.1") == [0.0, 0.1, 0.2, 0.3]
    assert parse_values("0.5,0,0.12,0.12") == [0.0, 0.12, 0.5]
    for bad in ("0:1", "a,b", "0:1:0", "1:0:0.1"):
        with pytest.raises(GridError):
            parse_values(bad)
    with pytest.raises(GridError, match="ε"):
        GainPoint(1.5)


def test_best_point_skips_terminated() -> None:
    a, b = GainPoint(0.0), GainPoint(0.1)
    rows = [
        ResultRow("p", kind="fixed", eps=a.eps, var_n2=0.06, force_d_n=15.0),
        ResultRow("p", kind="fixed", eps=b.eps, var_n2=0.01, force_d_n=15.0, terminated=True),
        ResultRow("p", kind="fixed", eps=b.eps, var_n2=0.01, force_d_n=15.0),
    ]
    assert best_point(rows, [a, b])[0] == a
    assert best_point(rows[2:], [a, b]) == (b, 0.01)


def test_fixed_tuner_widens_limits_only_when_needed() -> None:
    t = FixedGainsTuner(0.12)
    assert t.action_mode == "eps" and "tuning_limits" not in t.env_kwargs
    t = FixedGainsTuner(0.9, kp_scale=0.8)
    assert t.action_mode == "eps_gains"
    assert t.env_kwargs["tuning_limits"]["eps"] == (0.0, 0.9)


def test_unknown_controller_lists_valid_forms() -> None:
    with pytest.raises(ControllerSpecError, match="valid controllers: eps="):
        parse_controller("pid:3")
    assert parse_controller("eps=0.1,kp=0.8").point == GainPoint(0.1, 0.8)
    assert parse_controller("model:runs/x").kind == "sb3"


def test_missing_optional_module_is_a_clear_error(monkeypatch, tmp_path) -> None:
    from _driver_fixtures import write_dummy_policy

    path = write_dummy_policy(tmp_path, np.array([-0.6, 0.0, 0.0, 0.0]))
    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # import onnxruntime fails
    with pytest.raises(ControllerSpecError, match=r"--onnx: .*'onnxruntime'.*not installed"):
        ctl.preflight([parse_controller(f"onnx:{path}")])


# ---------------------------------------------------------------------------------------------
# SB3 models
# ---------------------------------------------------------------------------------------------


class _Dummy(gym.Env):
    def __init__(self, n_obs: int = 21, n_act: int = 1) -> None:
        self.observation_space = spaces.Box(-np.inf, np.inf, (n_obs,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (n_act,), np.float32)

    def reset(self, seed=None, options=None):
        return np.zeros(self.observation_space.shape, np.float32), {}

    def step(self, action):
        return np.zeros(self.observation_space.shape, np.float32), 0.0, False, True, {}


def _save_ppo(path: Path, n_obs: int = 21, n_act: int = 1) -> Path:
    from stable_baselines3 import PPO

    PPO("MlpPolicy", _Dummy(n_obs, n_act), n_steps=16, batch_size=16, device="cpu").save(path)
    return path


def _run_folder(tmp_path: Path, normalize: bool = True, stats_dim: int = 21) -> Path:
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    run = tmp_path / "ppo_1"
    run.mkdir()
    _save_ppo(run / "model.zip")
    if normalize:
        vn = VecNormalize(DummyVecEnv([lambda: _Dummy(stats_dim)]), norm_reward=False)
        vn.obs_rms.mean = np.linspace(-1, 1, stats_dim)
        vn.obs_rms.var = np.linspace(0.5, 2, stats_dim)
        vn.save(str(run / "vecnormalize.pkl"))
    cfg = {
        "algo": "ppo",
        "env_kwargs": {"action_mode": "eps", "decision_interval": 25},
        "observation_space": {"shape": [21], "dtype": "float32"},
        "action_space": {"shape": [1], "low": [-1.0], "high": [1.0]},
        "normalize": {"enabled": normalize},
    }
    (run / "config.yml").write_text(yaml.safe_dump(cfg))
    return run


def _spaces():
    return ctl.env_spaces()


def test_sb3_run_folder_loads_and_normalises(tmp_path) -> None:
    run = _run_folder(tmp_path)
    obs_space, acts = _spaces()
    t = load_sb3_tuner(run, obs_space, acts)
    # a config recorded before observation versions existed is a version-1 model, and one that
    # recorded no tuning limits was trained with the legacy ones (surftrack_env.tuning)
    assert t.action_mode == "eps"
    legacy = {
        "eps": [0.0, 0.6],
        "kp_scale": [0.4, 1.2],
        "ki_scale": [0.0, 2.0],
        "kd_scale": [0.0, 2.0],
    }
    assert t.env_kwargs == {
        "decision_interval": 25,
        "observation_version": 1,
        "tuning_limits": legacy,
    }
    with (run / "vecnormalize.pkl").open("rb") as fh:
        vn = pickle.load(fh)
    obs = np.linspace(0, 3, 21).astype(np.float32)
    want = np.clip((obs - vn.obs_rms.mean) / np.sqrt(vn.obs_rms.var + vn.epsilon), -10, 10)
    np.testing.assert_allclose(t.normalize(obs), want, rtol=1e-6)
    a = t.act(obs)
    assert a.shape == (1,) and np.all(np.abs(a) <= 1.0)
    np.testing.assert_array_equal(a, t.act(obs))  # deterministic


def test_sb3_missing_or_wrong_statistics(tmp_path) -> None:
    obs_space, acts = _spaces()
    run = _run_folder(tmp_path)
    (run / "vecnormalize.pkl").unlink()
    with pytest.raises(ModelLoadError, match="statistics"):
        load_sb3_tuner(run, obs_space, acts)
    other = tmp_path / "b"
    other.mkdir()
    run2 = _run_folder(other, stats_dim=5)
    with pytest.raises(ModelLoadError, match=r"statistics of shape \(5,\)"):
        load_sb3_tuner(run2, obs_space, acts)


def test_model_for_other_observation_space_fails_before_simulating(tmp_path, tiny_csv, capsys):
    zp = _save_ppo(tmp_path / "other.zip", n_obs=3)
    out = tmp_path / "out"
    rc = evaluate.main(
        ["--profiles", str(tiny_csv), "--model", str(zp), "--out", str(out), "--no-progress"]
    )
    err = capsys.readouterr().err
    assert rc == 2
    assert "observation space" in err and "(3,)" in err and "(21,)" in err
    assert not out.exists()  # nothing started


def test_model_for_other_action_space(tmp_path) -> None:
    obs_space, acts = _spaces()
    zp = _save_ppo(tmp_path / "a3.zip", n_act=3)
    with pytest.raises(ModelLoadError, match="matches no action mode"):
        load_sb3_tuner(zp, obs_space, acts)


def test_corrupt_and_foreign_zip(tmp_path) -> None:
    obs_space, acts = _spaces()
    bad = tmp_path / "bad.zip"
    bad.write_bytes(b"not a zip at all")
    with pytest.raises(ModelLoadError, match="not a readable Stable-Baselines3 model"):
        load_sb3_tuner(bad, obs_space, acts)
    foreign = tmp_path / "foreign.zip"
    with zipfile.ZipFile(foreign, "w") as z:
        z.writestr("readme.txt", "hello")
    with pytest.raises(ModelLoadError, match="not a Stable-Baselines3 model"):
        load_sb3_tuner(foreign, obs_space, acts)
    with pytest.raises(ModelLoadError, match="no such file"):
        load_sb3_tuner(tmp_path / "nope.zip", obs_space, acts)
    empty = tmp_path / "empty_run"
    empty.mkdir()
    with pytest.raises(ModelLoadError, match=r"no model\.zip"):
        load_sb3_tuner(empty, obs_space, acts)


def test_corrupt_zip_via_cli(tmp_path, tiny_csv, capsys) -> None:
    bad = tmp_path / "bad.zip"
    bad.write_bytes(b"\x00" * 64)
    rc = evaluate.main(["--profiles", str(tiny_csv), "--model", str(bad), "--out", str(tmp_path)])
    assert rc == 2
    assert "not a readable Stable-Baselines3 model" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------------


def test_unknown_profile_lists_valid_ones(tmp_path, capsys) -> None:
    rc = evaluate.main(["--profiles", "exp1,exp9", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2
    assert "unknown profile 'exp9'" in err
    for name in ("exp1", "exp2", "heldout", "validation", ".csv"):
        assert name in err


def test_bad_env_kwargs(tmp_path, tiny_csv, capsys) -> None:
    args = ["--profiles", str(tiny_csv), "--out", str(tmp_path / "o")]
    assert evaluate.main([*args, "--env-kwargs", "cell:{stiffness: 3}"]) == 2
    assert "unknown cell option" in capsys.readouterr().err
    assert evaluate.main([*args, "--env-kwargs", "profile:exp2"]) == 2
    assert evaluate.main([*args, "--env-kwargs", "nonsense:1"]) == 2
    assert "valid:" in capsys.readouterr().err


def test_baseline_cli_run_writes_everything(tmp_path, tiny_csv) -> None:
    out = tmp_path / "out"
    twin = tmp_path / "twin.csv"  # a second profile, for the across-profiles table
    twin.write_bytes(tiny_csv.read_bytes())
    rc = evaluate.main(
        [
            "--profiles",
            f"{tiny_csv},{twin}",
            "--eps",
            "0,0.12",
            "--seeds",
            "1",
            "--jobs",
            "1",
            "--out",
            str(out),
            "--no-progress",
            "--env-kwargs",
            "cell:{stiffness_n_mm: 19}",
        ]
    )
    assert rc == 0
    assert not (out / "results.partial.jsonl").exists()
    doc = json.loads((out / "results.json").read_text())
    assert {"versions", "env_kwargs", "git", "profiles", "controllers"} <= set(doc["meta"])
    # the plant is recorded with the env kwargs (the reference plant: evaluate.py's default)
    assert doc["meta"]["env_kwargs"] == {"cell": {"stiffness_n_mm": 19}, "plant": "pybullet"}
    rows = doc["rows"]
    assert {r["controller"] for r in rows} == {"eps=0", "eps=0.12", "best-eps[oracle]"}
    for r in rows:
        assert set(r) == set(ROW_KEYS)
        assert r["terminated"] is False and r["var_n2"] > 0
    by = {(r["profile"], r["controller"]): r for r in rows}
    profiles = sorted({r["profile"] for r in rows})
    assert len(profiles) == 2 and len(by) == len(rows)
    for prof in profiles:
        assert by[(prof, "eps=0")]["var_change_vs_eps0_pct"] == 0.0
        best = by[(prof, "best-eps[oracle]")]
        assert best["eps"] == min((0.0, 0.12), key=lambda e: by[(prof, f"eps={e:g}")]["var_n2"])
    with (out / "results.csv").open() as fh:
        csv_rows = list(csv.DictReader(fh))
    assert len(csv_rows) == len(rows) and list(csv_rows[0]) == list(ROW_KEYS)
    report = (out / "report.md").read_text()
    assert "Table 3" in report and "fuzzy PI" in report and "best-eps[oracle]" in report
    across = report.split("### Across the 2 profiles")[1].split("\n\n")[1].splitlines()
    col = across[0].split(" | ").index("geo-mean var ratio vs best ε")
    vs_best = {ln.split(" | ")[0].strip("| "): float(ln.split(" | ")[col]) for ln in across[2:]}
    for c in ("eps=0", "eps=0.12", "best-eps[oracle]"):
        ratios = [by[(q, c)]["var_n2"] / by[(q, "best-eps[oracle]")]["var_n2"] for q in profiles]
        assert vs_best[c] == pytest.approx(float(np.exp(np.mean(np.log(ratios)))), rel=5e-3)
    assert vs_best["best-eps[oracle]"] == 1.0 and max(vs_best.values()) > 1.0
    assert (out / "plots" / "force_vs_x_tiny.png").stat().st_size > 1000
    for name in ("variance_by_controller.png", "variance_by_part.png"):
        assert (out / "plots" / name).stat().st_size > 1000
        assert f"`plots/{name}`: " in report


def test_interrupted_run_leaves_no_report(tmp_path, tiny_csv, monkeypatch, capsys) -> None:
    import agents.evaluation.pipeline as ev

    real = ev.run_job
    calls = {"n": 0}

    def flaky(job):
        calls["n"] += 1
        if calls["n"] > 1:
            raise KeyboardInterrupt
        return real(job)

    monkeypatch.setattr(ev, "run_job", flaky)
    out = tmp_path / "out"
    out.mkdir()
    (out / "report.md").write_text("stale report of an earlier run")
    rc = evaluate.main(
        [
            *("--profiles", str(tiny_csv), "--eps", "0,0.5", "--seeds", "1", "--jobs", "1"),
            *("--out", str(out), "--no-progress"),
        ]
    )
    assert rc == 130
    assert not (out / "report.md").exists() and not (out / "results.json").exists()
    lines = (out / "results.partial.jsonl").read_text().splitlines()
    assert len(lines) == 1 and json.loads(lines[0])["controller"] == "eps=0"
    assert "interrupted" in capsys.readouterr().err


def test_learned_model_end_to_end(tmp_path, tiny_csv) -> None:
    run = _run_folder(tmp_path)
    out = tmp_path / "out"
    rc = evaluate.main(
        [
            *("--profiles", str(tiny_csv), "--eps", "0", "--model", str(run), "--seeds", "1"),
            *("--jobs", "1", "--out", str(out), "--no-progress"),
        ]
    )
    assert rc == 0
    rows = result_rows(out)
    learned = [r for r in rows if r["kind"] == "sb3"]
    assert len(learned) == 1 and learned[0]["eps"] is None
    assert learned[0]["controller"].startswith("ppo:")
    assert 0.0 <= learned[0]["eps_mean"] <= 0.6
    assert (out / "plots" / "gains_vs_x_tiny.png").exists()


def test_grid_gain_grid_and_validation_selection(tmp_path, tiny_csv) -> None:
    out = tmp_path / "out"
    rc = evaluate.main(
        [
            *("--profiles", str(tiny_csv), "--eps", "0", "--grid", "0:0.2:0.2"),
            *("--kp-grid", "0.8,1", "--select", "both", "--val-profiles", str(tiny_csv)),
            *("--seeds", "1", "--jobs", "1", "--out", str(out), "--no-progress"),
        ]
    )
    assert rc == 0
    doc = json.loads((out / "results.json").read_text())
    rows = doc["rows"]
    names = {r["controller"] for r in rows}
    assert {"best-eps[oracle]", "best-eps+gains[oracle]", "best-eps[validation]"} <= names
    grid = [r for r in rows if r["role"] == "grid"]
    assert {(r["eps"], r["kp_scale"]) for r in grid} == {(0.0, 0.8), (0.2, 0.8), (0.2, 1.0)}
    by = {r["controller"]: r for r in rows}
    fixed = [r for r in rows if r["kind"] == "fixed" and r["role"] in ("grid", "baseline")]
    assert by["best-eps+gains[oracle]"]["var_n2"] == min(r["var_n2"] for r in fixed)
    # validation on the same profile and seed picks the same settings
    assert by["best-eps[validation]"]["eps"] == by["best-eps[oracle]"]["eps"]
    assert doc["validation_rows"] and "best-eps[validation]" in doc["meta"]["selections"]
    assert "Fixed-gain grid search" in (out / "report.md").read_text()
    assert (out / "plots" / "eps_grid_tiny.png").exists()
    assert "`plots/eps_grid_*.png` (1 file)" in (out / "report.md").read_text()


def _schedule(path: Path, prof: Profile) -> Path:
    from surftrack_env.controller import ControllerGains
    from surftrack_env.tuners.schedule import GainSchedule
    from surftrack_env.tuning import TuningLimits

    b = ControllerGains.paper_exp1()
    x = np.array([prof.contact_start_mm, prof.contact_end_mm])
    sched = GainSchedule(
        x_mm=x,
        eps=np.array([0.05, 0.25]),
        kp=np.full(2, b.kp),
        ki=np.full(2, b.ki),
        kd=np.full(2, b.kd),
        action_mode="eps",
        base_gains=b,
        limits=TuningLimits(),
        profile_name=prof.name,
        profile_sha256=prof.sha256,
        force_d_n=15.0,
        dx_mm=0.012,
        dt_s=0.01,
        source_model_sha256="0" * 64,
        export_command="test",
        decision_interval=25,
        contact_mm=(prof.contact_start_mm, prof.contact_end_mm),
    )
    return sched.save(path)[0]


def test_schedule_runs_only_on_its_profile(tmp_path, tiny_csv, capsys) -> None:
    sp = _schedule(tmp_path / "sched.json", Profile.from_csv(tiny_csv))
    rc = evaluate.main(["--profiles", "exp1", "--schedule", str(sp), "--out", str(tmp_path / "x")])
    assert rc == 2 and "not among --profiles" in capsys.readouterr().err
    out = tmp_path / "out"
    rc = evaluate.main(
        [
            *("--profiles", str(tiny_csv), "--eps", "0", "--schedule", str(sp)),
            *("--seeds", "1", "--jobs", "1", "--out", str(out), "--no-progress"),
        ]
    )
    assert rc == 0
    rows = result_rows(out)
    sched = [r for r in rows if r["kind"] == "schedule"]
    assert len(sched) == 1 and sched[0]["error"] is None
    assert 0.05 < sched[0]["eps_mean"] < 0.25  # ε ramps along x
    assert (out / "plots" / "gains_vs_x_tiny.png").exists()


def test_model_file_companions(tmp_path) -> None:
    from agents.training.sb3_tuner import resolve_model_files

    run = tmp_path / "ppo_3"
    ck = run / "checkpoints"
    ck.mkdir(parents=True)
    for name in ("model.zip", "vecnormalize.pkl", "best_model.zip", "best_vecnormalize.pkl"):
        (run / name).write_bytes(b"")
    (run / "config.yml").write_text("algo: ppo\n")
    (ck / "ppo_2000_steps.zip").write_bytes(b"")
    (ck / "ppo_vecnormalize_2000_steps.pkl").write_bytes(b"")
    assert resolve_model_files(run) == (
        run / "model.zip",
        run / "vecnormalize.pkl",
        run / "config.yml",
    )
    assert resolve_model_files(run, prefer_best=True)[:2] == (
        run / "best_model.zip",
        run / "best_vecnormalize.pkl",
    )
    assert resolve_model_files(ck / "ppo_2000_steps.zip") == (
        ck / "ppo_2000_steps.zip",
        ck / "ppo_vecnormalize_2000_steps.pkl",
        run / "config.yml",
    )


def test_a_renamed_duplicate_profile_keeps_everything_but_its_name(tmp_path: Path) -> None:
    import dataclasses

    from agents.evaluation.pipeline import resolve_profiles
    from surftrack_env.profiles import get_profile

    p = get_profile("exp1")
    q = dataclasses.replace(p, z_mm=p.z_mm + 0.01)  # same name, other content
    for folder, prof in (("a", p), ("b", q)):
        (tmp_path / folder).mkdir()
        prof.to_csv(tmp_path / folder / "x.csv")
    out = resolve_profiles([str(tmp_path / "a" / "x.csv"), str(tmp_path / "b" / "x.csv")])
    assert [o.name for o in out] == ["exp1", "exp1#2"]
    assert out[1].part_seed == q.part_seed == 0 and out[1].sha256 == q.sha256


def test_duplicate_names_are_numbered() -> None:
    from agents.evaluation.pipeline import numbered

    assert numbered(["a", "b", "a", "a"], "#") == ["a", "b", "a#2", "a#3"]
    assert numbered(["eps=0", "eps=0"], " #") == ["eps=0", "eps=0 #2"]
