"""A trained Stable-Baselines3 model as a tuner, with the normalisation it was trained under.

Accepted paths (the run-folder contract of ``docs/interfaces.md``):

- a run folder ``<log-folder>/<algo>_<id>/``: ``model.zip`` (or ``best_model.zip`` with
  ``prefer_best=True``), ``vecnormalize.pkl`` and ``config.yml`` beside it;
- a ``.zip`` inside a run folder: ``model.zip`` with ``vecnormalize.pkl``, ``best_model.zip``
  with ``best_vecnormalize.pkl`` (as train/train.py writes them; ``vecnormalize.pkl`` with a
  warning if that is missing), and ``config.yml`` from the same folder;
- a checkpoint ``checkpoints/<prefix>_<steps>_steps.zip``: statistics from
  ``<prefix>_vecnormalize_<steps>_steps.pkl`` beside it, ``config.yml`` from the run folder above;
- a bare ``.zip`` with no config and no statistics (evaluated without normalisation, with a
  warning).

Normalisation is reproduced exactly as ``VecNormalize(training=False)`` does it: the pickled
statistics are loaded and :meth:`VecNormalize.normalize_obs` is applied to each observation (the
statistics never update); actions are deterministic. Everything that can be checked without
simulating is checked at load time (:class:`ModelLoadError`): readable SB3 archive, known algorithm,
observation and action spaces equal to the env's, statistics of the right shape, config and model
agreeing on the action mode.

Loading a model or statistics unpickles them: only load files you trust.
"""

from __future__ import annotations

import logging
import pickle
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from gymnasium import spaces

from surftrack_env.observation import OBS_DIMS, ObservationError, obs_dim, version_of_dim

from .sb3_envs import with_legacy_defaults

log = logging.getLogger(__name__)

__all__ = ["ModelLoadError", "SB3Tuner", "load_sb3_tuner", "resolve_model_files"]

#: env kwargs a model needs as it was trained (they define what its actions and observations mean)
REQUIRED_ENV_KEYS: tuple[str, ...] = (
    "decision_interval",
    "tuning_limits",
    "initial_eps",
    "observation_version",
)


class ModelLoadError(ValueError):
    """A model file that cannot be evaluated (unreadable, foreign, or for other spaces)."""


def _algo_classes() -> dict[str, type]:
    import stable_baselines3 as sb3

    algos: dict[str, type] = {
        "a2c": sb3.A2C,
        "ddpg": sb3.DDPG,
        "dqn": sb3.DQN,
        "ppo": sb3.PPO,
        "sac": sb3.SAC,
        "td3": sb3.TD3,
    }
    try:  # optional
        import sb3_contrib

        for name in ("TQC", "TRPO", "ARS", "RecurrentPPO", "CrossQ"):
            if hasattr(sb3_contrib, name):
                algos[name.lower()] = getattr(sb3_contrib, name)
    except ImportError:
        pass
    return algos


def resolve_model_files(
    path: str | Path, prefer_best: bool = False
) -> tuple[Path, Path | None, Path | None]:
    """(model zip, VecNormalize pickle or None, config.yml or None) for a run folder or zip.

    Raises:
        ModelLoadError: the path does not exist, or a folder holds no model.
    """
    p = Path(path)
    if not p.exists():
        raise ModelLoadError(f"model {p}: no such file or folder")
    if p.is_dir():
        order = ("best_model.zip", "model.zip") if prefer_best else ("model.zip", "best_model.zip")
        zp = next((p / n for n in order if (p / n).is_file()), None)
        if zp is None:
            raise ModelLoadError(
                f"model folder {p}: no model.zip or best_model.zip (a run folder of "
                "train/train.py holds them); pass the .zip itself for another layout"
            )
        if zp.name != order[0]:
            log.warning("model folder %s: %s not found, using %s", p, order[0], zp.name)
        folder = p
    else:
        zp = p
        folder = p.parent
    stats: Path | None = None
    config: Path | None = None
    m = re.fullmatch(r"(.*)_(\d+)_steps\.zip", zp.name)
    if m and folder.name == "checkpoints":
        cand = folder / f"{m.group(1)}_vecnormalize_{m.group(2)}_steps.pkl"
        stats = cand if cand.is_file() else None
        run = folder.parent
    elif zp.name == "best_model.zip":
        cand = folder / "best_vecnormalize.pkl"
        stats = cand if cand.is_file() else None
        if stats is None and (folder / "vecnormalize.pkl").is_file():
            stats = folder / "vecnormalize.pkl"
            log.warning(
                "%s: no best_vecnormalize.pkl beside it; using vecnormalize.pkl (the final "
                "model's statistics, which may differ from those the best model was saved with)",
                zp,
            )
        run = folder
    else:
        cand = folder / "vecnormalize.pkl"
        stats = cand if cand.is_file() else None
        run = folder
    cfg = run / "config.yml"
    config = cfg if cfg.is_file() else None
    return zp, stats, config


