"""The curvature rule optimised once over training profiles by CMA-ES (:mod:`surftrack_env.tuners.rule`).

The training profiles are the generator's training draws
(:meth:`~surftrack_env.profiles.ProfileGenerator.sample_training`, which never returns a
held-out or validation profile nor a held-out family): ``n_profiles`` consecutive draws of a
stream seeded with ``profile_seed``; the ``n_test_profiles`` draws after them are the
out-of-sample check (fresh parts of the training distribution — the held-out and validation sets
stay untouched, for ``evaluate.py``). Each profile is its own printed part (part seed from its
checksum) in the cell ``evaluate.py`` runs (``randomize=False`` unless ``env_kwargs`` says
otherwise).

Objective: the mean over profiles × episode seeds of ln(cost / F_d²), cost the episode's
track-phase variance of the measured F_n (:func:`agents.searches.cma_search.penalised_variance`) — the
logarithm of the geometric mean, the statistic the issue reports (ratio to the best fixed ε,
geo-mean over profiles), so a smooth part with 0.02 N² counts as much as a layered one with
0.5 N².

Parameters, each in [−1, 1]: for every free output (ε, K_p×, K_i×, K_d×) its bias over the
output's declared limit and one coefficient per feature over ±(limit width) (features are of
order 1, so a coefficient of the full width moves the output across its whole range). Outputs
that are not free keep ``fixed`` (ε: the start; multipliers: 1). The search starts from the best
single fixed ε of ``start_grid`` on the same episodes (all coefficients 0).

Files in the output folder: ``rule.json`` (the best rule so far: the constant best fixed ε
until a candidate beats it), ``checkpoint.pkl``,
``progress.jsonl``, ``result.json``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Unpack

import numpy as np

from surftrack_env.profiles import TRAINING_FAMILIES, GeneratorConfig, Profile, ProfileGenerator
from surftrack_env.tuners.rule import FEATURES, OUTPUTS, GainRule, OutputLaw, RuleError
from surftrack_env.tuning import TuningLimits

from . import cma_search as cs

log = logging.getLogger(__name__)

__all__ = [
    "DEFAULT_FEATURES",
    "DEFAULT_FREE",
    "RESULT_FORMAT",
    "RuleOptConfig",
    "RuleSpace",
    "optimize_rule",
    "training_profiles",
]

RESULT_FORMAT = "surftrack-cma-rule-result/1"
DEFAULT_FEATURES = ("abs_kappa", "abs_kappa_ahead")
DEFAULT_FREE = ("eps", "kp_scale")
RESERVED_ENV_KEYS = ("profile", "action_mode", "tuning_limits")
OBJECTIVE = (
    "mean over training profiles × seeds of ln(cost / F_d²), cost = the track-phase variance of "
    "the measured F_n [N²] (agents/evaluation/metrics.py), or F_d²·(2 − coverage) for a safety termination"
)


def training_profiles(
    n: int,
    families: Sequence[str],
    profile_seed: int,
    skip: int = 0,
    generator: GeneratorConfig | None = None,
) -> list[Profile]:
    """Draws ``skip`` … ``skip + n − 1`` of the generator's training stream seeded with
    ``profile_seed`` (never a held-out or validation profile, never a held-out family).

    Raises:
        ProfileError: an unknown or held-out family.
    """
    gen = ProfileGenerator(generator, training_families=tuple(families))
    rng = np.random.default_rng(int(profile_seed))
    draws = [gen.sample_training(rng) for _ in range(skip + n)]
    return draws[skip:]


@dataclass(frozen=True)
class RuleSpace:
    """Normalised parameters ↔ a :class:`GainRule` (module docstring).

    Attributes:
        features: the rule's features; free: the outputs optimised (among :data:`OUTPUTS`);
        fixed: the value of every other output; limits: the declared limits;
        decision_interval: stored in the rule (None: the env's).
    """

    features: tuple[str, ...]
    free: tuple[str, ...]
    limits: TuningLimits
    fixed: dict[str, float] = field(default_factory=dict)
    decision_interval: int | None = None

    def __post_init__(self) -> None:
        for f in self.features:
            if f not in FEATURES:
                raise RuleError(
                    "--features", f"unknown feature {f!r}; valid: {', '.join(FEATURES)}"
                )
        if not self.free or any(o not in OUTPUTS for o in self.free):
            raise RuleError(
                "--free", f"free outputs must be among {', '.join(OUTPUTS)}, got {self.free!r}"
            )
        fixed = {o: (0.0 if o == "eps" else 1.0) for o in OUTPUTS if o not in self.free}
        fixed.update({k: float(v) for k, v in self.fixed.items() if k in fixed})
        object.__setattr__(self, "free", tuple(o for o in OUTPUTS if o in self.free))
        object.__setattr__(self, "features", tuple(self.features))
        object.__setattr__(self, "fixed", fixed)

    @property
    def dim(self) -> int:
        """Number of parameters: (1 + features) per free output."""
        return len(self.free) * (1 + len(self.features))

    def _width(self, o: str) -> tuple[float, float]:
        lo, hi = getattr(self.limits, o)
        return lo, hi - lo

    def rule(self, x: np.ndarray, **source: Any) -> GainRule:
        """The rule of parameters ``x``."""
        a = np.clip(
            np.asarray(x, dtype=float).reshape(len(self.free), 1 + len(self.features)), -1, 1
        )
        laws = {}
        for o in OUTPUTS:
            if o in self.free:
                lo, w = self._width(o)
                row = a[self.free.index(o)]
                bias = lo + 0.5 * (row[0] + 1.0) * w
                laws[o] = OutputLaw(float(bias), tuple(float(c * w) for c in row[1:]))
            else:
                laws[o] = OutputLaw(self.fixed[o], (0.0,) * len(self.features))
        return GainRule(
            features=self.features,
            outputs=laws,
            action_mode="eps_gains",
            limits=self.limits,
            decision_interval=self.decision_interval,
            source=dict(source),
        )

    def params(self, bias: Mapping[str, float]) -> np.ndarray:
        """Parameters of a constant rule (biases given or as fixed/1; coefficients 0)."""
        rows = []
        for o in self.free:
            lo, w = self._width(o)
            b = float(bias.get(o, self.fixed.get(o, 0.0 if o == "eps" else 1.0)))
            rows.append([np.clip(2.0 * (b - lo) / w - 1.0, -1.0, 1.0)] + [0.0] * len(self.features))
        return np.asarray(rows, dtype=float).reshape(-1)


@dataclass(frozen=True)
class RuleOptConfig:
    """One optimisation of the rule.

    Attributes:
        n_profiles: training profiles; n_test_profiles: the next draws, for the report.
        families: generator families (training ones only); profile_seed: the draw stream.
        seeds: episode seeds per profile; test_seeds: those of the test profiles.
        features, free, fixed: the rule's form (:class:`RuleSpace`).
        start_grid / start_eps: the best single fixed ε to start from.
        settings: CMA-ES; env_kwargs: ``SurfTrack-v0`` kwargs; limits: declared limits.
        generator: the generator's bounds (default :class:`GeneratorConfig`; shorter parts make
            cheaper episodes).
    """

    n_profiles: int = 8
    n_test_profiles: int = 4
    families: tuple[str, ...] = TRAINING_FAMILIES
    profile_seed: int = 0
    seeds: tuple[int, ...] = (0,)
    test_seeds: tuple[int, ...] = (1000,)
    features: tuple[str, ...] = DEFAULT_FEATURES
    free: tuple[str, ...] = DEFAULT_FREE
    fixed: dict[str, float] = field(default_factory=dict)
    start_grid: tuple[float, ...] = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6)
    start_eps: float | None = None
    settings: cs.CmaSettings = field(default_factory=lambda: cs.CmaSettings(budget=200))
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    limits: TuningLimits = field(default_factory=TuningLimits)
    generator: GeneratorConfig = field(default_factory=GeneratorConfig)

    def check(self) -> None:
        """Validate what can be checked without simulating (RuleError / ProfileError)."""
        if self.n_profiles < 1 or self.n_test_profiles < 0 or not self.seeds:
            raise RuleError("--profiles", "need ≥ 1 training profile and seed, ≥ 0 test profiles")
        bad = [k for k in RESERVED_ENV_KEYS if k in self.env_kwargs]
        if bad:
            raise RuleError(
                "--env-kwargs",
                f"may not set {bad}: the profiles are the generator's training draws, the mode "
                "and limits the rule's",
            )
        if self.start_eps is None and not self.start_grid:
            raise RuleError("--start-grid", "give a start: --start-eps or a non-empty grid")
        ProfileGenerator(training_families=tuple(self.families))  # refuses held-out families

    def key(self) -> dict[str, Any]:
        """What a checkpoint must match to be resumed."""
        return {
            "n_profiles": self.n_profiles,
            "families": list(self.families),
            "profile_seed": self.profile_seed,
            "seeds": list(self.seeds),
            "features": list(self.features),
            "free": list(self.free),
            "fixed": dict(self.fixed),
            "env_kwargs": self.env_kwargs,
            "limits": cs.to_dict(self.limits),
            "generator": self.generator.to_dict(),
            "popsize": self.settings.popsize,
            "sigma0": self.settings.sigma0,
            "cma_seed": self.settings.seed,
        }


def _log_cost(s: cs.EpisodeScore) -> float:
    return math.log(s.cost_n2 / s.force_d_n**2)


def _evaluate(
    pool: cs.EpisodePool,
    docs: Sequence[Mapping[str, Any]],
    profiles: Sequence[Profile],
    seeds: Sequence[int],
    env_kwargs: Mapping[str, Any],
) -> list[list[cs.EpisodeScore]]:
    """Scores of each rule document on every profile × seed (profile-major per rule)."""
    tasks = [
        cs.EpisodeTask(p, env_kwargs, "rule", doc, s)
        for doc in docs
        for p in profiles
        for s in seeds
    ]
    scores = pool.map(tasks)
    per = len(profiles) * len(seeds)
    return [scores[i * per : (i + 1) * per] for i in range(len(docs))]


def _space(cfg: RuleOptConfig, eps: float) -> RuleSpace:
    """The rule's parameter space with ε (where not free) held at ``eps``; the rule records the
    decision interval it is optimised with."""
    import inspect

    from surftrack_env.env import SurfTrackEnv

    default = inspect.signature(SurfTrackEnv.__init__).parameters["decision_interval"].default
    di = int(cfg.env_kwargs.get("decision_interval", default))
    return RuleSpace(cfg.features, cfg.free, cfg.limits, {"eps": eps, **cfg.fixed}, di)


def _constant(cfg: RuleOptConfig, eps: float) -> dict[str, Any]:
    """A rule that holds ε = ``eps`` and the other outputs at their fixed values (the paper's
    gains unless ``fixed`` says otherwise): the fixed-ε baseline in the rule's own form."""
    space = _space(cfg, eps)
    return space.rule(space.params({"eps": eps})).to_dict()


