"""Export of a trained tuner: gain schedules, ONNX policies and the surftrack-export CLI.

Everything runs on a 6 mm contact span at Δx = 0.05 mm (5 decisions) with tiny untrained models
whose action head is perturbed so that actions span (and exceed) [−1, 1].
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from _train_fixtures import finish_run_folder

import surftrack_env  # noqa: F401  (registers SurfTrack-v0)
from agents.evaluation.rollout import make_env_kwargs, run_episode
from agents.evaluation.rows import TRACK_PHASE
from agents.export import export_onnx, load_model
from agents.schedule_build import reduce_to_grid, schedule_from_samples, smooth
from surftrack_env.controller import ControllerGains
from surftrack_env.observation import OBS_DIM, OBS_VERSION
from surftrack_env.profiles import SegmentBuilder
from surftrack_env.tuners.onnx_policy import OnnxPolicy, OnnxPolicyError, OnnxPolicyTuner
from surftrack_env.tuners.schedule import GainSchedule, ScheduleError, ScheduleTuner
from surftrack_env.tuning import TuningLimits
from train.export import main as export_main

DX_MM = 0.05
FAKE_SHA = "ab" * 32


def tiny_profile(name: str = "tiny", bend_deg: float = -10.0):
    b = SegmentBuilder()
    b.flat(3.0).convex_arc(math.radians(bend_deg), dx_mm=2.0).ramp(3.0)
    return b.build(name, 1.0, 7.0, [(1.0, 1.6), (6.4, 7.0)])


@pytest.fixture(scope="module")
def profile_csv(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("profiles") / "tiny.csv"
    tiny_profile().to_csv(path)
    return path


def make_run(
    folder: Path,
    algo: str = "ppo",
    mode: str = "eps_gains",
    normalize: bool = True,
    legacy: bool = False,
) -> Path:
    """A run folder (docs/interfaces.md) with an untrained model on the env's spaces; ``legacy``:
    a version-1 observation and a config that predates observation versions (no key)."""
    import torch
    from stable_baselines3 import PPO, SAC, TD3

    folder.mkdir(parents=True, exist_ok=True)
    kw = {"profile": "exp1", "action_mode": mode, "dx_mm": DX_MM, "decision_interval": 25}
    env = gym.make("SurfTrack-v0", **kw, observation_version=1 if legacy else OBS_VERSION)
    if not legacy:
        kw["observation_version"] = OBS_VERSION
    small = {"net_arch": [16, 16]}
    if algo == "ppo":
        model = PPO("MlpPolicy", env, n_steps=16, batch_size=16, policy_kwargs=small, seed=0)
        heads = [model.policy.action_net]
    elif algo == "sac":
        model = SAC("MlpPolicy", env, buffer_size=10, policy_kwargs=small, seed=0)
        heads = [model.policy.actor.mu]
    else:
        model = TD3("MlpPolicy", env, buffer_size=10, policy_kwargs=small, seed=0)
        heads = [model.policy.actor.mu]
    with torch.no_grad():
        gen = torch.Generator().manual_seed(1)
        for head in heads:
            for prm in head.parameters():
                prm.add_(torch.randn(prm.shape, generator=gen) * 0.6)
    model.save(folder / "model.zip")
    return finish_run_folder(folder, env, algo, kw, normalize, 1 if mode == "eps" else 4)


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory) -> Path:
    return make_run(tmp_path_factory.mktemp("runs") / "ppo_1")


@pytest.fixture(scope="module")
def exported(ppo_run: Path, profile_csv: Path) -> Path:
    """The CLI's output for the tiny PPO run on the tiny profile."""
    out = ppo_run / "export"
    rc = export_main(
        [str(ppo_run), "--profile", str(profile_csv), "--smoothing", "moving_average",
         "--window-mm", "1.0", "--out", str(out)]
    )  # fmt: skip
    assert rc == 0
    return out


# ---------------------------------------------------------------------------------------------
# ONNX
# ---------------------------------------------------------------------------------------------


def _torch_actions(m, obs: np.ndarray) -> np.ndarray:
    vn = m.tuner.vecnormalize
    x = vn.normalize_obs(obs) if vn is not None else obs
    a, _ = m.tuner.model.predict(x, deterministic=True)
    return np.clip(a, -1.0, 1.0)


