"""train/train.py and agents/{sb3_factory,training,hpo}: the run-folder contract, resume, Optuna,
bad input. Tiny budgets on a short flat profile (≈ 60 decisions per episode) in a tmp folder."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from _train_fixtures import InterruptAt
from conftest import REPO, short_flat_profile, tensorboard_scalar_count, wait_for
from stable_baselines3 import PPO

from agents.training import sb3_factory as fac
from agents.training.run import (
    CheckpointNotFoundError,
    CorruptCheckpointError,
    TrainRequest,
    find_checkpoint,
    train,
)
from agents.training.sb3_factory import HyperparameterError, parse_literal, resolve_spec
from surftrack_env.common.config_text import ConfigValueError, parse_key_values, parse_value
from surftrack_env.observation import OBS_VERSION, obs_dim
from train.train import main

SCRIPT = REPO / "train" / "train.py"
TINY_PPO = ["n_steps:64", "batch_size:32", "n_epochs:1"]


@pytest.fixture(scope="module")
def short_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 22 mm flat profile: contact 2.5–20 mm, ≈ 58 decisions per episode at 1.2 mm/s."""
    prof = short_flat_profile()
    path = tmp_path_factory.mktemp("profiles") / "short22.csv"
    prof.to_csv(path)
    return path


def cli(short_csv: Path, log_folder: Path, *extra: str, hyper: list[str] = TINY_PPO) -> list[str]:
    """Command-line arguments of a tiny run on the short profile (train and evaluate on it)."""
    return [
        "--n-envs",
        "1",
        "--env-kwargs",
        f"profile:{short_csv}",
        "randomize:False",
        "--eval-profiles",
        str(short_csv),
        "--log-folder",
        str(log_folder),
        "--no-progress",
        "--hyperparams",
        *hyper,
        *extra,
    ]


def run_dirs(log_folder: Path, algo: str = "ppo") -> list[Path]:
    return sorted(log_folder.glob(f"{algo}_*"), key=lambda p: int(p.name.split("_")[-1]))


def steps_in(zip_path: Path) -> int:
    return int(PPO.load(zip_path, device="cpu").num_timesteps)


# ---------------------------------------------------------------------------------------------
# training: the run folder
# ---------------------------------------------------------------------------------------------


def test_train_writes_the_run_folder_contract(short_csv: Path, tmp_path: Path) -> None:
    logs = tmp_path / "runs"
    args = cli(short_csv, logs, "--timesteps", "128", "--eval-freq", "64", "--save-freq", "64")
    assert main(args) == 0
    (run,) = run_dirs(logs)
    assert run.name == "ppo_1"
    for name in (
        "model.zip",
        "best_model.zip",
        "vecnormalize.pkl",
        "best_vecnormalize.pkl",
        "config.yml",
        "args.yml",
        "command.txt",
        "evaluations.npz",
        "checkpoints/ppo_64_steps.zip",
        "checkpoints/ppo_vecnormalize_64_steps.pkl",
        "checkpoints/ppo_128_steps.zip",
    ):
        assert (run / name).is_file(), name
    assert list((run / "tb").rglob("events.out.tfevents.*"))
    assert steps_in(run / "model.zip") == 128

    cfg = yaml.safe_load((run / "config.yml").read_text())
    assert cfg["algo"] == "ppo"
    assert cfg["seed"] == 0 and cfg["n_timesteps"] == 128
    assert cfg["hyperparams"]["n_steps"] == 64 and cfg["hyperparams"]["policy"] == "MlpPolicy"
    env_kwargs = cfg["env_kwargs"]
    assert env_kwargs["profile"] == str(short_csv) and env_kwargs["randomize"] is False
    assert env_kwargs["action_mode"] == "eps_gains"
    assert {"decision_interval", "tuning_limits", "initial_eps"} <= set(env_kwargs)
    # the observation layout the model learned (ppo.yml's) is recorded, so it is evaluated with it
    shipped = yaml.safe_load((REPO / "train/hyperparams/ppo.yml").read_text())["SurfTrack-v0"]
    version = shipped["env_kwargs"].get("observation_version", OBS_VERSION)
    assert env_kwargs["observation_version"] == version
    assert cfg["observation_space"] == {"shape": [obs_dim(version)], "dtype": "float32"}
    assert cfg["action_space"] == {
        "shape": [4],
        "dtype": "float32",
        "low": [-1.0] * 4,
        "high": [1.0] * 4,
    }
    assert {"surftrack", "stable_baselines3", "torch", "gymnasium"} <= set(cfg["versions"])
    assert cfg["normalize"]["enabled"] is True and cfg["normalize"]["norm_obs"] is True
    assert cfg["training"]["status"] == "finished" and cfg["training"]["num_timesteps"] == 128
    assert cfg["eval"]["profiles"] == [str(short_csv)]
    args_yml = yaml.safe_load((run / "args.yml").read_text())
    assert args_yml["timesteps"] == 128 and args_yml["hyperparams"] == TINY_PPO
    assert "--timesteps 128" in (run / "command.txt").read_text()


