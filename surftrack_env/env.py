"""``SurfTrack-v0``: learn to tune ε and the PID gains of the paper's force controller.

## Description
The simulated TX90 drags a Ø14 mm ball along a PLA profile under the paper's prior-velocity force
controller (10 ms cycle). Every ``decision_interval`` control cycles the agent sets ε (and, in mode
``"eps_gains"``, multipliers of K_p, K_i, K_d) within declared limits
(:class:`~surftrack_env.tuning.TuningLimits`). The goal is the paper's: a constant normal force —
the smallest normal-force variance — on surfaces the agent has never seen.

## Action Space
``Box(-1, 1, (n,), float32)``, n = 1 (``"eps"``) or 4 (``"eps_gains"``), rescaled inside the env by
:class:`~surftrack_env.tuning.TuningSpace` (ε ∈ [0, 0.6], K_p × [0.4, 1.2], K_i × [0, 2],
K_d × [0, 2] by default). NaN or out-of-bounds actions raise :class:`EnvError`.

## Observation Space
``Box(-inf, inf, (22,), float32)`` (observation version 2; ``observation_version=3``: 38, with the
force ripple and a history of three decisions, obs[22:38] in :mod:`surftrack_env.observation`;
``observation_version=1``: 21, the layout of models trained before versions existed) — only what
the real cell has:

| idx | observation |
|---|---|
| 0–4 | measured normal force over the last interval, normalised by F_d: (mean − F_d), std, (max − F_d), (min − F_d), (last − F_d) |
| 5 | distance since touchdown, min(x_c − contact start, 10 mm)/10 mm, x_c from FK of the measured joints (observation version 1: path progress) |
| 6 | tool height above the CAD contact height [mm] (FK of measured joints vs CAD), minus its running mean over ~10 mm of travel (version 1: not high-passed) |
| 7, 8 | CAD prior now: sin φ, κ·r (curvature × ball radius) |
| 9–14 | CAD preview at +2, +5, +10 mm ahead: sin φ (9–11), κ·r (12–14) |
| 15–18 | current action as applied (ε and the three multipliers, in [−1, 1]; 0 in mode "eps") |
| 19, 20 | F_d / 15 N, Δx / 0.012 mm (the set-points, randomised in training) |
| 21 | the part's print layer height / 0.3 mm (0: printed on its side); version 2 only |

## Rewards
Per decision, with c = min(mean(((F_n − F_d)/(0.02 F_d))²), force_cost_cap) over the interval's
control cycles (measured normal force; a 2 % RMS error gives c = 1, capped at ``force_cost_cap`` =
100, a 20 % RMS error): ``force = −c`` (``force_cost="squared"``, the default) or ``force = −ln
max(c, 10⁻³)`` (``force_cost="log"``: a 10 % lower force variance is worth the same on a clean part
as on a rough one, as in the evaluation's geometric-mean ratio; summed over an episode it is the log
of the geometric mean of the intervals' mean squared error) or ``force = −ln((S₀ + S_k)/(S₀ +
S_{k−1}))`` with S_k the sum of c over the episode's decisions so far (``force_cost="log_total"``:
the terms telescope, so an episode's force return is −ln(S₀ + S_end) + ln S₀, monotone in the
episode's total squared force error — nothing to gain by a worse interval — and each part counts
by its relative change, as in the geometric-mean ratio; S₀ =
:data:`~surftrack_env.reward.LOG_TOTAL_PRIOR`).
``smooth = −smooth_weight · ‖a − a_prev‖²`` (gain chatter is hard on a real robot), and on a
safety termination ``termination = −(termination_penalty + the largest force cost × decisions
left to the profile end)`` (under ``log_total``: ln of the cost sum grown by the cap per decision
left): ending an episode early is never cheaper than finishing it at the worst force cost. Each
term is in ``info["reward_terms"]``.

## Episode End
Reset runs the guarded approach (touchdown and settling, no agent action) with the episode's
approach gains (:func:`surftrack_env.episode_runner.approach_gains`: a P loop at K_p ×
``EpisodeRules.approach_kp_scale``, ε = 0 — the driver's approach too), force-checked as tracking
is: a force above ``force_limit_factor × F_d`` there lifts off and the first ``step`` returns
``terminated`` with ``info["termination_reason"]`` ("approach: force …"), whatever its action.
The initial action's gains apply from the first track cycle. Under every tuner runs the force
guard (``guard``, :mod:`surftrack_env.guard`): a force peak well below the limit cuts K_p, K_i,
K_d at once; its factor is the log's ``guard_kp_factor``, its trips ``info["guard_interventions"]``.
**Termination**: measured force above ``force_limit_factor × F_d``, or the true contact lost for
``contact_loss_s``. **Truncation**:
x_d reaches the profile's contact end (the env then runs the lift-off and the log is complete).

## Arguments
See :class:`SurfTrackEnv` (every keyword has a default, units in its name; unknown keywords and
out-of-range values raise :class:`EnvError` naming the parameter).
"""

