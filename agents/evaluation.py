"""Evaluate controllers × profiles × seeds in parallel and collect rows on the paper's terms.

Flow of :func:`run_evaluation`:

1. (optional) validation selection: the fixed-gain candidates (the ε grid × gain grid, else the
   ``eps`` list) run on the validation profiles; the point with the lowest mean variance/F_d²
   becomes ``best-eps[validation]`` (and ``best-eps+gains[validation]`` with a gain grid);
2. every controller runs on every target profile and seed (episodes shared between controllers that
   name the same setting run once);
3. per profile, the fixed point with the lowest seed-mean variance becomes ``best-eps[oracle]``
   (unit gains) and ``best-eps+gains[oracle]`` (any gains, only with a gain grid) — selected on the
   very episodes it is scored on, hence "oracle";
4. every row gets its paired (same seed) variance change against ε = 0 and the best fixed ε.

Parallelism: a ``spawn`` process pool, one env per process (rebuilt only when the profile or env
kwargs change), jobs submitted profile by profile. Each finished row is appended to
``results.partial.jsonl`` in the output folder at once (see :mod:`agents.report` for the final
files).
"""

from __future__ import annotations

import json
import logging
import math
import multiprocessing as mp
import os
import re
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from surftrack_env.profiles import (
    HELDOUT_SEEDS,
    VALIDATION_SEEDS,
    Profile,
    ProfileError,
    builtin_names,
    get_profile,
    load_profile_set,
)

from .baselines import GainPoint, best_point
from .controllers import ControllerSpec, build_tuner
from .metrics import episode_metrics, pct_change
from .rollout import make_env_kwargs, run_episode

log = logging.getLogger(__name__)

__all__ = [
    "ROW_KEYS",
    "EvalConfig",
    "EvalResult",
    "Job",
    "profile_choices",
    "resolve_profiles",
    "run_evaluation",
    "validate_env_kwargs",
]

#: Keys every result row has (results.json / results.csv column order starts with these).
ROW_KEYS: tuple[str, ...] = (
    "profile",
    "controller",
    "role",
    "kind",
    "eps",
    "kp_scale",
    "ki_scale",
    "kd_scale",
    "seed",
    "force_d_n",
    "mean_n",
    "min_n",
    "max_n",
    "var_n2",
    "std_n",
    "fluct_pct",
    "band_n",
    "rms_err_n",
    "var_change_vs_eps0_pct",
    "var_change_vs_best_pct",
    "var_convex_n2",
    "var_concave_n2",
    "contact_loss_s",
    "peak_force_n",
    "peak_true_force_n",
    "terminated",
    "termination_reason",
    "eps_mean",
    "kp_mean",
    "ki_mean",
    "kd_mean",
    "coverage",
    "n_samples",
    "track_s",
    "n_decisions",
    "reward",
    "wall_s",
    "selected_from",
    "profile_sha256",
    "error",
)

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
        f"validation:0..{len(VALIDATION_SEEDS) - 1}, or a path to a profile .csv"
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
            if tok in ("heldout", "validation"):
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
    names: dict[str, int] = {}
    final = []
    for p in out:
        n = names.get(p.name, 0) + 1
        names[p.name] = n
        if n > 1:
            p = Profile(
                name=f"{p.name}#{n}",
                x_mm=p.x_mm,
                z_mm=p.z_mm,
                contact_start_mm=p.contact_start_mm,
                contact_end_mm=p.contact_end_mm,
                trim_windows_mm=p.trim_windows_mm,
                regions=p.regions,
                layer_height_mm=p.layer_height_mm,
                description=p.description,
            )
        final.append(p)
    return final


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
# jobs (run in worker processes)
# ----------------------------------------------------------------------------------------------


@dataclass
class Job:
    """One episode: `spec` on `profile` with `seed`."""

    profile: Profile
    spec: ControllerSpec
    seed: int
    env_kwargs: dict[str, Any]
    trace: bool = False
    save_log: str | None = None

    @property
    def key(self) -> tuple:
        return (self.profile.name, self.profile.sha256, self.spec.key, self.seed)


_ENV: Any = None
_ENV_KEY: str | None = None
_TUNERS: dict[tuple, Any] = {}


def _worker_init() -> None:
    import signal

    # Ctrl-C is the parent's to handle: it cancels the queue and stops the workers
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")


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


