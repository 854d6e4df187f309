"""train/train.py --finetune (agents/training/finetune.py): a trained run specialised to one part.

Tiny budgets on short flat profiles (≈ 60 decisions per episode) in a tmp folder: a 64-step base
run, a 64-step fine-tuning on a longer flat part, its export, Ctrl-C and resume, and the input
that is refused before any simulation."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from _train_fixtures import InterruptAt
from conftest import short_flat_profile
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv

from agents.training.finetune import (
    DEFAULT_EVAL_PART_SEEDS,
    FinetuneError,
    find_finetune_source,
    scaled_learning_rate,
)
from agents.training.plan import plan_run
from agents.training.run import TrainRequest, train
from agents.training.sb3_factory import _SpacesOnlyEnv
from surftrack_env.tuners.schedule import GainSchedule
from train.export import main as export_main
from train.train import main

TINY_PPO = ["n_steps:64", "batch_size:32", "n_epochs:1"]


@pytest.fixture(scope="module")
def parts(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The training profile of the base run and the 'new part' (a longer flat one)."""
    d = tmp_path_factory.mktemp("parts")
    out = {"train": d / "short22.csv", "part": d / "my_part.csv"}
    short_flat_profile().to_csv(out["train"])
    short_flat_profile("my_part", 26.0).to_csv(out["part"])
    return out