def _random_obs(m, n: int = 100) -> np.ndarray:
    rng = np.random.default_rng(3)
    obs = rng.normal(0.0, 1.5, (n, m.tuner.model.observation_space.shape[0]))
    vn = m.tuner.vecnormalize
    if vn is not None:  # around the statistics, with some beyond clip_obs
        obs = vn.obs_rms.mean + obs * np.sqrt(vn.obs_rms.var)
        obs[:3] *= 1e3
    return obs.astype(np.float32)


def test_onnx_matches_torch_ppo_with_normalization(exported: Path, ppo_run: Path):
    m = load_model(ppo_run)
    pol = OnnxPolicy.load(exported / "policy.onnx")
    obs = _random_obs(m)
    want = _torch_actions(m, obs)
    got = pol.predict(obs)
    assert got.shape == (100, 4)
    np.testing.assert_allclose(got, want, atol=1e-5, rtol=0)
    assert np.any(np.abs(pol.raw_action(obs)) > 1.0)  # the clipping path is exercised
    for o, w in zip(obs[:5], want[:5], strict=True):  # single observations, with gains
        a, g = pol(o)
        np.testing.assert_allclose(a, w, atol=1e-5, rtol=0)
        assert g == pol.tuning.gains(a)


@pytest.mark.parametrize(
    ("algo", "mode", "normalize"),
    [("ppo", "eps", False), ("sac", "eps_gains", True), ("td3", "eps_gains", True)],
)
def test_onnx_matches_torch_other_models(tmp_path, profile_csv, algo, mode, normalize):
    run = make_run(tmp_path / f"{algo}_1", algo, mode, normalize)
    m = load_model(run)
    pol = export_onnx(m, tmp_path / "p.onnx", str(profile_csv))
    assert (pol.normalization is None) == (not normalize)
    obs = _random_obs(m)
    np.testing.assert_allclose(pol.predict(obs), _torch_actions(m, obs), atol=1e-5, rtol=0)


def test_onnx_sidecar_contents(exported: Path, ppo_run: Path):
    side = json.loads((exported / "policy.json").read_text())
    assert side["schema"] == "surftrack-onnx-policy/1"
    assert side["onnx"]["opset"] >= 17
    assert side["observation"]["shape"] == [OBS_DIM] and side["action"]["shape"] == [4]
    assert side["normalization"]["enabled"] and len(side["normalization"]["var"]) == OBS_DIM
    assert side["tuning"]["base_gains"] == {"kp": 1.88, "ki": 0.06, "kd": 0.0022}
    assert side["source"]["model_sha256"] == load_model(ppo_run).model_sha256
    import onnx

    graph = onnx.load(str(exported / "policy.onnx"))
    assert [i.name for i in graph.graph.input] == ["obs"]
    assert [o.name for o in graph.graph.output] == ["action"]


def _write_side(tmp_path: Path, exported: Path, edit) -> Path:
    (tmp_path / "policy.onnx").write_bytes((exported / "policy.onnx").read_bytes())
    doc = json.loads((exported / "policy.json").read_text())
    edit(doc)
    (tmp_path / "policy.json").write_text(json.dumps(doc))
    return tmp_path / "policy.onnx"


@pytest.mark.parametrize(
    ("field", "edit"),
    [
        ("schema", lambda d: d.update(schema="surftrack-onnx-policy/0")),
        ("normalization.var", lambda d: d["normalization"].update(var=[1.0] * 20)),
        ("onnx.sha256", lambda d: d["onnx"].update(sha256="0" * 64)),
        ("normalization.mean", lambda d: d["observation"].update(shape=[23])),
        (  # the graph takes 22 values
            "observation.shape",
            lambda d: d.update(observation={"shape": [23]}, normalization={"enabled": False}),
        ),
        ("action.shape", lambda d: d["action"].update(shape=[1], low=[-1.0], high=[1.0])),
        ("tuning.limits", lambda d: d["tuning"].pop("limits")),
        ("onnx.opset", lambda d: d["onnx"].update(opset=13)),
    ],
)
def test_onnx_sidecar_rejects_bad_input(tmp_path, exported, field, edit):
    path = _write_side(tmp_path, exported, edit)
    with pytest.raises(OnnxPolicyError) as ei:
        OnnxPolicy.load(path)
    assert ei.value.field == field


