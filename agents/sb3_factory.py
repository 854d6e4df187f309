"""Stable-Baselines3 building blocks for training tuners on ``SurfTrack-v0`` (rl-zoo style).

What lives here (``train/train.py`` and :mod:`agents.hpo` only compose it):

- :data:`ALGOS`, the algorithm registry (``ppo``, ``sac``, ``td3``);
- hyperparameter files ``train/hyperparams/<algo>.yml`` in rl-baselines3-zoo's format (a top-level
  ``SurfTrack-v0:`` entry holding ``n_timesteps``, ``policy``, ``n_envs``, ``normalize``,
  ``env_kwargs``, ``policy_kwargs`` and the algorithm's keyword arguments), their command-line
  overrides (``key:value``, :func:`surftrack_env.common.config_text.parse_key_values`) and their validation
  in one place, :func:`resolve_spec`: keys against the algorithm's ``__init__`` signature, a few
  ranges, then SB3 itself constructs the model on an env with SurfTrack-v0's spaces, so that a
  typo, a wrong type or a refused combination fails *before* any process or simulation starts
  (:class:`HyperparameterError`);
- the environment factory: ``SubprocVecEnv`` (one env per process, ``n_envs > 1``) or
  ``DummyVecEnv`` of :class:`~stable_baselines3.common.monitor.Monitor`-wrapped envs, optionally
  inside :class:`~stable_baselines3.common.vec_env.VecNormalize`; evaluation envs over a few
  *validation* profiles (never the held-out set, :func:`check_profile_use`);
- the model built from a spec (:func:`build_model`); the training callbacks are in
  :mod:`agents.callbacks`.

Hyperparameter values in files and on the command line
------------------------------------------------------
Files and ``key:value`` items are read by :func:`surftrack_env.common.config_text.load_yaml` (safe YAML with
``1e-4`` read as a float, as YAML 1.2 does; write ``0.0001`` or ``1.0e-4`` in files that rl-zoo's
plain PyYAML also reads). ``policy_kwargs`` and ``normalize`` may be mappings or rl-zoo strings such
as ``"dict(net_arch=[64, 64], activation_fn=nn.ReLU)"``, evaluated as rl-zoo does (with ``dict``,
``nn`` and ``th`` in scope) but without builtins or ``__`` names (:func:`parse_literal`).
``learning_rate`` and ``clip_range`` accept rl-zoo's ``"lin_<value>"`` (linear decay to 0).
"""

from __future__ import annotations

import contextlib
import inspect
import logging
import multiprocessing
import os
import re
import signal
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import yaml
from stable_baselines3 import PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise
from stable_baselines3.common.utils import LinearSchedule
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecNormalize

from surftrack_env.common.config_text import ConfigValueError, load_yaml, parse_key_values
from surftrack_env.common.files import atomic_write_text
from surftrack_env.common.jsonio import to_jsonable

log = logging.getLogger(__name__)

__all__ = [
    "ALGOS",
    "DEFAULT_EVAL_PROFILES",
    "ENV_ID",
    "AlgorithmError",
    "HyperparameterError",
    "TrainConfigError",
    "TrainSpec",
    "atomic_write_text",
    "build_model",
    "check_profile_use",
    "checked_env_kwargs",
    "close_vec_env",
    "default_hyperparams_path",
    "dump_yaml",
    "get_algo",
    "load_hyperparams",
    "load_yaml",
    "make_eval_env",
    "make_part_eval_env",
    "make_train_env",
    "parse_key_values",
    "parse_literal",
    "reserved_set",
    "resolve_env_kwargs",
    "resolve_spec",
    "with_legacy_defaults",
]

#: The Gymnasium id every tuner trains on (registered by importing :mod:`surftrack_env`).
ENV_ID = "SurfTrack-v0"

#: Algorithm registry: name on the command line → SB3 class.
ALGOS: dict[str, type[BaseAlgorithm]] = {"ppo": PPO, "sac": SAC, "td3": TD3}

#: Validation profiles the evaluation callback cycles through (one episode each by default):
#: the four shortest of the set (88–105 mm of contact, ≈ 1 300 decisions in all), two smooth and
#: two layered (0.2 / 0.25 mm), with convex and concave regions.
DEFAULT_EVAL_PROFILES: tuple[str, ...] = (
    "validation:0",
    "validation:2",
    "validation:8",
    "validation:11",
)

