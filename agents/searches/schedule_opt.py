"""Per-profile gain schedules optimised by CMA-ES: the headroom of a schedule on one part.

What an engineer with this simulator would do for one part: ε and the K_p, K_i, K_d multipliers
at ``n_knots`` knots equally spaced over the profile's contact range, linear in x_d between them
(a :class:`~surftrack_env.tuners.schedule.GainSchedule` whose table *is* the knots), chosen by CMA-ES to
minimise the **mean over a few episode seeds of the track-phase variance of the measured normal
force** (:func:`agents.evaluation.metrics.episode_metrics`, the paper's statistic; a safety termination
costs F_d²·(2 − coverage), :func:`agents.searches.cma_search.penalised_variance`). The cell is the one
``evaluate.py`` runs (the as-printed cell by default, ``randomize=False``: the printed part is the
profile's part seed, the episode seed draws the sensor noise), and every candidate runs through
:class:`~surftrack_env.tuners.schedule.ScheduleTuner` — the very controller ``evaluate.py --schedule`` and the
driver load — so the optimised number and the evaluated one are the same measurement.

**Across cells** (``cells``, ``optimize_schedule.py --cells N --cell-set SET``): each candidate
runs on every cell of ``cells`` × seed, and its cost is the mean over them — a schedule for the
cells an identification found (``--cell-set posterior:PATH``: each cell one whole sample of the
posterior, :mod:`surftrack_env.posterior_file`) or for a set of the table. The out-of-sample
check then runs on ``test_cells`` (drawn with the next seed from the same set) × the test seeds.
Each cell's options are applied as the evaluation across cells applies them
(:func:`agents.evaluation.cells.cell_jobs`: the stiffness ratio to the part's settings, over
the ``cell`` env kwargs).

The search starts from the best fixed ε (paper gains) among ``start_grid``, measured on the same
seeds, and parametrises each free gain at each knot in [−1, 1] over its declared limit
(:class:`~surftrack_env.tuning.TuningLimits`). Against overfitting to the optimisation seeds the
result reports the schedule (the best candidate, and CMA-ES's mean), and the best fixed ε, on
``test_seeds`` that the search never saw.

Files in the output folder: ``schedule.json`` + ``schedule.csv`` (the best so far: the start —
the constant best fixed ε — until a candidate beats it, rewritten whenever one does), ``checkpoint.pkl`` (per generation), ``progress.jsonl`` (one
line per generation), ``result.json`` (written at the start, per generation and at the end).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Unpack

import numpy as np

from surftrack_env.cells import CellDraw
from surftrack_env.controller import ControllerGains
from surftrack_env.experiments import settings_for
from surftrack_env.profiles import Profile, ProfileError, get_profile
from surftrack_env.tuners.schedule import GainSchedule
from surftrack_env.tuning import TuningLimits

from . import cma_search as cs

log = logging.getLogger(__name__)

__all__ = [
    "GAINS",
    "RESULT_FORMAT",
    "CellInfo",
    "KnotSpace",
    "ScheduleOptConfig",
    "ScheduleOptError",
    "optimize_schedule",
    "probe_cell",
]

RESULT_FORMAT = "surftrack-cma-schedule-result/1"
GAINS: tuple[str, ...] = ("eps", "kp", "ki", "kd")
_LIMIT = {"eps": "eps", "kp": "kp_scale", "ki": "ki_scale", "kd": "kd_scale"}
KNOTS_RANGE = (2, 50)
RESERVED_ENV_KEYS = ("profile", "action_mode", "randomize", "tuning_limits")
OBJECTIVE = (
    "mean over the optimisation seeds of the track-phase variance of the measured F_n [N²] "
    "(agents/evaluation/metrics.py); a safety termination or an episode without counted samples costs "
    "F_d²·(2 − coverage)"
)


class ScheduleOptError(ValueError):
    """Bad input to the schedule optimisation (knots, gains, profile, seeds, env kwargs)."""


def _check_knots(n: Any) -> int:
    """``n`` if it is a valid number of knots (an integer in :data:`KNOTS_RANGE`)."""
    lo, hi = KNOTS_RANGE
    if isinstance(n, bool) or not isinstance(n, int) or not lo <= n <= hi:
        raise ScheduleOptError(
            f"--knots must be an integer in [{lo}, {hi}] (10–20 is the intended range), got {n!r}"
        )
    return n


@dataclass(frozen=True)
class CellInfo:
    """What a schedule records of the cell it is made for (from one reset of the env).

    Attributes:
        base: the base gains the multipliers scale; force_d_n: F_d [N]; dx_mm: Δx [mm per
        cycle]; dt_s: Δt [s]; decision_interval: cycles per decision.
    """

    base: ControllerGains
    force_d_n: float
    dx_mm: float
    dt_s: float
    decision_interval: int


def probe_cell(profile: Profile, env_kwargs: Mapping[str, Any], action_mode: str) -> CellInfo:
    """Reset the env once (seed 0, approach only) and read the cell's settings."""
    import gymnasium as gym

    import surftrack_env  # noqa: F401  (registers SurfTrack-v0)

    env = gym.make("SurfTrack-v0", **{**env_kwargs, "profile": profile, "action_mode": action_mode})
    try:
        _, info = env.reset(seed=0)
        base = env.unwrapped
        return CellInfo(
            base=base.tuning.base,
            force_d_n=float(base.force_d_n),
            dx_mm=float(info["dx_mm"]),
            dt_s=float(base.control_dt_s),
            decision_interval=int(base.decision_interval),
        )
    finally:
        env.close()