def test_onnx_sidecar_carries_the_observation_version(tmp_path, exported, profile_csv):
    side = json.loads((exported / "policy.json").read_text())
    assert side["tuner_env_kwargs"]["observation_version"] == OBS_VERSION
    # a run recorded before observation versions existed is a version-1 model: exported as one
    legacy = make_run(tmp_path / "old" / "ppo_1", legacy=True)
    out = tmp_path / "old_export"
    rc = export_main([str(legacy), "--profile", str(profile_csv), "--out", str(out)])
    assert rc == 0
    old_side = json.loads((out / "policy.json").read_text())
    assert old_side["tuner_env_kwargs"]["observation_version"] == 1
    assert old_side["observation"]["shape"] == [21]
    tuner = OnnxPolicyTuner.load(out / "policy.onnx")
    assert tuner.env_kwargs["observation_version"] == 1 and tuner.observation_shape == (21,)
    # a sidecar written before the key existed loads as version 1
    d = tmp_path / "nokey"
    d.mkdir()
    old = _write_side(d, out, lambda d: d["tuner_env_kwargs"].pop("observation_version"))
    assert OnnxPolicy.load(old).tuner_env_kwargs["observation_version"] == 1
    future = _write_side(
        tmp_path, exported, lambda d: d["tuner_env_kwargs"].update(observation_version=9)
    )
    with pytest.raises(OnnxPolicyError, match="9") as ei:
        OnnxPolicy.load(future)
    assert ei.value.field == "tuner_env_kwargs.observation_version"


def test_onnx_tuner_checks_env(exported: Path):
    tuner = OnnxPolicyTuner.load(exported / "policy.onnx")
    assert tuner.action_mode == "eps_gains" and "tuning_limits" in tuner.env_kwargs
    env = gym.make("SurfTrack-v0", profile="exp1", action_mode="eps")
    with pytest.raises(OnnxPolicyError, match="action_mode='eps_gains'"):
        tuner.reset(env.unwrapped)
    with pytest.raises(OnnxPolicyError, match=r"\(22,\)"):
        tuner.policy.predict(np.zeros(21, np.float32))