from __future__ import annotations

import logging
import os
from dataclasses import replace
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .cells import DEFAULT_RANDOMIZATION as _CELL_RANGES
from .cells import CellRangeError, JointCells, env_randomization
from .common.limits import Interval
from .controller import ControllerGains
from .experiments import EXPERIMENTS, settings_for
from .guard import ForceGuard, GuardConfig, GuardError
from .kernels.stats import interval_stats
from .observation import OBS_DIM, OBS_VERSION, ObservationBuilder, ObservationError  # noqa: F401
from .paper import DX_MM
from .pass_log import sim_pass_columns, write_pass_log
from .posterior_file import Posterior, PosteriorFileError, posterior_path, read_posterior_file
from .profiles import TRAINING_FAMILIES, Profile, ProfileError, ProfileGenerator, get_profile
from .reward import EpisodeReward, RewardConfig
from .setpoint import FORCE_D_N, check_force_d
from .sim.cell import PLANTS, REALISMS, CellConfig, Phase, PolishingCell
from .sim.plant import CELL_OPTIONS, split_cell_options
from .tuning import ACTION_MODES, TuningError, TuningLimits, TuningSpace

log = logging.getLogger(__name__)


#: Domain-randomisation ranges (used when ``randomize=True``), each (low, high): defined with
#: the evaluation's cell draws in :mod:`surftrack_env.cells`, where their sources are.
DEFAULT_RANDOMIZATION = _CELL_RANGES


class EnvError(ValueError):
    """Invalid environment argument or action."""


#: The reward's defaults, the env's keywords' (defined once, by :class:`RewardConfig`).
_REWARD = RewardConfig()
#: The env's own keywords' ranges (the reward's are :attr:`RewardConfig.LIMITS`).
_LIMITS: dict[str, Interval] = {
    "decision_interval": Interval(1, 1000, integer=True),
    "force_d_n": replace(FORCE_D_N, optional=True),  # every command's (setpoint.py)
    "dx_mm": Interval(0.0, 0.2),
    "approach_kp_scale": Interval(0.01, 1.0, optional=True),
    "initial_eps": Interval(0.0, 1.0),
}


#: the env's own keywords' ranges, for the command lines that set them by flags (``--dx-mm``)
KEYWORD_LIMITS = _LIMITS


def _randomization(spec: Any) -> dict[str, tuple[Any, ...]] | JointCells:
    """The env's randomisation of ``spec``: :class:`JointCells` as given, a
    :class:`~surftrack_env.posterior_file.Posterior`'s or a ``"posterior:PATH"`` file's joint
    cells, else :func:`~surftrack_env.cells.env_randomization` (a set's name or ranges)."""
    if isinstance(spec, JointCells):
        return spec
    if isinstance(spec, Posterior):
        return spec.randomization()
    path = posterior_path(spec) if isinstance(spec, str) else None
    if path is not None:
        return read_posterior_file(path).randomization()
    return env_randomization(spec)


def _checked(name: str, value: Any) -> Any:
    """`value` of the env's keyword `name` when :data:`_LIMITS` allows it (as a float, an int
    for an integer range).

    Raises:
        EnvError: naming the keyword, its range and the value given.
    """
    return _LIMITS[name].check(name, value, EnvError)