def _summary(scores: Sequence[cs.EpisodeScore], profiles: Sequence[Profile], n_seeds: int) -> dict:
    logs = [_log_cost(s) for s in scores]
    per_profile = {
        p.name: [s.var_n2 for s in scores[i * n_seeds : (i + 1) * n_seeds]]
        for i, p in enumerate(profiles)
    }
    return {
        "mean_log_cost": float(np.mean(logs)),
        "geo_mean_var_over_fd2": float(math.exp(np.mean(logs))),
        "terminated": sum(s.terminated for s in scores),
        "var_n2": per_profile,
    }


def optimize_rule(
    cfg: RuleOptConfig, out_dir: Path, **options: Unpack[cs.SearchOptions]
) -> dict[str, Any]:
    """Run the optimisation (module docstring) in `out_dir` and return the result document.

    Args:
        options: how it runs (:class:`~agents.searches.cma_search.SearchOptions`: ``jobs``,
            ``progress``, ``resume``, ``command``).

    Raises:
        RuleError, ProfileError, CmaError: bad input. KeyboardInterrupt: after writing
        ``result.json`` with status "interrupted" (``rule.json`` and the checkpoint stay).
    """
    cfg.check()
    env_kwargs = {"randomize": False, **cfg.env_kwargs}
    train = training_profiles(cfg.n_profiles, cfg.families, cfg.profile_seed, 0, cfg.generator)
    test = training_profiles(
        cfg.n_test_profiles, cfg.families, cfg.profile_seed, cfg.n_profiles, cfg.generator
    )
    dim = _space(cfg, 0.0).dim  # refuses unknown features and outputs before any episode
    prof_doc = [
        {"name": p.name, "sha256": p.sha256, "layer_height_mm": p.layer_height_mm} for p in train
    ]
    details = {
        "training_profiles": prof_doc,
        "test_profiles": [{"name": p.name, "sha256": p.sha256} for p in test],
        "config": {
            **cfg.key(),
            "n_test_profiles": cfg.n_test_profiles,
            "test_seeds": list(cfg.test_seeds),
            "start_grid": list(cfg.start_grid),
            "budget": cfg.settings.budget,
            "dimension": dim,
        },
    }

    def search(run: cs.SearchRun) -> None:
        state = _search(cfg, run, train, test, env_kwargs, prof_doc)
        run.result["cma"] = cs.cma_record(state, len(train) * len(cfg.seeds), "best_mean_log_cost")

    return cs.run_search(out_dir, RESULT_FORMAT, OBJECTIVE, details, "rule.json", search, **options)