def test_onnx_policy_does_not_import_torch(exported: Path):
    code = (
        "import sys, numpy as np\n"
        "from surftrack_env.tuners.onnx_policy import OnnxPolicy, OnnxPolicyTuner\n"
        f"p = OnnxPolicy.load({str(exported / 'policy.onnx')!r})\n"
        "a, g = p(np.zeros(22, np.float32))\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('torch', 'stable_baselines3')]\n"
        "assert not bad, bad\n"
        "print('ok', a.shape)\n"
    )
    root = Path(__file__).resolve().parents[1]
    r = subprocess.run(
        [sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0, r.stderr
    assert "ok (4,)" in r.stdout


# ---------------------------------------------------------------------------------------------
# schedules
# ---------------------------------------------------------------------------------------------


def make_schedule(**kw) -> GainSchedule:
    prof = tiny_profile()
    args = {
        "x_mm": [1.0, 2.0, 4.0, 7.0],
        "eps": [0.0, 0.3, 0.6, 0.1],
        "kp": [1.88, 1.0, 2.256, 0.752],
        "ki": [0.06, 0.0, 0.12, 0.06],
        "kd": [0.0022, 0.0044, 0.0, 0.0022],
        "action_mode": "eps_gains",
        "base_gains": ControllerGains.paper_exp1(),
        "limits": TuningLimits(),
        "profile_name": prof.name,
        "profile_sha256": prof.sha256,
        "force_d_n": 15.0,
        "dx_mm": DX_MM,
        "dt_s": 0.01,
        "source_model_sha256": FAKE_SHA,
        "export_command": "surftrack-export run --profile tiny.csv",
        "decision_interval": 25,
        "contact_mm": (1.0, 7.0),
    }
    args.update(kw)
    return GainSchedule(**args)


def test_schedule_at_interpolates_and_holds():
    s = make_schedule()
    g = s.at(3.0)  # halfway between the rows at 2 and 4 mm
    assert (g.eps, g.kp, g.ki, g.kd) == pytest.approx((0.45, 1.628, 0.06, 0.0022), rel=1e-12)
    assert s.at(-5.0) == s.at(1.0) == ControllerGains(0.0, 1.88, 0.06, 0.0022)
    assert s.at(100.0) == s.at(7.0)
    with pytest.raises(ScheduleError):
        s.at(float("nan"))


def test_schedule_round_trip(tmp_path: Path):
    s = make_schedule()
    jpath, cpath = s.save(tmp_path / "s.json")
    assert cpath == tmp_path / "s.csv"
    assert cpath.read_text().splitlines()[0] == "x_mm,eps,kp,ki,kd"
    t = GainSchedule.load(jpath, profile=tiny_profile())
    for c in ("x_mm", "eps", "kp", "ki", "kd"):
        np.testing.assert_array_equal(getattr(t, c), getattr(s, c))
    for f in ("action_mode", "limits", "profile_sha256", "force_d_n", "dx_mm", "dt_s",
              "source_model_sha256", "export_command", "decision_interval", "contact_mm"):  # fmt: skip
        assert getattr(t, f) == getattr(s, f), f
    assert t.base_gains == s.base_gains
    doc = json.loads(jpath.read_text())
    assert doc["schema"] == "surftrack-gain-schedule/1" and doc["units"]["kp"] == "(mm/s)/N"


def _bad_doc(tmp_path: Path, edit) -> Path:
    jpath, _ = make_schedule().save(tmp_path / "s.json")
    doc = json.loads(jpath.read_text())
    doc.pop("table_csv")  # the CSV copy is checked separately
    edit(doc)
    jpath.write_text(json.dumps(doc))  # json writes NaN as a bare NaN literal, as a file might
    return jpath


def _set(path: str, value):
    def edit(doc):
        *parents, last = path.split(".")
        d = doc
        for p in parents:
            d = d[p]
        if "[" in last:
            key, idx = last[:-1].split("[")
            d[key][int(idx)] = value
        else:
            d[last] = value

    return edit


def _drop(path: str):
    def edit(doc):
        *parents, last = path.split(".")
        d = doc
        for p in parents:
            d = d[p]
        del d[last]

    return edit


@pytest.mark.parametrize(
    ("field", "edit"),
    [
        ("schema", _set("schema", "surftrack-gain-schedule/2")),
        ("table.eps[2]", _set("table.eps[2]", float("nan"))),
        ("table.kp[1]", _set("table.kp[1]", float("inf"))),
        ("table.x_mm[2]", _set("table.x_mm[2]", 2.0)),
        ("table.x_mm[3]", _set("table.x_mm[3]", 3.0)),
        ("table.eps[1]", _set("table.eps[1]", 1.5)),
        ("table.eps[0]", _set("table.eps[0]", -0.1)),
        ("table.eps[2]", _set("table.eps[2]", 0.8)),  # in [0, 1] but above the limit 0.6
        ("table.kp[0]", _set("table.kp[0]", 3.0)),  # above 1.2 × 1.88
        ("table.ki[1]", _set("table.ki[1]", -0.01)),
        ("table.kd", _set("table.kd", [0.0022] * 3)),
        ("table.kd", _drop("table.kd")),
        ("controller.dx_mm", _drop("controller.dx_mm")),
        ("source.model_sha256", _drop("source.model_sha256")),
        ("profile.sha256", _drop("profile.sha256")),
        ("units.kp", _set("units.kp", "N/mm")),
        ("controller.action_mode", _set("controller.action_mode", "gains")),
        ("controller.tuning_limits", _set("controller.tuning_limits.eps", [0.0, 2.0])),
    ],
)
def test_schedule_load_rejects_bad_input(tmp_path, field, edit):
    path = _bad_doc(tmp_path, edit)
    with pytest.raises(ScheduleError) as ei:
        GainSchedule.load(path)
    assert ei.value.field == field
    assert field.split("[")[0] in str(ei.value)


def test_schedule_load_checks_profile_checksum(tmp_path):
    path, _ = make_schedule().save(tmp_path / "s.json")
    GainSchedule.load(path, profile=tiny_profile())  # same CAD, fine
    other = tiny_profile(bend_deg=-12.0)
    with pytest.raises(ScheduleError, match="export a schedule for this profile") as ei:
        GainSchedule.load(path, profile=other)
    assert ei.value.field == "profile.sha256"


def test_schedule_load_checks_csv_copy(tmp_path):
    path, csv = make_schedule().save(tmp_path / "s.json")
    csv.write_text(csv.read_text().replace("0.3,", "0.35,"))
    with pytest.raises(ScheduleError) as ei:
        GainSchedule.load(path)
    assert ei.value.field == "table_csv"


def test_schedule_mode_eps_keeps_base_gains():
    b = ControllerGains.paper_exp1()
    with pytest.raises(ScheduleError) as ei:
        make_schedule(action_mode="eps")  # kp varies
    assert ei.value.field == "table.kp[1]"
    s = make_schedule(action_mode="eps", kp=[b.kp] * 4, ki=[b.ki] * 4, kd=[b.kd] * 4)
    assert s.at(3.0).kp == b.kp


def test_reduce_to_grid_averages_cells():
    x = np.arange(0.0, 2.0001, 0.1)  # 21 samples, 0 … 2 mm
    eps = np.where(x < 1.0 - 1e-9, 0.2, 0.4)
    grid, cols = reduce_to_grid(x, {"eps": eps}, 0.5)
    np.testing.assert_allclose(grid, [0.0, 0.5, 1.0, 1.5, 2.0])
    # node 1.0 takes the samples 0.8 … 1.2 (nearest): 0.8, 0.9 at 0.2 and 1.0, 1.1, 1.2 at 0.4
    np.testing.assert_allclose(cols["eps"], [0.2, 0.2, (2 * 0.2 + 3 * 0.4) / 5, 0.4, 0.4])
    grid, cols = reduce_to_grid(x, {"eps": eps}, 0.05)  # finer than the samples: interpolated
    assert np.all(np.isfinite(cols["eps"])) and grid.size == 41


def test_smoothing_and_bounding():
    grid = np.arange(0.0, 5.01, 0.5)
    step = np.where(grid < 2.5, 0.0, 0.6)
    ma = smooth(grid, step, "moving_average", 1.0)  # 3 points
    np.testing.assert_allclose(ma[4:7], [0.2, 0.4, 0.6])
    assert ma[0] == 0.0 and ma[-1] == 0.6
    sg = smooth(grid, step, "savgol", 2.0)
    assert np.max(sg) > 0.6  # Savitzky–Golay overshoots a step: bounding must catch it
    const = np.full(grid.size, 1.88)
    assert np.array_equal(smooth(grid, const, "savgol", 2.0), const)
    b = ControllerGains.paper_exp1()
    s = schedule_from_samples(
        grid,
        {"eps": step, "kp": np.full(grid.size, 5.0), "ki": const * 0 + b.ki, "kd": const * 0},
        grid_mm=0.5,
        smoothing="savgol",
        window_mm=2.0,
        **{k: v for k, v in vars(make_schedule()).items() if k in _META},
    )
    assert s.eps.max() == pytest.approx(0.6) and s.eps.min() >= 0.0
    assert np.all(s.kp == pytest.approx(1.2 * b.kp))  # clipped to the declared limit
    assert s.processing["clipped_points"]["kp"] == grid.size


_META = (
    "action_mode", "base_gains", "limits", "profile_name", "profile_sha256", "force_d_n",
    "dx_mm", "dt_s", "source_model_sha256", "export_command", "decision_interval", "contact_mm",
)  # fmt: skip


def test_schedule_tuner_applies_schedule(tmp_path, profile_csv):
    s = make_schedule()
    tuner = ScheduleTuner(s, lead_mm=0.0)
    kw = make_env_kwargs({}, tuner, str(profile_csv))
    env = gym.make("SurfTrack-v0", **kw)
    obs, _ = env.reset(seed=0)
    tuner.reset(env.unwrapped)
    xs, applied = [], []
    done = False
    while not done:
        xs.append(env.unwrapped.x_d_mm)
        obs, _, term, trunc, info = env.step(tuner.act(obs))
        applied.append((info["eps"], info["kp"], info["ki"], info["kd"]))
        done = term or trunc
    for x, g in zip(xs, applied, strict=True):
        want = s.at(x)
        np.testing.assert_allclose(
            g, (want.eps, want.kp, want.ki, want.kd), rtol=1e-6, atol=1e-9
        )  # float32 actions
    other = gym.make("SurfTrack-v0", **{**kw, "profile": "exp1"})
    other.reset(seed=0)
    with pytest.raises(ScheduleError) as ei:
        tuner.reset(other.unwrapped)
    assert ei.value.field == "profile.sha256"


# ---------------------------------------------------------------------------------------------
# the CLI
# ---------------------------------------------------------------------------------------------


def test_export_cli_writes_all_files(exported: Path, ppo_run: Path, profile_csv: Path):
    names = sorted(p.name for p in exported.iterdir())
    assert names == ["policy.json", "policy.onnx", "schedule_tiny.csv", "schedule_tiny.json"]
    s = GainSchedule.load(exported / "schedule_tiny.json", profile=str(profile_csv))
    doc = json.loads((exported / "schedule_tiny.json").read_text())
    assert doc["source"]["export_command"].startswith("surftrack-export ")
    assert s.source_model_sha256 == load_model(ppo_run).model_sha256
    assert s.processing["smoothing"] == {"method": "moving_average", "window_mm": 1.0}
    np.testing.assert_allclose(np.diff(s.x_mm)[:-1], 0.5)
    assert 1.0 <= s.x_mm[0] < 1.1 and s.x_mm[-1] == pytest.approx(7.0, abs=DX_MM)
    lo, hi = s.bounds()["kp"]
    assert np.all((s.kp >= lo) & (s.kp <= hi))


def test_export_cli_errors(tmp_path, ppo_run, capsys):
    assert export_main([str(tmp_path / "nope"), "--profile", "exp1"]) == 2
    assert "no such file" in capsys.readouterr().err
    assert export_main([str(ppo_run), "--profile", "heldout:999"]) == 2


def test_export_refuses_a_terminated_rollout(ppo_run, profile_csv, tmp_path, monkeypatch, capsys):
    import agents.export as ex

    def terminated(env, tuner, seed):
        res = run_episode(env, tuner, seed)
        res.terminated, res.reason = True, "force 40.0 N above the limit 37.5 N"
        return res

    monkeypatch.setattr(ex, "run_episode", terminated)
    out = tmp_path / "out"
    rc = export_main([str(ppo_run), "--profile", str(profile_csv), "--out", str(out)])
    assert rc == 1
    assert "safety termination" in capsys.readouterr().err
    assert not out.exists() or not any(out.glob("schedule_*"))


def test_exported_tuners_replay_the_policy(exported: Path, ppo_run: Path, profile_csv: Path):
    """In the simulator the ONNX tuner is the SB3 model; the schedule replays it closely."""
    m = load_model(ppo_run)
    onnx_t = OnnxPolicyTuner.load(exported / "policy.onnx")
    sched_t = ScheduleTuner.load(exported / "schedule_tiny.json", profile=str(profile_csv))
    logs = {}
    for t in (m.tuner, onnx_t, sched_t):
        env = gym.make("SurfTrack-v0", **make_env_kwargs({"dx_mm": DX_MM}, t, str(profile_csv)))
        res = run_episode(env, t, seed=0)
        assert not res.terminated
        logs[t.name] = res.log
        env.close()
    torch_log, onnx_log, sched_log = logs.values()
    for c in ("eps", "kp", "ki", "kd"):
        np.testing.assert_allclose(onnx_log[c], torch_log[c], atol=1e-5 * torch_log[c].max())
    track = torch_log["phase"] == TRACK_PHASE
    f_var = [np.var(lg["force_meas_n"][lg["phase"] == TRACK_PHASE]) for lg in logs.values()]
    assert f_var[1] == pytest.approx(f_var[0], rel=1e-3)
    assert np.mean(np.abs(sched_log["eps"][track] - torch_log["eps"][track])) < 0.1
