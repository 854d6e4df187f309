"""Turn a trained tuner into what a real cell can run: a gain schedule and an ONNX policy.

**Gain schedule** (:func:`export_schedule`): the target profile's CAD is known ahead, so the
deterministic policy is rolled out once in the simulator on it — ``gym.make("SurfTrack-v0",
**training env_kwargs, profile=target, randomize=False)`` (plus the caller's overrides, e.g. the
cell's F_d and Δx) — the gains it applied are read from ``env.unwrapped.episode_log()`` (x_d_mm,
eps, kp, ki, kd of the track cycles run under the policy's gains,
:func:`agents.evaluation.rows.tuned_track_mask`), reduced to a table on a regular x grid, optionally smoothed,
bounded to the declared limits and written with :meth:`GainSchedule.save`. A roll-out that ends in
a safety termination is refused: its schedule would stop mid-part.

**ONNX policy** (:func:`export_onnx`): the deterministic actor only —

- PPO/A2C (``ActorCriticPolicy``): ``action_net(mlp_extractor.forward_actor(features(obs)))``,
  the Gaussian mean (tanh of it with gSDE ``squash_output``);
- SAC: ``tanh(mu(latent_pi(features(obs))))``;
- TD3/DDPG: ``mu(features(obs))`` (ends in tanh);
- RecurrentPPO (sb3-contrib, ``RecurrentActorCriticPolicy``): one step of the actor's LSTM,
  ``action_net(mlp_extractor.forward_actor(lstm_actor(features(obs), (h, c))))``, with the state
  (h, c) as extra inputs ``state_h``, ``state_c`` and outputs ``state_h_out``, ``state_c_out``,
  each (n_lstm_layers, batch, hidden); the critic's LSTM is not exported;

input ``"obs"`` float32 (batch, obs_dim), output ``"action"`` float32 (batch, act_dim), opset ≥ 17,
plus the JSON sidecar of :mod:`surftrack_env.tuners.onnx_policy` (normalisation, clipping, gain mapping, shapes,
env kwargs, checksums; ``surftrack-onnx-policy/1``, a recurrent policy ``/2`` with its
``recurrent`` block). After writing, the graph is run with onnxruntime on random observations
and compared with the torch actor (:class:`ExportError` above 1e-5); a recurrent one on random
observation sequences with the state carried from step to step through each.

The model is loaded with :func:`agents.training.sb3_tuner.load_sb3_tuner` (run folder or ``.zip``,
VecNormalize statistics and config.yml found as evaluation finds them).
"""

from __future__ import annotations

import datetime as _dt
import io
import json
import logging
import math
import pickle
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import surftrack_env  # registers SurfTrack-v0
from surftrack_env.common.files import atomic_write_bytes, atomic_write_text, sha256_file, slug
from surftrack_env.common.jsonio import to_jsonable
from surftrack_env.tuners.onnx_policy import (
    INPUT_NAME,
    MIN_OPSET,
    OUTPUT_NAME,
    RECURRENT_SIDECAR_SCHEMA,
    SIDECAR_SCHEMA,
    STATE_INPUT_NAMES,
    STATE_OUTPUT_NAMES,
    OnnxPolicy,
)
from surftrack_env.tuners.schedule import GainSchedule

from .evaluation.controllers import env_spaces
from .evaluation.rollout import run_episode
from .evaluation.rows import tuned_track_mask
from .schedule_build import SMOOTHING_METHODS, schedule_from_samples
from .training.sb3_tuner import (
    REQUIRED_ENV_KEYS,
    ModelLoadError,
    SB3Tuner,
    _read_config,
    load_sb3_tuner,
)

log = logging.getLogger(__name__)

__all__ = [
    "ExportError",
    "LoadedModel",
    "export_onnx",
    "export_schedule",
    "load_model",
    "rollout_env_kwargs",
    "slug",
]

#: ONNX vs torch agreement demanded by the post-export check (float32 actor).
CHECK_ATOL = 1e-5


class ExportError(ValueError):
    """The model cannot be exported (unsupported policy, failed roll-out, graph mismatch)."""