def test_run_folder_loads_as_a_tuner(short_csv: Path, tmp_path: Path) -> None:
    """What evaluate.py does with a run folder: load it against the env's spaces and act."""
    sb3_tuner = pytest.importorskip("agents.training.sb3_tuner")
    import gymnasium as gym

    import surftrack_env  # noqa: F401

    logs = tmp_path / "runs"
    assert main(cli(short_csv, logs, "--timesteps", "64", "--eval-freq", "0")) == 0
    (run,) = run_dirs(logs)
    env = gym.make("SurfTrack-v0", profile=str(short_csv))
    spaces = {
        m: gym.make("SurfTrack-v0", profile=str(short_csv), action_mode=m).action_space
        for m in ("eps", "eps_gains")
    }
    tuner = sb3_tuner.load_sb3_tuner(run, env.observation_space, spaces)
    assert tuner.action_mode == "eps_gains" and tuner.vecnormalize is not None
    # the env runs the observation version the model learned (ppo.yml's), as evaluate.py does
    env.close()
    version = tuner.env_kwargs["observation_version"]
    env = gym.make("SurfTrack-v0", profile=str(short_csv), observation_version=version)
    obs, _ = env.reset(seed=0)
    tuner.reset(env.unwrapped)
    a = tuner.act(obs)
    assert a.shape == (4,) and np.all(np.abs(a) <= 1)
    env.close()


# ---------------------------------------------------------------------------------------------
# Ctrl-C and resume
# ---------------------------------------------------------------------------------------------


def test_ctrl_c_saves_a_checkpoint_and_resume_continues_the_count(
    short_csv: Path, tmp_path: Path
) -> None:
    logs = tmp_path / "runs"
    result = train(
        TrainRequest(
            algo="ppo",
            hyperparams={"n_steps": 32, "batch_size": 32, "n_epochs": 1},
            env_kwargs={"profile": str(short_csv), "randomize": False},
            n_timesteps=160,
            n_envs=1,
            log_folder=logs,
            eval_freq=0,
            save_freq=0,
            progress_bar=False,
            callbacks=[InterruptAt(40)],
        )
    )
    assert result.interrupted
    first = result.run_dir
    n0 = result.num_timesteps
    assert 40 <= n0 < 160
    assert (first / f"checkpoints/ppo_{n0}_steps.zip").is_file()
    assert (first / f"checkpoints/ppo_vecnormalize_{n0}_steps.pkl").is_file()
    cfg0 = yaml.safe_load((first / "config.yml").read_text())
    assert cfg0["training"]["status"] == "interrupted"
    assert find_checkpoint(first).num_timesteps == n0

    rc = main(["--resume", str(first), "--no-progress", "--eval-freq", "0", "--save-freq", "0"])
    assert rc == 0
    second = run_dirs(logs)[-1]
    assert second != first
    cfg = yaml.safe_load((second / "config.yml").read_text())
    assert cfg["resumed_from"]["num_timesteps"] == n0
    assert cfg["hyperparams"]["n_steps"] == 32 and cfg["n_timesteps"] == 160
    n1 = steps_in(second / "model.zip")
    assert n1 >= 160 and n1 - n0 < 160  # continued: only the remaining steps were trained

    # a finished run cannot be resumed without a larger budget
    assert main(["--resume", str(second), "--no-progress"]) == 2


