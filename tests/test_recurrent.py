"""A recurrent tuner end to end: RecurrentPPO training (resume, best model on validation
profiles × drawn cells), the model as a tuner, its ONNX export with the LSTM state as inputs and
outputs (``surftrack-onnx-policy/2``) checked against torch on observation sequences, the
``/1`` sidecars still read unchanged, and the state reset per run and advanced once per
decision — in the simulator and in the driver against the virtual cell.

Tiny budgets: an untrained 8-unit LSTM (``_train_fixtures.make_recurrent_run``), a 6 mm contact
span at Δx = 0.05 mm, a 22 mm flat profile for training.
"""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml
from _driver_fixtures import (
    make_driver,
    run_driver,
    short_profile,
    virtual_cell,
    write_dummy_policy,
)
from _train_fixtures import make_recurrent_run
from conftest import short_flat_profile

import surftrack_env  # noqa: F401  (registers SurfTrack-v0)
from agents.evaluation.rollout import run_episode
from agents.export import CHECK_ATOL, export_onnx, load_model, recurrent_check
from agents.training import sb3_factory as fac
from agents.training.sb3_envs import eval_cell_draws, eval_env_names
from surftrack_env.driver.gains import PolicyGains, gain_source
from surftrack_env.episode import EpisodeRules
from surftrack_env.profiles import SegmentBuilder
from surftrack_env.tuners import load_tuner
from surftrack_env.tuners.onnx_policy import (
    RECURRENT_SIDECAR_SCHEMA,
    SIDECAR_SCHEMA,
    OnnxPolicy,
    OnnxPolicyError,
    OnnxPolicyTuner,
)
from train.train import main as train_main

DX_MM = 0.05


def _tiny_profile():
    b = SegmentBuilder()
    b.flat(3.0).convex_arc(math.radians(-10.0), dx_mm=2.0).ramp(3.0)
    return b.build("tiny", 1.0, 7.0, [(1.0, 1.6), (6.4, 7.0)])


