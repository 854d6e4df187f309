"""Controller specifications for evaluation: what to build, picklable, checkable before simulating.

A :class:`ControllerSpec` names a tuner without holding it (SB3 models and ONNX sessions do not
travel between processes); :func:`build_tuner` builds it in whichever process runs the episode, and
:func:`preflight` builds every learned one once in the parent process so that unreadable files and
space mismatches are reported before any simulation starts.

Text form (``--controller``), see :data:`SPEC_FORMS`:

- ``eps=0.12`` or ``eps=0.1,kp=0.8,ki=1,kd=1`` — fixed gains (multipliers of the paper's gains);
- ``model:PATH`` (alias ``sb3:PATH``) — an SB3 run folder or ``.zip``;
- ``schedule:PATH`` — an exported gain schedule (``surftrack_env.tuners.ScheduleTuner``);
- ``onnx:PATH`` — an exported ONNX policy (``surftrack_env.tuners.OnnxPolicyTuner``);
- ``rule:PATH`` — a curvature rule (``surftrack_env.tuners.RuleTuner``, ``train/optimize_rule.py``).

Every kind but ``sb3`` is built by :func:`surftrack_env.tuners.load_tuner`, the factory the driver
and the searches use too; SB3 models need torch and are loaded by :mod:`agents.training.sb3_tuner`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from typing import Any

from surftrack_env.observation import OBS_VERSION, obs_dim
from surftrack_env.tuners import (
    BackoffRule,
    FixedGainsTuner,
    GainPoint,
    TunerError,
    load_tuner,
    parse_fixed,
)
from surftrack_env.tuners.loader import TUNER_KINDS
from surftrack_env.tuning import ACTION_MODES

from ..training.sb3_tuner import ModelLoadError, load_sb3_tuner

log = logging.getLogger(__name__)

__all__ = [
    "SPEC_FORMS",
    "ControllerSpec",
    "ControllerSpecError",
    "build_tuner",
    "env_spaces",
    "parse_controller",
    "preflight",
]

SPEC_FORMS = (
    "eps=<ε>[,kp=<×>][,ki=<×>][,kd=<×>]  (fixed gains, e.g. eps=0.12)",
    "model:<run folder or .zip>  (alias sb3:)",
    "schedule:<exported gain schedule>",
    "onnx:<exported ONNX policy>",
    "rule:<curvature rule, train/optimize_rule.py>",
    "backoff:<gain reduction on detected oscillation, surftrack-backoff-rule/1>",
)

#: the option of each file kind, for messages
_OPTION = {
    "schedule": "--schedule",
    "onnx": "--onnx",
    "rule": "--rule",
    "backoff": "--controller backoff:",
}
#: the kinds of files a spec may name (``model``/``sb3`` an SB3 model, the rest runtime tuners)
_FILE_KINDS = ("model", "sb3", *(k for k in TUNER_KINDS if k != "fixed"))


class ControllerSpecError(ValueError):
    """An unknown or malformed controller specification."""


@dataclass(frozen=True)
class ControllerSpec:
    """A controller to evaluate.

    Attributes:
        kind: ``"fixed"``, ``"sb3"``, ``"schedule"``, ``"onnx"``, ``"rule"`` or ``"backoff"``.
        point: the fixed setting (kind "fixed"; kind "backoff": the setting it guards).
        path: the model/schedule/policy file (learned kinds).
        role: ``"baseline"``, ``"grid"``, ``"best_eps"``, ``"best_gains"`` or ``"learned"``.
        label: report name; filled from the tuner by :func:`preflight` for learned kinds.
        prefer_best: SB3 run folders: load ``best_model.zip``.
        action_mode, env_kwargs: what the tuner requires (filled by :func:`preflight`).
        profile_sha256, profile_name: a tuner made for one profile (a gain schedule) runs only
            on the profile with this checksum.
        params: parameters of a tuner built from its point (kind "backoff": the
            :class:`~surftrack_env.tuners.BackoffRule` fields), as (name, value) pairs.
    """

    kind: str
    point: GainPoint | None = None
    path: str | None = None
    role: str = "baseline"
    label: str = ""
    prefer_best: bool = False
    action_mode: str = ""
    env_kwargs: dict[str, Any] = field(default_factory=dict, compare=False, hash=False)
    profile_sha256: str | None = None
    profile_name: str | None = None
    params: tuple[tuple[str, Any], ...] = ()

    @property
    def key(self) -> tuple:
        """What defines the episodes it produces (two specs with one key share simulations)."""
        return (self.kind, self.point, self.path, self.prefer_best, self.params)

    @property
    def eps(self) -> float | None:
        """The fixed ε, None for learned controllers."""
        return self.point.eps if self.point is not None else None

    @classmethod
    def fixed(cls, point: GainPoint, role: str = "baseline", label: str = "") -> ControllerSpec:
        t = FixedGainsTuner(point.eps, point.kp_scale, point.ki_scale, point.kd_scale)
        return cls(
            kind="fixed",
            point=point,
            role=role,
            label=label or t.name,
            action_mode=t.action_mode,
            env_kwargs=dict(t.env_kwargs),
        )


def parse_controller(text: str) -> ControllerSpec:
    """Parse a ``--controller`` spec (see :data:`SPEC_FORMS`).

    Raises:
        ControllerSpecError: listing the valid forms.
    """
    s = str(text).strip()
    valid = "valid controllers: " + "; ".join(SPEC_FORMS)
    kind, sep, rest = s.partition(":")
    if sep and kind in _FILE_KINDS:
        if not rest:
            raise ControllerSpecError(f"controller {text!r} needs a path after ':'; {valid}")
        return ControllerSpec(
            kind="sb3" if kind in ("model", "sb3") else kind, path=rest, role="learned"
        )
    if s.startswith("eps="):
        try:
            point = parse_fixed(s)
        except TunerError as exc:
            raise ControllerSpecError(f"controller {text!r}: {exc}; {valid}") from None
        return ControllerSpec.fixed(point)
    raise ControllerSpecError(f"unknown controller {text!r}; {valid}")


def env_spaces() -> tuple[Any, dict[str, Any]]:
    """(observation space, {action mode: action space}) of SurfTrack-v0, without simulating."""
    from surftrack_env.env import SurfTrackEnv

    obs = None
    acts = {}
    for mode in ACTION_MODES:
        env = SurfTrackEnv(profile="exp1", action_mode=mode)  # builds no cell until reset()
        obs = env.observation_space
        acts[mode] = env.action_space
    return obs, acts


def _load_learned(kind: str, path: str) -> Any:
    option = _OPTION[kind]
    try:
        return load_tuner(f"{kind}:{path}")
    except ModuleNotFoundError as exc:
        raise ControllerSpecError(
            f"{option}: surftrack_env.tuners needs the package {exc.name!r}, which is not installed"
        ) from exc
    except FileNotFoundError as exc:
        raise ModelLoadError(f"{option} {path}: no such file ({exc})") from exc
    except Exception as exc:
        raise ModelLoadError(
            f"{option} {path}: cannot be loaded ({type(exc).__name__}: {exc})"
        ) from exc


def _check_tuner(tuner: Any, spec: ControllerSpec, obs_space: Any, act_spaces: dict) -> None:
    where = f"{spec.kind} {spec.path}"
    for attr in ("act", "reset"):
        if not callable(getattr(tuner, attr, None)):
            raise ModelLoadError(f"{where}: the loaded object has no {attr}() (not a Tuner)")
    mode = getattr(tuner, "action_mode", None)
    if mode not in ACTION_MODES:
        raise ModelLoadError(f"{where}: action_mode {mode!r} is not one of {ACTION_MODES}")
    shape = getattr(getattr(tuner, "observation_space", None), "shape", None)
    if shape is None:
        shape = getattr(tuner, "observation_shape", None)
    # the env runs the observation version the tuner asks for (its env_kwargs), else the default
    version = (getattr(tuner, "env_kwargs", None) or {}).get("observation_version")
    want = tuple(obs_space.shape) if version is None else (obs_dim(version),)
    if shape is not None and tuple(shape) != want:
        raise ModelLoadError(
            f"{where}: made for observations of shape {tuple(shape)}, the env "
            f"(observation version {version or OBS_VERSION}) has {want}"
        )
    ashape = getattr(getattr(tuner, "action_space", None), "shape", None)
    if ashape is None and getattr(tuner, "action_dim", None) is not None:
        ashape = (int(tuner.action_dim),)
    if ashape is not None and tuple(ashape) != tuple(act_spaces[mode].shape):
        raise ModelLoadError(
            f"{where}: gives actions of shape {tuple(ashape)}, mode {mode!r} needs "
            f"{act_spaces[mode].shape}"
        )


_SPACES: tuple[Any, dict[str, Any]] | None = None


def build_tuner(spec: ControllerSpec) -> Any:
    """Build the tuner `spec` names (loads files for learned kinds).

    Raises:
        ModelLoadError, ControllerSpecError: see :func:`preflight`.
    """
    global _SPACES
    if spec.kind == "fixed":
        if spec.point is None:
            raise ControllerSpecError("a fixed controller spec needs its point (GainPoint)")
        return load_tuner(spec.point, name=spec.label or None)
    if _SPACES is None:
        _SPACES = env_spaces()
    obs_space, act_spaces = _SPACES
    if spec.kind == "backoff" and spec.path is None:  # built on a selected point (--cells)
        if spec.point is None:
            raise ControllerSpecError("a backoff controller spec needs a path or a base point")
        return load_tuner(BackoffRule(spec.point, **dict(spec.params)), name=spec.label or None)
    if spec.kind == "sb3":
        return load_sb3_tuner(spec.path, obs_space, act_spaces, prefer_best=spec.prefer_best)
    if spec.kind in _OPTION:
        tuner = _load_learned(spec.kind, str(spec.path))
        _check_tuner(tuner, spec, obs_space, act_spaces)
        if not getattr(tuner, "name", None):
            tuner.name = f"{spec.kind}:{spec.path}"
        if getattr(tuner, "env_kwargs", None) is None:
            tuner.env_kwargs = {}
        return tuner
    raise ControllerSpecError(f"unknown controller kind {spec.kind!r}; valid: {SPEC_FORMS}")


def preflight(specs: list[ControllerSpec]) -> list[ControllerSpec]:
    """Build every learned controller once (in this process) and fill in label, action mode and
    required env kwargs; report all problems before any simulation.

    Raises:
        ModelLoadError: unreadable, foreign or mismatched model files (all of them, one message).
        ControllerSpecError: a missing optional module (schedule/ONNX support).
    """
    out: list[ControllerSpec] = []
    errors: list[ValueError] = []
    for spec in specs:
        if spec.kind == "fixed":
            out.append(spec)
            continue
        try:
            tuner = build_tuner(spec)
        except (ModelLoadError, ControllerSpecError) as exc:
            errors.append(exc)
            continue
        sched = getattr(tuner, "schedule", None)
        out.append(
            replace(
                spec,
                label=spec.label or str(tuner.name),
                action_mode=str(tuner.action_mode),
                env_kwargs=dict(tuner.env_kwargs or {}),
                profile_sha256=getattr(sched, "profile_sha256", None),
                profile_name=getattr(sched, "profile_name", None),
            )
        )
    if len(errors) == 1:
        raise errors[0]
    if errors:
        raise ModelLoadError(
            f"{len(errors)} controllers cannot be evaluated:\n  "
            + "\n  ".join(str(e) for e in errors)
        )
    return out