# ---------------------------------------------------------------------------------------------
# Optuna
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["journal", "sqlite"])
def test_workers_opening_a_new_storage_at_once_share_one_study(tmp_path: Path, kind: str) -> None:
    """The race of a fresh SQLite file (two workers creating its schema at once) cannot happen:
    four processes released by one barrier open a new storage and study together."""
    import multiprocessing as mp

    from conftest import open_study_together, set_barrier

    url = str(tmp_path / "study.journal") if kind == "journal" else f"sqlite:///{tmp_path}/s.db"
    ctx = mp.get_context("spawn")
    n = 4
    with ctx.Pool(n, initializer=set_barrier, initargs=(ctx.Barrier(n),)) as pool:
        seen = pool.map(open_study_together, [url] * n)
    assert seen == [1] * n


def test_two_processes_share_one_optuna_study(short_csv: Path, tmp_path: Path) -> None:
    """Two workers of the same command on the default storage (a journal file in the log
    folder) add their trials to one study."""
    import optuna
    from optuna.storages.journal import JournalFileBackend, JournalStorage

    logs = tmp_path / "runs"
    args = [
        sys.executable,
        str(SCRIPT),
        "--optimize",
        "--n-trials",
        "1",
        "--trial-timesteps",
        "32",
        "--n-evaluations",
        "1",
        "--study-name",
        "shared",
        "--seed",
        "1",
        *cli(short_csv, logs, hyper=["n_epochs:1"]),
    ]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    procs = [
        subprocess.Popen(args, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        for _ in range(2)
    ]
    try:
        outs = [p.communicate(timeout=300)[0].decode() for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    for p, out in zip(procs, outs, strict=True):
        assert p.returncode == 0, out
    storage = JournalStorage(JournalFileBackend(str(logs / "optuna.journal")))
    study = optuna.load_study(study_name="shared", storage=storage)
    assert len(study.trials) == 2
    assert all(t.state.is_finished() for t in study.trials)
    best = logs / "optuna" / "shared_best.yml"
    assert "SurfTrack-v0" in yaml.safe_load(best.read_text())


# ---------------------------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------------------------


def test_unknown_algorithm_lists_the_choices(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--algo", "dqnx"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "dqnx" in err and "ppo" in err and "sac" in err and "td3" in err
    with pytest.raises(fac.AlgorithmError, match="valid choices: ppo, sac, td3"):
        fac.get_algo("a3c")


@pytest.mark.parametrize(
    ("hyper", "match"),
    [
        (["n_step:64"], r"unknown hyperparameter 'n_step'.*n_steps"),
        (["n_steps:abc"], r"PPO refused the hyperparameters.*'n_steps': 'abc'"),
        (["learning_rate:fast"], r"learning_rate='fast'.*lin_<value>"),
        (["gamma:1.5"], r"gamma=1.5 must be in \(0, 1\]"),
        (["batch_size:1"], r"batch_size=1 must be >= 2"),
        (["policy:CnnPolicyX"], r"valid choices for PPO: MlpPolicy"),
        (["policy_kwargs:__import__('os')"], r"'__' are not allowed"),
        (["noise_type:normal"], r"off-policy"),
        (["normalize:{norm_obs: true, clipobs: 5}"], r"unknown VecNormalize key"),
    ],
)
def test_bad_hyperparameters_fail_before_training(
    short_csv: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    hyper: list[str],
    match: str,
) -> None:
    logs = tmp_path / "runs"
    assert main(cli(short_csv, logs, hyper=hyper)) == 2
    import re

    assert re.search(match, capsys.readouterr().err), match
    assert not run_dirs(logs)  # nothing was started


@pytest.mark.parametrize(
    ("extra", "match"),
    [
        (["--env-kwargs", "profil:exp1"], r"unknown env kwarg.*profile"),
        (["--env-kwargs", "decision_interval:0"], r"decision_interval"),
        (["--env-kwargs", "profile:heldout:0"], r"held-out"),
        (["--env-kwargs", "profile:validation:1"], r"validation"),
        (["--eval-profiles", "heldout:3"], r"heldout set"),
        (["--hyperparams", "oops"], r"not key:value"),
    ],
)
def test_bad_env_kwargs_and_profiles_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], match: str
) -> None:
    assert main(["--log-folder", str(tmp_path), "--no-progress", *extra]) == 2
    import re

    assert re.search(match, capsys.readouterr().err), match


def test_resume_from_a_missing_or_corrupt_checkpoint_is_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["--resume", str(tmp_path / "nope"), "--no-progress"]) == 2
    assert "no such run folder or checkpoint" in capsys.readouterr().err
    with pytest.raises(CheckpointNotFoundError):
        find_checkpoint(tmp_path / "nope")

    run = tmp_path / "ppo_1"
    (run / "checkpoints").mkdir(parents=True)
    with pytest.raises(CheckpointNotFoundError, match="holds no checkpoint"):
        find_checkpoint(run)
    bad = run / "checkpoints" / "ppo_64_steps.zip"
    bad.write_bytes(b"not a zip file")
    (run / "config.yml").write_text(
        "algo: ppo\nhyperparams: {policy: MlpPolicy, n_timesteps: 128}\nenv_kwargs: {}\n"
        "seed: 0\nn_timesteps: 128\n"
    )
    assert main(["--resume", str(bad), "--no-progress"]) == 2
    assert "not a readable Stable-Baselines3 checkpoint" in capsys.readouterr().err
    with pytest.raises(CorruptCheckpointError, match="no readable checkpoint"):
        find_checkpoint(run)
    with zipfile.ZipFile(bad, "w") as zf:  # a zip, but not SB3's
        zf.writestr("hello.txt", "hi")
    with pytest.raises(CorruptCheckpointError, match="KeyError"):
        find_checkpoint(bad)