@dataclass(frozen=True)
class KnotSpace:
    """Normalised parameters ↔ a piecewise-linear gain schedule on one profile.

    Parameter vector: for each free gain (in :data:`GAINS` order) its value at every knot,
    mapped from [−1, 1] onto its declared limit (ε absolute; K_p, K_i, K_d as multipliers of the
    base gains). Gains that are not free keep ``fixed`` (ε, or a multiplier) everywhere.

    Attributes:
        profile: the profile; knots from its contact start to its contact end.
        n_knots: number of knots (2–50; 10–20 is the intended use).
        free: the free gains; fixed: the value of every other gain (default: multiplier 1).
        limits: the declared limits; cell: the cell's settings (:func:`probe_cell`).
        action_mode: ``"eps"`` when only ε is free and the multipliers are 1, else
            ``"eps_gains"``.
    """

    profile: Profile
    n_knots: int
    free: tuple[str, ...]
    limits: TuningLimits
    cell: CellInfo
    fixed: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = _check_knots(self.n_knots)
        span = self.profile.contact_end_mm - self.profile.contact_start_mm
        step = self.cell.decision_interval * self.cell.dx_mm
        if span / (n - 1) < step:
            raise ScheduleOptError(
                f"{n} knots over the {span:.1f} mm contact of {self.profile.name!r} are "
                f"{span / (n - 1):.3f} mm apart, closer than one decision's travel ({step:.3f} mm); "
                f"use at most {int(span / step) + 1} knots"
            )
        if (
            not self.free
            or any(g not in GAINS for g in self.free)
            or len(set(self.free)) != len(self.free)
        ):
            raise ScheduleOptError(
                f"free gains must be distinct names among {', '.join(GAINS)}, got {self.free!r}"
            )
        fixed = {g: (0.0 if g == "eps" else 1.0) for g in GAINS if g not in self.free}
        for g, v in self.fixed.items():
            if g not in fixed:
                raise ScheduleOptError(f"fixed gain {g!r} is free or unknown; fixed: {list(fixed)}")
            fixed[g] = float(v)
        for g, v in fixed.items():
            lo_v, hi_v = getattr(self.limits, _LIMIT[g])
            if not lo_v <= v <= hi_v:
                raise ScheduleOptError(
                    f"fixed {g} = {v} is outside its limit [{lo_v}, {hi_v}] (TuningLimits)"
                )
        object.__setattr__(self, "free", tuple(g for g in GAINS if g in self.free))
        object.__setattr__(self, "fixed", fixed)

    @property
    def action_mode(self) -> str:
        """The action mode of the schedules (``"eps"`` keeps the base PID gains)."""
        unit = all(self.fixed.get(g) == 1.0 for g in ("kp", "ki", "kd"))
        return "eps" if self.free == ("eps",) and unit else "eps_gains"

    @property
    def dim(self) -> int:
        """Number of parameters."""
        return self.n_knots * len(self.free)

    @property
    def knots_mm(self) -> np.ndarray:
        """Knot positions x_d [mm]: equally spaced over the contact range."""
        p = self.profile
        return np.linspace(p.contact_start_mm, p.contact_end_mm, self.n_knots)

    def _range(self, g: str) -> tuple[float, float]:
        return getattr(self.limits, _LIMIT[g])

    def values(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """Gain → its values at the knots (ε absolute, multipliers), from parameters ``x``."""
        a = np.clip(np.asarray(x, dtype=float).reshape(len(self.free), self.n_knots), -1.0, 1.0)
        out = {}
        for g in GAINS:
            if g in self.free:
                lo, hi = self._range(g)
                out[g] = lo + 0.5 * (a[self.free.index(g)] + 1.0) * (hi - lo)
            else:
                out[g] = np.full(self.n_knots, self.fixed[g])
        return out

    def params(self, values: Mapping[str, float | np.ndarray]) -> np.ndarray:
        """Parameters for gain values (scalars are held at every knot; missing gains: ε 0,
        multipliers 1)."""
        rows = []
        for g in self.free:
            v = np.broadcast_to(np.asarray(values.get(g, 0.0 if g == "eps" else 1.0)), self.n_knots)
            lo, hi = self._range(g)
            rows.append(np.clip(2.0 * (v - lo) / (hi - lo) - 1.0, -1.0, 1.0))
        return np.concatenate(rows)

    def schedule(self, x: np.ndarray, **source: Any) -> GainSchedule:
        """The :class:`GainSchedule` of parameters ``x`` (``source`` is stored as provenance)."""
        v = self.values(x)
        b = self.cell.base
        command = str(source.pop("command", ""))
        digest = hashlib.sha256(
            json.dumps(
                {"x": np.asarray(x, dtype=float).round(12).tolist(), "profile": self.profile.sha256}
            ).encode()
        ).hexdigest()
        mode = self.action_mode
        mult = {g: (v[g] if mode == "eps_gains" else np.ones(self.n_knots)) for g in GAINS}
        return GainSchedule(
            x_mm=self.knots_mm,
            eps=v["eps"],
            kp=b.kp * mult["kp"],
            ki=b.ki * mult["ki"],
            kd=b.kd * mult["kd"],
            action_mode=mode,
            base_gains=b,
            limits=self.limits,
            profile_name=self.profile.name,
            profile_sha256=self.profile.sha256,
            force_d_n=self.cell.force_d_n,
            dx_mm=self.cell.dx_mm,
            dt_s=self.cell.dt_s,
            decision_interval=self.cell.decision_interval,
            contact_mm=(self.profile.contact_start_mm, self.profile.contact_end_mm),
            source_model_sha256=digest,
            export_command=command,
            processing={
                "method": "cma-es knots",
                "knots": self.n_knots,
                "free": list(self.free),
                "fixed": dict(self.fixed),
                "parametrisation": "table = the knots, equally spaced over the contact range; "
                "linear in x_d between them",
            },
            source={"method": "cma-es", "model_sha256_is": "sha256 of the parameters", **source},
        )


@dataclass(frozen=True)
class ScheduleOptConfig:
    """One optimisation.

    Attributes:
        profile: profile spec (``exp1``, ``heldout:3``, a CSV …).
        n_knots: knots (10–20 intended).
        free: the gains to optimise; fixed: values of the others.
        seeds: episode seeds of the objective; test_seeds: seeds for the report, disjoint.
        start_grid: fixed ε values (paper gains) to start from; start_eps: skip the grid and
            start here.
        settings: CMA-ES budget, population, step, seed.
        env_kwargs: ``SurfTrack-v0`` kwargs (``realism``, ``settings``, ``cell`` …; not
            profile, action_mode, randomize, tuning_limits).
        limits: the declared limits.
        cells: the cells each candidate is scored on (their mean; empty: the one cell of
            ``env_kwargs``); test_cells: the cells of the out-of-sample check (empty: ``cells``).
        cell_set: where the cells come from (``plausible``, ``posterior:PATH`` …), for the
            record.
    """

    profile: str
    n_knots: int = 12
    free: tuple[str, ...] = GAINS
    fixed: dict[str, float] = field(default_factory=dict)
    seeds: tuple[int, ...] = (0, 1)
    test_seeds: tuple[int, ...] = (1000, 1001, 1002)
    start_grid: tuple[float, ...] = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6)
    start_eps: float | None = None
    settings: cs.CmaSettings = field(default_factory=lambda: cs.CmaSettings(budget=300))
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    limits: TuningLimits = field(default_factory=TuningLimits)
    cells: tuple[CellDraw, ...] = ()
    test_cells: tuple[CellDraw, ...] = ()
    cell_set: str | None = None

    def check(self) -> Profile:
        """Validate what can be checked without simulating; return the profile."""
        _check_knots(self.n_knots)
        if not self.free or any(g not in GAINS for g in self.free):
            raise ScheduleOptError(
                f"--free must name gains among {', '.join(GAINS)}, got {','.join(self.free)!r}"
            )
        try:
            prof = get_profile(self.profile)
        except ProfileError as exc:
            raise ScheduleOptError(f"--profile {self.profile!r}: {exc}") from None
        if not self.seeds:
            raise ScheduleOptError("need at least one optimisation seed (--seeds ≥ 1)")
        overlap = set(self.seeds) & set(self.test_seeds)
        if overlap:
            raise ScheduleOptError(
                f"test seeds {sorted(overlap)} are also optimisation seeds; the report would not "
                "be out of sample — move --test-seed-offset"
            )
        bad = [k for k in RESERVED_ENV_KEYS if k in self.env_kwargs]
        if bad:
            raise ScheduleOptError(
                f"--env-kwargs may not set {bad}: the profile is --profile, the schedule's cell is "
                "fixed (randomize=False: one printed part, the profile's part seed) and the "
                "limits are the declared ones"
            )
        if self.start_eps is None and not self.start_grid:
            raise ScheduleOptError("give a start: --start-eps or a non-empty --start-grid")
        lo, hi = self.limits.eps
        for e in (*self.start_grid, *(() if self.start_eps is None else (self.start_eps,))):
            if not lo <= e <= hi:
                raise ScheduleOptError(f"start ε {e} is outside the ε limit [{lo}, {hi}]")
        return prof

    def key(self, prof: Profile) -> dict[str, Any]:
        """What a checkpoint must match to be resumed."""
        return {
            "profile_sha256": prof.sha256,
            "n_knots": self.n_knots,
            "free": list(self.free),
            "fixed": dict(self.fixed),
            "seeds": list(self.seeds),
            "env_kwargs": self.env_kwargs,
            "limits": cs.to_dict(self.limits),
            "popsize": self.settings.popsize,
            "sigma0": self.settings.sigma0,
            "cma_seed": self.settings.seed,
            **({"cells": [c.to_dict() for c in self.cells]} if self.cells else {}),
        }