@pytest.fixture(scope="module")
def tiny_csv(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("profiles") / "tiny.csv"
    _tiny_profile().to_csv(path)
    return path


@pytest.fixture(scope="module")
def rec_run(tmp_path_factory) -> Path:
    return make_recurrent_run(tmp_path_factory.mktemp("runs") / "recurrentppo_1", dx_mm=DX_MM)


@pytest.fixture(scope="module")
def rec_export(rec_run: Path, tiny_csv: Path) -> Path:
    out = rec_run / "export" / "policy.onnx"
    export_onnx(load_model(rec_run), out, str(tiny_csv))
    return out


def _raw_sequences(m, n_seq: int, n_steps: int, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    n = m.tuner.model.observation_space.shape[0]
    obs = rng.normal(0.0, 1.0, (n_steps, n_seq, n))
    vn = m.tuner.vecnormalize
    return (vn.obs_rms.mean + obs * np.sqrt(vn.obs_rms.var)).astype(np.float32)


# ---------------------------------------------------------------------------------------------
# ONNX: the sidecar, the graph against torch, the state
# ---------------------------------------------------------------------------------------------


def test_recurrent_export_writes_the_state_into_the_sidecar_and_graph(rec_export: Path):
    doc = json.loads(rec_export.with_suffix(".json").read_text())
    assert doc["schema"] == RECURRENT_SIDECAR_SCHEMA and doc["algo"] == "RecurrentPPO"
    rec = doc["recurrent"]
    assert rec["state_inputs"] == ["state_h", "state_c"]
    assert rec["state_outputs"] == ["state_h_out", "state_c_out"]
    assert rec["state_shapes"] == [[1, 8], [1, 8]]
    assert rec["reset"] == "zeros" and rec["advance"] == "decision"
    pol = OnnxPolicy.load(rec_export)
    assert pol.recurrent is not None and pol.recurrent.shapes == ((1, 8), (1, 8))
    ins = [i.name for i in pol._session.get_inputs()]
    assert ins == ["obs", "state_h", "state_c"]


def test_recurrent_onnx_matches_the_sb3_model_on_sequences(rec_run: Path, rec_export: Path):
    """The deterministic action of ``model.predict(obs, state, episode_start)`` — what training's
    evaluation and the SB3 tuner run — against the graph, with the state carried, over 4
    sequences of 20 decisions; and the export's own check (torch actor, h and c too)."""
    m = load_model(rec_run)
    pol = OnnxPolicy.load(rec_export)
    seqs = _raw_sequences(m, n_seq=4, n_steps=20)
    worst = 0.0
    for k in range(seqs.shape[1]):
        m.tuner.reset(None)
        pol.reset()
        for t in range(seqs.shape[0]):
            want = m.tuner.act(seqs[t, k])  # normalised, predicted, clipped, state advanced
            got = pol.predict(seqs[t, k])
            worst = max(worst, float(np.max(np.abs(got - want))))
    assert worst <= CHECK_ATOL, worst
    # batched sequences through step() agree with one-at-a-time decisions
    state = pol.recurrent.zeros(seqs.shape[1])
    pol.reset()
    for t in range(seqs.shape[0]):
        raw, state = pol.step(seqs[t], state)
        one = pol.raw_action(seqs[t, 0])
        assert np.max(np.abs(raw[0] - one[0])) <= 1e-6
    from agents.export import _actor_module

    module, _ = _actor_module(m.tuner.model)
    assert recurrent_check(module.eval(), pol, m, n_seq=3, n_steps=12, seed=5) <= CHECK_ATOL


def test_the_state_matters_and_reset_restores_it(rec_export: Path):
    pol = OnnxPolicy.load(rec_export)
    obs = np.asarray(pol.normalization.mean, dtype=np.float32)
    first = [pol.predict(obs) for _ in range(6)]
    # the same observation, another action: the state advanced once per call
    assert np.max(np.abs(first[0] - first[-1])) > 1e-3
    assert not np.allclose(pol.state[0], 0.0)
    pol.reset()
    assert all(np.all(s == 0.0) for s in pol.state)
    again = [pol.predict(obs) for _ in range(6)]
    np.testing.assert_array_equal(np.stack(first), np.stack(again))
    with pytest.raises(OnnxPolicyError, match="one observation at a time"):
        pol.predict(np.stack([obs, obs]))
    with pytest.raises(OnnxPolicyError, match="state of shapes"):
        pol.step(obs, [np.zeros((1, 2, 8), np.float32)] * 2)


def _edit_side(tmp_path: Path, export: Path, edit, name: str = "p") -> Path:
    doc = json.loads(export.with_suffix(".json").read_text())
    edit(doc)
    folder = tmp_path / name
    folder.mkdir()
    onnx = folder / "policy.onnx"
    onnx.write_bytes(export.read_bytes())
    (folder / "policy.json").write_text(json.dumps(doc))
    return onnx


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda d: d.update(schema=SIDECAR_SCHEMA), "recurrent.*has no state"),
        (lambda d: d.pop("recurrent"), "recurrent: missing"),
        (lambda d: d.update(recurrent=None), "graph must have inputs \\['obs'\\]"),
        (lambda d: d["recurrent"].update(state_shapes=[[1, 16], [1, 16]]), "state_shapes"),
        (lambda d: d["recurrent"].update(state_shapes=[[1, 8]]), "state_shapes"),
        (lambda d: d["recurrent"].update(state_inputs=["h", "c"]), "graph must have inputs"),
        (lambda d: d["recurrent"].update(reset="carry"), "recurrent.reset"),
        (lambda d: d["recurrent"].update(advance="cycle"), "recurrent.advance"),
        (lambda d: d.update(schema="surftrack-onnx-policy/3"), "this reader understands"),
    ],
)
def test_recurrent_sidecar_that_does_not_fit_the_graph_is_refused(
    tmp_path, rec_export, edit, match
):
    path = _edit_side(tmp_path, rec_export, edit)
    with pytest.raises(OnnxPolicyError, match=match):
        OnnxPolicy.load(path)


def test_old_schema_sidecars_and_graphs_load_unchanged(tmp_path, rec_export):
    """A ``surftrack-onnx-policy/1`` fixture (the dummy policy's, as every earlier export): read
    as before, no state, pure; the same graph under a ``/2`` sidecar with ``recurrent: null``
    too; a feed-forward graph under a recurrent block is refused, naming the inputs."""
    a = np.array([-0.6, 0.0, 0.0, 0.0])
    old = write_dummy_policy(tmp_path / "v1", a, weight_scale=0.02)
    doc = json.loads(old.with_suffix(".json").read_text())
    assert doc["schema"] == SIDECAR_SCHEMA and "recurrent" not in doc
    pol = OnnxPolicy.load(old)
    assert pol.recurrent is None and pol.state == []
    obs = np.linspace(-1.0, 1.0, pol.obs_shape[0]).astype(np.float32)
    first = pol.predict(obs)
    np.testing.assert_array_equal(first, pol.predict(obs))  # no state: the same action
    batch = pol.predict(np.stack([obs, obs, obs]))
    assert batch.shape == (3, 4)
    assert isinstance(load_tuner(str(old)), OnnxPolicyTuner)
    v2 = copy.deepcopy(doc)
    v2.update(schema=RECURRENT_SIDECAR_SCHEMA, recurrent=None)
    (tmp_path / "v1" / "v2.json").write_text(json.dumps(v2))
    np.testing.assert_array_equal(
        OnnxPolicy.load(old, tmp_path / "v1" / "v2.json").predict(obs), first
    )
    rec = json.loads(rec_export.with_suffix(".json").read_text())["recurrent"]
    v2["recurrent"] = rec
    (tmp_path / "v1" / "bad.json").write_text(json.dumps(v2))
    with pytest.raises(OnnxPolicyError, match="state_h"):
        OnnxPolicy.load(old, tmp_path / "v1" / "bad.json")


