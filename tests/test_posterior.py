"""The posterior file (surftrack_env/posterior_file.py) and tuning for an identified cell: the
file's round trip and its refusals, joint seeded draws, the env's randomisation from a posterior,
``evaluate.py --cell FILE --cell-set posterior:PATH`` and ``train.py --finetune`` on a posterior.

The posterior is a handful of hand-written samples inside the plausible ranges; the simulations
run on the servo plant on short profiles (tiny budgets)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import short_flat_profile

from surftrack_env.cell_file import write_cell_file
from surftrack_env.cells import CELL_DRAW_SEED, DRAW_KEYS, PLAUSIBLE, CellDraw, given_cell
from surftrack_env.common.files import sha256_file
from surftrack_env.env import EnvError, SurfTrackEnv
from surftrack_env.experiments import EXPERIMENTS
from surftrack_env.posterior_file import (
    POSTERIOR_SCHEMA,
    PosteriorFileError,
    read_posterior_file,
    write_posterior_file,
)
from surftrack_env.profiles import SegmentBuilder

#: hand-written samples of every unknown of the table, inside the plausible ranges; each a
#: distinct cell (a stiff short-latency one, a soft slow one …) so a mixed draw would show
SAMPLES = [
    {
        "stiffness_scale": 1.40,
        "damping_n_s_mm": 0.03,
        "friction": 0.25,
        "cmd_latency_cycles": 1,
        "sensor_noise_scale": 0.8,
        "cmd_interpolation": "hold",
        "noise_at_output": False,
        "roughness_scale": 0.9,
    },
    {
        "stiffness_scale": 0.70,
        "damping_n_s_mm": 0.08,
        "friction": 0.60,
        "cmd_latency_cycles": 3,
        "sensor_noise_scale": 1.6,
        "cmd_interpolation": "cs8_4ms",
        "noise_at_output": True,
        "roughness_scale": 1.5,
    },
    {
        "stiffness_scale": 1.05,
        "damping_n_s_mm": 0.05,
        "friction": 0.40,
        "cmd_latency_cycles": 2,
        "sensor_noise_scale": 1.1,
        "cmd_interpolation": "hold",
        "noise_at_output": True,
        "roughness_scale": 1.2,
    },
    {
        "stiffness_scale": 1.80,
        "damping_n_s_mm": 0.02,
        "friction": 0.70,
        "cmd_latency_cycles": 1,
        "sensor_noise_scale": 0.6,
        "cmd_interpolation": "cs8_4ms",
        "noise_at_output": False,
        "roughness_scale": 0.8,
    },
]


def _post(tmp: Path, samples=SAMPLES, name: str = "posterior.json", **kw):
    return write_posterior_file(tmp / name, samples, samples[0], "exp1", go=True, **kw)


def _key(sample) -> tuple:
    return tuple(sample[k] for k in sorted(sample))


# ------------------------------------------------------------------------------ the file


def test_round_trip(tmp_path: Path) -> None:
    prior = {k: list(PLAUSIBLE.ranges[k]) for k in reversed(DRAW_KEYS)}  # any order given
    prior["stiffness_scale"] = [0.6, 1.9]
    post = write_posterior_file(
        tmp_path / "sub" / "p.json",
        [{**s, "cmd_latency_cycles": float(s["cmd_latency_cycles"])} for s in SAMPLES],
        {**SAMPLES[2], "friction": np.float64(0.41)},
        "exp2",
        unknowns=prior,
        summaries={"period_s": 0.11},
        sbi_version="0.23.2",
        go=True,
        verdict="narrow",
        meta={"log": "pass.csv"},
    )
    back = read_posterior_file(tmp_path / "sub" / "p.json")
    assert back == post
    assert back.sha256 == sha256_file(tmp_path / "sub" / "p.json")
    assert back.names == DRAW_KEYS  # written in the table's order
    assert back.prior["stiffness_scale"] == (0.6, 1.9)
    assert back.samples == tuple(SAMPLES)  # 1.0 latency read as the integer 1
    assert isinstance(back.samples[0]["cmd_latency_cycles"], int)
    assert back.map["friction"] == pytest.approx(0.41) and back.settings == "exp2"
    assert (back.summaries, back.sbi_version, back.go, back.verdict, back.meta) == (
        {"period_s": 0.11},
        "0.23.2",
        True,
        "narrow",
        {"log": "pass.csv"},
    )
    doc = json.loads((tmp_path / "sub" / "p.json").read_text())
    assert doc["schema"] == POSTERIOR_SCHEMA and back.to_document() == doc
    m = back.map_cell()
    assert m.label == "map:cell0" and m.friction == pytest.approx(0.41)
    k = m.options("exp2")["stiffness_n_mm"]
    assert k == pytest.approx(1.05 * EXPERIMENTS["exp2"].series_stiffness_n_mm)


def test_an_unknown_not_inferred_is_left_out(tmp_path: Path) -> None:
    only = [{"friction": 0.3, "cmd_latency_cycles": 2}, {"friction": 0.5, "cmd_latency_cycles": 1}]
    post = _post(tmp_path, only)
    assert post.names == ("friction", "cmd_latency_cycles")
    assert post.prior["friction"] == PLAUSIBLE.ranges["friction"]
    c = post.draws(1, 0)[0]
    assert c.stiffness_scale == 1.0 and c.damping_n_s_mm is None  # the settings' own
    opts = post.randomization().options(c, "exp1")
    assert set(opts) == {"friction", "cmd_latency_cycles"}  # the stiffness is not set


def _doc(**changes):
    doc = {
        "schema": POSTERIOR_SCHEMA,
        "created": "2026-12-24T05:00:00+00:00",
        "settings": "exp1",
        "unknowns": [
            {"name": "stiffness_scale", "prior": [0.5, 2.0]},
            {"name": "cmd_latency_cycles", "prior": [1, 3]},
            {"name": "noise_at_output", "prior": [False, True]},
        ],
        "samples": [
            {"stiffness_scale": 1.2, "cmd_latency_cycles": 2, "noise_at_output": False},
            {"stiffness_scale": 0.9, "cmd_latency_cycles": 1, "noise_at_output": True},
        ],
        "map": {"stiffness_scale": 1.2, "cmd_latency_cycles": 2, "noise_at_output": False},
    }
    for k, v in changes.items():
        if v is None:
            doc.pop(k)
        else:
            doc[k] = v
    return doc


def _sample(**kw):
    return [{"stiffness_scale": 1.2, "cmd_latency_cycles": 2, "noise_at_output": False, **kw}]


@pytest.mark.parametrize(
    ("changes", "words"),
    [
        ({"schema": "surftrack-posterior/0"}, ["schema", "surftrack-posterior/1"]),
        ({"samples": None}, ["missing", "samples"]),
        ({"map": None}, ["missing", "map"]),
        ({"extra": 1}, ["unknown key", "extra", "meta"]),
        ({"settings": "exp3"}, ["settings", "exp1"]),
        ({"created": 5}, ["created"]),
        ({"samples": []}, ["samples", "empty"]),
        ({"samples": {"stiffness_scale": 1}}, ["samples", "list"]),
        ({"samples": _sample(stiffness_scale=2.5)}, ["samples[0].stiffness_scale", "outside"]),
        ({"samples": _sample(stiffness_scale="1.2")}, ["samples[0].stiffness_scale", "number"]),
        ({"samples": _sample(cmd_latency_cycles=1.5)}, ["cmd_latency_cycles", "integer"]),
        ({"samples": _sample(cmd_latency_cycles=4)}, ["cmd_latency_cycles", "outside"]),
        ({"samples": _sample(noise_at_output=1)}, ["noise_at_output", "boolean"]),
        ({"samples": _sample(friction=0.3)}, ["samples[0]", "friction", "unknowns"]),
        ({"samples": [{"stiffness_scale": 1.2}]}, ["samples[0]", "lacks", "cmd_latency_cycles"]),
        ({"samples": [None]}, ["samples[0]", "object"]),
        ({"map": {"stiffness_scale": 1.2}}, ["map", "lacks"]),
        ({"go": "yes"}, ["go", "true or false"]),
        ({"meta": [1]}, ["meta", "object"]),
        (
            {"unknowns": [{"name": "friction", "prior": [0.1, 0.5]}]},
            ["unknowns[0].prior", "plausible"],
        ),
        ({"unknowns": [{"name": "frictio", "prior": [0.2, 0.5]}]}, ["unknowns[0]", "frictio"]),
        (
            {
                "unknowns": [
                    {"name": "cmd_latency_cycles", "prior": [1, 3]},
                    {"name": "stiffness_scale", "prior": [0.5, 2.0]},
                    {"name": "noise_at_output", "prior": [False, True]},
                ]
            },
            ["order", "DRAW_KEYS"],
        ),
        (
            {
                "unknowns": [
                    {"name": "stiffness_scale", "prior": [0.5, 2.0]},
                    {"name": "cmd_latency_cycles", "prior": [1, 3]},
                    {"name": "noise_at_output", "prior": [0, 1]},
                ]
            },
            ["noise_at_output", "prior"],
        ),
        (
            {
                "unknowns": [
                    {"name": "stiffness_scale", "prior": [0.5, 2.0]},
                    {"name": "cmd_latency_cycles", "prior": [1, 3]},
                    {"name": "noise_at_output", "prior": [False, True]},
                    {"name": "cmd_interpolation", "prior": ["linear"]},
                ]
            },
            ["cmd_interpolation"],
        ),
    ],
)
def test_bad_files_are_refused_naming_the_file_and_key(tmp_path: Path, changes, words) -> None:
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(_doc(**changes)))
    with pytest.raises(PosteriorFileError) as err:
        read_posterior_file(path)
    msg = str(err.value)
    assert str(path) in msg
    for w in words:
        assert w in msg, msg


def test_unreadable_files_and_refused_writes(tmp_path: Path) -> None:
    with pytest.raises(PosteriorFileError, match="cannot read"):
        read_posterior_file(tmp_path / "none.json")
    (tmp_path / "x.json").write_text("{not json")
    with pytest.raises(PosteriorFileError, match="not valid JSON"):
        read_posterior_file(tmp_path / "x.json")
    (tmp_path / "ok.json").write_text(json.dumps(_doc()))
    assert len(read_posterior_file(tmp_path / "ok.json").samples) == 2
    # a refused write leaves nothing behind (and an older file untouched)
    target = tmp_path / "w.json"
    with pytest.raises(PosteriorFileError, match="friction"):
        write_posterior_file(target, [{**SAMPLES[0], "friction": 0.9}], SAMPLES[0], "exp1")
    assert not target.exists() and list(tmp_path.glob(".w.*")) == []
    with pytest.raises(PosteriorFileError, match=r"NaN|number"):
        write_posterior_file(target, [{**SAMPLES[0], "friction": math.nan}], SAMPLES[0], "exp1")
    assert not target.exists()


# ------------------------------------------------------------------------------ draws


def test_draws_are_seeded_joint_and_prefix_stable(tmp_path: Path) -> None:
    post = _post(tmp_path)
    a, b = post.draws(12, seed=5), post.draws(12, seed=5)
    assert a == b
    assert post.draws(4, seed=5) == a[:4]  # the first k of n are a k-draw's
    assert [c.index for c in a] == list(range(12)) and a[0].label == "posterior:cell0"
    other = post.draw_indices(12, seed=6)
    assert other != post.draw_indices(12, seed=5)  # another seed, other cells
    samples = {_key(s) for s in SAMPLES}
    for c in a + post.draws(12, seed=6):
        vals = {k: getattr(c, k) for k in DRAW_KEYS}
        assert _key(vals) in samples  # a whole sample, never a mix of two
    assert set(post.draw_indices(40, seed=1)) == set(range(len(SAMPLES)))  # with replacement
    with pytest.raises(PosteriorFileError):
        post.draws(-1)


def test_require_go(tmp_path: Path) -> None:
    no = write_posterior_file(tmp_path / "no.json", SAMPLES, SAMPLES[0], "exp1", go=False,
                              verdict="fits no cell of the prior")  # fmt: skip
    with pytest.raises(PosteriorFileError, match=r"no-go.*fits no cell"):
        no.require_go("train.py")
    _post(tmp_path).require_go("train.py")


# ------------------------------------------------------------------------------ the env


def test_env_randomisation_draws_whole_samples(tmp_path: Path) -> None:
    post = _post(tmp_path)
    env = SurfTrackEnv(
        profile="exp1",
        plant="servo",
        randomize=True,
        randomization=f"posterior:{post.path}",
        cell={"sensor_latency_cycles": 1},
    )
    seen = set()
    try:
        for seed in range(8):
            _, info = env.reset(seed=seed)
            c = dict(info["cell"])
            assert c.pop("sensor_latency_cycles") == 1  # the caller's options stay
            assert c.pop("part_seed") > 0  # a new printed part, as any randomisation
            c["stiffness_scale"] = c.pop("stiffness_n_mm") / 19.0
            match = [
                j
                for j, s in enumerate(SAMPLES)
                if set(s) == set(c)
                and all(
                    (c[k] == pytest.approx(v)) if isinstance(v, float) else c[k] == v
                    for k, v in s.items()
                )
            ]
            assert len(match) == 1, c
            seen.add(match[0])
            assert 6.0 <= info["force_d_n"] <= 15.0 and 0.008 <= info["dx_mm"] <= 0.016
        # the draw is the env's np_random: the same seed, the same cell
        _, again = env.reset(seed=3)
        _, first = SurfTrackEnv(
            profile="exp1", plant="servo", randomize=True, randomization=post
        ).reset(seed=3)
        assert again["cell"]["friction"] == first["cell"]["friction"]
    finally:
        env.close()
    assert len(seen) >= 2
    with pytest.raises(EnvError, match=r"randomization.*cannot read"):
        SurfTrackEnv(randomization=f"posterior:{tmp_path / 'none.json'}")


def test_the_ranges_randomisation_is_unchanged() -> None:
    """The joint hook leaves the ranges' draw as it was: training_v1's draw, by hand."""
    env = SurfTrackEnv(profile="exp1", plant="servo", randomize=True)
    rng = np.random.default_rng(11)
    o, f, dx = env._draw_randomized(np.random.default_rng(11), "exp1")
    want = [rng.uniform(14, 20), rng.uniform(0.02, 0.1), rng.uniform(0.2, 0.4)]
    want += [rng.uniform(0.5, 2.0), int(rng.integers(1, 3))]
    got = [o[k] for k in ("stiffness_n_mm", "damping_n_s_mm", "friction", "sensor_noise_scale")]
    assert [*got, o["cmd_latency_cycles"]] == want
    assert o["part_seed"] == int(rng.integers(1, 2**31 - 1))
    assert (f, dx) == (rng.uniform(6.0, 15.0), rng.uniform(0.008, 0.016))


def test_given_cell_keeps_every_option() -> None:
    c = given_cell({"stiffness_n_mm": 38.0, "friction": 0.5, "sensor_latency_cycles": 2}, "exp1",
                   "file:x")  # fmt: skip
    assert c.label == "file:x" and c.stiffness_scale == pytest.approx(2.0)
    assert c.options("exp1") == {"stiffness_n_mm": 38.0, "friction": 0.5,
                                 "sensor_latency_cycles": 2}  # fmt: skip
    assert c.options("exp2")["stiffness_n_mm"] == pytest.approx(78.0)
    assert isinstance(c, CellDraw) and not c.nominal


# ------------------------------------------------------------------------------ evaluate


def _tiny_csv(tmp: Path) -> Path:
    b = SegmentBuilder()
    b.flat(3.0).convex_arc(math.radians(-15), dx_mm=3.0).ramp(2.0)
    b.concave_arc(math.radians(0), dx_mm=3.0).flat(3.0)
    prof = b.build(
        "tiny", contact_start_mm=1.0, contact_end_mm=12.0,
        trim_windows_mm=((1.0, 1.3), (11.7, 12.0)),
    )  # fmt: skip
    path = tmp / "tiny.csv"
    prof.to_csv(path)
    return path


def test_evaluate_on_a_cell_file_and_posterior_draws(tmp_path: Path) -> None:
    from train.evaluate import main

    post = _post(tmp_path)
    true = write_cell_file(
        tmp_path / "true_cell.json",
        {"stiffness_n_mm": 24.0, "cmd_latency_cycles": 2, "friction": 0.45},
        settings="exp1",
    )
    out = tmp_path / "eval"
    rc = main(
        ["--profiles", str(_tiny_csv(tmp_path)), "--eps", "", "--grid", "0.1,0.3",
         "--cell", str(true), "--cells", "1", "--cell-set", f"posterior:{post.path}",
         "--robust-cells", "1", "--seeds", "1", "--plant", "servo", "--jobs", "1",
         "--no-progress", "--out", str(out)]
    )  # fmt: skip
    assert rc == 0
    doc = json.loads((out / "results.json").read_text())
    meta = doc["meta"]
    assert [c["label"] for c in meta["cells"]] == ["file:true_cell", "posterior:cell0"]
    assert meta["cells"][0]["stiffness_scale"] == pytest.approx(24.0 / 19.0)
    # the drawn and the fair robust choice's cells are whole posterior samples, as recorded
    (j,) = meta["posterior"]["cell_samples"]
    (k,) = meta["posterior"]["robust_cell_samples"]
    assert meta["cells"][1]["friction"] == SAMPLES[j]["friction"]
    (sel,) = meta["robust_cells"]
    assert sel["label"] == "select:cell0" and sel["friction"] == SAMPLES[k]["friction"]
    assert meta["posterior"]["sha256"] == post.sha256
    assert {r["cell"] for r in doc["rows"]} == {
        "nominal", "file:true_cell", "posterior:cell0", "select:cell0"
    }  # fmt: skip
    fair = [r for r in doc["rows"] if r["controller"] == "robust fixed[other cells]"]
    assert {r["cell"] for r in fair} == {"nominal", "file:true_cell", "posterior:cell0"}
    report = (out / "report.md").read_text()
    assert "file:true_cell" in report and "posterior:cell0" in report
    assert str(true) in report and str(post.path) in report


def test_evaluate_refuses_bad_posterior_and_cell_input(tmp_path: Path, capsys) -> None:
    from train.evaluate import main

    post = _post(tmp_path)
    base = ["--profiles", "exp1", "--grid", "0,0.2", "--out", str(tmp_path / "o")]
    for extra, words in (
        (["--cells", "1", "--cell-set", "posterior:" + str(tmp_path / "no.json")],
         ("--cell-set", "cannot read")),
        (["--cells", "1", "--cell-set", f"posterior:{post.path}", "--cell-ranges",
          "friction:[0.2, 0.3]"], ("--cell-ranges", "posterior")),
        (["--cell", str(tmp_path / "no_cell.json")], ("--cell",)),
    ):  # fmt: skip
        assert main(base + extra) == 2
        err = capsys.readouterr().err
        assert all(w in err for w in words), err
    with pytest.raises(SystemExit):
        main([*base, "--cells", "1", "--cell-set", "posterio"])


# ------------------------------------------------------------------------------ train


@pytest.fixture(scope="module")
def made_up_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A run folder with an untrained PPO (no normalisation) on a short flat part."""
    import gymnasium as gym
    from _train_fixtures import finish_run_folder
    from stable_baselines3 import PPO

    from surftrack_env.observation import OBS_VERSION

    root = tmp_path_factory.mktemp("runs")
    part = root / "short22.csv"
    short_flat_profile().to_csv(part)
    folder = root / "ppo_1"
    folder.mkdir()
    kw = {"profile": str(part), "action_mode": "eps_gains", "decision_interval": 25,
          "observation_version": OBS_VERSION, "plant": "servo"}  # fmt: skip
    env = gym.make("SurfTrack-v0", **kw)
    PPO("MlpPolicy", env, n_steps=64, batch_size=32, policy_kwargs={"net_arch": [8]}, seed=0).save(
        folder / "model.zip"
    )
    finish_run_folder(folder, env, "ppo", kw, False, 4)
    cfg = yaml.safe_load((folder / "config.yml").read_text())
    cfg["hyperparams"] = {"policy": "MlpPolicy", "n_steps": 64, "batch_size": 32, "n_epochs": 1,
                          "learning_rate": 3e-4, "policy_kwargs": "dict(net_arch=[8])"}  # fmt: skip
    cfg["seed"] = 0
    cfg["n_timesteps"] = 64
    (folder / "config.yml").write_text(yaml.safe_dump(cfg))
    return folder, part