@dataclass
class LoadedModel:
    """A model ready for export.

    Attributes:
        tuner: the SB3 model with its normalisation (:class:`SB3Tuner`).
        env_kwargs: the training env kwargs (config.yml, plus ``action_mode``), or the caller's
            for a bare ``.zip``.
        model_path: the ``.zip``; model_sha256: its SHA-256.
        vecnormalize_path, vecnormalize_sha256: the statistics file and its SHA-256 (or None).
        config_path: config.yml (or None).
    """

    tuner: SB3Tuner
    env_kwargs: dict[str, Any]
    model_path: Path
    model_sha256: str
    vecnormalize_path: Path | None
    vecnormalize_sha256: str | None
    config_path: Path | None

    @property
    def algo(self) -> str:
        """The SB3 algorithm class name ("PPO", "SAC", …)."""
        return type(self.tuner.model).__name__


def load_model(
    path: str | Path,
    prefer_best: bool = False,
    vecnormalize: str | Path | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> LoadedModel:
    """Load a run folder or model ``.zip`` for export (checks spaces against SurfTrack-v0).

    Args:
        path: run folder or ``.zip`` (see :mod:`agents.training.sb3_tuner`).
        prefer_best: in a run folder, export ``best_model.zip``.
        vecnormalize: an explicit VecNormalize pickle (overrides the one found beside the model).
        env_kwargs: env kwargs for a model without config.yml; merged over config.yml's otherwise.

    Raises:
        ModelLoadError: unreadable model, spaces that differ from the env's, missing statistics.
    """
    obs_space, act_spaces = env_spaces()
    tuner = load_sb3_tuner(path, obs_space, act_spaces, prefer_best=prefer_best)
    if vecnormalize is not None:
        vp = Path(vecnormalize)
        try:
            with vp.open("rb") as fh:
                vn = pickle.load(fh)
        except Exception as exc:
            raise ModelLoadError(f"{vp}: cannot read VecNormalize statistics ({exc})") from exc
        mean = getattr(getattr(vn, "obs_rms", None), "mean", None)
        if not hasattr(vn, "normalize_obs") or np.shape(mean) != obs_space.shape:
            raise ModelLoadError(
                f"{vp}: not VecNormalize statistics for observations of shape {obs_space.shape}"
            )
        vn.training, vn.norm_reward = False, False
        tuner.vecnormalize = vn
        tuner.files["vecnormalize"] = str(vp)
    cfg_path = Path(tuner.files["config"]) if tuner.files.get("config") else None
    cfg = _read_config(cfg_path)
    kw = dict(cfg.get("env_kwargs") or {})
    kw.update(env_kwargs or {})
    if kw.get("action_mode", tuner.action_mode) != tuner.action_mode:
        raise ModelLoadError(
            f"env_kwargs action_mode {kw['action_mode']!r} differs from the model's "
            f"{tuner.action_mode!r}"
        )
    kw["action_mode"] = tuner.action_mode
    mp = Path(tuner.files["model"])
    vpath = Path(tuner.files["vecnormalize"]) if tuner.files.get("vecnormalize") else None
    return LoadedModel(
        tuner=tuner,
        env_kwargs=kw,
        model_path=mp,
        model_sha256=sha256_file(mp),
        vecnormalize_path=vpath,
        vecnormalize_sha256=sha256_file(vpath) if vpath else None,
        config_path=cfg_path,
    )


def rollout_env_kwargs(
    train_env_kwargs: dict[str, Any], profile: str, overrides: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The training env kwargs with ``profile`` = target, ``randomize=False``, then ``overrides``."""
    kw = {k: v for k, v in train_env_kwargs.items() if k != "render_mode"}
    kw.update(profile=str(profile), randomize=False)
    kw.update(overrides or {})
    return kw


def _versions() -> dict[str, str]:
    import onnx
    import onnxruntime
    import stable_baselines3
    import torch

    return {
        "surftrack": surftrack_env.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "onnx": onnx.__version__,
        "onnxruntime": onnxruntime.__version__,
        "gymnasium": gym.__version__,
    }


def _source(m: LoadedModel, command: str) -> dict[str, Any]:
    return {
        "algo": m.algo,
        "model_path": str(m.model_path),
        "model_sha256": m.model_sha256,
        "vecnormalize_path": str(m.vecnormalize_path) if m.vecnormalize_path else None,
        "vecnormalize_sha256": m.vecnormalize_sha256,
        "config_path": str(m.config_path) if m.config_path else None,
        "export_command": command,
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "versions": _versions(),
    }


def _make_env(m: LoadedModel, kw: dict[str, Any]) -> gym.Env:
    env = gym.make("SurfTrack-v0", **kw)
    obs_m = m.tuner.model.observation_space
    act_m = m.tuner.model.action_space
    if obs_m.shape != env.observation_space.shape or act_m.shape != env.action_space.shape:
        env.close()
        raise ModelLoadError(
            f"model {m.model_path}: spaces obs {obs_m.shape} / action {act_m.shape} differ from "
            f"the export env's {env.observation_space.shape} / {env.action_space.shape}"
        )
    return env


# ---------------------------------------------------------------------------------------------
# gain schedule
# ---------------------------------------------------------------------------------------------


def export_schedule(
    m: LoadedModel,
    profile: str,
    out_path: str | Path | None = None,
    *,
    grid_mm: float = 0.5,
    smoothing: str = "none",
    window_mm: float = 0.0,
    polyorder: int = 2,
    seed: int = 0,
    overrides: dict[str, Any] | None = None,
    command: str = "",
) -> GainSchedule:
    """Roll the deterministic policy out on ``profile`` and tabulate its gains against x_d.

    Args:
        m: the loaded model (:func:`load_model`).
        profile: the target profile spec (``"exp1"``, ``"heldout:3"``, a CSV path).
        out_path: where to write the schedule ``.json`` (the ``.csv`` goes beside it); ``None``
            writes nothing.
        grid_mm: table spacing [mm].
        smoothing, window_mm, polyorder: see :func:`agents.schedule_build.smooth`.
        seed: roll-out seed (sensor noise).
        overrides: env kwargs applied after the training's (``force_d_n``, ``dx_mm``, ``cell``…).
        command: the command line, stored as provenance.

    Raises:
        ExportError: the roll-out ended in a safety termination, or never tracked.
    """
    if smoothing not in SMOOTHING_METHODS:
        raise ExportError(f"smoothing must be one of {SMOOTHING_METHODS}, got {smoothing!r}")
    kw = rollout_env_kwargs(m.env_kwargs, profile, overrides)
    env = _make_env(m, kw)
    try:
        res = run_episode(env, m.tuner, seed=seed)
        base = env.unwrapped
        if res.terminated:
            raise ExportError(
                f"the policy's roll-out on {profile!r} ended in a safety termination "
                f"({res.reason}) at x_d = {res.log['x_d_mm'][-1]:.2f} mm; a schedule of it "
                "would stop mid-part — check the model and the cell settings on this profile"
            )
        lg = res.log
        track = tuned_track_mask(lg["phase"])
        if np.count_nonzero(track) < 2:
            raise ExportError(f"the roll-out on {profile!r} has no tracking phase to tabulate")
        prof = base.profile
        tun = base.tuning
        sched = schedule_from_samples(
            lg["x_d_mm"][track],
            {c: lg[c][track] for c in ("eps", "kp", "ki", "kd")},
            grid_mm=grid_mm,
            smoothing=smoothing,
            window_mm=window_mm,
            polyorder=polyorder,
            action_mode=tun.mode,
            base_gains=tun.base,
            limits=tun.limits,
            profile_name=prof.name,
            profile_sha256=prof.sha256,
            force_d_n=float(base.force_d_n),
            dx_mm=float(res.reset_info["dx_mm"]),
            dt_s=float(base.control_dt_s),
            decision_interval=int(base.decision_interval),
            contact_mm=(prof.contact_start_mm, prof.contact_end_mm),
            source_model_sha256=m.model_sha256,
            export_command=command,
            processing={"rollout_seed": int(seed), "rollout_decisions": res.n_decisions},
            source={
                k: v
                for k, v in _source(m, command).items()
                if k not in ("model_sha256", "export_command")
            }
            | {"env_kwargs": to_jsonable(kw)},
        )
    finally:
        env.close()
    if out_path is not None:
        sched.save(out_path)
    return sched


# ---------------------------------------------------------------------------------------------
# ONNX
# ---------------------------------------------------------------------------------------------


def _actor_module(model: Any) -> tuple[Any, str]:
    """(torch module obs → raw action, description of the raw output) for an SB3 model."""
    import torch
    from stable_baselines3.common.distributions import (
        DiagGaussianDistribution,
        StateDependentNoiseDistribution,
    )
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.sac.policies import SACPolicy
    from stable_baselines3.td3.policies import TD3Policy

    policy = model.policy
    try:
        from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy
    except ImportError:  # sb3-contrib is in the [train] extra; without it no recurrent model loads
        RecurrentActorCriticPolicy = None

    class RecurrentActor(torch.nn.Module):
        """One decision of a RecurrentPPO actor: (obs, h, c) → (raw action, h', c'), as
        ``RecurrentActorCriticPolicy.get_distribution`` computes it for a sequence of one step
        (its reset at an episode start is the caller's: a zero state)."""

        def __init__(self, p: Any) -> None:
            super().__init__()
            self.p = p

        def forward(
            self, obs: torch.Tensor, h: torch.Tensor, c: torch.Tensor
        ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
            from stable_baselines3.common.policies import BasePolicy

            p = self.p
            features = BasePolicy.extract_features(p, obs, p.pi_features_extractor)
            out, (h1, c1) = p.lstm_actor(features.unsqueeze(0), (h, c))
            mean = p.action_net(p.mlp_extractor.forward_actor(out.squeeze(0)))
            return (torch.tanh(mean) if p.squash_output else mean), h1, c1

    class ActorCritic(torch.nn.Module):
        def __init__(self, p: ActorCriticPolicy) -> None:
            super().__init__()
            self.p = p

        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            p = self.p
            features = p.extract_features(obs, p.pi_features_extractor)
            mean = p.action_net(p.mlp_extractor.forward_actor(features))
            return torch.tanh(mean) if p.squash_output else mean

    class OffPolicyActor(torch.nn.Module):
        """The deterministic action of an SAC actor (tanh of μ of its latent) or of a TD3 actor
        (μ, which ends in a tanh)."""

        def __init__(self, p: SACPolicy | TD3Policy) -> None:
            super().__init__()
            self.a = p.actor
            self.sac = isinstance(p, SACPolicy)

        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            a = self.a
            features = a.extract_features(obs, a.features_extractor)
            if self.sac:
                return torch.tanh(a.mu(a.latent_pi(features)))
            return a.mu(features)

    if RecurrentActorCriticPolicy is not None and isinstance(policy, RecurrentActorCriticPolicy):
        if not isinstance(policy.action_dist, DiagGaussianDistribution):
            raise ExportError(
                f"{type(policy.action_dist).__name__} actions are not supported (continuous Box only)"
            )
        kind = "tanh-squashed mean" if policy.squash_output else "gaussian mean (unbounded)"
        return RecurrentActor(policy), kind
    if isinstance(policy, ActorCriticPolicy):
        if not isinstance(
            policy.action_dist, DiagGaussianDistribution | StateDependentNoiseDistribution
        ):
            raise ExportError(
                f"{type(policy.action_dist).__name__} actions are not supported (continuous Box only)"
            )
        kind = "tanh-squashed mean" if policy.squash_output else "gaussian mean (unbounded)"
        return ActorCritic(policy), kind
    if isinstance(policy, SACPolicy):
        return OffPolicyActor(policy), "tanh-squashed mean"
    if isinstance(policy, TD3Policy):
        return OffPolicyActor(policy), "tanh output"
    raise ExportError(
        f"cannot export a {type(model).__name__} policy ({type(policy).__name__}); supported: "
        "PPO/A2C, SAC, TD3/DDPG with MLP policies, RecurrentPPO with MlpLstmPolicy"
    )


def _lstm_shape(module: Any) -> tuple[int, int] | None:
    """(n_layers, hidden) of a recurrent actor's LSTM, or None for a feed-forward actor."""
    lstm = getattr(getattr(module, "p", None), "lstm_actor", None)
    if lstm is None:
        return None
    return int(lstm.num_layers), int(lstm.hidden_size)


def _normalization_doc(vn: Any) -> dict[str, Any]:
    if vn is None or not getattr(vn, "norm_obs", False):
        return {"enabled": False}
    rms = vn.obs_rms
    return {
        "enabled": True,
        "formula": "clip((obs - mean) / sqrt(var + epsilon), -clip_obs, clip_obs)",
        "mean": np.asarray(rms.mean, dtype=np.float64).tolist(),
        "var": np.asarray(rms.var, dtype=np.float64).tolist(),
        "epsilon": float(vn.epsilon),
        "clip_obs": float(vn.clip_obs) if math.isfinite(vn.clip_obs) else None,
        "count": float(rms.count),
    }


def export_onnx(
    m: LoadedModel,
    out_path: str | Path,
    profile: str,
    *,
    opset: int = MIN_OPSET,
    overrides: dict[str, Any] | None = None,
    command: str = "",
    n_check: int = 64,
) -> OnnxPolicy:
    """Write ``out_path`` (.onnx) and its sidecar (same stem, .json); return them loaded.

    Args:
        m: the loaded model.
        out_path: the ``.onnx`` file.
        profile: the target profile spec (the env is reset on it once, for the gain mapping in
            use there — the base gains depend on the profile with ``settings="auto"``).
        opset: ONNX opset (≥ 17).
        overrides: env kwargs applied after the training's.
        command: the command line, stored as provenance.
        n_check: random observations for the ONNX-vs-torch check.

    Raises:
        ExportError: unsupported policy, or the graph disagrees with the torch actor.
    """
    import torch

    out_path = Path(out_path)
    if out_path.suffix.lower() != ".onnx":
        raise ExportError(f"the ONNX file must end in .onnx, got {out_path.name!r}")
    if not (isinstance(opset, int) and opset >= MIN_OPSET):
        raise ExportError(f"opset must be an integer ≥ {MIN_OPSET}, got {opset!r}")
    kw = rollout_env_kwargs(m.env_kwargs, profile, overrides)
    env = _make_env(m, kw)
    try:
        env.reset(seed=0)
        base = env.unwrapped
        tun = base.tuning
        prof = base.profile
        obs_dim = int(env.observation_space.shape[0])
        act_dim = int(env.action_space.shape[0])
    finally:
        env.close()
    model = m.tuner.model
    module, raw_kind = _actor_module(model)
    module = module.to("cpu").eval()
    lstm = _lstm_shape(module)
    dummy: tuple[Any, ...] = (torch.zeros((1, obs_dim), dtype=torch.float32),)
    inputs, outputs = [INPUT_NAME], [OUTPUT_NAME]
    axes: dict[str, dict[int, str]] = {INPUT_NAME: {0: "batch"}, OUTPUT_NAME: {0: "batch"}}
    if lstm is not None:  # the state (h, c): (n_layers, batch, hidden), batch on axis 1
        dummy += tuple(torch.zeros((lstm[0], 1, lstm[1])) for _ in STATE_INPUT_NAMES)
        inputs += list(STATE_INPUT_NAMES)
        outputs += list(STATE_OUTPUT_NAMES)
        axes.update({n: {1: "batch"} for n in (*STATE_INPUT_NAMES, *STATE_OUTPUT_NAMES)})
    buf = io.BytesIO()
    with torch.no_grad(), warnings.catch_warnings():
        # the TorchScript exporter (dynamo=False) needs no onnxscript; it warns that it is legacy
        # (and, for an LSTM, that a batch other than 1 depends on the state's batch: it does)
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", UserWarning)
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        torch.onnx.export(
            module,
            dummy,
            buf,
            input_names=inputs,
            output_names=outputs,
            dynamic_axes=axes,
            opset_version=opset,
            dynamo=False,
        )
    data = buf.getvalue()
    import onnx

    try:
        onnx.checker.check_model(onnx.load_from_string(data))
    except onnx.checker.ValidationError as exc:
        raise ExportError(f"the exported graph is not valid ONNX: {exc}") from exc
    atomic_write_bytes(out_path, data)
    sidecar = {
        "schema": SIDECAR_SCHEMA if lstm is None else RECURRENT_SIDECAR_SCHEMA,
        "onnx": {
            "file": out_path.name,
            "sha256": sha256_file(out_path),
            "opset": opset,
            "input": INPUT_NAME,
            "output": OUTPUT_NAME,
        },
        "algo": m.algo,
        **(
            {}
            if lstm is None
            else {
                "recurrent": {
                    "kind": "lstm",
                    "state_inputs": list(STATE_INPUT_NAMES),
                    "state_outputs": list(STATE_OUTPUT_NAMES),
                    "state_shapes": [list(lstm) for _ in STATE_INPUT_NAMES],
                    "state_layout": "(n_layers, batch, hidden); the LSTM's hidden h and cell c",
                    "reset": "zeros",
                    "advance": "decision",
                }
            }
        ),
        "observation": {"shape": [obs_dim], "dtype": "float32"},
        "action": {
            "shape": [act_dim],
            "low": [-1.0] * act_dim,
            "high": [1.0] * act_dim,
            "raw_output": raw_kind,
        },
        "normalization": _normalization_doc(m.tuner.vecnormalize),
        "postprocess": {
            "clip": [-1.0, 1.0],
            "formula": "action = clip(raw, -1, 1); gains = TuningSpace(mode, base, limits).gains(action)",
        },
        "tuning": {
            "mode": tun.mode,
            "limits": {k: list(v) for k, v in asdict(tun.limits).items()},
            "base_gains": {"kp": tun.base.kp, "ki": tun.base.ki, "kd": tun.base.kd},
        },
        "env_kwargs": to_jsonable(m.env_kwargs),
        # what any env running the policy must use: the training's interval and initial ε, and
        # the limits its actions are scaled to
        "tuner_env_kwargs": to_jsonable(
            {k: m.env_kwargs[k] for k in REQUIRED_ENV_KEYS if k in m.env_kwargs}
            | {"tuning_limits": asdict(tun.limits)}
        ),
        "profile": {"name": prof.name, "sha256": prof.sha256},
        "source": {k: v for k, v in _source(m, command).items() if k != "algo"},
    }
    side = out_path.with_suffix(".json")
    atomic_write_text(side, json.dumps(sidecar, indent=2, allow_nan=False) + "\n")
    policy = OnnxPolicy.load(out_path, side)
    if lstm is None:
        _check_against_torch(module, policy, m, obs_dim, n_check)
    else:
        _check_recurrent_against_torch(module, policy, m, obs_dim, n_check)
    log.info("wrote ONNX policy %s (+ %s), opset %d, %s", out_path, side.name, opset, m.algo)
    return policy


def _check_against_torch(
    module: Any, policy: OnnxPolicy, m: LoadedModel, obs_dim: int, n: int
) -> None:
    import torch

    rng = np.random.default_rng(0)
    obs = rng.normal(0.0, 1.0, (max(n, 1), obs_dim)).astype(np.float32)
    vn = m.tuner.vecnormalize
    if vn is not None and getattr(vn, "norm_obs", False):  # raw obs around the training's
        obs = (vn.obs_rms.mean + obs * np.sqrt(vn.obs_rms.var)).astype(np.float32)
    x = policy.normalize(obs)
    with torch.no_grad():
        want = module(torch.as_tensor(x)).numpy()
    got = policy.raw_action(obs)
    err = float(np.max(np.abs(got - want)))
    if not math.isfinite(err) or err > CHECK_ATOL:
        raise ExportError(
            f"the ONNX graph differs from the torch actor by {err:.3g} (> {CHECK_ATOL}); "
            "do not deploy it — report the model and versions"
        )
    log.debug("ONNX vs torch max |Δaction| = %.3g on %d observations", err, len(obs))


def _raw_obs(m: LoadedModel, rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Random raw observations around the training's statistics (standard normal without)."""
    obs = rng.normal(0.0, 1.0, shape).astype(np.float32)
    vn = m.tuner.vecnormalize
    if vn is not None and getattr(vn, "norm_obs", False):
        obs = (vn.obs_rms.mean + obs * np.sqrt(vn.obs_rms.var)).astype(np.float32)
    return obs


def recurrent_check(
    module: Any,
    policy: OnnxPolicy,
    m: LoadedModel,
    n_seq: int = 4,
    n_steps: int = 16,
    seed: int = 0,
) -> float:
    """max |Δ raw action| of the ONNX graph against the torch actor over ``n_seq`` random
    observation sequences of ``n_steps`` decisions, each from a zero state with the state
    carried from step to step (the graph's and torch's each its own), batched as sequences."""
    import torch

    rng = np.random.default_rng(seed)
    obs = _raw_obs(m, rng, (n_steps, max(n_seq, 1), int(policy.obs_shape[0])))
    state = policy.recurrent.zeros(obs.shape[1])  # type: ignore[union-attr]
    h, c = (torch.as_tensor(s) for s in state)
    err = 0.0
    for t in range(n_steps):
        got, state = policy.step(obs[t], state)
        with torch.no_grad():
            want, h, c = module(torch.as_tensor(policy.normalize(obs[t])), h, c)
        err = max(err, float(np.max(np.abs(got - want.numpy()))))
        err = max(err, float(np.max(np.abs(state[0] - h.numpy()))))
        err = max(err, float(np.max(np.abs(state[1] - c.numpy()))))
    return err


def _check_recurrent_against_torch(
    module: Any, policy: OnnxPolicy, m: LoadedModel, obs_dim: int, n: int
) -> None:
    n_steps = 16
    err = recurrent_check(module, policy, m, n_seq=max(n // n_steps, 1), n_steps=n_steps)
    if not math.isfinite(err) or err > CHECK_ATOL:
        raise ExportError(
            f"the recurrent ONNX graph differs from the torch actor by {err:.3g} (> {CHECK_ATOL}) "
            "over observation sequences with the state carried; do not deploy it — report the "
            "model and versions"
        )
    log.debug("recurrent ONNX vs torch max |Δ| (action, h, c) = %.3g", err)