# ---------------------------------------------------------------------------------------------
# the simulator: the tuner's state per episode
# ---------------------------------------------------------------------------------------------


def test_recurrent_tuners_reset_per_episode_in_the_simulator(rec_run, rec_export, tiny_csv):
    """Two episodes of the ONNX tuner in one env give the same actions (reset at each episode
    start, advanced once per decision), and they are the SB3 model's own."""
    onnx_tuner = load_tuner(str(rec_export))
    assert isinstance(onnx_tuner, OnnxPolicyTuner)
    kw = {"profile": str(tiny_csv), "dx_mm": DX_MM, "randomize": False, **onnx_tuner.env_kwargs}
    env = gym.make("SurfTrack-v0", **kw)
    try:
        runs = [run_episode(env, onnx_tuner, seed=0) for _ in range(2)]
        m = load_model(rec_run)
        sb3 = run_episode(env, m.tuner, seed=0)
    finally:
        env.close()

    def gains(r) -> np.ndarray:  # the gains each cycle ran with (the actions, mapped)
        return np.stack([r.log[c] for c in ("eps", "kp", "ki", "kd")], axis=1)

    assert runs[0].n_decisions >= 3 and not runs[0].terminated
    np.testing.assert_array_equal(gains(runs[0]), gains(runs[1]))
    assert sb3.n_decisions == runs[0].n_decisions
    assert np.max(np.abs(gains(sb3) - gains(runs[0]))) <= 1e-4  # ≤ 1e-5 in action × the gains
    assert len(np.unique(np.round(gains(runs[0])[:, 0], 6))) > 2  # ε changes along the pass


# ---------------------------------------------------------------------------------------------
# the driver: the gain source's state per run, through the virtual cell
# ---------------------------------------------------------------------------------------------


class _Recording:
    """The policy, keeping each observation and action of the driver's decisions."""

    def __init__(self, policy: OnnxPolicy) -> None:
        self.policy = policy
        self.tuning = policy.tuning
        self.tuner_env_kwargs = policy.tuner_env_kwargs
        self.recurrent = policy.recurrent
        self.path = policy.path
        self.obs: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []

    def reset(self) -> None:
        self.policy.reset()

    def __call__(self, obs):
        a, g = self.policy(obs)
        self.obs.append(np.array(obs))
        self.actions.append(np.array(a))
        return a, g


def test_driver_gain_source_resets_the_state_per_run(rec_export: Path):
    pol = OnnxPolicy.load(rec_export)
    tuner = load_tuner(str(rec_export))
    src = gain_source(tuner, pol.tuning.base)
    assert (
        isinstance(src, PolicyGains) and src.describe()["recurrent"]["state_shapes"] == [[1, 8]] * 2
    )
    obs = [np.asarray(pol.normalization.mean, np.float32) * s for s in (1.0, 0.9, 1.1, 1.0)]

    def one_run() -> list[np.ndarray]:
        src.reset()
        return [np.asarray(src.tuning.action_for(src.decide(o)), float) for o in obs]

    a1, a2 = one_run(), one_run()
    np.testing.assert_allclose(np.stack(a1), np.stack(a2), atol=1e-12)
    assert not np.allclose(a1[0], a1[3], atol=1e-4)  # same observation, another state


