"""Evaluate controllers × profiles × seeds in parallel and collect rows on the paper's terms.

:func:`run_evaluation` is one pipeline of five stages, each a function of this module:

1. **resolve** (:func:`resolve_controllers`): the user's controllers become a :class:`Plan` —
   the fixed baselines (ε = 0 added as the reference), the learned controllers and the fixed
   candidate points of the best-fixed selection (ε grid × gain grid plus the unit-gain
   baselines);
2. **jobs** (:func:`make_jobs`): one :class:`Job` per controller × profile × seed, profile-major
   (workers keep their env); jobs that name the same setting share one episode;
3. **run** (:class:`Runner`): one task per episode on :mod:`agents.pools`' executor (this
   process, a ``spawn`` process pool, or a Ray cluster), one env per worker process (rebuilt
   only when the profile or env kwargs change); every episode is seeded by its own key, so the
   rows do not depend on where it ran; each finished row is appended to
   ``results.partial.jsonl`` at once;
4. **select** the best fixed setting: on the validation profiles before the target episodes
   (:func:`select_on_validation`, ``best-eps[validation]`` and, with a gain grid,
   ``best-eps+gains[validation]``), and per target profile on the very episodes it is scored on
   (:func:`select_oracle`, ``best-eps[oracle]`` / ``best-eps+gains[oracle]``, hence "oracle");
   the lowest (seed-)mean variance wins, a safety termination never does;
5. **rows** (:func:`finish_rows`): every :class:`~agents.evaluation.rows.ResultRow` gets its paired (same
   seed) variance change against ε = 0 and the best fixed ε.

The controllers themselves are :mod:`agents.evaluation.controllers` (specs, loading) and
:mod:`agents.evaluation.baselines` (fixed gains, grids, :func:`~agents.evaluation.baselines.best_point`); the final
files are :mod:`agents.evaluation.report`'s.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import re
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from surftrack_env.common.files import atomic_path
from surftrack_env.common.jsonio import to_jsonable
from surftrack_env.profiles import (
    HELDOUT_SEEDS,
    HELDOUT_WAVE_SEEDS,
    VALIDATION_SEEDS,
    Profile,
    ProfileError,
    builtin_names,
    get_profile,
    load_profile_set,
)

from ..pools import Executor, ExecutorSpec, open_executor
from .baselines import GainPoint, best_point
from .controllers import ControllerSpec, build_tuner
from .metrics import episode_metrics, pct_change
from .rollout import make_env_kwargs, run_episode
from .rows import ROW_KEYS, TRACK_PHASE, ResultRow

log = logging.getLogger(__name__)

__all__ = [
    "ROW_KEYS",
    "EvalConfig",
    "EvalResult",
    "Job",
    "JobResult",
    "Plan",
    "Runner",
    "finish_rows",
    "make_jobs",
    "numbered",
    "profile_choices",
    "resolve_controllers",
    "resolve_profiles",
    "run_evaluation",
    "run_job",
    "select_on_validation",
    "select_oracle",
    "validate_env_kwargs",
]

#: env kwargs the evaluator sets itself
RESERVED_ENV_KEYS = frozenset({"profile", "action_mode"})

LABEL_EPS0 = "eps=0"
TRACE_MAX_POINTS = 6000
TRACE_FIELDS = ("x_d_mm", "m_x_mm", "force_meas_n", "eps", "kp", "ki", "kd")


# ----------------------------------------------------------------------------------------------
# profiles and env kwargs
# ----------------------------------------------------------------------------------------------


def profile_choices() -> str:
    """Human-readable list of valid profile specs."""
    return (
        f"{', '.join(builtin_names())}, heldout (all {len(HELDOUT_SEEDS)}), "
        f"heldout:0..{len(HELDOUT_SEEDS) - 1}, validation (all {len(VALIDATION_SEEDS)}), "
        f"validation:0..{len(VALIDATION_SEEDS) - 1}, heldout_wave (all "
        f"{len(HELDOUT_WAVE_SEEDS)}: the held-out wave family), "
        f"heldout_wave:0..{len(HELDOUT_WAVE_SEEDS) - 1}, or a path to a profile .csv"
    )


def resolve_profiles(specs: Iterable[str]) -> list[Profile]:
    """Profiles for comma-separated specs (``exp1``, ``heldout``, ``validation:3``, a CSV …).

    Duplicates (same content and name) are dropped; two different profiles with one name get
    ``#2``… suffixes.

    Raises:
        ProfileError: an unknown spec or unreadable file, listing the valid specs.
    """
    out: list[Profile] = []
    seen: set[tuple[str, str]] = set()
    for group in specs:
        for tok in (t.strip() for t in str(group).split(",")):
            if not tok:
                continue
            if tok in ("heldout", "validation", "heldout_wave"):
                profs = load_profile_set(tok)  # type: ignore[arg-type]
            else:
                try:
                    profs = [get_profile(tok)]
                except ProfileError as exc:
                    if "unknown profile" in str(exc):
                        raise ProfileError(
                            f"unknown profile {tok!r}; valid: {profile_choices()}"
                        ) from None
                    raise
            for p in profs:
                key = (p.name, p.sha256)
                if key in seen:
                    continue
                seen.add(key)
                out.append(p)
    if not out:
        raise ProfileError(f"no profiles given; valid: {profile_choices()}")
    final = []
    for p, name in zip(out, numbered([p.name for p in out], "#"), strict=True):
        final.append(p if name == p.name else dataclasses.replace(p, name=name))
    return final


def numbered(names: Sequence[str], sep: str) -> list[str]:
    """`names` with the second, third … occurrence of a name suffixed ``<sep>2``, ``<sep>3`` …
    (report labels must be unique)."""
    seen: dict[str, int] = {}
    out = []
    for name in names:
        n = seen.get(name, 0) + 1
        seen[name] = n
        out.append(name if n == 1 else f"{name}{sep}{n}")
    return out


def validate_env_kwargs(
    env_kwargs: Mapping[str, Any], specs: Sequence[ControllerSpec], profile: Profile
) -> None:
    """Construct (not reset) the env for every distinct action mode/kwargs, so that bad values
    fail now with the env's message.

    Raises:
        ValueError: a reserved key, or any EnvError from the env's constructor.
    """
    bad = RESERVED_ENV_KEYS & set(env_kwargs)
    if bad:
        raise ValueError(
            f"--env-kwargs may not set {sorted(bad)}: the profile comes from --profiles and the "
            "action mode from the controller"
        )
    from surftrack_env.env import SurfTrackEnv

    tried: set[str] = set()
    for spec in specs:
        kw = _merged_kwargs(env_kwargs, spec, profile)
        key = repr(sorted((k, repr(v)) for k, v in kw.items() if k != "profile"))
        if key in tried:
            continue
        tried.add(key)
        try:
            SurfTrackEnv(**kw).close()
        except TypeError as exc:
            import inspect

            params = [p for p in inspect.signature(SurfTrackEnv.__init__).parameters if p != "self"]
            raise ValueError(
                f"invalid env kwargs for {spec.label}: {exc}; valid: "
                f"{', '.join(p for p in params if p not in RESERVED_ENV_KEYS)}"
            ) from None


class _SpecTuner:
    """Stand-in exposing a spec's requirements to :func:`make_env_kwargs` (no files loaded)."""

    def __init__(self, spec: ControllerSpec) -> None:
        self.name = spec.label
        self.action_mode = spec.action_mode
        self.env_kwargs = spec.env_kwargs