#: Keys of a hyperparameter block that are not algorithm arguments (rl-zoo's meaning).
SPECIAL_KEYS: dict[str, str] = {
    "n_timesteps": "total env steps of training (int)",
    "n_envs": "number of parallel envs (int ≥ 1; SubprocVecEnv when > 1)",
    "normalize": "VecNormalize: true/false or a mapping/string of its kwargs",
    "env_kwargs": "keyword arguments of gym.make('SurfTrack-v0', ...) (mapping)",
    "noise_type": "off-policy exploration noise: 'normal' or 'ornstein-uhlenbeck'",
    "noise_std": "standard deviation of that noise (float ≥ 0, actions are in [-1, 1])",
}
#: ``__init__`` parameters set by the trainer itself, never from a hyperparameter file.
_RESERVED_ARGS = frozenset(
    {"self", "env", "tensorboard_log", "verbose", "seed", "device", "_init_setup_model"}
)
#: ``__init__`` parameters that cannot come from YAML (objects); use the listed key instead.
_OBJECT_ARGS = {
    "action_noise": "noise_type/noise_std",
    "replay_buffer_class": None,
    "rollout_buffer_class": None,
}
_NORMALIZE_KEYS = frozenset(
    {"training", "norm_obs", "norm_reward", "clip_obs", "clip_reward", "gamma", "epsilon"}
)


# ---------------------------------------------------------------------------------------------
# errors
# ---------------------------------------------------------------------------------------------


class TrainConfigError(ValueError):
    """A training configuration that cannot be run (raised before any simulation starts)."""


class AlgorithmError(TrainConfigError):
    """Unknown algorithm name."""


class HyperparameterError(TrainConfigError):
    """Unknown hyperparameter key, value of the wrong type or out of range, bad file."""


# ---------------------------------------------------------------------------------------------
# YAML and literal parsing
# ---------------------------------------------------------------------------------------------


class _Dumper(yaml.SafeDumper):
    """Block-style mappings, flow-style lists of scalars (``shape: [21]``)."""