def run_job(job: Job) -> dict[str, Any]:
    """Run one episode and return its row (plus ``_trace`` when asked); errors become a row with
    ``error`` set, so one failing episode does not stop the evaluation."""
    spec = job.spec
    row: dict[str, Any] = {
        "profile": job.profile.name,
        "profile_sha256": job.profile.sha256,
        "seed": job.seed,
    }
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
        row["error"] = f"{type(exc).__name__}: {exc}"
        return row
    m = episode_metrics(res.log, job.profile, res.force_d_n)
    row.update(m)
    row.update(
        force_d_n=res.force_d_n,
        dx_mm=res.reset_info.get("dx_mm"),
        terminated=res.terminated,
        termination_reason=res.reason,
        n_decisions=res.n_decisions,
        reward=res.reward,
        wall_s=res.wall_s,
        error=None,
    )
    if job.trace:
        tr = res.log["phase"] == 1
        row["_trace"] = {k: _decimate(res.log[k][tr], TRACE_MAX_POINTS) for k in TRACE_FIELDS}
    if job.save_log:
        path = Path(job.save_log)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez_compressed(tmp, **res.log)
        os.replace(tmp, path)
    return row


# ----------------------------------------------------------------------------------------------
# orchestration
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
        jobs: worker processes (1 = in this process).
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
    out_dir: Path = Path("runs/eval")
    save_logs: bool = False


@dataclass
class EvalResult:
    """Rows (one per controller × profile × seed; grid rows with role "grid"), traces of the first
    seed per (profile, controller) for the plots, and what was selected."""

    rows: list[dict[str, Any]]
    traces: dict[tuple[str, str], dict[str, np.ndarray]]
    controllers: list[ControllerSpec]
    selections: dict[str, Any]
    val_rows: list[dict[str, Any]]
    wall_s: float
    n_episodes: int


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=+-]+", "_", name).strip("_") or "x"


class _Runner:
    """Runs jobs (deduplicated) in a pool, appending finished rows to the partial file."""

    def __init__(self, cfg: EvalConfig, partial: Path | None, progress: bool) -> None:
        self.cfg = cfg
        self.partial = partial
        self.progress = progress
        self.done: dict[tuple, dict[str, Any]] = {}
        self._pool: ProcessPoolExecutor | None = None
        if partial is not None:
            partial.parent.mkdir(parents=True, exist_ok=True)
            partial.write_text("")

    def __enter__(self) -> _Runner:
        if self.cfg.jobs > 1:
            self._pool = ProcessPoolExecutor(
                max_workers=self.cfg.jobs,
                mp_context=mp.get_context("spawn"),
                initializer=_worker_init,
            )
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if self._pool is None:
            return
        if exc_type is None:
            self._pool.shutdown(wait=True)
            return
        # interrupted or failed: drop the queue and stop the episodes still running (the
        # processes this pool started), so that Ctrl-C returns at once
        procs = list(getattr(self._pool, "_processes", {}).values())
        self._pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            if p.is_alive():
                p.terminate()
        for p in procs:
            p.join(timeout=5)

    def _record(self, job: Job, row: dict[str, Any]) -> None:
        self.done[job.key] = row
        if self.partial is not None:
            rec = {k: v for k, v in row.items() if not k.startswith("_")}
            rec["controller"] = job.spec.label
            rec["role"] = job.spec.role
            with self.partial.open("a") as fh:
                fh.write(json.dumps(_jsonable(rec)) + "\n")

    def run(self, jobs: Sequence[Job], desc: str) -> None:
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
        try:
            if self._pool is None:
                for j in todo:
                    row = run_job(j)
                    self._record(j, row)
                    bar.set_postfix_str(f"{j.profile.name} {j.spec.label} s{j.seed}", refresh=False)
                    bar.update()
            else:
                pending: dict[Future, Job] = {self._pool.submit(run_job, j): j for j in todo}
                while pending:
                    finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in finished:
                        j = pending.pop(fut)
                        self._record(j, fut.result())
                        bar.set_postfix_str(
                            f"{j.profile.name} {j.spec.label} s{j.seed}", refresh=False
                        )
                        bar.update()
        finally:
            bar.close()

    def row(self, job: Job) -> dict[str, Any]:
        return self.done[job.key]