def _merged_kwargs(
    env_kwargs: Mapping[str, Any], spec: ControllerSpec, profile: Profile
) -> dict[str, Any]:
    return make_env_kwargs(env_kwargs, _SpecTuner(spec), profile)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------------------------
# configuration and result
# ----------------------------------------------------------------------------------------------


@dataclass
class EvalConfig:
    """What to evaluate.

    Attributes:
        profiles: target profiles.
        controllers: fixed baselines and (preflighted) learned controllers, in report order.
        grid: fixed candidate points for the best-fixed selection (ε grid × gain grid); the
            baselines with unit gains are always candidates too.
        select: ``{"oracle"}``, ``{"validation"}`` or both.
        val_profiles: profiles for validation selection.
        seeds: episode seeds of the target profiles.
        val_seeds: seeds of the validation selection.
        env_kwargs: the user's env kwargs (before each tuner's requirements).
        jobs: worker processes (1 = in this process); with ``ray`` and no cluster to join,
            the CPUs of the local Ray cluster.
        ray: run on Ray (:class:`agents.pools.ExecutorSpec`): None no, ``""`` ``RAY_ADDRESS``
            or a new local cluster, ``"auto"`` or an address joins that cluster.
        out_dir: where partial results (and logs) go.
        save_logs: write each episode's full log as ``logs/<profile>/<controller>_s<seed>.npz``.
    """

    profiles: list[Profile]
    controllers: list[ControllerSpec]
    grid: list[GainPoint] = field(default_factory=list)
    select: frozenset[str] = frozenset({"oracle"})
    val_profiles: list[Profile] = field(default_factory=list)
    seeds: list[int] = field(default_factory=lambda: [0])
    val_seeds: list[int] = field(default_factory=lambda: [0])
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    jobs: int = 1
    ray: str | None = None
    out_dir: Path = Path("runs/eval")
    save_logs: bool = False