def _read_config(path: Path | None) -> dict[str, Any]:
    if path is None:
        return {}
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ModelLoadError(f"{path}: cannot read the run's config ({exc})") from exc
    if not isinstance(data, dict):
        raise ModelLoadError(f"{path}: expected a mapping (config.yml of train/train.py)")
    env_kw = data.get("env_kwargs")
    if isinstance(env_kw, dict):
        with_legacy_defaults(env_kw)
    return data


def _guess_algo(data: dict[str, Any]) -> str:
    pc = data.get("policy_class")
    mod = getattr(pc, "__module__", "") or ""
    if ".recurrent." in mod:  # sb3_contrib.common.recurrent.policies
        return "recurrentppo"
    if ".sac." in mod:
        return "sac"
    if ".td3." in mod:
        return "td3"
    if ".dqn." in mod:
        return "dqn"
    if "clip_range" in data:
        return "ppo"
    return "a2c"


def _box_desc(s: Any) -> str:
    if isinstance(s, spaces.Box):
        return f"Box(shape={s.shape}, dtype={s.dtype}, low={np.min(s.low)}, high={np.max(s.high)})"
    return repr(s)


def _check_spaces(
    where: str,
    obs_model: Any,
    act_model: Any,
    obs_env: spaces.Box,
    act_env: spaces.Box,
) -> None:
    if not isinstance(obs_model, spaces.Box) or obs_model.shape != obs_env.shape:
        raise ModelLoadError(
            f"{where}: trained for observation space {_box_desc(obs_model)}, but the env "
            f"(SurfTrack-v0) has {_box_desc(obs_env)} (observation versions: "
            f"{', '.join(f'{v}: ({n},)' for v, n in OBS_DIMS.items())}); the model belongs to "
            "another environment or env version"
        )
    if not isinstance(act_model, spaces.Box) or act_model.shape != act_env.shape:
        raise ModelLoadError(
            f"{where}: trained for action space {_box_desc(act_model)}, but the env in this "
            f"action mode has {_box_desc(act_env)} (mode 'eps' has 1 action, 'eps_gains' 4)"
        )
    if not (np.allclose(act_model.low, -1.0) and np.allclose(act_model.high, 1.0)):
        raise ModelLoadError(
            f"{where}: action space bounds {_box_desc(act_model)} are not [-1, 1] as SurfTrack-v0"
            " expects"
        )