def test_finetune_on_a_posterior_keeps_the_parts(made_up_run, tmp_path: Path) -> None:
    from train.train import main

    run, part = made_up_run
    post = _post(tmp_path)
    args = ["--finetune", str(run), "--env-kwargs", f"randomization:posterior:{post.path}",
            "--eval-profiles", str(part), "--eval-cells", "1", "--n-envs", "1",
            "--timesteps", "64", "--eval-freq", "64", "--save-freq", "0",
            "--log-folder", str(tmp_path / "ft"), "--no-progress"]  # fmt: skip
    assert main(args) == 0
    (ft,) = (tmp_path / "ft").iterdir()
    assert ft.name == f"ppo_1_ft_cell_{post.sha256[:8]}"
    cfg = yaml.safe_load((ft / "config.yml").read_text())
    assert cfg["env_kwargs"]["profile"] == str(part)  # the run's parts, not one new part
    assert cfg["env_kwargs"]["randomization"] == f"posterior:{post.path.resolve()}"
    assert cfg["env_kwargs"]["randomize"] is True
    for rec in (cfg["posterior"], cfg["finetune"]["posterior"]):
        assert rec["sha256"] == post.sha256 and rec["path"] == str(post.path.resolve())
    assert cfg["finetune"]["profile"] is None
    ev = cfg["eval"]
    assert ev["cell_set"].startswith("posterior:") and ev["profiles"] == [str(part)]
    (cell,) = ev["cells"]
    assert _key({k: cell[k] for k in DRAW_KEYS}) in {_key(s) for s in SAMPLES}
    assert cfg["training"]["status"] == "finished" and (ft / "best_model.zip").is_file()
    # a resume draws the same selection cells from the same file, and refuses a changed file
    from agents.training.checkpoints import ResumeError
    from agents.training.plan import plan_run
    from agents.training.run import TrainRequest

    plan = plan_run(TrainRequest(resume=str(ft), n_timesteps=128))
    assert plan.eval_cell_list == post.draws(1, cfg["eval"]["cell_seed"])
    assert plan.eval_part_seeds is None and plan.eval_profiles == [str(part)]
    _post(tmp_path, SAMPLES[::-1])  # the same path, other contents
    with pytest.raises(ResumeError, match="changed"):
        plan_run(TrainRequest(resume=str(ft), n_timesteps=128))