@dataclass
class EvalResult:
    """Rows (one per controller × profile × seed; grid rows with role "grid"), traces of the first
    seed per (profile, controller) for the plots, and what was selected."""

    rows: list[ResultRow]
    traces: dict[tuple[str, str], dict[str, np.ndarray]]
    controllers: list[ControllerSpec]
    selections: dict[str, Any]
    val_rows: list[ResultRow]
    wall_s: float
    n_episodes: int
    #: where the episodes ran (:attr:`agents.pools.Executor.provenance`)
    executor: dict[str, Any] = field(default_factory=dict)


# ----------------------------------------------------------------------------------------------
# 1. resolve controllers
# ----------------------------------------------------------------------------------------------


@dataclass
class Plan:
    """The controllers of an evaluation, resolved (stage 1).

    Attributes:
        baselines: fixed controllers, ε = 0 (the reference of every variance change) included.
        learned: learned controllers (preflighted).
        grid: the user's fixed candidate points (sorted, unique).
        oracle: whether the per-profile (oracle) selection runs.
    """

    baselines: list[ControllerSpec]
    learned: list[ControllerSpec]
    grid: list[GainPoint]
    oracle: bool

    @property
    def base_points(self) -> list[GainPoint]:
        """The baselines' settings."""
        return [c.point for c in self.baselines if c.point is not None]

    @property
    def points(self) -> list[GainPoint]:
        """Every fixed setting that runs on the target profiles (grid and baselines)."""
        return sorted(set(self.grid) | set(self.base_points))

    @property
    def validation_candidates(self) -> list[GainPoint]:
        """What the validation selection chooses among: the grid, else the baselines."""
        return sorted(set(self.grid) or set(self.base_points))

    @property
    def with_gains(self) -> bool:
        """Whether a gain grid was given (then "+gains" selections are made too)."""
        return any(not p.unit_gains for p in self.grid)

    def grid_specs(self) -> list[ControllerSpec]:
        """Specs (role "grid") of the grid points that are not baselines, for the oracle."""
        if not self.oracle:
            return []
        base = set(self.base_points)
        return [_grid_spec(p) for p in self.grid if p not in base]


def _grid_spec(point: GainPoint) -> ControllerSpec:
    return ControllerSpec.fixed(point, role="grid", label=f"grid:{point.label}")