# ---------------------------------------------------------------------------------------------
# parsing and the hyperparameter files
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "value"),
    [
        ("1e-4", 1e-4),
        ("3E5", 300000.0),
        ("0.99", 0.99),
        ("64", 64),
        ("true", True),
        ("True", True),
        ("exp1", "exp1"),
        ("'exp1'", "exp1"),
        ("validation:0", "validation:0"),
        ("[64,64]", [64, 64]),
        ("{a: 1}", {"a": 1}),
        ("", None),
    ],
)
def test_values_parse_as_yaml(text: str, value: object) -> None:
    parsed = parse_value(text)
    assert parsed == value and type(parsed) is type(value)
    # the one key:value parser of train.py and evaluate.py types values the same way
    assert parse_key_values([f"k:{text}"]) == {"k": value}


def test_key_values_merge_mappings_and_refuse_bad_items() -> None:
    items = ["profile:'generator'", "randomize:True", "cell:{a: 1}", "cell:{b: 2}"]
    assert parse_key_values(items, merge_mappings=True) == {
        "profile": "generator",
        "randomize": True,
        "cell": {"a": 1, "b": 2},
    }
    assert parse_key_values(items)["cell"] == {"b": 2}
    for bad in ("oops", ":1", "a b:1", "k:[1,"):
        with pytest.raises(ConfigValueError):
            parse_key_values([bad])


def test_zoo_strings_evaluate_without_builtins() -> None:
    import torch.nn as nn

    kw = parse_literal("dict(net_arch=dict(pi=[64], vf=[64]), activation_fn=nn.ReLU)")
    assert kw == {"net_arch": {"pi": [64], "vf": [64]}, "activation_fn": nn.ReLU}
    for bad in ("__import__('os').system('true')", "open('x')", "dict(**x)", "().__class__"):
        with pytest.raises(HyperparameterError):
            parse_literal(bad)
    with pytest.raises(HyperparameterError, match=r"not a torch\.nn module"):
        resolve_spec(
            "ppo",
            {"policy": "MlpPolicy", "n_timesteps": 8},
            {"policy_kwargs": {"activation_fn": "dict"}},
        )