def cell_env_kwargs(
    env_kwargs: Mapping[str, Any], profile: Profile, cells: Sequence[CellDraw]
) -> list[Mapping[str, Any]]:
    """The env kwargs of each of ``cells`` on ``profile`` (the cell's options, its stiffness
    scaled to the part's settings, over the ``cell`` env kwargs); ``[env_kwargs]`` without
    cells."""
    if not cells:
        return [env_kwargs]
    settings = settings_for(str(env_kwargs.get("settings", "auto")), profile.name)
    user = dict(env_kwargs.get("cell") or {})
    return [{**env_kwargs, "cell": {**user, **c.options(settings)}} for c in cells]


def _tasks(
    space: KnotSpace,
    env_kwargs: Mapping[str, Any],
    xs: Sequence[np.ndarray],
    seeds: Sequence[int],
    cells: Sequence[CellDraw] = (),
) -> list[cs.EpisodeTask]:
    """Every candidate on every cell × seed (the candidate's episodes contiguous)."""
    out = []
    kws = cell_env_kwargs(env_kwargs, space.profile, cells)
    for x in xs:
        doc = space.schedule(x).to_dict()
        out.extend(
            cs.EpisodeTask(space.profile, kw, "schedule", doc, s) for kw in kws for s in seeds
        )
    return out