@pytest.fixture(scope="module")
def base_run(parts: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 64-step PPO run with a best model (one evaluation) and normalisation."""
    logs = tmp_path_factory.mktemp("runs")
    args = [
        "--n-envs",
        "1",
        "--env-kwargs",
        f"profile:{parts['train']}",
        "randomize:False",
        "--eval-profiles",
        str(parts["train"]),
        "--log-folder",
        str(logs),
        "--no-progress",
        "--hyperparams",
        *TINY_PPO,
        "--timesteps",
        "64",
        "--eval-freq",
        "64",
        "--save-freq",
        "0",
    ]
    assert main(args) == 0
    run = logs / "ppo_1"
    assert (run / "best_model.zip").is_file()
    return run


@pytest.fixture(scope="module")
def ft_run(base_run: Path, parts: dict[str, Path]) -> Path:
    args = [
        "--finetune",
        str(base_run),
        "--profile",
        str(parts["part"]),
        "--n-envs",
        "1",
        "--timesteps",
        "64",
        "--eval-freq",
        "64",
        "--save-freq",
        "64",
        "--eval-part-seeds",
        "7",
        "--no-progress",
    ]
    assert main(args) == 0
    run = base_run.parent / "ppo_1_ft_my_part"
    assert run.is_dir()
    return run


def test_finetune_writes_a_run_folder(ft_run: Path, base_run: Path, parts: dict[str, Path]) -> None:
    for name in (
        "model.zip",
        "vecnormalize.pkl",
        "best_model.zip",
        "best_vecnormalize.pkl",
        "evaluations.npz",
        "config.yml",
        "args.yml",
        "command.txt",
        "train.log",
        "checkpoints/ppo_64_steps.zip",
        "checkpoints/ppo_vecnormalize_64_steps.pkl",
    ):
        assert (ft_run / name).is_file(), name
    cfg = yaml.safe_load((ft_run / "config.yml").read_text())
    base_cfg = yaml.safe_load((base_run / "config.yml").read_text())
    assert cfg["algo"] == "ppo" and cfg["n_timesteps"] == 64
    kw = cfg["env_kwargs"]
    assert kw["profile"] == str(parts["part"].resolve()) and kw["randomize"] is True
    for key in ("action_mode", "decision_interval", "tuning_limits", "initial_eps"):
        assert kw[key] == base_cfg["env_kwargs"][key]
    hp = cfg["hyperparams"]
    assert hp["n_steps"] == 64 and hp["learning_rate"] == pytest.approx(1e-4)
    ft = cfg["finetune"]
    assert ft["from"]["model"] == str(base_run / "best_model.zip")
    assert ft["from"]["vecnormalize"] == str(base_run / "best_vecnormalize.pkl")
    assert ft["profile"]["name"] == "my_part" and ft["profile"]["reserved_set"] is None
    assert ft["base_learning_rate"] == pytest.approx(3e-4)
    assert ft["update_normalization"] is False
    assert cfg["eval"]["part_seeds"] == [7] and cfg["eval"]["n_episodes"] == 1
    assert cfg["training"]["status"] == "finished"
    # the step count restarts; the start is scored before the first update
    assert PPO.load(ft_run / "model.zip", device="cpu").num_timesteps == 64
    with np.load(ft_run / "evaluations.npz") as d:
        assert list(d["timesteps"]) == [0, 64]
    # the loaded statistics are frozen by default
    import pickle

    with (base_run / "best_vecnormalize.pkl").open("rb") as fh:
        before = pickle.load(fh)
    with (ft_run / "vecnormalize.pkl").open("rb") as fh:
        after = pickle.load(fh)
    assert after.obs_rms.count == before.obs_rms.count
    np.testing.assert_array_equal(after.obs_rms.mean, before.obs_rms.mean)


def test_export_writes_the_fine_tuned_schedule(ft_run: Path, parts: dict[str, Path]) -> None:
    out = ft_run / "export_test"
    rc = export_main(
        [str(ft_run), "--profile", str(parts["part"]), "--best", "--no-onnx", "--out", str(out)]
    )
    assert rc == 0
    sched = GainSchedule.load(out / "schedule_my_part.json")
    assert len(sched) > 2 and (out / "schedule_my_part.csv").is_file()


def test_ctrl_c_and_resume_of_a_finetuning_run(base_run: Path, parts: dict[str, Path]) -> None:
    res = train(
        TrainRequest(
            finetune=base_run / "model.zip",
            finetune_profile=str(parts["part"]),
            n_timesteps=128,
            n_envs=1,
            hyperparams={"n_steps": 32, "batch_size": 32},
            eval_freq=0,
            save_freq=0,
            log_folder=base_run.parent / "resume",
            progress_bar=False,
            callbacks=[InterruptAt(40)],
        )
    )
    assert res.interrupted and res.run_dir.name == "ppo_1_ft_my_part"
    n0 = res.num_timesteps
    assert (res.run_dir / f"checkpoints/ppo_{n0}_steps.zip").is_file()
    cfg0 = yaml.safe_load((res.run_dir / "config.yml").read_text())
    assert cfg0["training"]["status"] == "interrupted"
    assert cfg0["finetune"]["from"]["model"] == str(base_run / "model.zip")

    rc = main(["--resume", str(res.run_dir), "--no-progress", "--eval-freq", "0"])
    assert rc == 0
    second = res.run_dir.with_name("ppo_1_ft_my_part_2")
    cfg = yaml.safe_load((second / "config.yml").read_text())
    assert cfg["resumed_from"]["num_timesteps"] == n0
    assert cfg["finetune"]["name"] == "ppo_1_ft_my_part"
    assert cfg["env_kwargs"]["profile"] == str(parts["part"].resolve())
    assert cfg["hyperparams"]["learning_rate"] == pytest.approx(1e-4)
    assert PPO.load(second / "model.zip", device="cpu").num_timesteps >= 128  # whole rollouts


def test_a_held_out_profile_may_be_fine_tuned_on(base_run: Path) -> None:
    """Only planned (no simulation): the committed held-out set is allowed, and recorded."""
    plan = plan_run(TrainRequest(finetune=base_run, finetune_profile="heldout:4", n_envs=1))
    assert plan.finetune is not None
    assert plan.finetune["profile"]["reserved_set"] == "heldout"
    assert plan.finetune["eval_part_seeds"] == list(DEFAULT_EVAL_PART_SEEDS)
    assert plan.spec.env_kwargs["profile"] == "heldout:4" and plan.run_name == "ppo_1_ft_heldout_04"
    assert plan.init is not None and plan.init.model_path.name == "best_model.zip"


def test_the_newest_model_when_there_is_no_best(base_run: Path, tmp_path: Path) -> None:
    run = tmp_path / "ppo_9"
    run.mkdir()
    for name in ("model.zip", "vecnormalize.pkl", "config.yml"):
        shutil.copy2(base_run / name, run / name)
    src = find_finetune_source(run)
    assert src.model_path == run / "model.zip" and src.vecnormalize_path == run / "vecnormalize.pkl"


def _wrong_space_run(base_run: Path, where: Path) -> Path:
    """A run folder whose model observes 20 floats (SurfTrack-v0 gives 22)."""
    where.mkdir()
    obs = spaces.Box(-np.inf, np.inf, (20,), np.float32)
    act = spaces.Box(-1.0, 1.0, (4,), np.float32)
    env = DummyVecEnv([lambda: _SpacesOnlyEnv(obs, act)])
    PPO("MlpPolicy", env, n_steps=64, batch_size=32, device="cpu").save(where / "model.zip")
    env.close()
    shutil.copy2(base_run / "config.yml", where / "config.yml")
    shutil.copy2(base_run / "vecnormalize.pkl", where / "vecnormalize.pkl")
    return where


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("missing", "no such run folder or model file"),
        ("empty", "holds no model"),
        ("no_config", "no config.yml"),
        ("damaged", "not a readable Stable-Baselines3 model"),
        ("obs_space", "the model observes (20,)"),
        ("no_profile", "needs --profile PART"),
        ("missing_profile", "no such profile file"),
        ("malformed_profile", "--profile"),
        ("generator", "one part"),
        ("policy_kwargs", "'policy_kwargs' cannot change"),
        ("env_profile", "give the part with --profile"),
        ("action_mode", "'action_mode' cannot change"),
        ("algo", "trained with ppo, not sac"),
        ("eval_profiles", "drop --eval-profiles"),
        ("profile_alone", "belong to --finetune RUN"),
        ("resume_and_finetune", "cannot be combined"),
        ("part_seeds", "distinct seeds"),
    ],
)
def test_bad_finetune_input_is_refused_before_training(
    case: str,
    message: str,
    base_run: Path,
    parts: dict[str, Path],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    run, profile = str(base_run), str(parts["part"])
    extra: list[str] = []
    if case == "missing":
        run = str(tmp_path / "nope")
    elif case == "empty":
        (tmp_path / "empty").mkdir()
        run = str(tmp_path / "empty")
    elif case == "no_config":
        (tmp_path / "nc").mkdir()
        shutil.copy2(base_run / "model.zip", tmp_path / "nc" / "model.zip")
        run = str(tmp_path / "nc")
    elif case == "damaged":
        (tmp_path / "dm").mkdir()
        (tmp_path / "dm" / "model.zip").write_bytes(b"not a zip")
        shutil.copy2(base_run / "config.yml", tmp_path / "dm" / "config.yml")
        run = str(tmp_path / "dm")
    elif case == "obs_space":
        run = str(_wrong_space_run(base_run, tmp_path / "ws"))
    elif case == "missing_profile":
        profile = str(tmp_path / "missing.csv")
    elif case == "malformed_profile":
        bad = tmp_path / "bad.csv"
        bad.write_text("x_mm,z_mm\n0,0\nfoo,bar\n")
        profile = str(bad)
    elif case == "generator":
        profile = "generator"
    elif case == "policy_kwargs":
        extra = ["--hyperparams", 'policy_kwargs:"dict(net_arch=[8])"']
    elif case == "env_profile":
        extra = ["--env-kwargs", "profile:exp1"]
    elif case == "action_mode":
        extra = ["--env-kwargs", "action_mode:eps"]
    elif case == "algo":
        extra = ["--algo", "sac"]
    elif case == "eval_profiles":
        extra = ["--eval-profiles", "validation:0"]
    elif case == "part_seeds":
        extra = ["--eval-part-seeds", "3", "3"]
    if case == "profile_alone":
        argv = ["--profile", profile]
    elif case == "resume_and_finetune":
        argv = ["--finetune", run, "--resume", run, "--profile", profile]
    elif case == "no_profile":
        argv = ["--finetune", run]
    else:
        argv = ["--finetune", run, "--profile", profile, *extra]
    before = sorted(p.name for p in base_run.parent.iterdir())
    assert main([*argv, "--no-progress", "--n-envs", "1"]) == 2
    err = capsys.readouterr().err
    assert message in err, err
    assert sorted(p.name for p in base_run.parent.iterdir()) == before  # no run folder


def test_a_bad_model_raises_finetune_error(tmp_path: Path) -> None:
    (tmp_path / "x.txt").write_text("")
    with pytest.raises(FinetuneError, match=r"expected a run folder or a model \.zip"):
        find_finetune_source(tmp_path / "x.txt")


def test_scaled_learning_rate() -> None:
    assert scaled_learning_rate(3e-4) == pytest.approx(1e-4)
    assert scaled_learning_rate("lin_0.0003") == "lin_0.0001"
    with pytest.raises(FinetuneError):
        scaled_learning_rate("cosine")


def test_sac_finetune_starts_without_a_random_warm_up(
    parts: dict[str, Path], tmp_path: Path
) -> None:
    """Off-policy: learning_starts 0 and an empty replay buffer (the run's holds other parts)."""
    from stable_baselines3 import SAC

    logs = tmp_path / "runs"
    base = [
        "--algo",
        "sac",
        "--n-envs",
        "1",
        "--env-kwargs",
        f"profile:{parts['train']}",
        "randomize:False",
        "--log-folder",
        str(logs),
        "--no-progress",
        "--hyperparams",
        "learning_starts:32",
        "batch_size:32",
        "buffer_size:1000",
        "--timesteps",
        "64",
        "--eval-freq",
        "0",
        "--save-freq",
        "0",
    ]
    assert main(base) == 0
    ft = ["--finetune", str(logs / "sac_1"), "--profile", str(parts["part"]), "--n-envs", "1"]
    assert main([*ft, "--timesteps", "48", "--eval-freq", "0", "--no-progress"]) == 0
    run = logs / "sac_1_ft_my_part"
    cfg = yaml.safe_load((run / "config.yml").read_text())
    assert cfg["hyperparams"]["learning_starts"] == 0
    assert cfg["finetune"]["from"]["model"] == str(logs / "sac_1" / "model.zip")
    model = SAC.load(run / "model.zip", device="cpu")
    assert model.learning_starts == 0 and model.num_timesteps == 48
    assert model.learning_rate == pytest.approx(1e-4)
    assert (run / "replay_buffer.pkl").is_file()