def test_finetune_refuses_a_no_go_or_changed_posterior(made_up_run, tmp_path: Path) -> None:
    from agents.training.finetune import FinetuneError
    from agents.training.plan import plan_run
    from agents.training.run import TrainRequest

    run, part = made_up_run
    no = write_posterior_file(tmp_path / "no.json", SAMPLES, SAMPLES[0], "exp1", go=False)
    with pytest.raises(FinetuneError, match="no-go"):
        plan_run(
            TrainRequest(finetune=str(run), env_kwargs={"randomization": f"posterior:{no.path}"})
        )
    with pytest.raises(FinetuneError, match="eval-part-seeds"):
        plan_run(
            TrainRequest(
                finetune=str(run),
                env_kwargs={"randomization": f"posterior:{_post(tmp_path).path}"},
                eval_part_seeds=[7],
            )
        )
    # a part of its own on the identified cell: selection on the part's prints on the MAP cell
    post = _post(tmp_path, name="p2.json")
    plan = plan_run(
        TrainRequest(
            finetune=str(run),
            finetune_profile=str(part),
            env_kwargs={"randomization": f"posterior:{post.path}"},
        )
    )
    assert plan.part_eval_cell["friction"] == SAMPLES[0]["friction"]
    assert plan.run_name == f"ppo_1_ft_short22_cell_{post.sha256[:8]}"
    assert plan.finetune["posterior"]["sha256"] == post.sha256