def _costs(scores: Sequence[cs.EpisodeScore], n_cand: int) -> list[float]:
    per = len(scores) // n_cand
    return [
        float(np.mean([s.cost_n2 for s in scores[i * per : (i + 1) * per]])) for i in range(n_cand)
    ]


def optimize_schedule(
    cfg: ScheduleOptConfig, out_dir: Path, **options: Unpack[cs.SearchOptions]
) -> dict[str, Any]:
    """Run the optimisation (module docstring) in `out_dir` and return the result document.

    Args:
        options: how it runs (:class:`~agents.searches.cma_search.SearchOptions`: ``jobs``,
            ``progress``, ``resume``, ``command``).

    Raises:
        ScheduleOptError, CmaError: bad input (before any episode where possible).
        KeyboardInterrupt: after writing ``result.json`` with status "interrupted" (the best
            schedule so far and the checkpoint stay).
    """
    prof = cfg.check()
    env_kwargs = {**cfg.env_kwargs, "randomize": False}
    # the base gains, F_d and Δx do not depend on the action mode
    cell = probe_cell(prof, {**env_kwargs, "tuning_limits": cs.to_dict(cfg.limits)}, "eps_gains")
    space = KnotSpace(prof, cfg.n_knots, tuple(cfg.free), cfg.limits, cell, dict(cfg.fixed))
    test_cells = cfg.test_cells or cfg.cells
    details = {
        "profile": {"name": prof.name, "sha256": prof.sha256, "part_seed": prof.part_seed},
        "config": {
            "knots": cfg.n_knots,
            "knots_mm": space.knots_mm,
            "free": list(space.free),
            "fixed": space.fixed,
            "action_mode": space.action_mode,
            "seeds": list(cfg.seeds),
            "test_seeds": list(cfg.test_seeds),
            "start_grid": list(cfg.start_grid),
            "cma": cs.to_dict(cfg.settings),
            "env_kwargs": env_kwargs,
            "limits": cs.to_dict(cfg.limits),
            "cell": cs.to_dict(cell),
            "dimension": space.dim,
            **(
                {
                    "cell_set": cfg.cell_set,
                    "cells": [c.to_dict() | {"label": c.label} for c in cfg.cells],
                    "test_cells": [c.to_dict() | {"label": c.label} for c in test_cells],
                }
                if cfg.cells
                else {}
            ),
        },
    }

    def search(run: cs.SearchRun) -> None:
        result = run.result

        def objective(xs: list[np.ndarray]) -> list[float]:
            tasks = _tasks(space, env_kwargs, xs, cfg.seeds, cfg.cells)
            return _costs(run.pool.map(tasks), len(xs))

        save_schedule = cs.best_saver(
            space.schedule,
            run.best_path,
            "cost_n2",
            run.command,
            OBJECTIVE,
            seeds=list(cfg.seeds),
            env_kwargs=env_kwargs,
            **(
                {"cell_set": cfg.cell_set, "cells": [c.label for c in cfg.cells]}
                if cfg.cells
                else {}
            ),
        )

        if result.get("start") is None:
            result["start"] = _start(cfg, space, objective)
        cs.write_json(run.result_path, result)
        x0 = space.params({"eps": result["start"]["eps"]})
        if not run.resuming:  # the best so far, until a candidate beats it
            save_schedule(x0, result["start"]["cost_n2"], 0)
        log.info(
            "start: fixed ε %.3g, cost %.5g N² (%d parameters, %d knots)",
            result["start"]["eps"],
            result["start"]["cost_n2"],
            space.dim,
            cfg.n_knots,
        )
        state = cs.run_cma(
            objective,
            x0,
            cfg.settings,
            run.checkpoint_path,
            cfg.key(prof),
            resume=run.resume,
            progress=run.progress,
            on_generation=cs.generation_recorder(
                save_schedule, result, run.progress_path, run.result_path
            ),
            f0=result["start"]["cost_n2"],
        )
        result["cma"] = cs.cma_record(state, len(cfg.seeds), "best_cost_n2", sigma=True)
        result["test"] = _test(
            cfg, space, env_kwargs, state, result["start"]["eps"], run.pool, test_cells
        )

    return cs.run_search(
        out_dir, RESULT_FORMAT, OBJECTIVE, details, "schedule.json", search, **options
    )