def _search(
    cfg: RuleOptConfig,
    run: cs.SearchRun,
    train: Sequence[Profile],
    test: Sequence[Profile],
    env_kwargs: Mapping[str, Any],
    prof_doc: list[dict[str, Any]],
) -> cs.CmaState:
    """The start grid, the search and the out-of-sample check; fills ``run.result``."""
    pool, result = run.pool, run.result

    def mean_log_costs(docs: list[dict[str, Any]]) -> list[float]:
        per = _evaluate(pool, docs, train, cfg.seeds, env_kwargs)
        return [float(np.mean([_log_cost(s) for s in sc])) for sc in per]

    if result.get("start") is None:
        result["start"] = cs.best_start(
            cfg.start_eps,
            cfg.start_grid,
            lambda grid: mean_log_costs([_constant(cfg, e) for e in grid]),
            "mean_log_cost",
            "one fixed ε (paper gains) for every training profile, as a constant rule",
        )
    cs.write_json(run.result_path, result)
    eps0 = float(result["start"]["eps"])
    space = _space(cfg, eps0)
    log.info(
        "start: fixed ε %.3g, mean ln(var/F_d²) %.4f (%d parameters)",
        eps0,
        result["start"]["mean_log_cost"],
        space.dim,
    )

    def objective(xs: list[np.ndarray]) -> list[float]:
        return mean_log_costs([space.rule(x).to_dict() for x in xs])

    save_rule = cs.best_saver(
        space.rule,
        run.best_path,
        "mean_log_cost",
        run.command,
        OBJECTIVE,
        training_profiles=prof_doc,
        seeds=list(cfg.seeds),
        env_kwargs=env_kwargs,
    )

    x0 = space.params({"eps": eps0})
    if not run.resuming:  # best so far until beaten
        save_rule(x0, result["start"]["mean_log_cost"], 0)
    state = cs.run_cma(
        objective,
        space.params({"eps": eps0}),
        cfg.settings,
        run.checkpoint_path,
        cfg.key(),
        resume=run.resume,
        progress=run.progress,
        on_generation=cs.generation_recorder(save_rule, result, run.progress_path, run.result_path),
        f0=result["start"]["mean_log_cost"],
    )
    if test and state.best_x is not None:
        docs = [_constant(cfg, eps0), space.rule(state.best_x).to_dict()]
        sc = _evaluate(pool, docs, test, cfg.test_seeds, env_kwargs)
        n = len(cfg.test_seeds)
        rows = {"best_fixed_eps": _summary(sc[0], test, n), "rule": _summary(sc[1], test, n)}
        rows["rule"]["geo_mean_ratio_to_best_fixed_eps"] = math.exp(
            rows["rule"]["mean_log_cost"] - rows["best_fixed_eps"]["mean_log_cost"]
        )
        result["test"] = {"seeds": list(cfg.test_seeds), **rows}
        log.info(
            "test profiles: rule × %.3f of the best fixed ε (geo-mean)",
            rows["rule"]["geo_mean_ratio_to_best_fixed_eps"],
        )
    return state