# ------------------------------------------------------------------------------ CMA schedule


def test_cma_schedule_scored_on_posterior_draws(tmp_path: Path) -> None:
    from conftest import FAST_ENV, episode_var

    from surftrack_env.profiles import get_profile
    from surftrack_env.tuners.schedule import GainSchedule, ScheduleTuner
    from train.optimize_schedule import main

    csv = tmp_path / "short22.csv"
    short_flat_profile().to_csv(csv)
    post = _post(tmp_path)
    out = tmp_path / "cma"
    rc = main(
        ["--profile", str(csv), "--knots", "2", "--seeds", "1", "--test-seeds", "1",
         "--start-grid", "0.1,0.3", "--budget", "4", "--popsize", "4", "--cells", "1",
         "--cell-set", f"posterior:{post.path}", "--env-kwargs", "dx_mm:0.048",
         "--no-progress", "--out", str(out)]
    )  # fmt: skip
    assert rc == 0
    res = json.loads((out / "result.json").read_text())
    cfg = res["config"]
    assert cfg["cell_set"] == f"posterior:{post.path}"
    ((j,), (k,)) = post.draw_indices(1), post.draw_indices(1, seed=CELL_DRAW_SEED + 1)
    (cell,), (test,) = cfg["cells"], cfg["test_cells"]
    assert cell["label"] == "posterior:cell0" and cell["friction"] == SAMPLES[j]["friction"]
    assert test["label"] == "test:cell0" and test["friction"] == SAMPLES[k]["friction"]
    # the saved schedule's cost is its variance on the posterior's cell, not on the nominal one
    prof = get_profile(str(csv))
    sched = GainSchedule.load(out / "schedule.json", profile=prof)
    assert sched.source["cells"] == ["posterior:cell0"]
    kw = {**FAST_ENV, "plant": "servo", "cell": post.cell(j).options("exp1")}
    var = episode_var(ScheduleTuner(sched), prof, 0, kw)
    assert var == pytest.approx(sched.source["cost_n2"], rel=1e-9)
    no = write_posterior_file(tmp_path / "no.json", SAMPLES, SAMPLES[0], "exp1", go=False)
    assert main(["--profile", str(csv), "--cells", "1", "--cell-set", f"posterior:{no.path}",
                 "--out", str(tmp_path / "cma_no")]) == 2  # fmt: skip