def _start(cfg: ScheduleOptConfig, space: KnotSpace, objective: Any) -> dict[str, Any]:
    """The best fixed ε (paper gains) of the grid on the optimisation seeds, as constant
    schedules (the same controller path as the candidates)."""
    return cs.best_start(
        cfg.start_eps,
        cfg.start_grid,
        lambda grid: objective([space.params({"eps": e}) for e in grid]),
        "cost_n2",
        "fixed ε with the paper's gains, evaluated on the optimisation seeds",
    )


def _test(
    cfg: ScheduleOptConfig,
    space: KnotSpace,
    env_kwargs: Mapping[str, Any],
    state: cs.CmaState,
    start_eps: float,
    pool: cs.EpisodePool,
    cells: Sequence[CellDraw] = (),
) -> dict[str, Any]:
    """The schedule (best candidate, CMA mean) and the best fixed ε on the test seeds (× the
    test ``cells``, when there are cells)."""
    if not cfg.test_seeds or state.best_x is None:
        return {}
    cands = {
        "best_fixed_eps": space.params({"eps": start_eps}),
        "schedule": state.best_x,
        "cma_mean": state.mean_x,
    }
    scores = pool.map(_tasks(space, env_kwargs, list(cands.values()), cfg.test_seeds, cells))
    n = len(cfg.test_seeds) * max(1, len(cells))
    out: dict[str, Any] = {"seeds": list(cfg.test_seeds)}
    if cells:
        out["cells"] = [c.label for c in cells]
    for i, name in enumerate(cands):
        out[name] = cs.scores_summary(scores[i * n : (i + 1) * n])
    ref = out["best_fixed_eps"]["mean_cost_n2"]
    for name in ("schedule", "cma_mean"):
        v = out[name]["mean_cost_n2"]
        out[name]["ratio_to_best_fixed_eps"] = v / ref if ref and math.isfinite(ref) else None
    log.info(
        "test seeds %s: schedule %.5g N² (× %.3f of the best fixed ε %.5g N²)",
        list(cfg.test_seeds),
        out["schedule"]["mean_cost_n2"],
        out["schedule"]["ratio_to_best_fixed_eps"] or math.nan,
        ref,
    )
    return out
