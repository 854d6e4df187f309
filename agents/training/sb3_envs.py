"""The environments of an SB3 training run on ``SurfTrack-v0``: the env kwargs resolved and
checked (:func:`resolve_env_kwargs`, :func:`checked_env_kwargs`; older runs' defaults,
:func:`with_legacy_defaults`), the profiles a purpose may use (:func:`check_profile_use`: training
and its evaluations never draw the held-out set), and the vectorised envs: ``SubprocVecEnv`` (one
env per process, ``n_envs > 1``) or ``DummyVecEnv`` of
:class:`~stable_baselines3.common.monitor.Monitor`-wrapped envs, optionally inside
:class:`~stable_baselines3.common.vec_env.VecNormalize` (:func:`make_train_env`), the evaluation
envs over validation profiles × cells or one part (:func:`make_eval_env`, :func:`make_part_eval_env`) and
their orderly close (:func:`close_vec_env`). The algorithms, hyperparameters and the model are
:mod:`agents.training.sb3_factory`'s.
"""

from __future__ import annotations

import contextlib
import inspect
import logging
import multiprocessing
import os
import signal
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict
from typing import Any

import gymnasium as gym
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecNormalize

from surftrack_env.common.jsonio import to_jsonable

from .sb3_factory import ENV_ID, HyperparameterError, _env_class

log = logging.getLogger(__name__)

__all__ = [
    "check_profile_use",
    "checked_env_kwargs",
    "close_vec_env",
    "eval_cell_draws",
    "eval_env_names",
    "make_eval_env",
    "make_part_eval_env",
    "make_train_env",
    "reserved_set",
    "resolve_env_kwargs",
    "with_legacy_defaults",
]


def with_legacy_defaults(env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """A saved run's recorded ``env_kwargs`` completed with the values of keys added since it was
    recorded (in place, and returned): a run without ``observation_version`` was trained on
    observation version 1 (:data:`surftrack_env.observation.LEGACY_OBS_VERSION`); one without
    (some of) ``tuning_limits`` was trained with :data:`surftrack_env.tuning.LEGACY_LIMITS`, so its
    actions keep their meaning whatever the default limits become."""
    from surftrack_env.observation import LEGACY_OBS_VERSION
    from surftrack_env.tuning import recorded_limits

    env_kwargs.setdefault("observation_version", LEGACY_OBS_VERSION)
    lim = env_kwargs.get("tuning_limits")
    if lim is None or isinstance(lim, Mapping):
        env_kwargs["tuning_limits"] = to_jsonable(asdict(recorded_limits(lim)))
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


def eval_cell_draws(n: int, seed: int) -> list[Any]:
    """The cells of a run's model selection: the nominal cell, then ``n`` cells drawn from the
    plausible set with ``seed`` (:func:`surftrack_env.cells.draw_cells`)."""
    from surftrack_env.cells import NOMINAL_CELL, draw_cells

    return [NOMINAL_CELL, *draw_cells(int(n), int(seed))] if n > 0 else [NOMINAL_CELL]


def eval_env_names(profiles: Sequence[Any], cells: Sequence[Any] = ()) -> list[str]:
    """The names of :func:`make_eval_env`'s envs, in its order: the profile specs on the nominal
    cell alone, else ``<profile>@<cell label>`` for each cell, then each profile."""
    if len(cells) <= 1 and all(getattr(c, "nominal", True) for c in cells):
        return [str(p) for p in profiles]
    return [f"{p}@{c.label}" for c in cells for p in profiles]


def _settings_of(env_kwargs: Mapping[str, Any], prof: Any) -> str:
    """The paper settings (exp1/exp2) a profile runs with in these env kwargs."""
    from surftrack_env.experiments import settings_for
    from surftrack_env.profiles import get_profile

    name = prof.name if hasattr(prof, "name") else get_profile(str(prof)).name
    return settings_for(str(env_kwargs.get("settings", "auto")), name)


def make_eval_env(
    env_kwargs: Mapping[str, Any],
    profiles: Sequence[Any],
    seed: int,
    normalize_kwargs: Mapping[str, Any] | None = None,
    cells: Sequence[Any] = (),
) -> VecEnv:
    """Evaluation envs (in this process): one per profile and cell, without domain
    randomisation, so that ``n_eval_episodes`` = their number runs each pair once, in the
    order of :func:`eval_env_names`. ``cells`` (:class:`~surftrack_env.cells.CellDraw`, e.g.
    :func:`eval_cell_draws`; empty: the nominal cell only) are applied as the evaluation across
    cells does: the cell's options, its stiffness scaled to the profile's settings, over the
    ``cell`` env kwargs. Wrapped in a non-updating VecNormalize (raw rewards) when training
    normalises; EvalCallback syncs its statistics.
    """
    for prof in profiles:
        check_profile_use(prof, "eval")
    user_cell = dict(env_kwargs.get("cell") or {})
    envs = []
    for cell in cells or [None]:
        for prof in profiles:
            kw = {**env_kwargs, "profile": prof, "randomize": False}
            if cell is not None and not cell.nominal:
                kw["cell"] = {**user_cell, **cell.options(_settings_of(env_kwargs, prof))}
            envs.append(kw)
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
    :mod:`agents.training.finetune`). Normalised as :func:`make_eval_env`.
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