def _jobs(
    cfg: EvalConfig,
    profiles: Sequence[Profile],
    specs: Sequence[ControllerSpec],
    seeds: Sequence[int],
    trace: bool,
) -> list[Job]:
    out = []
    for p in profiles:  # profile-major: workers keep their env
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


def _row_for(spec: ControllerSpec, raw: dict[str, Any], selected_from: str | None = None) -> dict:
    row = {k: v for k, v in raw.items() if not k.startswith("_")}
    p = spec.point
    row.update(
        controller=spec.label,
        role=spec.role,
        kind=spec.kind,
        eps=p.eps if p is not None else None,
        kp_scale=p.kp_scale if p is not None else None,
        ki_scale=p.ki_scale if p is not None else None,
        kd_scale=p.kd_scale if p is not None else None,
        selected_from=selected_from,
    )
    if p is not None:
        row["point"] = p
    return row


def _select_validation(
    cfg: EvalConfig, runner: _Runner, candidates: list[GainPoint], progress_desc: str
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    specs = [ControllerSpec.fixed(pt, role="grid", label=f"grid:{pt.label}") for pt in candidates]
    jobs = _jobs(cfg, cfg.val_profiles, specs, cfg.val_seeds, trace=False)
    runner.run(jobs, progress_desc)
    rows = [_row_for(j.spec, runner.row(j)) for j in jobs]
    ok = [r for r in rows if not r.get("error")]
    sel: dict[str, Any] = {}
    unit = [p for p in candidates if p.unit_gains]
    b = best_point(ok, unit, normalise=True)
    if b is not None:
        sel["best-eps[validation]"] = {"point": b[0], "score_var_over_fd2": b[1]}
    if any(not p.unit_gains for p in candidates):
        b = best_point(ok, candidates, normalise=True)
        if b is not None:
            sel["best-eps+gains[validation]"] = {"point": b[0], "score_var_over_fd2": b[1]}
    for r in rows:
        r.pop("point", None)
    return sel, rows


def run_evaluation(
    cfg: EvalConfig,
    progress: bool = True,
    partial_path: Path | None = None,
    on_phase: Callable[[str], None] | None = None,
) -> EvalResult:
    """Run everything `cfg` asks for (see the module docstring) and return the rows.

    Raises:
        KeyboardInterrupt: passed on after the pool has been shut down (the partial file keeps
            the rows finished so far).
    """
    t0 = time.perf_counter()
    baselines = [c for c in cfg.controllers if c.kind == "fixed"]
    learned = [c for c in cfg.controllers if c.kind != "fixed"]
    if not any(c.point == GainPoint(0.0) for c in baselines):
        baselines.insert(0, ControllerSpec.fixed(GainPoint(0.0), role="reference"))
        log.info("adding ε = 0 as the reference of the variance reduction")
    base_points = [c.point for c in baselines if c.point is not None]
    candidates = sorted(set(cfg.grid) | {p for p in base_points if p.unit_gains})
    grid_only = [p for p in sorted(set(cfg.grid)) if p not in base_points]
    selections: dict[str, Any] = {}
    val_rows: list[dict[str, Any]] = []
    with _Runner(cfg, partial_path, progress) as runner:
        if "validation" in cfg.select and cfg.val_profiles:
            if on_phase:
                on_phase("validation selection")
            sel, val_rows = _select_validation(
                cfg, runner, sorted(set(cfg.grid) or set(base_points)), "validation grid"
            )
            selections.update(sel)
        grid_specs = (
            [ControllerSpec.fixed(p, role="grid", label=f"grid:{p.label}") for p in grid_only]
            if "oracle" in cfg.select
            else []
        )
        val_specs = []
        for name, s in selections.items():
            pt = s["point"]
            role = "best_eps" if "+gains" not in name else "best_gains"
            val_specs.append(ControllerSpec.fixed(pt, role=role, label=name))
        # run all target episodes: baselines, grid, validation picks, learned
        all_specs = baselines + grid_specs + val_specs + learned
        if on_phase:
            on_phase("evaluation")
        jobs = _jobs(cfg, cfg.profiles, all_specs, cfg.seeds, trace=True)
        runner.run(jobs, "evaluate")
        n_episodes = len(runner.done)

    # ---- assemble rows
    rows: list[dict[str, Any]] = []
    traces: dict[tuple[str, str], dict[str, np.ndarray]] = {}
    point_rows: dict[tuple[str, GainPoint], list[dict[str, Any]]] = {}
    point_traces: dict[tuple[str, GainPoint], dict[str, np.ndarray]] = {}
    for j in jobs:
        raw = runner.row(j)
        sel_from = j.spec.point.label if j.spec in val_specs and j.spec.point else None
        row = _row_for(j.spec, raw, selected_from=sel_from)
        if j.spec.point is not None and j.spec.role != "best_eps" and j.spec.role != "best_gains":
            point_rows.setdefault((j.profile.name, j.spec.point), []).append(row)
            if "_trace" in raw:
                point_traces[(j.profile.name, j.spec.point)] = raw["_trace"]
        rows.append(row)
        if "_trace" in raw and j.spec.role != "grid":
            traces[(j.profile.name, j.spec.label)] = raw["_trace"]
    oracle_specs: list[ControllerSpec] = []
    if "oracle" in cfg.select:
        any_gains = any(not p.unit_gains for p in candidates) or any(
            not p.unit_gains for p in cfg.grid
        )
        all_points = sorted(set(cfg.grid) | set(base_points))
        for prof in cfg.profiles:
            prow = [r for (pn, _), rs in point_rows.items() if pn == prof.name for r in rs]
            prow = [r for r in prow if not r.get("error")]
            picks = [("best-eps[oracle]", "best_eps", [p for p in all_points if p.unit_gains])]
            if any_gains:
                picks.append(("best-eps+gains[oracle]", "best_gains", all_points))
            for label, role, cands in picks:
                b = best_point(prow, cands)
                if b is None:
                    continue
                pt = b[0]
                selections.setdefault(label, {})[prof.name] = {"point": pt, "score_var_n2": b[1]}
                spec = ControllerSpec.fixed(pt, role=role, label=label)
                if label not in [s.label for s in oracle_specs]:
                    oracle_specs.append(spec)
                src = pt.label
                for r in point_rows.get((prof.name, pt), []):
                    nr = dict(r)
                    nr.update(controller=label, role=role, selected_from=src)
                    rows.append(nr)
                if (prof.name, pt) in point_traces:
                    traces[(prof.name, label)] = point_traces[(prof.name, pt)]
    # order: baselines, oracle picks, validation picks, learned (grid rows stay in `rows`)
    controllers = baselines + oracle_specs + val_specs + learned
    _add_reductions(rows)
    for r in rows:
        r.pop("point", None)
    return EvalResult(
        rows=rows,
        traces=traces,
        controllers=controllers,
        selections=selections,
        val_rows=val_rows,
        wall_s=time.perf_counter() - t0,
        n_episodes=n_episodes,
    )


def _add_reductions(rows: list[dict[str, Any]]) -> None:
    """Paired (same profile and seed) variance change vs ε = 0 and vs the best fixed ε."""
    ref0: dict[tuple[str, int], float] = {}
    best: dict[tuple[str, int], float] = {}
    best_val: dict[tuple[str, int], float] = {}
    for r in rows:
        k = (r["profile"], r["seed"])
        if r.get("var_n2") is None:
            continue
        if (
            r.get("kind") == "fixed"
            and r.get("role") in ("baseline", "reference")
            and (
                r.get("eps") == 0.0
                and r.get("kp_scale") == 1.0
                and r.get("ki_scale") == 1.0
                and r.get("kd_scale") == 1.0
            )
        ):
            ref0[k] = r["var_n2"]
        if r.get("controller") == "best-eps[oracle]":
            best[k] = r["var_n2"]
        if r.get("controller") == "best-eps[validation]":
            best_val[k] = r["var_n2"]
    for r in rows:
        k = (r["profile"], r["seed"])
        r["var_change_vs_eps0_pct"] = pct_change(r.get("var_n2"), ref0.get(k))
        r["var_change_vs_best_pct"] = pct_change(r.get("var_n2"), best.get(k, best_val.get(k)))


def _jsonable(v: Any) -> Any:
    """JSON-safe copy: numpy scalars/arrays to Python, NaN/inf to None, GainPoint to dict."""
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, GainPoint):
        return {
            "eps": v.eps,
            "kp_scale": v.kp_scale,
            "ki_scale": v.ki_scale,
            "kd_scale": v.kd_scale,
        }
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, Path):
        return str(v)
    return v


def jsonable(v: Any) -> Any:
    """Public alias of the JSON conversion used for results.json."""
    return _jsonable(v)