def _guard_config(guard: Any) -> GuardConfig | None:
    """The env's ``guard`` keyword as a :class:`GuardConfig` (``None``: off).

    Raises:
        EnvError: naming the keyword or the guard's field.
    """
    if guard is None or guard is False:
        return None
    if guard is True:
        return GuardConfig()
    if isinstance(guard, GuardConfig):
        return guard
    if isinstance(guard, dict):
        try:
            return GuardConfig(**guard)
        except (TypeError, GuardError) as exc:
            raise EnvError(f"guard: {exc}") from exc
    raise EnvError(f"guard must be True, False, None, a GuardConfig or a dict, got {guard!r}")


def paper_settings(name: str) -> tuple[float, ControllerGains]:
    """(F_d [N], base gains) of the paper's experiment `name` ('exp1' or 'exp2')."""
    if name not in EXPERIMENTS:
        raise EnvError(f"paper settings must be 'exp1' or 'exp2', got {name!r}")
    e = EXPERIMENTS[name]
    return e.force_d_n, e.gains


class SurfTrackEnv(gym.Env):
    """Gymnasium environment over the simulated cell (see the module docstring for the manual).

    Args:
        profile: ``"exp1"``, ``"exp2"``, ``"heldout:<i>"``, ``"validation:<i>"``, a CSV path, a
            :class:`Profile`, or ``"generator"`` (a new training profile per reset, never a
            held-out or validation one; lines and arcs) — ``"generator:spline,blend"`` draws from
            the named generator families, ``"generator:all"`` from every training family
            (:data:`~surftrack_env.profiles.TRAINING_FAMILIES`; the held-out ``wave`` family is
            refused).
        settings: the paper's settings for F_d, the base gains and (as-printed cell) the series
            stiffness: ``"auto"`` (exp2's for the profile "exp2", exp1's otherwise), ``"exp1"`` or
            ``"exp2"`` (surftrack_env/experiments.py).
        realism: ``"as_printed"`` (default: the part as printed, the sensor as its datasheet and
            its per-axis compliance; docs/physics.md) or ``"ideal"`` (the part is its CAD, one
            constant stiffness, the earlier cleaner sensor).
        plant: what integrates the arm: ``"pybullet"`` (default, the reference plant) or
            ``"servo"`` (the same servo, link and torque limits without the engine, faster:
            docs/results.md, "Speed and times"; as-printed only; ``CellConfig.plant``,
            docs/physics.md "The servo plant"). Training
            and the searches use ``"servo"``; evaluations report on ``"pybullet"``.
        force_d_n: F_d [N]; overrides the settings' value when given. In [0.5, 80] N, the
            set-point range of every command (:data:`surftrack_env.setpoint.FORCE_D_N`): its
            force stop, ``force_limit_factor`` × F_d, stays inside the sensor's rated ±200 N.
        dx_mm: feed per cycle Δx [mm] (paper 0.012).
        action_mode: ``"eps"`` or ``"eps_gains"``.
        decision_interval: control cycles per agent decision (default 25 = 0.25 s: two to three
            periods of the force loop's ~10 Hz oscillation, enough to see it, and 0.3 mm of travel).
        tuning_limits: declared limits (default :class:`TuningLimits`).
        cell: flat options of the cell, e.g. ``{"stiffness_n_mm": 18, "cmd_latency_cycles": 2,
            "friction": 0.3, "sensor_latency_cycles": 1, "part_seed": 7}``: each is applied to
            the sub-configuration that owns it by :meth:`CellConfig.with_overrides` (the
            controller's ``state_feedback`` and ``contact_point`` to the controller); the valid
            keys are :data:`~surftrack_env.sim.plant.CELL_OPTIONS`.
        randomize: draw cell parameters and set-points per episode from `randomization` (and,
            as-printed, a new part seed).
        randomization: a cell set's name (``"plausible"``, ``"training_v1"``:
            :data:`surftrack_env.cells.CELL_SETS`) or ranges overriding
            :data:`DEFAULT_RANDOMIZATION` (training_v1's; keys of the cells' table,
            ``stiffness_n_mm`` or ``force_d_n``/``dx_mm``); a ``stiffness_scale`` is × the
            settings' nominal series stiffness. Or cells drawn jointly: ``"posterior:PATH"``
            (a posterior file, :mod:`surftrack_env.posterior_file`), a
            :class:`~surftrack_env.posterior_file.Posterior` or a
            :class:`~surftrack_env.cells.JointCells` — each episode takes one whole sample
            (uniformly, with the env's ``np_random``), the set-point and feed still from
            :data:`~surftrack_env.cells.TASK_RANGES`.
        force_limit_factor … force_cost_cap: the reward's and the safety termination's settings,
            checked and held by :class:`~surftrack_env.reward.RewardConfig` (``reward_config``).
        force_limit_factor: safety termination when the measured force exceeds this × F_d.
        contact_loss_s: safety termination when the true contact is lost this long.
        smooth_weight: weight of the action-change penalty.
        termination_penalty: fixed part of the reward subtracted on a safety termination.
        force_cost: ``"squared"`` (the interval's mean squared force error, in units of a 2 %
            error), ``"log"`` (its natural log) or ``"log_total"`` (the change of the log of
            the episode's cost sum); see Rewards in the module docstring.
        force_cost_cap: largest force cost of one decision (also charged per decision left on a
            safety termination).
        approach_kp_scale: K_p multiplier during the approach and settling; ``None`` (default):
            the episode rules' (``EpisodeRules.approach_kp_scale``, the driver's too).
        guard: the force guard under the tuner: ``True`` (default: :class:`~surftrack_env.guard.
            GuardConfig`'s thresholds), a :class:`~surftrack_env.guard.GuardConfig` or a dict of
            its fields, or ``False``/``None`` (off).
        initial_eps: ε before the first action (the paper's ε for its experiments is 0.12/0.15).
        observation_version: 2 (default: 22 floats, with the layer height), 3 (38 floats: 2 and
            the force ripple and three decisions of history, to infer the cell in context) or 1
            (21 floats, obs[5] the path progress; models trained before versions existed)
            (:mod:`surftrack_env.observation`; a saved model is evaluated with its own).
        render_mode: ``"human"`` (PyBullet GUI) or ``"rgb_array"``.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 4}

    def __init__(
        self,
        profile: str | Profile = "exp1",
        settings: str = "auto",
        realism: str = "as_printed",
        plant: str = "pybullet",
        force_d_n: float | None = None,
        dx_mm: float = DX_MM,
        action_mode: str = "eps_gains",
        decision_interval: int = 25,
        tuning_limits: TuningLimits | dict | None = None,
        cell: dict[str, Any] | None = None,
        randomize: bool = False,
        randomization: str | dict[str, Any] | JointCells | Any | None = None,
        force_limit_factor: float = _REWARD.force_limit_factor,
        contact_loss_s: float = _REWARD.contact_loss_s,
        smooth_weight: float = _REWARD.smooth_weight,
        termination_penalty: float = _REWARD.termination_penalty,
        force_cost: str = _REWARD.force_cost,
        force_cost_cap: float = _REWARD.force_cost_cap,
        approach_kp_scale: float | None = None,
        guard: bool | GuardConfig | dict | None = True,
        initial_eps: float = 0.0,
        observation_version: int = OBS_VERSION,
        render_mode: str | None = None,
    ) -> None:
        super().__init__()
        if action_mode not in ACTION_MODES:
            raise EnvError(f"action_mode must be one of {ACTION_MODES}, got {action_mode!r}")
        if settings not in ("auto", "exp1", "exp2"):
            raise EnvError(f"settings must be 'auto', 'exp1' or 'exp2', got {settings!r}")
        if realism not in REALISMS:
            raise EnvError(f"realism must be one of {REALISMS}, got {realism!r}")
        self.realism = realism
        if plant not in PLANTS:
            raise EnvError(f"plant must be one of {PLANTS}, got {plant!r}")
        if plant == "servo" and realism != "as_printed":
            raise EnvError(
                "plant='servo' needs realism='as_printed' (the ideal cell's contact is "
                "PyBullet's own)"
            )
        if plant == "servo" and render_mode == "human":
            raise EnvError("render_mode='human' (the PyBullet GUI) needs plant='pybullet'")
        self.plant = plant
        self.decision_interval = _checked("decision_interval", decision_interval)
        self.force_d_override = _checked("force_d_n", force_d_n)
        self.dx_mm = _checked("dx_mm", dx_mm)
        self.approach_kp_scale = _checked("approach_kp_scale", approach_kp_scale)
        self.guard_config = _guard_config(guard)
        self.initial_eps = _checked("initial_eps", initial_eps)
        try:
            self.reward_config = RewardConfig(
                force_limit_factor=force_limit_factor,
                contact_loss_s=contact_loss_s,
                smooth_weight=smooth_weight,
                termination_penalty=termination_penalty,
                force_cost=force_cost,
                force_cost_cap=force_cost_cap,
            )
        except ValueError as exc:
            raise EnvError(str(exc)) from exc
        if self.force_d_override is not None:  # a larger factor: its stop inside the sensor's range
            check_force_d(
                "force_d_n", self.force_d_override, EnvError, self.reward_config.force_limit_factor
            )
        self._reward = EpisodeReward(self.reward_config)
        try:
            self._obs = ObservationBuilder(observation_version)
        except ObservationError as exc:
            raise EnvError(str(exc)) from exc
        self.observation_version = self._obs.version
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise EnvError(f"render_mode must be None, 'human' or 'rgb_array', got {render_mode!r}")
        self.profile_spec = profile
        self.settings = settings
        self.action_mode = action_mode
        if isinstance(tuning_limits, dict):
            tuning_limits = TuningLimits(**{k: tuple(v) for k, v in tuning_limits.items()})
        self.tuning_limits = tuning_limits or TuningLimits()
        self.cell_overrides = self._check_cell_overrides(cell or {})
        self.randomize = bool(randomize)
        try:  # a set's name or ranges over training's (surftrack_env/cells.py, the one table)
            self.randomization = _randomization(randomization)
        except (CellRangeError, PosteriorFileError) as exc:
            raise EnvError(f"randomization: {exc}") from exc
        self.render_mode = render_mode

        n_act = 1 if action_mode == "eps" else 4
        self.action_space = spaces.Box(-1.0, 1.0, (n_act,), dtype=np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, (self._obs.dim,), dtype=np.float32)
        self._generator: ProfileGenerator | None = None
        self._fixed_profile: Profile | None = None
        if isinstance(profile, Profile):
            self._fixed_profile = profile
        elif str(profile).partition(":")[0] == "generator":
            fams = str(profile).partition(":")[2]
            if fams == "all":
                families: tuple[str, ...] = TRAINING_FAMILIES
            else:
                families = tuple(f for f in fams.split(",") if f.strip()) or ("segments",)
            try:
                self._generator = ProfileGenerator(training_families=families)
            except ProfileError as exc:
                raise EnvError(f"profile {profile!r}: {exc}") from exc
        else:
            try:
                self._fixed_profile = get_profile(str(profile))
            except ProfileError as exc:
                raise EnvError(f"profile {profile!r}: {exc}") from exc
        self.cell: PolishingCell | None = None
        self._cell_key: tuple | None = None
        self._last_log: dict[str, np.ndarray] | None = None

    # ------------------------------------------------------------------ configuration
    #: the flat cell options the env takes (``cell={...}``): :data:`~.sim.plant.CELL_OPTIONS`
    _CELL_KEYS: ClassVar[frozenset[str]] = CELL_OPTIONS

    def _check_cell_overrides(self, cell: dict[str, Any]) -> dict[str, Any]:
        unknown = set(cell) - self._CELL_KEYS
        if unknown:
            raise EnvError(
                f"unknown cell option(s) {sorted(unknown)}; valid: {sorted(self._CELL_KEYS)}"
            )
        try:  # validate now, not at the first reset
            self._cell_config(dict(cell), 15.0, self.realism, "exp1", self.plant)
        except ValueError as exc:
            raise EnvError(f"cell option out of range: {exc}") from exc
        return dict(cell)

    @staticmethod
    def _cell_config(
        o: dict[str, Any], force_d_n: float, realism: str, settings: str, plant: str = "pybullet"
    ) -> tuple[CellConfig, dict[str, Any]]:
        """The cell of the settings with the flat options `o` applied by the config that owns
        each (:meth:`CellConfig.with_overrides`), and the controller's overrides."""
        cell, ctrl = split_cell_options(o)
        cfg = CellConfig.for_experiment(settings, realism, plant=plant).with_overrides(**cell)
        return cfg, {"force_d_n": force_d_n, **ctrl}

    def _draw_randomized(
        self, rng: np.random.Generator, settings: str
    ) -> tuple[dict[str, Any], float, float]:
        r = self.randomization
        if isinstance(r, JointCells):
            return self._draw_joint(r, rng, settings)
        o = dict(self.cell_overrides)
        # training_v1 (the default) draws in the earlier order, so old runs reproduce
        for k in ("stiffness_n_mm", "damping_n_s_mm", "friction", "sensor_noise_scale"):
            if k == "stiffness_n_mm" and "stiffness_scale" in r:  # one ratio for both settings
                k_nom = EXPERIMENTS[settings].series_stiffness_n_mm
                o[k] = k_nom * float(rng.uniform(*r["stiffness_scale"]))
            else:
                o[k] = float(rng.uniform(*r[k]))
        lo, hi = r["cmd_latency_cycles"]
        o["cmd_latency_cycles"] = int(rng.integers(int(lo), int(hi) + 1))
        for k in ("cmd_interpolation", "noise_at_output"):  # choices, where the set has them
            if k in r:
                o[k] = r[k][int(rng.integers(len(r[k])))] if len(r[k]) > 1 else r[k][0]
        if "roughness_scale" in r:
            o["roughness_scale"] = float(rng.uniform(*r["roughness_scale"]))
        if self.realism == "as_printed" and "part_seed" not in self.cell_overrides:
            o["part_seed"] = int(rng.integers(1, 2**31 - 1))  # a new printed part (0: nominal)
        return o, float(rng.uniform(*r["force_d_n"])), float(rng.uniform(*r["dx_mm"]))

    def _draw_joint(
        self, r: JointCells, rng: np.random.Generator, settings: str
    ) -> tuple[dict[str, Any], float, float]:
        """One whole cell of ``r`` (its values together), then the part and the task as the
        ranges' draw does them."""
        o = {**self.cell_overrides, **r.options(r.draw(rng), settings)}
        if self.realism == "as_printed" and "part_seed" not in self.cell_overrides:
            o["part_seed"] = int(rng.integers(1, 2**31 - 1))  # a new printed part (0: nominal)
        t = r.task_ranges
        return o, float(rng.uniform(*t["force_d_n"])), float(rng.uniform(*t["dx_mm"]))

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        profile = self._fixed_profile
        if self._generator is not None:
            profile = self._generator.sample_training(rng)
        assert profile is not None
        settings = settings_for(self.settings, profile.name)
        force_d, base_gains = paper_settings(settings)
        if self.force_d_override is not None:
            force_d = self.force_d_override
        dx = self.dx_mm
        overrides = self.cell_overrides
        if self.randomize:
            overrides, force_d, dx = self._draw_randomized(rng, settings)
        cfg, ctrl = self._cell_config(overrides, force_d, self.realism, settings, self.plant)
        if self.approach_kp_scale is not None:  # else the episode rules' (the driver's too)
            cfg = replace(
                cfg, episode=replace(cfg.episode, approach_kp_scale=self.approach_kp_scale)
            )
        ctrl["dx_mm"] = dx
        self.tuning = TuningSpace(self.action_mode, base_gains, self.tuning_limits)
        a0 = self.tuning.action_for(replace(base_gains, eps=self.initial_eps))
        self._action = np.asarray(a0, dtype=float)
        key = (profile.sha256, repr(cfg), repr(sorted(ctrl.items())))
        if self.cell is None or key != self._cell_key:
            if self.cell is not None:
                self.cell.close()
            self.cell = PolishingCell(
                profile,
                cfg,
                self.tuning.gains(a0),
                controller=ctrl,
                gui=self.render_mode == "human",
            )
            self._cell_key = key
        self.profile = profile
        self.force_d_n = force_d
        cell_seed = int(rng.integers(0, 2**31 - 1))
        cfg_guard = self.guard_config
        guard = None if cfg_guard is None else ForceGuard(cfg_guard, force_d)
        cell = self.cell
        # the guarded approach (the episode rules' gains, the driver's too), force-checked as
        # tracking is; the initial action's gains take over at the first track cycle
        cell.reset(seed=cell_seed, gains=self.tuning.gains(a0), base=base_gains, guard=guard)
        limit = self.reward_config.force_limit_factor * force_d
        self._approach_stop = ""
        while cell.phase is Phase.APPROACH:
            f = cell.step_cycle().force_meas_n
            if f > limit:
                self._approach_stop = f"approach: force {f:.1f} N above the limit {limit:.1f} N"
                log.info("episode stopped on %s: %s", profile.name, self._approach_stop)
                cell.episode.retract(cell.t_s)
                while not cell.done:  # the lift-off, as the driver's, so the log is whole
                    cell.step_cycle()
        self._feed_mm = dx
        self._no_contact_cycles = 0
        self._reward.reset()
        self._forces = np.zeros(self.decision_interval)
        self._forces[:] = self.cell.last_record.force_meas_n
        self._last_log = None
        self._obs.ball_radius_mm = self.cell.ball_radius_mm
        self._obs.reset()
        obs = self._observation()
        return obs, {
            "profile": profile.name,
            "force_d_n": force_d,
            "dx_mm": dx,
            "cell": dict(overrides),
            "approach_stop": self._approach_stop,
        }

    def step(self, action):
        if self.cell is None:
            raise EnvError("call reset() before step()")
        a = np.asarray(action, dtype=float).reshape(-1)
        if a.shape != self.action_space.shape:
            raise EnvError(f"action must have shape {self.action_space.shape}, got {a.shape}")
        try:  # TuningSpace checks finiteness and the [-1, 1] range
            gains = self.tuning.gains(a)
        except TuningError as exc:
            raise EnvError(f"{exc} (the env rescales the action to the gains)") from exc
        cell = self.cell
        if self._approach_stop:  # the approach stopped: this episode ends as a safety stop
            return self._approach_stopped(a, gains)
        cell.set_gains(gains)
        fd = self.force_d_n
        rules = self.reward_config
        limit = rules.force_limit_factor * fd
        loss_cycles = max(1, round(rules.contact_loss_s / cell.config.dt_s))
        n = 0
        terminated = False
        reason = ""
        forces = self._forces
        for _ in range(self.decision_interval):
            rec = cell.step_cycle()
            f = rec.force_meas_n
            if rec.phase is Phase.TRACK:
                forces[n] = f
                n += 1
            if f > limit:
                terminated, reason = True, f"force {f:.1f} N above the limit {limit:.1f} N"
                break
            self._no_contact_cycles = self._no_contact_cycles + 1 if rec.n_contacts == 0 else 0
            if self._no_contact_cycles >= loss_cycles:
                terminated, reason = True, f"contact lost for {rules.contact_loss_s} s"
                break
            if rec.phase is not Phase.TRACK:
                break
        truncated = False
        if not terminated and cell.phase is not Phase.TRACK:
            while not cell.done:  # lift-off, so the log holds the whole run
                cell.step_cycle()
            truncated = True
        fw = forces[:n] if n else forces[:1]
        f_mean, f_var, _, _, _, msd = interval_stats(fw, fd)
        r_force = self._reward.force(msd, fd) if n else 0.0
        r_smooth = self._reward.smooth(a - self._action)
        r_term = 0.0
        if terminated:
            per_decision_mm = max(cell.dx_mm * self.decision_interval, 1e-9)
            left = max(self.profile.contact_end_mm - cell.x_d_mm, 0.0) / per_decision_mm
            r_term = self._reward.termination(left)
        self._action = a.copy()
        reward = r_force + r_smooth + r_term
        obs = self._observation(fw)
        info = {
            "reward_terms": {"force": r_force, "smooth": r_smooth, "termination": r_term},
            "x_mm": cell.x_d_mm,
            "eps": gains.eps,
            "kp": gains.kp,
            "ki": gains.ki,
            "kd": gains.kd,
            "force_mean_n": f_mean,
            "force_var_n2": f_var,
            "guard_kp_factor": cell.runner.guard_factor,
            "guard_interventions": cell.runner.guard_interventions,
        }
        if terminated:
            info["termination_reason"] = reason
            log.info("episode terminated on %s: %s", self.profile.name, reason)
        if terminated or truncated:
            self._last_log = cell.log_columns()
        return obs, float(reward), terminated, truncated, info

    def _approach_stopped(self, a: np.ndarray, gains: ControllerGains):
        """The step after an approach that stopped on the force limit (reset ran its lift-off):
        terminated, charged as a termination with the whole profile left, whatever the action."""
        cell = self.cell
        assert cell is not None
        per_decision_mm = max(self._feed_mm * self.decision_interval, 1e-9)
        left = max(self.profile.contact_end_mm - cell.x_d_mm, 0.0) / per_decision_mm
        r_term = self._reward.termination(left)
        r_smooth = self._reward.smooth(a - self._action)
        self._action = a.copy()
        reason = self._approach_stop
        self._approach_stop = ""
        obs = self._observation()
        self._last_log = cell.log_columns()
        info = {
            "reward_terms": {"force": 0.0, "smooth": r_smooth, "termination": r_term},
            "x_mm": cell.x_d_mm,
            "eps": gains.eps,
            "kp": gains.kp,
            "ki": gains.ki,
            "kd": gains.kd,
            "force_mean_n": float("nan"),
            "force_var_n2": float("nan"),
            "guard_kp_factor": 1.0,
            "guard_interventions": 0,
            "termination_reason": reason,
        }
        return obs, float(r_smooth + r_term), True, False, info

    def _observation(self, forces: np.ndarray | None = None) -> np.ndarray:
        cell = self.cell
        assert cell is not None
        p_B = cell.measured_tool_position_B_m()
        o = cell.config.p_B_workpiece_m
        dx = cell.dx_mm if cell.phase is Phase.TRACK else self.dx_mm
        return self._obs(
            self._forces if forces is None else forces,
            (p_B[0] - o[0]) * 1e3,
            (p_B[2] - o[2]) * 1e3,
            self.profile,
            self._action,
            self.force_d_n,
            dx,
        )

    # ------------------------------------------------------------------ extras
    @property
    def x_d_mm(self) -> float | None:
        """The controller's desired x now [mm in {P}]; None before the first reset."""
        return None if self.cell is None else self.cell.x_d_mm

    @property
    def feed_mm(self) -> float | None:
        """The feed per control cycle now, Δx [mm] (0 outside tracking); None before the first
        reset."""
        return None if self.cell is None else self.cell.dx_mm

    @property
    def control_dt_s(self) -> float:
        """The control period Δt [s] of the current cell.

        Raises:
            EnvError: before the first reset.
        """
        if self.cell is None:
            raise EnvError("call reset() before reading control_dt_s")
        return self.cell.config.dt_s

    def episode_log(self) -> dict[str, np.ndarray]:
        """Per-cycle log of the last finished episode (or the running one): x, measured and true
        F_n, ε, gains and the controller internals; see :data:`surftrack_env.sim.cell.LOG_FIELDS`."""
        if self._last_log is not None:
            return self._last_log
        if self.cell is None:
            raise EnvError("no episode has run yet")
        return self.cell.log_columns()

    def write_pass_log(self, path: str | os.PathLike[str]) -> Path:
        """Write :meth:`episode_log` as a pass log (:mod:`surftrack_env.pass_log`, source
        ``"sim"``, atomically; the driver's format), its header recording the profile, F_d,
        Δx and the cell (:meth:`~surftrack_env.sim.cell.PolishingCell.pass_log_meta`) and the
        env's settings; returns the path.

        Raises:
            EnvError: no episode has run yet.
        """
        log_ = self.episode_log()
        assert self.cell is not None
        meta = {
            **self.cell.pass_log_meta(),
            "env": {"settings": self.settings, "realism": self.realism, "plant": self.plant},
        }
        summary = {"guard_interventions": self.cell.runner.guard_interventions}
        return write_pass_log(path, sim_pass_columns(log_), "sim", meta, summary)

    def render(self):
        if self.render_mode == "rgb_array" and self.cell is not None:
            return self.cell.render_rgb()
        return None

    def close(self) -> None:
        if self.cell is not None:
            self.cell.close()
            self.cell = None