@pytest.mark.parametrize("algo", ["ppo", "sac", "td3"])
def test_hyperparameter_files_are_valid_and_zoo_compatible(algo: str) -> None:
    path = fac.default_hyperparams_path(algo)
    raw = yaml.safe_load(path.read_text())  # what rl_zoo3 reads (plain PyYAML)
    block = raw["SurfTrack-v0"]
    for key, value in block.items():
        if key in ("learning_rate", "gamma", "tau", "gae_lambda", "noise_std"):
            assert isinstance(value, float), f"{key} must load as a float in plain PyYAML"
    assert block["env_kwargs"]["profile"] == "generator" and block["env_kwargs"]["randomize"]
    spec = resolve_spec(algo, fac.load_hyperparams(algo))
    assert spec.n_envs == 2 and spec.normalize
    assert spec.normalize_kwargs["gamma"] == block["gamma"]
    assert spec.algo_kwargs["policy_kwargs"]["net_arch"] == [64, 64]
    if algo == "td3":
        assert spec.action_noise == ("normal", 0.1)


def test_linear_schedule_and_off_policy_train_freq() -> None:
    spec = resolve_spec(
        "sac",
        {"policy": "MlpPolicy", "n_timesteps": 10, "learning_rate": "lin_0.001"},
        overrides={"train_freq": [1, "episode"], "ent_coef": "auto_0.1"},
    )
    assert spec.algo_kwargs["learning_rate"](1.0) == pytest.approx(0.001)
    assert spec.algo_kwargs["learning_rate"](0.0) == pytest.approx(0.0)
    assert spec.algo_kwargs["train_freq"] == (1, "episode")
    with pytest.raises(HyperparameterError, match="ent_coef"):
        resolve_spec("sac", {"policy": "MlpPolicy", "n_timesteps": 10, "ent_coef": "autox"})


# ---------------------------------------------------------------------------------------------
# other algorithms; subprocess envs and a real Ctrl-C (slow)
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_off_policy_algorithms_train_and_resume(algo: str, short_csv: Path, tmp_path: Path) -> None:
    logs = tmp_path / "runs"
    hyper = ["learning_starts:32", "batch_size:32", "buffer_size:1000"]
    args = cli(
        short_csv, logs, "--algo", algo, "--timesteps", "96", "--eval-freq", "48", hyper=hyper
    )
    assert main(args) == 0
    (run,) = run_dirs(logs, algo)
    assert (run / "replay_buffer.pkl").is_file() and (run / "best_model.zip").is_file()
    rc = main(["--resume", str(run), "--timesteps", "160", "--no-progress", "--eval-freq", "0"])
    assert rc == 0
    cfg = yaml.safe_load((run_dirs(logs, algo)[-1] / "config.yml").read_text())
    assert cfg["resumed_from"]["num_timesteps"] >= 96
    assert cfg["training"]["num_timesteps"] >= 160


@pytest.mark.slow
def test_sigint_to_a_subprocess_run_saves_and_resumes(short_csv: Path, tmp_path: Path) -> None:
    """The default pipeline's layout (2 envs in subprocesses) and a real Ctrl-C to the group."""
    logs = tmp_path / "runs"
    args = [
        sys.executable,
        str(SCRIPT),
        *cli(short_csv, logs, "--timesteps", "100000", "--eval-freq", "0", "--save-freq", "0"),
    ]
    args[args.index("--n-envs") + 1] = "2"
    proc = subprocess.Popen(
        args,
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        start_new_session=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    assert proc.stdout is not None
    lines = []
    try:
        for line in proc.stdout:
            lines.append(line.decode())
            if "training PPO" in lines[-1]:
                break
        (run,) = wait_for(lambda: run_dirs(logs), what="the run folder")
        # two PPO updates logged (each after a 2 × 64-step rollout), then a Ctrl-C mid-run
        wait_for(
            lambda: tensorboard_scalar_count(run / "tb", "train/loss") >= 2,
            timeout_s=120,
            what="two logged PPO iterations",
        )
        os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does
        out = "".join(lines) + proc.communicate(timeout=120)[0].decode()
    finally:  # never leave a 100k-step training running behind a failed test
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, out
    (run,) = run_dirs(logs)
    ck = find_checkpoint(run)
    assert ck.model_path.parent.name in ("checkpoints", run.name) and ck.num_timesteps > 0
    assert ck.vecnormalize_path is not None
    cfg = yaml.safe_load((run / "config.yml").read_text())
    assert cfg["vec_env"] == "subproc" and cfg["training"]["status"] == "interrupted"
    rc = main(["--resume", str(run), "--timesteps", str(ck.num_timesteps + 64), "--no-progress"])
    assert rc == 0