def test_recurrent_policy_drives_the_virtual_cell_twice_from_a_zero_state(rec_export, tmp_path):
    """Two driven runs in one process with one gain source: each run's decisions are exactly a
    fresh zero-state sequence over that run's observations (so the state was reset at the start
    of the run and advanced once per decision), and both runs complete."""
    rec = _Recording(OnnxPolicy.load(rec_export))
    source = PolicyGains(rec)
    profile = short_profile(2.0)
    seqs = []
    for k in range(2):
        with virtual_cell(profile) as cell:
            driver = make_driver(
                profile,
                cell,
                source,
                tmp_path / f"drive{k}.csv",
                episode=EpisodeRules(settle_s=0.2),
            )
            res = run_driver(driver)
        assert res.completed, (res.reason, res.detail)
        seqs.append((list(rec.obs), list(rec.actions)))
        rec.obs.clear()
        rec.actions.clear()
    fresh = OnnxPolicy.load(rec_export)
    for obs, acts in seqs:
        assert len(obs) >= 3
        fresh.reset()
        replay = np.stack([fresh.predict(o) for o in obs])
        np.testing.assert_array_equal(replay, np.stack(acts))
    # the first decisions of both runs start from the same (zero) state
    fresh.reset()
    np.testing.assert_array_equal(fresh.predict(seqs[1][0][0]), seqs[1][1][0])


def test_drive_cli_dry_runs_a_recurrent_policy(tmp_path, rec_export):
    """``surftrack-drive --onnx`` with a ``/2`` export against the virtual cell; a recurrent
    sidecar whose state does not fit its graph is refused before any connection."""
    from _driver_fixtures import dry_run_tuner_file

    bad = _edit_side(
        tmp_path, rec_export, lambda d: d["recurrent"].update(state_shapes=[[2, 8], [2, 8]]), "bad"
    )
    out, header, summary = dry_run_tuner_file(tmp_path, "--onnx", rec_export, bad)
    assert out.returncode == 2 and "state_shapes" in out.stderr
    assert summary["reason"] == "completed"
    assert header["gains"]["recurrent"]["state_inputs"] == ["state_h", "state_c"]


def test_a_bare_recurrent_zip_loads_as_a_tuner(rec_run, tmp_path):
    """Without config.yml the algorithm is recognised from the policy class (not PPO's)."""
    from agents.evaluation.controllers import env_spaces
    from agents.training.sb3_tuner import load_sb3_tuner

    (tmp_path / "m.zip").write_bytes((rec_run / "model.zip").read_bytes())
    obs_space, act_spaces = env_spaces()
    t = load_sb3_tuner(tmp_path / "m.zip", obs_space, act_spaces)
    assert t.name.startswith("recurrentppo:") and type(t.model).__name__ == "RecurrentPPO"


