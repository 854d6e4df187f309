"""Stable-Baselines3 building blocks for training tuners on ``SurfTrack-v0`` (rl-zoo style).

What lives here (``train/train.py`` and :mod:`agents.training.hpo` only compose it):

- :data:`ALGOS`, the algorithm registry (``ppo``, ``sac``, ``td3``, and ``recurrentppo``:
  sb3-contrib's ``RecurrentPPO`` with an LSTM policy, rl-zoo's ``ppo_lstm``);
- hyperparameter files ``train/hyperparams/<algo>.yml`` in rl-baselines3-zoo's format (a top-level
  ``SurfTrack-v0:`` entry holding ``n_timesteps``, ``policy``, ``n_envs``, ``normalize``,
  ``env_kwargs``, ``policy_kwargs`` and the algorithm's keyword arguments), their command-line
  overrides (``key:value``, :func:`surftrack_env.common.config_text.parse_key_values`) and their validation
  in one place, :func:`resolve_spec`: keys against the algorithm's ``__init__`` signature, a few
  ranges, then SB3 itself constructs the model on an env with SurfTrack-v0's spaces, so that a
  typo, a wrong type or a refused combination fails *before* any process or simulation starts
  (:class:`HyperparameterError`);
- the model selection of a run (:func:`load_selection`): a second top-level block ``selection:``
  of the same file, which rl-zoo ignores (it reads only the env's block, and would hand an
  unknown key of it to the algorithm): ``eval_cells``, the cells drawn from the plausible set
  that the best model is chosen on besides the nominal one (:data:`DEFAULT_EVAL_CELLS`; 0: the
  nominal cell only, as before);
- the environments of training and its evaluations are :mod:`agents.training.sb3_envs`'s;
- the model built from a spec (:func:`build_model`); the training callbacks are in
  :mod:`agents.training.callbacks`.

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

import inspect
import logging
import os
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import yaml
from sb3_contrib import RecurrentPPO
from stable_baselines3 import PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise
from stable_baselines3.common.utils import LinearSchedule
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from surftrack_env.common.config_text import ConfigValueError, load_yaml, parse_key_values
from surftrack_env.common.files import atomic_write_text
from surftrack_env.common.jsonio import to_jsonable

log = logging.getLogger(__name__)

__all__ = [
    "ALGOS",
    "DEFAULT_EVAL_CELLS",
    "DEFAULT_EVAL_PROFILES",
    "ENV_ID",
    "EVAL_CELL_SEED",
    "AlgorithmError",
    "HyperparameterError",
    "TrainConfigError",
    "TrainSpec",
    "atomic_write_text",
    "build_model",
    "default_hyperparams_path",
    "dump_yaml",
    "get_algo",
    "load_hyperparams",
    "load_selection",
    "load_yaml",
    "parse_key_values",
    "parse_literal",
    "resolve_spec",
]

#: The Gymnasium id every tuner trains on (registered by importing :mod:`surftrack_env`).
ENV_ID = "SurfTrack-v0"

#: Algorithm registry: name on the command line → SB3 class.
ALGOS: dict[str, type[BaseAlgorithm]] = {
    "ppo": PPO,
    "sac": SAC,
    "td3": TD3,
    "recurrentppo": RecurrentPPO,
}

#: Validation profiles the evaluation callback cycles through (one episode each by default):
#: the four shortest of the set (88–105 mm of contact, ≈ 1 300 decisions in all), two smooth and
#: two layered (0.2 / 0.25 mm), with convex and concave regions.
DEFAULT_EVAL_PROFILES: tuple[str, ...] = (
    "validation:0",
    "validation:2",
    "validation:8",
    "validation:11",
)

#: Cells drawn from the plausible set (:func:`surftrack_env.cells.draw_cells`) that the best model
#: is chosen on besides the nominal cell: each validation profile runs on the nominal cell and
#: on each of them (``selection: eval_cells:`` of a hyperparameter file, ``--eval-cells``).
DEFAULT_EVAL_CELLS = 2
#: The seed of those cells: fixed, and apart from the evaluation's (``CELL_DRAW_SEED`` and the
#: fair robust choice's ``CELL_DRAW_SEED + 1``), so the cells a model is chosen on are never the
#: cells it is measured on.
EVAL_CELL_SEED = 20261224
#: Keys of a hyperparameter file's ``selection:`` block (not rl-zoo's; it ignores the block).
SELECTION_KEYS: dict[str, str] = {
    "eval_cells": "cells drawn from the plausible set the best model is also chosen on (int >= 0;"
    " 0: the nominal cell only)",
}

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
    return Path(__file__).resolve().parents[2] / "train" / "hyperparams" / f"{algo.lower()}.yml"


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


def load_selection(algo: str, path: str | os.PathLike[str] | None = None) -> dict[str, Any]:
    """The ``selection:`` block of a hyperparameter file (``{}`` where it has none), checked.

    It sits beside the env's block, not in it: rl-zoo passes every unknown key of the env's
    block to the algorithm, and reads nothing else of the file.

    Raises:
        HyperparameterError: unreadable file, an unknown key or a bad value.
    """
    get_algo(algo)
    p = Path(path) if path is not None else default_hyperparams_path(algo)
    try:
        data = load_yaml(p.read_text(encoding="utf-8"), where=str(p))
    except OSError as exc:
        raise HyperparameterError(f"hyperparameter file {p}: cannot read it ({exc})") from exc
    except ConfigValueError as exc:
        raise HyperparameterError(str(exc)) from exc
    block = data.get("selection") if isinstance(data, dict) else None
    if block is None:
        return {}
    if not isinstance(block, dict):
        raise HyperparameterError(
            f"{p}: 'selection' must be a mapping ({', '.join(SELECTION_KEYS)})"
        )
    unknown = set(block) - set(SELECTION_KEYS)
    if unknown:
        raise HyperparameterError(
            f"{p}: unknown selection key(s) {sorted(unknown)}; valid: "
            + "; ".join(f"{k}: {v}" for k, v in SELECTION_KEYS.items())
        )
    out = dict(block)
    if "eval_cells" in out:
        out["eval_cells"] = _as_int("selection.eval_cells", out["eval_cells"], 0)
    return out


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


def _env_class() -> type:
    from surftrack_env.env import SurfTrackEnv

    return SurfTrackEnv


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