def resolve_controllers(cfg: EvalConfig) -> Plan:
    """Stage 1: split `cfg`'s controllers into fixed baselines and learned ones, add ε = 0 as the
    reference when it is missing, and collect the candidate points of the selections."""
    baselines = [c for c in cfg.controllers if c.kind == "fixed"]
    learned = [c for c in cfg.controllers if c.kind != "fixed"]
    if not any(c.point == GainPoint(0.0) for c in baselines):
        baselines.insert(0, ControllerSpec.fixed(GainPoint(0.0), role="reference"))
        log.info("adding ε = 0 as the reference of the variance reduction")
    return Plan(
        baselines=baselines,
        learned=learned,
        grid=sorted(set(cfg.grid)),
        oracle="oracle" in cfg.select,
    )


# ----------------------------------------------------------------------------------------------
# 2. jobs
# ----------------------------------------------------------------------------------------------


@dataclass
class Job:
    """One episode: `spec` on `profile` with `seed` (on the cell labelled `cell`, whose options
    are in `env_kwargs`, in an evaluation across cells)."""

    profile: Profile
    spec: ControllerSpec
    seed: int
    env_kwargs: dict[str, Any]
    trace: bool = False
    save_log: str | None = None
    cell: str | None = None

    @property
    def key(self) -> tuple:
        """What defines the episode (jobs with one key share it)."""
        return (self.profile.name, self.profile.sha256, self.spec.key, self.seed, self.cell)


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=+-]+", "_", name).strip("_") or "x"


def make_jobs(
    cfg: EvalConfig,
    profiles: Sequence[Profile],
    specs: Sequence[ControllerSpec],
    seeds: Sequence[int],
    trace: bool,
) -> list[Job]:
    """Stage 2: every spec on every profile and seed, profile-major (workers keep their env); a
    spec made for one profile (a gain schedule) only on that one. `trace`: keep the first seed's
    track-phase trace for the plots."""
    out = []
    for p in profiles:
        for spec in specs:
            if spec.profile_sha256 is not None and spec.profile_sha256 != p.sha256:
                continue  # a schedule made for another profile
            for s in seeds:
                save = None
                if cfg.save_logs:
                    save = str(
                        cfg.out_dir / "logs" / _safe(p.name) / f"{_safe(spec.label)}_s{s}.npz"
                    )
                out.append(
                    Job(
                        profile=p,
                        spec=spec,
                        seed=int(s),
                        env_kwargs=dict(cfg.env_kwargs),
                        trace=trace and s == seeds[0],
                        save_log=save,
                    )
                )
    return out


# ----------------------------------------------------------------------------------------------
# 3. run (in worker processes)
# ----------------------------------------------------------------------------------------------


@dataclass
class JobResult:
    """An episode's row (controller fields not yet filled) and, when asked, its trace."""

    row: ResultRow
    trace: dict[str, np.ndarray] | None = None


_ENV: Any = None
_ENV_KEY: str | None = None
_TUNERS: dict[tuple, Any] = {}


def _get_env(kwargs: dict[str, Any]) -> Any:
    global _ENV, _ENV_KEY
    prof = kwargs["profile"]
    key = repr(
        (prof.name, prof.sha256, sorted((k, repr(v)) for k, v in kwargs.items() if k != "profile"))
    )
    if _ENV is None or key != _ENV_KEY:
        if _ENV is not None:
            _ENV.close()
        import gymnasium as gym

        import surftrack_env  # noqa: F401  (registers SurfTrack-v0)

        _ENV = gym.make("SurfTrack-v0", **kwargs)
        _ENV_KEY = key
    return _ENV


def _decimate(a: np.ndarray, n_max: int) -> np.ndarray:
    step = max(1, math.ceil(a.size / n_max))
    return a[::step].astype(np.float32)


