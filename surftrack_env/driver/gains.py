"""Where the driver's controller gains come from: fixed values, a gain schedule, or an ONNX policy.

The driver (:mod:`.loop`) asks its :class:`GainSource` for

* :meth:`~GainSource.initial` gains at the start (the tuner's first, used from the first track
  cycle: the approach runs the episode's guarded approach gains on :attr:`~GainSource.base`,
  :func:`surftrack_env.episode_runner.approach_gains`, as the simulator does),
* :meth:`~GainSource.per_cycle` gains every cycle (a schedule looks them up at the controller's
  x_d [mm]; ``None`` = keep the current ones),
* and, every :attr:`~GainSource.decision_interval` track cycles, a :meth:`~GainSource.decide` on
  the observation built by :class:`surftrack_env.observation.ObservationBuilder` (of the
  source's :attr:`~GainSource.observation_version`) — exactly as
  ``SurfTrack-v0`` does (first decision when the approach has settled, on a force window filled
  with the last approach force; then one per interval of track cycles).

No file format is read here: :class:`ScheduleGains` takes anything with ``at(x_mm) ->
ControllerGains`` (``surftrack_env.tuners.GainSchedule``) and :class:`PolicyGains` anything
callable ``obs -> (action, ControllerGains)`` with a ``tuning``
(``surftrack_env.tuners.OnnxPolicy``, ``RulePolicy``); :func:`gain_source` makes the one or the
other of a tuner of :func:`surftrack_env.tuners.load_tuner` (its ``cell_policy``).

The driver calls :meth:`~GainSource.reset` at the start of each run: a policy's gain source
goes back to its initial action and a recurrent policy (``surftrack-onnx-policy/2``) to its
zero state, which then advances once per :meth:`~GainSource.decide`, as in the simulator.

Units: gains as in :class:`~surftrack_env.controller.ControllerGains`; x in mm in {P}.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ..controller import ControllerGains
from ..observation import OBS_VERSION, ObservationError, check_observation_version
from .errors import DriverConfigError

__all__ = ["FixedGains", "GainSource", "PolicyGains", "ScheduleGains", "gain_source"]


class GainSource:
    """Base class: fixed gains unless a subclass overrides a method.

    Attributes:
        name: shown in logs and reports.
        decision_interval: track cycles per :meth:`decide` (``None`` = never).
        action: the tuner action currently applied, in [−1, 1] (for the observation); an empty
            array for sources without actions.
        observation_version: the observation layout :meth:`decide` expects
            (:mod:`surftrack_env.observation`).
        base: the run's base gains (the experiment's), what the guarded approach's gains are
            made of; ``None``: the :meth:`initial` gains.
    """

    name: str = "gains"
    decision_interval: int | None = None
    observation_version: int = OBS_VERSION

    def __init__(self, base: ControllerGains | None = None) -> None:
        self.action = np.zeros(0)
        if base is not None and not isinstance(base, ControllerGains):
            raise DriverConfigError(f"base must be a ControllerGains, got {type(base).__name__}")
        self.base = base

    def reset(self) -> None:
        """The start of a run (the driver calls it before anything else): nothing to forget for
        fixed gains and schedules."""

    def initial(self, x_d_mm: float) -> ControllerGains:
        """Gains at the start of the run (the approach), at path position ``x_d_mm`` [mm]."""
        raise NotImplementedError

    def per_cycle(self, x_d_mm: float) -> ControllerGains | None:
        """Gains for the next cycle at ``x_d_mm`` [mm], or ``None`` to keep the current ones."""
        return None

    def decide(self, obs: np.ndarray) -> ControllerGains:
        """A tuner decision on observation ``obs`` (only when :attr:`decision_interval` is set)."""
        raise NotImplementedError

    def describe(self) -> dict[str, Any]:
        """JSON-able description for the log header."""
        return {"name": self.name, "decision_interval": self.decision_interval}


class FixedGains(GainSource):
    """The same ε, K_p, K_i, K_d for the whole run (``base``: the experiment's gains, what the
    approach's are made of; default ``gains``)."""

    def __init__(self, gains: ControllerGains, base: ControllerGains | None = None) -> None:
        super().__init__(base)
        if not isinstance(gains, ControllerGains):
            raise DriverConfigError(f"gains must be a ControllerGains, got {type(gains).__name__}")
        self.gains = gains
        self.name = f"fixed(eps={gains.eps:g}, kp={gains.kp:g}, ki={gains.ki:g}, kd={gains.kd:g})"

    def initial(self, x_d_mm: float) -> ControllerGains:
        return self.gains

    def describe(self) -> dict[str, Any]:
        return {**super().describe(), "gains": dataclasses.asdict(self.gains)}


@runtime_checkable
class _Schedule(Protocol):
    def at(self, x_mm: float) -> ControllerGains: ...


class ScheduleGains(GainSource):
    """Gains looked up every cycle at the controller's x_d [mm] (``GainSchedule.at``).

    Args:
        schedule: anything with ``at(x_mm) -> ControllerGains`` (``tuners.GainSchedule``).
        name: shown in reports.
    """

    def __init__(
        self, schedule: _Schedule, name: str | None = None, base: ControllerGains | None = None
    ) -> None:
        super().__init__(base)
        if not callable(getattr(schedule, "at", None)):
            raise DriverConfigError("schedule must have at(x_mm) -> ControllerGains")
        self.schedule = schedule
        self.name = name or f"schedule:{getattr(schedule, 'profile_name', '?')}"

    def initial(self, x_d_mm: float) -> ControllerGains:
        return self.schedule.at(x_d_mm)

    def per_cycle(self, x_d_mm: float) -> ControllerGains | None:
        return self.schedule.at(x_d_mm)


class PolicyGains(GainSource):
    """An exported policy deciding every ``decision_interval`` track cycles (as in the env).

    Args:
        policy: callable ``obs -> (action, ControllerGains)`` with a ``tuning``
            (:class:`~surftrack_env.tuning.TuningSpace`) and optionally ``env_kwargs`` (the
            training env's): ``tuners.OnnxPolicy``, ``tuners.RulePolicy``.
        decision_interval: cycles per decision; default the policy's (``tuner_env_kwargs`` or
            the training env's; 25 when unknown).
        initial_eps: ε before the first decision; default the policy's ``initial_eps`` (0 when
            unknown). The PID gains start at the tuning's base gains.
        name: shown in reports.
    """

    def __init__(
        self,
        policy: Any,
        decision_interval: int | None = None,
        initial_eps: float | None = None,
        name: str | None = None,
    ) -> None:
        super().__init__()
        if not callable(policy) or getattr(policy, "tuning", None) is None:
            raise DriverConfigError(
                "policy must be callable obs -> (action, gains) and have a .tuning (OnnxPolicy)"
            )
        # what an env running the policy must use (the export's tuner_env_kwargs), else the
        # training env's kwargs
        env_kwargs = dict(getattr(policy, "env_kwargs", None) or {})
        env_kwargs.update(getattr(policy, "tuner_env_kwargs", None) or {})
        di = (
            decision_interval
            if decision_interval is not None
            else env_kwargs.get("decision_interval", 25)
        )
        if not (isinstance(di, int) and di >= 1):
            raise DriverConfigError(f"decision_interval must be an int ≥ 1, got {di!r}")
        eps0 = initial_eps if initial_eps is not None else env_kwargs.get("initial_eps", 0.0)
        if not (isinstance(eps0, int | float) and math.isfinite(eps0) and 0.0 <= eps0 <= 1.0):
            raise DriverConfigError(f"initial_eps must be in [0, 1], got {eps0!r}")
        try:
            self.observation_version = check_observation_version(
                env_kwargs.get("observation_version", OBS_VERSION)
            )
        except ObservationError as exc:
            raise DriverConfigError(f"policy {getattr(policy, 'path', '?')}: {exc}") from exc
        self.policy = policy
        self.tuning = policy.tuning
        self.base = policy.tuning.base
        self.decision_interval = di
        self.name = name or f"onnx:{getattr(policy, 'path', '?')}"
        base = self.tuning.base
        self._initial_action = np.asarray(
            self.tuning.action_for(dataclasses.replace(base, eps=float(eps0))), dtype=float
        )
        self.action = self._initial_action.copy()
        self.decisions = 0
        # a policy with a state (a recurrent OnnxPolicy) forgets it at the start of each run
        reset = getattr(policy, "reset", None)
        self._policy_reset = reset if callable(reset) else None
        self.recurrent = getattr(policy, "recurrent", None)

    def reset(self) -> None:
        """The start of a run: the initial action, no decisions, the policy's state zeroed."""
        self.action = self._initial_action.copy()
        self.decisions = 0
        if self._policy_reset is not None:
            self._policy_reset()

    def initial(self, x_d_mm: float) -> ControllerGains:
        return self.tuning.gains(self.action)

    def decide(self, obs: np.ndarray) -> ControllerGains:
        action, gains = self.policy(obs)
        self.action = np.asarray(action, dtype=float).reshape(-1)
        self.decisions += 1
        return gains

    def describe(self) -> dict[str, Any]:
        return {
            **super().describe(),
            "action_mode": self.tuning.mode,
            "initial_action": self.action.tolist(),
            "observation_version": self.observation_version,
            **(
                {"recurrent": self.recurrent.describe()}
                if callable(getattr(self.recurrent, "describe", None))
                else {}
            ),
        }


def gain_source(
    tuner: Any,
    base: ControllerGains,
    decision_interval: int | None = None,
    name: str | None = None,
) -> GainSource:
    """The driver's gain source of a tuner (:func:`surftrack_env.tuners.load_tuner`).

    The tuner's ``cell_policy(base)`` is either looked up every cycle (``at(x_mm)``: a schedule,
    fixed gains) or decides on the observation every ``decision_interval`` track cycles (a
    callable with a ``tuning``: an ONNX policy, the curvature rule).

    Args:
        tuner: a tuner with ``cell_policy(base)``.
        base: the experiment's base gains [controller units] (what multipliers scale).
        decision_interval: deciding policies: cycles per decision (default the policy's).
        name: shown in reports (default the tuner's ``name``).

    Raises:
        DriverConfigError: the tuner has no ``cell_policy`` or it gives neither form.
    """
    make = getattr(tuner, "cell_policy", None)
    if not callable(make):
        raise DriverConfigError(
            f"{type(tuner).__name__} has no cell_policy(base); build tuners with "
            "surftrack_env.tuners.load_tuner"
        )
    policy = make(base)
    label = name or getattr(tuner, "name", None)
    if isinstance(policy, _Schedule):
        return ScheduleGains(policy, name=label, base=base)
    return PolicyGains(policy, decision_interval=decision_interval, name=label)