# ---------------------------------------------------------------------------------------------
# training: train.py --algo recurrentppo, resume, the best model on parts × cells
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def short_csv(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("profiles") / "short22.csv"
    short_flat_profile().to_csv(path)
    return path


def _cli(short_csv: Path, logs: Path, *extra: str) -> list[str]:
    return [
        "--algo", "recurrentppo", "--n-envs", "1",
        "--env-kwargs", f"profile:{short_csv}", "randomize:False",
        "--eval-profiles", str(short_csv), "--log-folder", str(logs), "--no-progress",
        "--hyperparams", "n_steps:32", "batch_size:16", "n_epochs:1",
        'policy_kwargs:"dict(net_arch=[8], lstm_hidden_size=8)"',
        *extra,
    ]  # fmt: skip


def test_recurrentppo_trains_resumes_and_selects_on_parts_and_cells(short_csv, tmp_path):
    logs = tmp_path / "runs"
    args = _cli(short_csv, logs, "--timesteps", "64", "--eval-freq", "32", "--save-freq", "32")
    assert train_main(args) == 0
    (run,) = sorted(logs.glob("recurrentppo_*"))
    for name in ("model.zip", "best_model.zip", "best_vecnormalize.pkl", "evaluations.npz",
                 "checkpoints/recurrentppo_32_steps.zip"):  # fmt: skip
        assert (run / name).is_file(), name
    cfg = yaml.safe_load((run / "config.yml").read_text())
    assert cfg["algo"] == "recurrentppo" and cfg["hyperparams"]["policy"] == "MlpLstmPolicy"
    ev = cfg["eval"]
    # the shipped file's selection: the nominal cell and 2 drawn plausible cells, fixed seed
    assert ev["n_cells"] == 2 and ev["cell_seed"] == fac.EVAL_CELL_SEED and ev["n_episodes"] == 3
    assert [c["index"] for c in ev["cells"]] == [-1, 0, 1]
    cells = eval_cell_draws(2, fac.EVAL_CELL_SEED)
    assert [c.to_dict() for c in cells] == ev["cells"]
    with np.load(run / "evaluations.npz") as d:
        assert d["results"].shape == (2, 3)  # 2 evaluations × (profile × 3 cells)
    # the drawn cells are other cells: the same profile scores differently on them
    assert len(set(np.round(np.load(run / "evaluations.npz")["results"][0], 6))) > 1
    # resume: the count carries on, the cells are the run's
    assert train_main(["--resume", str(run), "--timesteps", "96", "--no-progress"]) == 0
    cfg2 = yaml.safe_load((sorted(logs.glob("recurrentppo_*"))[-1] / "config.yml").read_text())
    assert cfg2["training"]["num_timesteps"] >= 96 and cfg2["eval"]["n_cells"] == 2
    rc = train_main(
        ["--resume", str(run), "--timesteps", "96", "--no-progress", "--eval-cells", "0"]
    )
    assert rc == 2
    # the best model is a tuner (state reset per episode) and exports
    m = load_model(run, prefer_best=True)
    assert type(m.tuner.model).__name__ == "RecurrentPPO"
    pol = export_onnx(m, tmp_path / "exp" / "policy.onnx", str(short_csv))
    assert pol.recurrent is not None and pol.recurrent.shapes == ((1, 8), (1, 8))


def test_eval_cells_zero_keeps_the_nominal_selection(short_csv, tmp_path):
    logs = tmp_path / "runs"
    args = _cli(short_csv, logs, "--timesteps", "32", "--eval-freq", "32", "--eval-cells", "0")
    assert train_main(args) == 0
    (run,) = sorted(logs.glob("recurrentppo_*"))
    ev = yaml.safe_load((run / "config.yml").read_text())["eval"]
    assert (
        ev["n_cells"] == 0 and ev["n_episodes"] == 1 and [c["index"] for c in ev["cells"]] == [-1]
    )
    assert eval_env_names([str(short_csv)], eval_cell_draws(0, 1)) == [str(short_csv)]
    assert eval_env_names(["a", "b"], eval_cell_draws(1, 1)) == [
        "a@nominal", "b@nominal", "a@cell0", "b@cell0"
    ]  # fmt: skip
    assert train_main(_cli(short_csv, logs, "--timesteps", "32", "--eval-cells", "-1")) == 2


def test_hyperparameter_file_selection_block(tmp_path):
    """recurrentppo.yml: ppo.yml's env settings, a small LSTM, and every shipped file's
    selection block (which rl-zoo never reads) is valid."""
    rec = fac.load_hyperparams("recurrentppo")
    ppo = fac.load_hyperparams("ppo")
    assert rec["env_kwargs"] == ppo["env_kwargs"]
    spec = fac.resolve_spec("recurrentppo", rec)
    assert spec.normalize and 32 <= spec.algo_kwargs["policy_kwargs"]["lstm_hidden_size"] <= 64
    raw = yaml.safe_load(fac.default_hyperparams_path("recurrentppo").read_text())
    assert set(raw) == {"SurfTrack-v0", "selection"}
    for algo in fac.ALGOS:
        assert fac.load_selection(algo) == {"eval_cells": fac.DEFAULT_EVAL_CELLS}
    bad = tmp_path / "bad.yml"
    bad.write_text("SurfTrack-v0: {policy: MlpPolicy, n_timesteps: 8}\nselection: {eval_cell: 2}\n")
    with pytest.raises(fac.HyperparameterError, match="eval_cell"):
        fac.load_selection("ppo", bad)
    bad.write_text(
        "SurfTrack-v0: {policy: MlpPolicy, n_timesteps: 8}\nselection: {eval_cells: -1}\n"
    )
    with pytest.raises(fac.HyperparameterError, match="eval_cells"):
        fac.load_selection("ppo", bad)
    none = tmp_path / "none.yml"
    none.write_text("SurfTrack-v0: {policy: MlpPolicy, n_timesteps: 8}\n")
    assert fac.load_selection("ppo", none) == {}


def test_a_recurrentppo_search_runs_a_trial(short_csv, tmp_path):
    """``--optimize --algo recurrentppo``: its sampler (PPO's and the LSTM's size) and the
    trial's evaluation (the state carried through ``model.predict``) run."""
    import optuna

    logs = tmp_path / "runs"
    args = [
        "--optimize", "--algo", "recurrentppo", "--n-trials", "1", "--trial-timesteps", "32",
        "--n-evaluations", "1", "--n-envs", "1", "--seed", "0",
        "--env-kwargs", f"profile:{short_csv}", "randomize:False",
        "--eval-profiles", str(short_csv), "--log-folder", str(logs), "--no-progress",
        "--hyperparams", "n_epochs:1",
    ]  # fmt: skip
    assert train_main(args) == 0
    storage = optuna.storages.JournalStorage(
        optuna.storages.journal.JournalFileBackend(str(logs / "optuna.journal"))
    )
    (study,) = optuna.get_all_study_summaries(storage)
    trials = optuna.load_study(study_name=study.study_name, storage=storage).trials
    assert len(trials) == 1 and "lstm_hidden_size" in trials[0].params