def run_job(job: Job) -> JobResult:
    """Run one episode and return its row (plus the trace when asked); errors become a row with
    ``error`` set, so one failing episode does not stop the evaluation."""
    spec = job.spec
    base = ResultRow(
        profile=job.profile.name, profile_sha256=job.profile.sha256, seed=job.seed, cell=job.cell
    )
    try:
        tuner = _TUNERS.get(spec.key)
        if tuner is None:
            tuner = build_tuner(spec)
            _TUNERS[spec.key] = tuner
        kwargs = make_env_kwargs(job.env_kwargs, tuner, job.profile)
        env = _get_env(kwargs)
        res = run_episode(env, tuner, job.seed)
    except Exception as exc:  # reported in the row and the report
        log.exception("job %s on %s seed %d failed", spec.label, job.profile.name, job.seed)
        return JobResult(base.replace(error=f"{type(exc).__name__}: {exc}"))
    m = episode_metrics(res.log, job.profile, res.force_d_n)
    row = base.replace(
        **{f.name: getattr(m, f.name) for f in dataclasses.fields(m)},
        force_d_n=res.force_d_n,
        dx_mm=res.reset_info.get("dx_mm"),
        terminated=res.terminated,
        termination_reason=res.reason,
        n_decisions=res.n_decisions,
        reward=res.reward,
        wall_s=res.wall_s,
    )
    trace = None
    if job.trace:
        tr = res.log["phase"] == TRACK_PHASE
        trace = {k: _decimate(res.log[k][tr], TRACE_MAX_POINTS) for k in TRACE_FIELDS}
    if job.save_log:
        with atomic_path(job.save_log) as tmp:
            np.savez_compressed(tmp, **res.log)
    return JobResult(row, trace)


class Runner:
    """Stage 3: runs jobs (deduplicated by :attr:`Job.key`) on the executor of ``cfg.jobs`` /
    ``cfg.ray``, appending finished rows to the partial file; :meth:`result` gives a job's
    :class:`JobResult`, :attr:`executor` where they ran."""

    def __init__(self, cfg: EvalConfig, partial: Path | None, progress: bool) -> None:
        self.cfg = cfg
        self.partial = partial
        self.progress = progress
        self.done: dict[tuple, JobResult] = {}
        self._executor: Executor | None = None
        self.executor: dict[str, Any] = {}
        if partial is not None:
            partial.parent.mkdir(parents=True, exist_ok=True)
            partial.write_text("")

    def __enter__(self) -> Runner:
        ex = open_executor(ExecutorSpec(jobs=self.cfg.jobs, ray=self.cfg.ray))
        self._executor = ex
        self.executor = ex.provenance
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if self._executor is not None:
            self._executor.close(failed=exc_type is not None)
            self._executor = None

    def _record(self, job: Job, result: JobResult) -> None:
        self.done[job.key] = result
        if self.partial is not None:
            rec = result.row.replace(controller=job.spec.label, role=job.spec.role)
            with self.partial.open("a") as fh:
                fh.write(json.dumps(to_jsonable(rec)) + "\n")

    def run(self, jobs: Sequence[Job], desc: str) -> None:
        """Run the jobs not run yet (a progress bar named `desc`)."""
        todo: list[Job] = []
        keys: set[tuple] = set()
        for j in jobs:
            if j.key in self.done or j.key in keys:
                continue
            keys.add(j.key)
            todo.append(j)
        if not todo:
            return
        from tqdm.auto import tqdm

        bar = tqdm(total=len(todo), desc=desc, unit="ep", disable=not self.progress, leave=True)
        ex = self._executor
        if ex is None:  # used without ``with``: in this process
            ex = open_executor(ExecutorSpec())
        try:
            # one bar for every worker of the pool or the cluster: results arrive here
            for i, result in ex.imap_unordered(run_job, todo):
                j = todo[i]
                self._record(j, result)
                bar.set_postfix_str(f"{j.profile.name} {j.spec.label} s{j.seed}", refresh=False)
                bar.update()
        finally:
            bar.close()

    def result(self, job: Job) -> JobResult:
        """The finished job's result."""
        return self.done[job.key]