def _represent_list(dumper: yaml.SafeDumper, data: list) -> yaml.Node:
    flow = all(not isinstance(v, dict | list) for v in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


_Dumper.add_representer(list, _represent_list)


def dump_yaml(obj: Any) -> str:
    """YAML text of ``obj`` (plain types, see :func:`~surftrack_env.common.jsonio.to_jsonable`; keys in
    insertion order)."""
    return yaml.dump(
        to_jsonable(obj), Dumper=_Dumper, sort_keys=False, default_flow_style=False, width=100
    )


def parse_literal(text: str) -> Any:
    """Evaluate an rl-zoo string such as ``"dict(net_arch=[64, 64], activation_fn=nn.ReLU)"``
    the way rl_zoo3 does (Python with ``dict``, ``nn`` = ``torch.nn`` and ``th`` = ``torch`` in
    scope), without builtins and refusing any ``__`` name, so a file cannot reach ``os``.

    Raises:
        HyperparameterError: the text does not evaluate, or names a dunder.
    """
    import torch
    import torch.nn as nn

    if "__" in text:
        raise HyperparameterError(f"{text!r}: names with '__' are not allowed")
    try:
        return eval(text.strip(), {"__builtins__": {}}, {"dict": dict, "nn": nn, "th": torch})
    except Exception as exc:
        raise HyperparameterError(
            f"{text!r} cannot be evaluated as a literal, dict(...) or torch.nn name "
            f"({type(exc).__name__}: {exc})"
        ) from None


# ---------------------------------------------------------------------------------------------
# hyperparameters
# ---------------------------------------------------------------------------------------------


def get_algo(name: str) -> type[BaseAlgorithm]:
    """The SB3 class of algorithm ``name`` (case-insensitive).

    Raises:
        AlgorithmError: unknown name (the message lists the valid choices).
    """
    key = str(name).lower()
    if key not in ALGOS:
        raise AlgorithmError(f"unknown algorithm {name!r}; valid choices: {', '.join(ALGOS)}")
    return ALGOS[key]


def default_hyperparams_path(algo: str) -> Path:
    """``train/hyperparams/<algo>.yml`` (the ``train`` package is installed beside ``agents``;
    found by path because ``python train/train.py`` shadows the package name ``train``)."""
    return Path(__file__).resolve().parents[1] / "train" / "hyperparams" / f"{algo.lower()}.yml"


def load_hyperparams(
    algo: str, path: str | os.PathLike[str] | None = None, env_id: str = ENV_ID
) -> dict[str, Any]:
    """The hyperparameter block of ``env_id`` in a zoo-style YAML file (a copy).

    A file whose top level has no ``env_id`` key but looks like a block itself (it has
    ``policy`` or ``n_timesteps``) is accepted as the block.

    Raises:
        HyperparameterError: missing/unreadable file, or no block for ``env_id``.
    """
    get_algo(algo)
    p = Path(path) if path is not None else default_hyperparams_path(algo)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise HyperparameterError(f"hyperparameter file {p}: cannot read it ({exc})") from exc
    try:
        data = load_yaml(text, where=str(p))
    except ConfigValueError as exc:
        raise HyperparameterError(str(exc)) from exc
    if not isinstance(data, dict):
        raise HyperparameterError(f"{p}: expected a mapping with a top-level {env_id!r} key")
    if env_id in data:
        block = data[env_id]
    elif "policy" in data or "n_timesteps" in data:
        block = data
    else:
        raise HyperparameterError(
            f"{p}: no hyperparameters for {env_id!r} (top-level keys: {sorted(data)})"
        )
    if not isinstance(block, dict):
        raise HyperparameterError(f"{p}: the {env_id!r} entry must be a mapping")
    return dict(block)


#: (check, description) applied to processed values of these keys (when they are numbers).
_RANGES: dict[str, tuple[Callable[[float], bool], str]] = {
    "learning_rate": (lambda v: v > 0, "> 0"),
    "gamma": (lambda v: 0 < v <= 1, "in (0, 1]"),
    "gae_lambda": (lambda v: 0 < v <= 1, "in (0, 1]"),
    "tau": (lambda v: 0 < v <= 1, "in (0, 1]"),
    "n_steps": (lambda v: v >= 1, ">= 1"),
    "batch_size": (lambda v: v >= 2, ">= 2"),
    "n_epochs": (lambda v: v >= 1, ">= 1"),
    "buffer_size": (lambda v: v >= 1, ">= 1"),
    "learning_starts": (lambda v: v >= 0, ">= 0"),
    "clip_range": (lambda v: v > 0, "> 0"),
    "ent_coef": (lambda v: v >= 0, ">= 0"),
    "vf_coef": (lambda v: v >= 0, ">= 0"),
    "max_grad_norm": (lambda v: v > 0, "> 0"),
    "gradient_steps": (lambda v: v >= 1 or v == -1, ">= 1 or -1 (as many as env steps)"),
    "policy_delay": (lambda v: v >= 1, ">= 1"),
}


@dataclass
class TrainSpec:
    """A validated, resolved training configuration (everything but the run folder).

    Attributes:
        algo: registry name (``"ppo"`` …).
        hyperparams: the hyperparameter block as used (YAML-able; ``env_kwargs`` removed, see
            ``env_kwargs``), i.e. what ``config.yml`` records under ``hyperparams``.
        env_kwargs: gym.make kwargs with the defaults that define the model's actions and
            observations filled in (``action_mode``, ``decision_interval``, ``tuning_limits``,
            ``initial_eps``).
        n_timesteps: total env steps of the run.
        n_envs: parallel training envs.
        normalize: whether VecNormalize wraps the envs; ``normalize_kwargs`` its arguments.
        algo_kwargs: constructor kwargs of the SB3 class (processed: schedules, policy kwargs
            as objects); not YAML-able.
        action_noise: (noise type, std) of off-policy exploration noise, or None.
    """

    algo: str
    hyperparams: dict[str, Any]
    env_kwargs: dict[str, Any]
    n_timesteps: int
    n_envs: int
    normalize: bool
    normalize_kwargs: dict[str, Any]
    algo_kwargs: dict[str, Any] = field(repr=False)
    action_noise: tuple[str, float] | None = None

    def normalize_record(self) -> dict[str, Any]:
        """``config.yml``'s ``normalize``: ``{enabled: bool, <VecNormalize kwargs>}``."""
        return {"enabled": self.normalize, **(self.normalize_kwargs if self.normalize else {})}


def _as_int(key: str, v: Any, minimum: int) -> int:
    if isinstance(v, float) and v.is_integer():
        v = int(v)
    if not (isinstance(v, int) and not isinstance(v, bool)) or v < minimum:
        raise HyperparameterError(
            f"hyperparameter {key}={v!r} ({type(v).__name__}) must be an integer >= {minimum}"
        )
    return int(v)


def _schedule(key: str, v: Any) -> Any:
    if isinstance(v, str):
        m = re.fullmatch(r"lin_([-+0-9.eE]+)", v.strip())
        if m is None:
            raise HyperparameterError(
                f"hyperparameter {key}={v!r}: a string must be a linear schedule 'lin_<value>' "
                "(e.g. lin_0.0003); give a number for a constant"
            )
        try:
            start = float(m.group(1))
        except ValueError:
            raise HyperparameterError(f"hyperparameter {key}={v!r}: bad number") from None
        if not start > 0:
            raise HyperparameterError(f"hyperparameter {key}={v!r}: start must be > 0")
        return LinearSchedule(start, 0.0, 1.0)
    return v


def _normalize(value: Any, gamma: float | None) -> tuple[bool, dict[str, Any]]:
    if isinstance(value, str):
        value = parse_literal(value)
    if value is None or value is False:
        return False, {}
    if value is True:
        kw: dict[str, Any] = {}
    elif isinstance(value, dict):
        kw = dict(value)
        if kw.pop("enabled", True) is False:
            return False, {}
    else:
        raise HyperparameterError(
            f"hyperparameter normalize={value!r}: must be true/false or a mapping of VecNormalize "
            f"kwargs ({', '.join(sorted(_NORMALIZE_KEYS))})"
        )
    unknown = set(kw) - _NORMALIZE_KEYS
    if unknown:
        raise HyperparameterError(
            f"normalize: unknown VecNormalize key(s) {sorted(unknown)}; valid: "
            f"{', '.join(sorted(_NORMALIZE_KEYS))}"
        )
    for k in ("training", "norm_obs", "norm_reward"):
        if k in kw and not isinstance(kw[k], bool):
            raise HyperparameterError(f"normalize.{k}={kw[k]!r} must be true or false")
    for k in ("clip_obs", "clip_reward", "gamma", "epsilon"):
        if k in kw and (
            not isinstance(kw[k], int | float) or isinstance(kw[k], bool) or not kw[k] > 0
        ):
            raise HyperparameterError(f"normalize.{k}={kw[k]!r} must be a number > 0")
    full = {"norm_obs": True, "norm_reward": True, "clip_obs": 10.0, "clip_reward": 10.0}
    full.update({k: v for k, v in kw.items() if k != "training"})
    if "gamma" not in full and gamma is not None:  # as rl-zoo: the algorithm's discount
        full["gamma"] = float(gamma)
    return True, full


def _policy_kwargs(value: Any) -> dict[str, Any] | None:
    if value is None:
        return None
    if isinstance(value, str):
        value = parse_literal(value)
    if not isinstance(value, dict):
        raise HyperparameterError(
            f"hyperparameter policy_kwargs={value!r} must be a mapping or a string like "
            '"dict(net_arch=[64, 64])"'
        )
    out = dict(value)
    if isinstance(out.get("activation_fn"), str):
        import torch.nn as nn

        fn = parse_literal(out["activation_fn"])
        if not (isinstance(fn, type) and issubclass(fn, nn.Module)):
            raise HyperparameterError(
                f"policy_kwargs.activation_fn={out['activation_fn']!r} is not a torch.nn module "
                "(e.g. nn.ReLU, nn.Tanh)"
            )
        out["activation_fn"] = fn
    return out


def resolve_spec(
    algo: str,
    hyperparams: Mapping[str, Any],
    overrides: Mapping[str, Any] | None = None,
    env_overrides: Mapping[str, Any] | None = None,
    n_timesteps: int | None = None,
    n_envs: int | None = None,
) -> TrainSpec:
    """Merge, validate and process a hyperparameter block (no env is created).

    Args:
        algo: algorithm name (see :data:`ALGOS`).
        hyperparams: the block of the YAML file.
        overrides: ``--hyperparams`` values (replace keys of the block).
        env_overrides: ``--env-kwargs`` values (update the block's ``env_kwargs``).
        n_timesteps, n_envs: ``--timesteps`` / ``--n-envs`` (override the block).

    Raises:
        AlgorithmError, HyperparameterError: with the valid choices / the expected type.
    """
    cls = get_algo(algo)
    algo = algo.lower()
    hp: dict[str, Any] = dict(hyperparams)
    hp.update(overrides or {})
    if n_timesteps is not None:
        hp["n_timesteps"] = n_timesteps
    if n_envs is not None:
        hp["n_envs"] = n_envs
    params = inspect.signature(cls.__init__).parameters
    valid = sorted((set(params) - _RESERVED_ARGS - set(_OBJECT_ARGS)) | set(SPECIAL_KEYS))
    for key in hp:
        if key in _OBJECT_ARGS:
            alt = _OBJECT_ARGS[key]
            raise HyperparameterError(
                f"hyperparameter {key!r} of {cls.__name__} takes an object and cannot be set "
                "from YAML" + (f"; use {alt}" if alt else "")
            )
        if key not in valid:
            close = [k for k in valid if k.startswith(key[:3])][:5]
            raise HyperparameterError(
                f"unknown hyperparameter {key!r} for {cls.__name__}"
                + (f" (did you mean {', '.join(close)}?)" if close else "")
                + f"; valid keys: {', '.join(valid)}"
            )
    if "policy" not in hp:
        raise HyperparameterError(
            f"hyperparameter 'policy' is required; valid: {', '.join(cls.policy_aliases)}"
        )
    if "n_timesteps" not in hp:
        raise HyperparameterError("hyperparameter 'n_timesteps' is required (or pass --timesteps)")
    steps = _as_int("n_timesteps", hp["n_timesteps"], 1)
    envs = _as_int("n_envs", hp.get("n_envs", 1), 1)
    hp["n_timesteps"], hp["n_envs"] = steps, envs
    env_kwargs = hp.pop("env_kwargs", None) or {}
    if not isinstance(env_kwargs, dict):
        raise HyperparameterError(f"hyperparameter env_kwargs={env_kwargs!r} must be a mapping")
    env_kwargs = {**env_kwargs, **(env_overrides or {})}

    kwargs: dict[str, Any] = {
        k: v for k, v in hp.items() if k not in SPECIAL_KEYS and k != "policy_kwargs"
    }
    policy = kwargs.get("policy")
    if not isinstance(policy, str) or policy not in cls.policy_aliases:
        raise HyperparameterError(
            f"hyperparameter policy={policy!r}: valid choices for {cls.__name__}: "
            f"{', '.join(cls.policy_aliases)}"
        )
    for key in ("learning_rate", "clip_range", "clip_range_vf"):
        if key in kwargs:
            kwargs[key] = _schedule(key, kwargs[key])
    if isinstance(kwargs.get("train_freq"), list):
        kwargs["train_freq"] = tuple(kwargs["train_freq"])
    for key, value in kwargs.items():
        if key in _RANGES and isinstance(value, int | float) and not isinstance(value, bool):
            check, desc = _RANGES[key]
            if not check(value):
                raise HyperparameterError(f"hyperparameter {key}={value!r} must be {desc}")
    ent = kwargs.get("ent_coef")
    if isinstance(ent, str) and not re.fullmatch(r"auto(_[0-9.eE+-]+)?", ent):
        raise HyperparameterError(
            f"hyperparameter ent_coef={kwargs['ent_coef']!r}: a number, 'auto' or 'auto_<init>'"
        )
    if "train_freq" in kwargs and isinstance(kwargs["train_freq"], tuple):
        tf = kwargs["train_freq"]
        if not (
            len(tf) == 2 and isinstance(tf[0], int) and tf[0] >= 1 and tf[1] in ("step", "episode")
        ):
            raise HyperparameterError(
                f"hyperparameter train_freq={list(tf)!r}: an int >= 1 or [n, 'step'|'episode']"
            )
    kwargs["policy_kwargs"] = _policy_kwargs(hp.get("policy_kwargs"))
    if kwargs["policy_kwargs"] is None:
        del kwargs["policy_kwargs"]

    noise_type = hp.get("noise_type")
    if noise_type is not None or "noise_std" in hp:
        if "action_noise" not in params:
            raise HyperparameterError(
                f"noise_type/noise_std are for off-policy algorithms (sac, td3), not {algo}"
            )
        std = hp.get("noise_std", 0.1)
        if not isinstance(std, int | float) or isinstance(std, bool) or std < 0:
            raise HyperparameterError(f"hyperparameter noise_std={std!r} must be a number >= 0")
        if noise_type not in ("normal", "ornstein-uhlenbeck"):
            raise HyperparameterError(
                f"hyperparameter noise_type={noise_type!r}: valid: normal, ornstein-uhlenbeck"
            )
        noise = (str(noise_type), float(std))
    else:
        noise = None

    gamma = kwargs.get("gamma", params["gamma"].default if "gamma" in params else None)
    norm, norm_kw = _normalize(hp.get("normalize", False), gamma)
    spec = TrainSpec(
        algo=algo,
        hyperparams=hp,
        env_kwargs=env_kwargs,
        n_timesteps=steps,
        n_envs=envs,
        normalize=norm,
        normalize_kwargs=norm_kw,
        algo_kwargs=kwargs,
        action_noise=noise,
    )
    _check_with_sb3(spec)
    return spec


class _SpacesOnlyEnv(gym.Env):
    """An env with SurfTrack-v0's spaces that cannot be stepped: lets SB3 construct a model (and
    so check its arguments) without any simulation."""

    def __init__(self, observation_space: gym.Space, action_space: gym.Space) -> None:
        self.observation_space = observation_space
        self.action_space = action_space

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> Any:
        raise RuntimeError("_SpacesOnlyEnv is for constructing models only")

    def step(self, action: Any) -> Any:
        raise RuntimeError("_SpacesOnlyEnv is for constructing models only")


def _check_with_sb3(spec: TrainSpec) -> None:
    """The one check of argument types and combinations: SB3 constructs the model on an env with
    the training env's spaces (no simulation, no process).

    Raises:
        HyperparameterError: the SB3 class refuses the arguments (with its message).
    """
    from surftrack_env.tuning import ACTION_MODES

    cls = _env_class()
    mode = spec.env_kwargs.get("action_mode")
    if mode not in ACTION_MODES:  # a bad mode is reported by resolve_env_kwargs
        mode = inspect.signature(cls.__init__).parameters["action_mode"].default
    probe = cls(profile="exp1", action_mode=mode)  # builds no cell until reset()
    env = DummyVecEnv([lambda: _SpacesOnlyEnv(probe.observation_space, probe.action_space)])
    try:
        build_model(spec, env, seed=None)
    finally:
        env.close()
        probe.close()


# ---------------------------------------------------------------------------------------------
# environments
# ---------------------------------------------------------------------------------------------


def _env_class() -> type:
    from surftrack_env.env import SurfTrackEnv

    return SurfTrackEnv


def with_legacy_defaults(env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """A saved run's recorded ``env_kwargs`` completed with the values of keys added since it was
    recorded (in place, and returned): a run without ``observation_version`` was trained on
    observation version 1 (:data:`surftrack_env.observation.LEGACY_OBS_VERSION`)."""
    from surftrack_env.observation import LEGACY_OBS_VERSION

    env_kwargs.setdefault("observation_version", LEGACY_OBS_VERSION)
    return env_kwargs


def resolve_env_kwargs(env_kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """``env_kwargs`` checked by constructing the env once (no simulation), with the defaults
    that define a model's actions and observations written out explicitly.

    Raises:
        HyperparameterError: unknown keyword (listing the valid ones) or a value the env refuses.
    """
    from surftrack_env.tuning import TuningLimits

    cls = _env_class()
    params = inspect.signature(cls.__init__).parameters
    valid = sorted(set(params) - {"self", "render_mode"})
    unknown = set(env_kwargs) - set(valid)
    if unknown:
        raise HyperparameterError(
            f"unknown env kwarg(s) {sorted(unknown)} for {ENV_ID}; valid: {', '.join(valid)}"
        )
    out = dict(env_kwargs)
    for key in ("action_mode", "decision_interval", "initial_eps", "observation_version"):
        out.setdefault(key, params[key].default)
    limits = out.get("tuning_limits")
    if limits is None:
        out["tuning_limits"] = to_jsonable(asdict(TuningLimits()))
    elif isinstance(limits, dict):
        out["tuning_limits"] = to_jsonable(limits)
    env = _make_raw_env(out)
    env.close()
    return out


def _make_raw_env(env_kwargs: Mapping[str, Any]) -> gym.Env:
    import surftrack_env  # noqa: F401 - registers SurfTrack-v0

    try:
        return gym.make(ENV_ID, **env_kwargs)
    except (TypeError, ValueError) as exc:
        raise HyperparameterError(f"env_kwargs {dict(env_kwargs)!r}: {exc}") from exc


def _reserved_shas(set_name: str) -> frozenset[str]:
    from surftrack_env.profiles import load_profile_set

    return frozenset(p.sha256 for p in load_profile_set(set_name))  # type: ignore[arg-type]


def reserved_set(prof: Any, sets: Sequence[str] | None = None) -> str | None:
    """The committed set of ``sets`` (default: the held-out sets and validation) that a profile
    belongs to by checksum (a CSV copy included), or None."""
    from surftrack_env.profiles import HELDOUT_SETS

    for kind in (*HELDOUT_SETS, "validation") if sets is None else sets:
        if prof.sha256 in _reserved_shas(kind):
            return kind
    return None


def check_profile_use(spec: Any, purpose: str) -> None:
    """Refuse a profile spec that would leak a reserved set into ``purpose``.

    ``purpose="train"``: neither held-out nor validation profiles; ``purpose="eval"`` (model
    selection): no held-out profile. CSV copies of reserved profiles are caught by checksum.

    Raises:
        HyperparameterError: the spec names or copies a reserved profile.
    """
    from surftrack_env.profiles import HELDOUT_SETS, Profile, ProfileError, get_profile

    forbidden = HELDOUT_SETS if purpose == "eval" else (*HELDOUT_SETS, "validation")
    if isinstance(spec, str):
        if spec.partition(":")[0] == "generator":  # the env checks the families
            return
        kind = spec.partition(":")[0]
        if kind in forbidden:
            raise HyperparameterError(
                f"profile {spec!r} is in the {kind} set, which {purpose} must never use "
                + (
                    "(the held-out set is for the final evaluation only)"
                    if kind in HELDOUT_SETS
                    else "(validation profiles select the best model; train on 'generator')"
                )
            )
        try:
            prof = get_profile(spec)
        except ProfileError as exc:
            raise HyperparameterError(f"profile {spec!r}: {exc}") from exc
    elif isinstance(spec, Profile):
        prof = spec
    else:
        return
    kind = reserved_set(prof, forbidden)
    if kind is not None:
        raise HyperparameterError(
            f"profile {spec!r} is a copy of a {kind} profile (same sha256); {purpose} must "
            "never use it"
        )


def checked_env_kwargs(env_kwargs: Mapping[str, Any], eval_profiles: Sequence[Any] = ()) -> dict:
    """:func:`resolve_env_kwargs` of a training's env kwargs, after :func:`check_profile_use` of
    its profile ("train") and before that of each of ``eval_profiles`` ("eval")."""
    check_profile_use(env_kwargs.get("profile", "exp1"), "train")
    out = resolve_env_kwargs(env_kwargs)
    for prof in eval_profiles:
        check_profile_use(prof, "eval")
    return out


def _env_factory(env_kwargs: dict[str, Any], in_subprocess: bool) -> Callable[[], gym.Env]:
    def _init() -> gym.Env:
        if in_subprocess and multiprocessing.parent_process() is not None:
            # Ctrl-C reaches the whole process group: the main process saves and closes the
            # workers cleanly, so the workers themselves ignore SIGINT.
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            logging.getLogger("surftrack_env").setLevel(logging.WARNING)
        return Monitor(_make_raw_env(env_kwargs))

    return _init


def make_train_env(
    env_kwargs: Mapping[str, Any],
    n_envs: int,
    seed: int,
    normalize_kwargs: Mapping[str, Any] | None = None,
    vecnormalize_path: str | os.PathLike[str] | None = None,
    vecnormalize_training: bool = True,
) -> VecEnv:
    """Training envs: ``SubprocVecEnv`` when ``n_envs > 1`` (one env per process), else
    ``DummyVecEnv``; each env Monitor-wrapped and seeded ``seed + rank`` at its first reset.

    Args:
        normalize_kwargs: VecNormalize kwargs, or None for no normalisation.
        vecnormalize_path: statistics to continue from (resume, fine-tuning); requires
            ``normalize_kwargs``.
        vecnormalize_training: whether loaded statistics keep updating (a fine-tuning run
            freezes them by default).
    """
    kw = dict(env_kwargs)
    if n_envs > 1:
        venv: VecEnv = SubprocVecEnv([_env_factory(kw, True) for _ in range(n_envs)])
    else:
        venv = DummyVecEnv([_env_factory(kw, False)])
    venv.seed(seed)
    if vecnormalize_path is not None:
        venv = VecNormalize.load(str(vecnormalize_path), venv)
        venv.training = bool(vecnormalize_training)
    elif normalize_kwargs is not None:
        venv = VecNormalize(venv, **normalize_kwargs)
    return venv


def close_vec_env(venv: VecEnv, timeout_s: float = 5.0) -> None:
    """Close ``venv`` without hanging after an interrupted step.

    A KeyboardInterrupt inside ``SubprocVecEnv.step_wait`` can leave some workers' replies read
    and others pending; SB3's ``close()`` then waits for a reply that never comes. Here pending
    replies are drained with a timeout, the workers are asked to close, and any worker still alive
    after ``timeout_s`` is terminated.
    """
    base = venv.unwrapped
    if not isinstance(base, SubprocVecEnv) or base.closed:
        venv.close()
        return
    if base.waiting:
        for remote in base.remotes:
            with contextlib.suppress(EOFError, OSError):
                if remote.poll(timeout_s / max(len(base.remotes), 1)):
                    remote.recv()
        base.waiting = False
    for remote in base.remotes:
        with contextlib.suppress(OSError):
            remote.send(("close", None))
    for proc in base.processes:
        proc.join(timeout_s)
        if proc.is_alive():
            log.warning("env worker %s did not close; terminating it", proc.pid)
            proc.terminate()
            proc.join(timeout_s)
    base.closed = True


def make_eval_env(
    env_kwargs: Mapping[str, Any],
    profiles: Sequence[Any],
    seed: int,
    normalize_kwargs: Mapping[str, Any] | None = None,
) -> VecEnv:
    """Evaluation envs (in this process): one per profile, without domain randomisation, so that
    ``n_eval_episodes = len(profiles)`` runs each profile once. Wrapped in a non-updating
    VecNormalize (raw rewards) when training normalises; EvalCallback syncs its statistics.
    """
    for prof in profiles:
        check_profile_use(prof, "eval")
    envs = [{**env_kwargs, "profile": prof, "randomize": False} for prof in profiles]
    return _eval_vec_env(envs, seed, normalize_kwargs)


def make_part_eval_env(
    env_kwargs: Mapping[str, Any],
    profile: Any,
    part_seeds: Sequence[int],
    seed: int,
    normalize_kwargs: Mapping[str, Any] | None = None,
) -> VecEnv:
    """Evaluation envs of a fine-tuning run (in this process): one per printed part of
    ``part_seeds``, all on ``profile``, without domain randomisation (the cell's nominal
    parameters, only the part differs), so ``n_eval_episodes = len(part_seeds)`` runs each part
    once. The profile is the fine-tuning run's own (held-out ones included, see
    :mod:`agents.finetune`). Normalised as :func:`make_eval_env`.
    """
    cell = dict(env_kwargs.get("cell") or {})
    envs = [
        {
            **env_kwargs,
            "profile": profile,
            "randomize": False,
            "cell": {**cell, "part_seed": int(ps)},
        }
        for ps in part_seeds
    ]
    return _eval_vec_env(envs, seed, normalize_kwargs)


def _eval_vec_env(
    env_kwargs_each: Sequence[dict[str, Any]],
    seed: int,
    normalize_kwargs: Mapping[str, Any] | None,
) -> VecEnv:
    """One in-process env per kwargs, seeded; in a non-updating VecNormalize with raw rewards
    when training normalises (EvalCallback syncs its statistics)."""
    venv: VecEnv = DummyVecEnv([_env_factory(kw, False) for kw in env_kwargs_each])
    venv.seed(seed)
    if normalize_kwargs is not None:
        kw = {k: v for k, v in normalize_kwargs.items() if k != "training"}
        venv = VecNormalize(venv, training=False, **{**kw, "norm_reward": False})
    return venv


# ---------------------------------------------------------------------------------------------
# model
# ---------------------------------------------------------------------------------------------


def build_model(
    spec: TrainSpec,
    env: VecEnv,
    seed: int | None,
    device: str = "cpu",
    tensorboard_log: str | None = None,
    verbose: int = 0,
) -> BaseAlgorithm:
    """Construct the SB3 model of ``spec`` on ``env``.

    Raises:
        HyperparameterError: SB3 refuses the combination (e.g. ``batch_size`` > rollout size).
    """
    cls = get_algo(spec.algo)
    kwargs = dict(spec.algo_kwargs)
    noise = spec.action_noise
    if noise is not None:
        n_act = int(np.prod(env.action_space.shape))
        noise_cls = NormalActionNoise if noise[0] == "normal" else OrnsteinUhlenbeckActionNoise
        kwargs["action_noise"] = noise_cls(mean=np.zeros(n_act), sigma=noise[1] * np.ones(n_act))
    try:
        return cls(
            env=env,
            seed=seed,
            device=device,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            **kwargs,
        )
    except (AssertionError, ValueError, TypeError) as exc:
        raise HyperparameterError(
            f"{cls.__name__} refused the hyperparameters {spec.hyperparams}: {exc}"
        ) from exc