@dataclass(eq=False, repr=False)
class SB3Tuner:
    """A loaded SB3 model (implements the ``Tuner`` protocol); build it with :func:`load_sb3_tuner`.

    Attributes:
        name: ``"<algo>:<path>"``.
        action_mode: ``"eps"`` or ``"eps_gains"`` (from the config, else the action dimension).
        env_kwargs: the training env kwargs that define the model's actions/observations
            (:data:`REQUIRED_ENV_KEYS` present in ``config.yml``).
        model, vecnormalize: the SB3 model and the VecNormalize statistics (or None).
        files: the paths it was loaded from (``model``, ``vecnormalize``, ``config``; None where
            absent).
    """

    model: Any
    vecnormalize: Any | None
    name: str
    action_mode: str
    env_kwargs: dict[str, Any]
    files: dict[str, str | None]

    def __post_init__(self) -> None:
        self.reset(None)

    def reset(self, env: Any) -> None:
        """New episode: clear a recurrent policy's state (the next :meth:`act` starts from a
        zero state, ``episode_start`` true; each :meth:`act` after it advances the state once)."""
        self._state: Any = None
        self._start = np.ones((1,), dtype=bool)

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """The observation as the policy saw it in training (VecNormalize, training=False)."""
        o = np.asarray(obs, dtype=np.float32)
        if self.vecnormalize is None:
            return o
        return np.asarray(self.vecnormalize.normalize_obs(o[None, :])[0], dtype=np.float32)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic action in [−1, 1] for one raw env observation."""
        o = self.normalize(obs)
        action, self._state = self.model.predict(
            o[None, :], state=self._state, episode_start=self._start, deterministic=True
        )
        self._start = np.zeros((1,), dtype=bool)
        a = np.asarray(action, dtype=np.float32).reshape(-1)
        return np.clip(a, -1.0, 1.0)


def load_sb3_tuner(
    path: str | Path,
    env_observation_space: spaces.Box,
    action_spaces: dict[str, spaces.Box],
    prefer_best: bool = False,
    device: str = "cpu",
) -> SB3Tuner:
    """Load and check a model so that nothing fails once simulation has started.

    Args:
        path: run folder or ``.zip`` (see the module docstring).
        env_observation_space: the env's observation space (a model records the observation
            version it was trained on, and is checked against that version's space).
        action_spaces: the env's action space per action mode (``{"eps": Box(1), ...}``).
        prefer_best: in a run folder, load ``best_model.zip`` rather than ``model.zip``.
        device: torch device for the policy.

    Raises:
        ModelLoadError: unreadable/corrupt/foreign file, unknown algorithm, spaces or statistics
            that differ from the env's, or a config contradicting the model.
    """
    zp, stats_path, cfg_path = resolve_model_files(path, prefer_best)
    cfg = _read_config(cfg_path)
    from stable_baselines3.common.save_util import load_from_zip_file

    try:
        data, _, _ = load_from_zip_file(
            zp,
            device=device,
            load_data=True,
            custom_objects={"lr_schedule": lambda _: 0.0, "clip_range": lambda _: 0.0},
        )
    except Exception as exc:  # SB3 raises ValueError/KeyError/RuntimeError/… on bad archives
        raise ModelLoadError(
            f"model {zp}: not a readable Stable-Baselines3 model archive ({exc})"
        ) from exc
    if not data or "observation_space" not in data or "action_space" not in data:
        raise ModelLoadError(
            f"model {zp}: a zip file, but not a Stable-Baselines3 model (no 'data' entry with "
            "observation/action spaces)"
        )
    where = str(zp)
    obs_m, act_m = data["observation_space"], data["action_space"]
    # which action mode: the config's, else the one whose action space has the model's shape
    env_kw = cfg.get("env_kwargs") or {}
    if not isinstance(env_kw, dict):
        raise ModelLoadError(f"{cfg_path}: env_kwargs must be a mapping")
    mode = env_kw.get("action_mode")
    if mode is None:
        shape = getattr(act_m, "shape", None)
        mode = next((m for m, s in action_spaces.items() if s.shape == shape), None)
        if mode is None:
            raise ModelLoadError(
                f"{where}: trained for action space {_box_desc(act_m)}, which matches no action "
                f"mode of SurfTrack-v0 ({', '.join(f'{m}: {s.shape}' for m, s in action_spaces.items())})"
            )
    if mode not in action_spaces:
        raise ModelLoadError(
            f"{cfg_path}: env_kwargs.action_mode {mode!r} is not one of {sorted(action_spaces)}"
        )
    # the observation of the version the model was trained on (the env is made with it)
    version = env_kw.get("observation_version")
    if version is None:  # a bare .zip: the version whose length the model takes
        version = version_of_dim(int(np.prod(getattr(obs_m, "shape", (0,)))))
    if version is not None:
        try:
            n_obs = obs_dim(version)
        except ObservationError as exc:
            raise ModelLoadError(f"{cfg_path or where}: {exc}") from exc
        env_observation_space = spaces.Box(-np.inf, np.inf, (n_obs,), dtype=np.float32)
        env_kw = {**env_kw, "observation_version": int(version)}
    _check_spaces(where, obs_m, act_m, env_observation_space, action_spaces[mode])
    for key, space in (("observation_space", obs_m), ("action_space", act_m)):
        rec = cfg.get(key)
        if isinstance(rec, dict) and "shape" in rec and tuple(rec["shape"]) != space.shape:
            raise ModelLoadError(
                f"{cfg_path}: {key} shape {tuple(rec['shape'])} differs from the model's "
                f"{space.shape}; the config belongs to another model"
            )
    algo = str(cfg.get("algo") or _guess_algo(data)).lower()
    algos = _algo_classes()
    if algo not in algos:
        raise ModelLoadError(
            f"{where}: unknown algorithm {algo!r}; installed: {', '.join(sorted(algos))}"
        )
    # VecNormalize statistics
    norm_cfg = cfg.get("normalize")
    if isinstance(norm_cfg, dict):
        wants_norm = bool(norm_cfg.get("enabled", True)) and bool(norm_cfg.get("norm_obs", True))
    else:
        wants_norm = bool(norm_cfg)
    vecnorm = None
    if stats_path is not None:
        try:
            with stats_path.open("rb") as fh:
                vecnorm = pickle.load(fh)
        except Exception as exc:
            raise ModelLoadError(
                f"{stats_path}: cannot read VecNormalize statistics ({exc})"
            ) from exc
        rms = getattr(vecnorm, "obs_rms", None)
        if not hasattr(vecnorm, "normalize_obs") or rms is None:
            raise ModelLoadError(f"{stats_path}: not a VecNormalize pickle")
        if getattr(vecnorm, "norm_obs", True) and getattr(rms, "mean", np.zeros(0)).shape != (
            env_observation_space.shape
        ):
            raise ModelLoadError(
                f"{stats_path}: observation statistics of shape {np.shape(rms.mean)}, the env's "
                f"observations have {env_observation_space.shape}"
            )
        vecnorm.training = False
        vecnorm.norm_reward = False
    elif wants_norm:
        raise ModelLoadError(
            f"{where}: {cfg_path} says the model was trained with VecNormalize, but its statistics "
            f"(vecnormalize.pkl) are missing beside the model; evaluating without them would feed "
            "the policy unnormalised observations"
        )
    elif cfg_path is None:
        log.warning(
            "model %s: no config.yml and no vecnormalize.pkl beside it; evaluating without "
            "observation normalisation",
            zp,
        )
    # schedules are not needed to predict, and may not unpickle across Python versions
    custom = {"learning_rate": 0.0, "lr_schedule": lambda _: 0.0, "clip_range": lambda _: 0.0}
    try:
        model = algos[algo].load(zp, device=device, custom_objects=custom)
    except Exception as exc:
        raise ModelLoadError(f"model {zp}: cannot be loaded as {algo.upper()} ({exc})") from exc
    required = {k: env_kw[k] for k in REQUIRED_ENV_KEYS if k in env_kw}
    versions = cfg.get("versions") or {}
    if isinstance(versions, dict):
        import stable_baselines3

        trained = versions.get("stable_baselines3")
        if trained and str(trained) != stable_baselines3.__version__:
            log.warning(
                "model %s was trained with stable-baselines3 %s, evaluating with %s",
                zp,
                trained,
                stable_baselines3.__version__,
            )
    return SB3Tuner(
        model,
        vecnorm,
        name=f"{algo}:{path}",
        action_mode=mode,
        env_kwargs=required,
        files={
            "model": str(zp),
            "vecnormalize": str(stats_path) if stats_path else None,
            "config": str(cfg_path) if cfg_path else None,
        },
    )