def _row_for(spec: ControllerSpec, raw: ResultRow, selected_from: str | None = None) -> ResultRow:
    """`raw` labelled as `spec`'s row."""
    p = spec.point
    return raw.replace(
        controller=spec.label,
        role=spec.role,
        kind=spec.kind,
        eps=p.eps if p is not None else None,
        kp_scale=p.kp_scale if p is not None else None,
        ki_scale=p.ki_scale if p is not None else None,
        kd_scale=p.kd_scale if p is not None else None,
        selected_from=selected_from,
    )


# ----------------------------------------------------------------------------------------------
# 4. select the best fixed setting
# ----------------------------------------------------------------------------------------------


def select_on_validation(
    cfg: EvalConfig, plan: Plan, runner: Runner
) -> tuple[dict[str, Any], list[ControllerSpec], list[ResultRow]]:
    """Stage 4a: run the candidate points on the validation profiles and pick the lowest mean
    variance/F_d² (unit gains; and any gains with a gain grid).

    Returns:
        (selections ``{label: {"point", "score_var_over_fd2"}}``, the picks as specs to run on
        the target profiles, the validation rows).
    """
    if "validation" not in cfg.select or not cfg.val_profiles:
        return {}, [], []
    candidates = plan.validation_candidates
    jobs = make_jobs(
        cfg, cfg.val_profiles, [_grid_spec(p) for p in candidates], cfg.val_seeds, trace=False
    )
    runner.run(jobs, "validation grid")
    rows = [_row_for(j.spec, runner.result(j).row) for j in jobs]
    ok = [r for r in rows if not r.error]
    picks = [("best-eps[validation]", "best_eps", [p for p in candidates if p.unit_gains])]
    if any(not p.unit_gains for p in candidates):
        picks.append(("best-eps+gains[validation]", "best_gains", candidates))
    sel: dict[str, Any] = {}
    specs: list[ControllerSpec] = []
    for label, role, cands in picks:
        b = best_point(ok, cands, normalise=True)
        if b is not None:
            sel[label] = {"point": b[0], "score_var_over_fd2": b[1]}
            specs.append(ControllerSpec.fixed(b[0], role=role, label=label))
    return sel, specs, rows


def select_oracle(
    cfg: EvalConfig,
    plan: Plan,
    point_rows: Mapping[tuple[str, GainPoint], list[ResultRow]],
) -> tuple[dict[str, dict[str, Any]], list[ControllerSpec], list[tuple[str, str, GainPoint]]]:
    """Stage 4b: per target profile, the fixed point with the lowest seed-mean variance among
    the episodes run on it (unit gains; and any gains with a gain grid).

    Args:
        point_rows: (profile, point) → the rows of that fixed point on that profile.

    Returns:
        (selections ``{label: {profile: {"point", "score_var_n2"}}}``, one spec per label,
        the picks as (profile, label, point)).
    """
    if not plan.oracle:
        return {}, [], []
    points = plan.points
    choices = [("best-eps[oracle]", "best_eps", [p for p in points if p.unit_gains])]
    if plan.with_gains:
        choices.append(("best-eps+gains[oracle]", "best_gains", points))
    selections: dict[str, dict[str, Any]] = {}
    specs: dict[str, ControllerSpec] = {}
    picks: list[tuple[str, str, GainPoint]] = []
    for prof in cfg.profiles:
        prow = [
            r for (pn, _), rs in point_rows.items() if pn == prof.name for r in rs if not r.error
        ]
        for label, role, cands in choices:
            b = best_point(prow, cands)
            if b is None:
                continue
            selections.setdefault(label, {})[prof.name] = {"point": b[0], "score_var_n2": b[1]}
            specs.setdefault(label, ControllerSpec.fixed(b[0], role=role, label=label))
            picks.append((prof.name, label, b[0]))
    return selections, list(specs.values()), picks


# ----------------------------------------------------------------------------------------------
# 5. rows
# ----------------------------------------------------------------------------------------------


