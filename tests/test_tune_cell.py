"""``surftrack-tune-cell`` (agents/tune_cell.py, train/tune_cell.py): from a posterior file to
the driver's files and the predicted variance on the identified cell; the refusal of a no-go
posterior, the step records (a re-run skips, Ctrl-C keeps the finished steps), bad input.

The posterior is a few hand-written samples inside the plausible ranges; the episodes run on
the servo plant on a short flat part at 4× the paper's feed (tiny budgets)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import FAST_ENV, short_flat_profile

from surftrack_env.cell_file import write_cell_file
from surftrack_env.common.files import sha256_file
from surftrack_env.posterior_file import write_posterior_file
from surftrack_env.profiles import get_profile
from surftrack_env.tuners import load_tuner
from surftrack_env.tuners.schedule import GainSchedule

#: three cells of every unknown, near the nominal one and apart from each other
SAMPLES = [
    {
        "stiffness_scale": 1.2,
        "damping_n_s_mm": 0.05,
        "friction": 0.4,
        "cmd_latency_cycles": 2,
        "sensor_noise_scale": 1.0,
        "cmd_interpolation": "hold",
        "noise_at_output": False,
        "roughness_scale": 1.0,
    },
    {
        "stiffness_scale": 0.9,
        "damping_n_s_mm": 0.07,
        "friction": 0.5,
        "cmd_latency_cycles": 2,
        "sensor_noise_scale": 1.3,
        "cmd_interpolation": "cs8_4ms",
        "noise_at_output": True,
        "roughness_scale": 1.2,
    },
    {
        "stiffness_scale": 1.5,
        "damping_n_s_mm": 0.03,
        "friction": 0.3,
        "cmd_latency_cycles": 1,
        "sensor_noise_scale": 0.8,
        "cmd_interpolation": "hold",
        "noise_at_output": False,
        "roughness_scale": 0.9,
    },
]

#: the tiny budget of every run here
TINY = [
    "--grid", "0.1,0.4", "--kp-grid", "0.7,1", "--select-cells", "2", "--predict-cells", "3",
    "--seeds", "1", "--no-progress", "--env-kwargs", f"dx_mm:{FAST_ENV['dx_mm']}",
]  # fmt: skip


@pytest.fixture(scope="module")
def part(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("part") / "short22.csv"
    short_flat_profile().to_csv(path)
    return path


def _post(tmp: Path, name: str = "posterior.json", go: bool = True, samples=SAMPLES):
    return write_posterior_file(
        tmp / name, samples, samples[0], "exp1", go=go, verdict="GO: test" if go else "NO-GO: wide"
    )


def _run(args: list[str]) -> int:
    from train.tune_cell import main

    return main(args)


@pytest.fixture(scope="module")
def tuned(tmp_path_factory: pytest.TempPathFactory, part: Path) -> tuple[Path, object]:
    """One finished command: its output folder and posterior."""
    tmp = tmp_path_factory.mktemp("tuned")
    post = _post(tmp)
    out = tmp / "cell"
    rc = _run(["--posterior", str(post.path), "--out", str(out), "--profiles", str(part), *TINY])
    assert rc == 0
    return out, post


def test_it_writes_the_drivers_files_and_a_sane_interval(tuned, part: Path) -> None:
    out, post = tuned
    assert sha256_file(out / "posterior.json") == post.sha256
    prof = get_profile(str(part))
    sched = GainSchedule.load(out / "fixed_short22.json", profile=prof)  # the driver's file
    assert np.ptp(sched.eps) == 0 and np.ptp(sched.kp) == 0  # a fixed setting
    tuner = load_tuner(f"schedule:{out / 'fixed_short22.json'}")  # as surftrack-drive loads it
    assert tuner.kind == "schedule"
    sel = json.loads((out / "steps" / "select.json").read_text())["record"]["parts"]["short22"]
    # the robust choice: among the settings that finished on every draw, the best worst case
    grid = sel["grid"]
    ok = {k: v["worst_var_n2"] for k, v in grid.items() if not v["stops"]}
    assert sel["label"] == min(ok, key=ok.get)
    assert sched.eps[0] == pytest.approx(sel["point"]["eps"])
    assert sched.kp[0] == pytest.approx(sel["gains"]["kp"])
    pred = json.loads((out / "prediction.json").read_text())
    assert pred["schema"] == "surftrack-tune-cell/1" and pred["posterior"]["sha256"] == post.sha256
    (entry,) = pred["parts"]["short22"]["files"]
    iv = entry["interval_var_n2"]
    assert 0 < iv["lo"] <= iv["median"] <= iv["hi"]
    assert entry["episodes"] == 3 and entry["stops"] == 0 and entry["map_cell_var_n2"] > 0
    # the prediction's cells are other draws of the same posterior than the selection's
    assert pred["predict_cell_samples"] == post.draw_indices(3, 20261221 + 1)
    readme = (out / "README.md").read_text()
    assert "--schedule" in readme and str((out / "fixed_short22.json").resolve()) in readme
    assert f"[{iv['lo']:.4g}, {iv['hi']:.4g}]" in readme


def test_predicted_interval_is_the_10th_to_90th_percentile() -> None:
    from agents.tune_cell import predicted_interval

    iv = predicted_interval([float(v) for v in range(11)])
    assert (iv["lo"], iv["median"], iv["hi"]) == pytest.approx((1.0, 5.0, 9.0))
    assert predicted_interval([]) is None
    assert predicted_interval([2.0, float("nan")])["hi"] == 2.0


def test_a_rerun_skips_the_finished_steps(tuned, part: Path) -> None:
    from agents.tune_cell import TuneCellConfig, tune_cell
    from train.tune_cell import build_parser, config_from_args

    out, post = tuned
    before = {p.name: sha256_file(p) for p in out.iterdir() if p.is_file()}
    args = ["--posterior", str(post.path), "--out", str(out), "--profiles", str(part), *TINY]
    cfg = config_from_args(build_parser().parse_args(args))
    seen: list[tuple[str, str]] = []
    tune_cell(cfg, out, posterior=post.path, on_step=lambda s, st, _: seen.append((s, st)))
    assert dict(seen) == {
        "posterior": "skipped", "select": "skipped", "schedule": "off", "finetune": "off",
        "predict": "skipped",
    }  # fmt: skip
    assert {p.name: sha256_file(p) for p in out.iterdir() if p.is_file()} == before
    # another prediction budget reruns the prediction only
    seen.clear()
    more = TuneCellConfig(**{**cfg.__dict__, "predict_cells": 4})
    res = tune_cell(more, out, posterior=post.path, on_step=lambda s, st, _: seen.append((s, st)))
    assert dict(seen)["select"] == "skipped" and dict(seen)["predict"] == "done"
    assert res.prediction["parts"]["short22"]["files"][0]["episodes"] == 4
    assert sha256_file(out / "fixed_short22.json") == before["fixed_short22.json"]


def test_ctrl_c_keeps_the_finished_steps(tmp_path: Path, part: Path, monkeypatch) -> None:
    import agents.tune_cell as tc

    post = _post(tmp_path)
    out = tmp_path / "cell"
    real = tc._predict_step

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(tc, "_predict_step", interrupted)
    args = ["--posterior", str(post.path), "--out", str(out), "--profiles", str(part), *TINY]
    assert _run(args) == 130
    assert (out / "steps" / "select.json").is_file() and (out / "fixed_short22.json").is_file()
    assert not (out / "prediction.json").exists() and not (out / "README.md").exists()
    kept = sha256_file(out / "fixed_short22.json")
    monkeypatch.setattr(tc, "_predict_step", real)
    seen: list[tuple[str, str]] = []
    cfg = tc.TuneCellConfig(
        profiles=(str(part),), eps_grid=(0.1, 0.4), kp_grid=(0.7, 1.0), select_cells=2,
        predict_cells=3, env_kwargs=dict(FAST_ENV),
    )  # fmt: skip
    tc.tune_cell(cfg, out, posterior=post.path, on_step=lambda s, st, _: seen.append((s, st)))
    assert dict(seen)["select"] == "skipped" and dict(seen)["predict"] == "done"
    assert sha256_file(out / "fixed_short22.json") == kept and (out / "README.md").is_file()


def test_from_logs_the_identification_runs_once(tmp_path: Path, part: Path, monkeypatch):
    """LOG …: the identification (stubbed here: surftrack-identify's own tests cover it) writes
    DIR/identify/posterior.json; a re-run with the same logs does not identify again."""
    import agents.tune_cell as tc

    log_file = tmp_path / "pass.csv"
    log_file.write_text("a pass log\n")
    calls = []

    def identify(logs, out, cfg, command):
        calls.append([str(p) for p in logs])
        return _post(out, "posterior.json").path

    monkeypatch.setattr(tc, "_identify", identify)
    out = tmp_path / "cell"
    args = [str(log_file), "--out", str(out), "--profiles", str(part), *TINY]
    assert _run(args) == 0 and _run(args) == 0
    assert calls == [[str(log_file)]]
    assert sha256_file(out / "posterior.json") == sha256_file(out / "identify" / "posterior.json")
    assert (out / "fixed_short22.json").is_file()
    assert _run([str(tmp_path / "gone.csv"), "--out", str(out), *TINY]) == 2


def test_a_no_go_posterior_is_refused_with_nothing_written(
    tmp_path: Path, part: Path, capsys
) -> None:
    no = _post(tmp_path, "nogo.json", go=False)
    out = tmp_path / "cell"
    rc = _run(["--posterior", str(no.path), "--out", str(out), "--profiles", str(part), *TINY])
    assert rc == 3
    err = capsys.readouterr().err
    assert "no-go" in err and "NO-GO: wide" in err
    assert f"surftrack-drive --profile {part.resolve()} --onnx" in err  # the safe setting
    assert not out.exists()


@pytest.mark.parametrize(
    ("make", "extra", "words"),
    [
        (None, [], ("--posterior", "no such file")),
        ("cell", [], ("--posterior", "schema")),
        ("nothing", [], ("LOG", "--posterior")),
        ("post", ["--env-kwargs", "randomize:false"], ("--env-kwargs", "randomize")),
        ("post", ["--grid", "0.1,0.9"], ("--grid", "0.9")),
        ("post", ["--profiles", "no_such_part"], ("--profiles", "no_such_part")),
    ],
)
def test_bad_input_gets_a_clear_error(tmp_path: Path, part: Path, capsys, make, extra, words):
    src = tmp_path / "given.json"
    if make == "cell":
        write_cell_file(src, {"stiffness_n_mm": 20.0}, settings="exp1")
    elif make == "post":
        _post(tmp_path, "given.json")
    out = tmp_path / "cell"
    given = [] if make == "nothing" else ["--posterior", str(src)]
    rc = _run([*given, "--out", str(out), "--profiles", str(part), *TINY, *extra])
    assert rc == 2
    err = capsys.readouterr().err
    assert all(w in err for w in words), err
    assert not (out / "steps").exists()


def test_a_count_out_of_range_names_its_flag(tmp_path: Path, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        _run(["--posterior", "p.json", "--out", str(tmp_path / "o"), "--select-cells", "0"])
    assert exc.value.code == 2
    assert "--select-cells must be an integer in [1, 100000], got 0" in capsys.readouterr().err


def test_an_output_folder_of_another_posterior_is_refused(tuned, part: Path, capsys) -> None:
    out, _ = tuned
    other = _post(out.parent, "other.json", samples=SAMPLES[::-1])
    rc = _run(["--posterior", str(other.path), "--out", str(out), "--profiles", str(part), *TINY])
    assert rc == 2
    assert "another posterior" in capsys.readouterr().err


def test_the_parser_follows_the_one_convention() -> None:
    from surftrack_env.common.cli import DefaultsHelpFormatter
    from train.tune_cell import build_parser

    parser = build_parser()
    assert parser.formatter_class is DefaultsHelpFormatter
    args = parser.parse_args(["--posterior", "p.json", "--out", "o"])
    assert args.log_level == "INFO" and args.finetune is None
    assert parser.parse_args(["--out", "o", "--finetune"]).finetune.endswith("ppo_plausible")
    fmt = parser._get_formatter()
    for action in parser._actions:
        text = fmt._expand_help(action) if action.help else ""
        assert text.lower().count("default") <= 1, (action.option_strings, text)


def test_the_schedule_and_the_finetuned_policy_are_exported_and_predicted(
    tmp_path: Path, part: Path, monkeypatch
) -> None:
    """--schedule (a tiny CMA-ES) and --finetune (an untrained PPO of a made-up run folder),
    the fine-tuning interrupted once (Ctrl-C) and resumed by the re-run."""
    import gymnasium as gym
    import yaml
    from _train_fixtures import InterruptAt, finish_run_folder
    from stable_baselines3 import PPO

    import agents.training.run as training
    from surftrack_env.observation import OBS_VERSION

    run = tmp_path / "ppo_1"
    run.mkdir()
    kw = {"profile": str(part), "action_mode": "eps_gains", "decision_interval": 25,
          "observation_version": OBS_VERSION, "plant": "servo"}  # fmt: skip
    env = gym.make("SurfTrack-v0", **kw)
    PPO("MlpPolicy", env, n_steps=64, batch_size=32, policy_kwargs={"net_arch": [8]}, seed=0).save(
        run / "model.zip"
    )
    finish_run_folder(run, env, "ppo", kw, False, 4)
    cfg = yaml.safe_load((run / "config.yml").read_text())
    cfg["hyperparams"] = {"policy": "MlpPolicy", "n_steps": 32, "batch_size": 32, "n_epochs": 1,
                          "learning_rate": 3e-4, "policy_kwargs": "dict(net_arch=[8])"}  # fmt: skip
    cfg.update(seed=0, n_timesteps=64)
    (run / "config.yml").write_text(yaml.safe_dump(cfg))
    post = _post(tmp_path)
    out = tmp_path / "cell"
    args = ["--posterior", str(post.path), "--out", str(out), "--profiles", str(part), *TINY,
            "--schedule", "--schedule-budget", "4", "--popsize", "4", "--knots", "2",
            "--schedule-cells", "1", "--finetune", str(run), "--finetune-timesteps", "96",
            "--finetune-eval-cells", "1"]  # fmt: skip
    real = training.train

    def interrupted(req):
        req.callbacks.append(InterruptAt(32))
        return real(req)

    monkeypatch.setattr(training, "train", interrupted)
    assert _run(args) == 130
    sched_rec = (out / "steps" / "schedule.json").read_text()
    assert not (out / "steps" / "finetune.json").exists() and not (out / "README.md").exists()
    monkeypatch.setattr(training, "train", real)
    assert _run(args) == 0
    assert (out / "steps" / "schedule.json").read_text() == sched_rec  # skipped, not redone
    (root,) = (out / "work").glob("finetune_*")
    status = {
        p.name: yaml.safe_load((p / "config.yml").read_text())["training"] for p in root.iterdir()
    }
    assert sorted(s["status"] for s in status.values()) == ["finished", "interrupted"]
    prof = get_profile(str(part))
    GainSchedule.load(out / "schedule_short22.json", profile=prof)
    assert load_tuner(f"onnx:{out / 'policy_short22.onnx'}").kind == "onnx"
    files = json.loads((out / "prediction.json").read_text())["parts"]["short22"]["files"]
    assert [e["kind"] for e in files] == ["fixed", "schedule", "policy"]
    for e in files:
        iv = e["interval_var_n2"]
        assert e["stops"] or 0 < iv["lo"] <= iv["hi"]
    readme = (out / "README.md").read_text()
    assert "--onnx" in readme and "policy_short22.onnx" in readme