def finish_rows(rows: Sequence[ResultRow]) -> list[ResultRow]:
    """Stage 5: every row with its paired (same profile and seed) variance change vs ε = 0 and vs
    the best fixed ε (the oracle's, else the validation's)."""
    ref0: dict[tuple[str, int], float] = {}
    best: dict[tuple[str, int], float] = {}
    best_val: dict[tuple[str, int], float] = {}
    for r in rows:
        k = (r.profile, r.seed)
        if r.var_n2 is None:
            continue
        if r.kind == "fixed" and r.role in ("baseline", "reference") and r.point == GainPoint(0.0):
            ref0[k] = r.var_n2
        if r.controller == "best-eps[oracle]":
            best[k] = r.var_n2
        if r.controller == "best-eps[validation]":
            best_val[k] = r.var_n2
    out = []
    for r in rows:
        k = (r.profile, r.seed)
        out.append(
            r.replace(
                var_change_vs_eps0_pct=pct_change(r.var_n2, ref0.get(k)),
                var_change_vs_best_pct=pct_change(r.var_n2, best.get(k, best_val.get(k))),
            )
        )
    return out


# ----------------------------------------------------------------------------------------------
# the pipeline
# ----------------------------------------------------------------------------------------------


def run_evaluation(
    cfg: EvalConfig,
    progress: bool = True,
    partial_path: Path | None = None,
    on_phase: Callable[[str], None] | None = None,
) -> EvalResult:
    """Run everything `cfg` asks for: resolve → jobs → run → select → rows (module docstring).

    Raises:
        KeyboardInterrupt: passed on after the pool has been shut down (the partial file keeps
            the rows finished so far).
    """
    t0 = time.perf_counter()
    plan = resolve_controllers(cfg)  # 1
    with Runner(cfg, partial_path, progress) as runner:
        if on_phase and "validation" in cfg.select and cfg.val_profiles:
            on_phase("validation selection")
        selections, val_specs, val_rows = select_on_validation(cfg, plan, runner)  # 4a
        specs = plan.baselines + plan.grid_specs() + val_specs + plan.learned
        if on_phase:
            on_phase("evaluation")
        jobs = make_jobs(cfg, cfg.profiles, specs, cfg.seeds, trace=True)  # 2
        runner.run(jobs, "evaluate")  # 3
        n_episodes = len(runner.done)

    rows: list[ResultRow] = []
    traces: dict[tuple[str, str], dict[str, np.ndarray]] = {}
    point_rows: dict[tuple[str, GainPoint], list[ResultRow]] = {}
    point_traces: dict[tuple[str, GainPoint], dict[str, np.ndarray]] = {}
    for j in jobs:
        res = runner.result(j)
        picked = j.spec.role in ("best_eps", "best_gains")  # a validation pick
        row = _row_for(j.spec, res.row, j.spec.point.label if picked and j.spec.point else None)
        if j.spec.point is not None and not picked:
            point_rows.setdefault((j.profile.name, j.spec.point), []).append(row)
            if res.trace is not None:
                point_traces[(j.profile.name, j.spec.point)] = res.trace
        rows.append(row)
        if res.trace is not None and j.spec.role != "grid":
            traces[(j.profile.name, j.spec.label)] = res.trace
    oracle_sel, oracle_specs, picks = select_oracle(cfg, plan, point_rows)  # 4b
    selections.update(oracle_sel)
    for prof_name, label, pt in picks:
        role = "best_eps" if "+gains" not in label else "best_gains"
        for r in point_rows.get((prof_name, pt), []):
            rows.append(r.replace(controller=label, role=role, selected_from=pt.label))
        if (prof_name, pt) in point_traces:
            traces[(prof_name, label)] = point_traces[(prof_name, pt)]
    return EvalResult(
        rows=finish_rows(rows),  # 5
        traces=traces,
        # order: baselines, oracle picks, validation picks, learned (grid rows stay in `rows`)
        controllers=plan.baselines + oracle_specs + val_specs + plan.learned,
        selections=selections,
        val_rows=val_rows,
        wall_s=time.perf_counter() - t0,
        n_episodes=n_episodes,
        executor=runner.executor,
    )
