"""CMA-ES over controller parameters, scored by the paper's normal-force variance.

The shared machinery of ``train/optimize_schedule.py`` (a per-profile gain schedule,
:mod:`agents.searches.schedule_opt`) and ``train/optimize_rule.py`` (the curvature rule,
:mod:`agents.searches.rule_opt`):

- :func:`score_episode`: one episode of a candidate controller (a gain schedule or a gain rule,
  passed as its JSON document so that it travels to a worker process) on one profile and seed, run
  exactly as ``evaluate.py`` runs it (:func:`agents.evaluation.rollout.run_episode` with the tuner's env
  kwargs) and reduced by :func:`agents.evaluation.metrics.episode_metrics` to the track-phase variance of
  the measured normal force;
- :func:`penalised_variance`: the episode's cost [N²]: that variance, or for a safety
  termination (or an episode without counted samples) ``F_d² · (2 − coverage)``, more than any
  tracked variance and smaller the further the episode went;
- :class:`EpisodePool`: episodes on :mod:`agents.pools`' executor — this process (``jobs=1``),
  a ``spawn`` pool or a Ray cluster (``ray``) — one env per profile and worker process, kept
  between generations; every episode carries its own seed, so the costs do not depend on where
  it ran;
- :func:`run_cma`: the ask–evaluate–tell loop of the ``cma`` package in normalised coordinates
  (every parameter in [−1, 1], ``bounds`` handled by ``cma``), a checkpoint after every
  generation (the ``cma`` state is pickled with its random generator, so a resumed run continues
  the same search), a progress bar (tqdm), and Ctrl-C: the generation in flight is dropped, the
  last checkpoint and whatever the caller saved per generation stay;
- :func:`run_search`: the frame of one optimisation in its output folder (the result document,
  resuming, the episode pool, the status and wall time written however it ends), handing the
  search a :class:`SearchRun`; :func:`search_main`: the command line around it.

Units: variances in N², forces in N; the CMA coordinates are dimensionless.
"""

from __future__ import annotations

import argparse
import atexit
import dataclasses
import json
import logging
import math
import pickle
import shlex
import sys
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypedDict

import numpy as np

from surftrack_env.common.cli import configure_logging_from, sigterm_as_interrupt
from surftrack_env.common.config_text import add_key_value_option
from surftrack_env.common.files import atomic_path, atomic_write_text
from surftrack_env.common.jsonio import to_jsonable
from surftrack_env.profiles import Profile

from ..plant_option import add_plant_argument
from ..pools import Executor, ExecutorError, ExecutorSpec, add_executor_arguments, open_executor

log = logging.getLogger(__name__)

__all__ = [
    "CHECKPOINT_FORMAT",
    "CmaError",
    "CmaSettings",
    "CmaState",
    "EpisodePool",
    "EpisodeScore",
    "EpisodeTask",
    "SearchOptions",
    "SearchRun",
    "add_cma_arguments",
    "append_jsonl",
    "best_saver",
    "best_start",
    "build_tuner",
    "close_envs",
    "cma_record",
    "generation_recorder",
    "penalised_variance",
    "recorded_run",
    "restore_start",
    "run_cma",
    "run_search",
    "score_episode",
    "scores_summary",
    "search_main",
    "settings_from_args",
    "to_dict",
    "write_json",
]

CHECKPOINT_FORMAT = "surftrack-cma-checkpoint/1"
#: The files of an optimisation's output folder besides the best candidate's (:class:`SearchRun`).
CHECKPOINT_FILE, PROGRESS_FILE, RESULT_FILE = "checkpoint.pkl", "progress.jsonl", "result.json"
TUNER_KINDS = ("schedule", "rule")
_ENV_CACHE_SIZE = 8


class CmaError(ValueError):
    """Bad input to a CMA-ES search (settings, a checkpoint that belongs to another search)."""


# ---------------------------------------------------------------------------------------------
# one episode
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class EpisodeTask:
    """One episode to score.

    Attributes:
        profile: the profile (its part seed fixes the printed part).
        env_kwargs: the user's ``SurfTrack-v0`` kwargs (not ``profile``/``action_mode``).
        kind: ``"schedule"`` (a ``surftrack-gain-schedule/1`` document) or ``"rule"`` (a
            ``surftrack-gain-rule/1`` document).
        doc: the controller's JSON document.
        seed: the episode seed (sensor noise; the cell's draws when randomised).
    """

    profile: Profile
    env_kwargs: Mapping[str, Any]
    kind: str
    doc: Mapping[str, Any]
    seed: int


@dataclass(frozen=True)
class EpisodeScore:
    """What an episode scored (the statistics of :func:`agents.evaluation.metrics.episode_metrics`).

    Attributes:
        var_n2: track-phase variance of the measured F_n [N²] (None without counted samples).
        mean_n: its mean [N].
        terminated: ended by a safety termination.
        coverage: tracked fraction of the contact range.
        force_d_n: F_d of the episode [N].
        seed: the episode seed.
    """

    var_n2: float | None
    mean_n: float | None
    terminated: bool
    coverage: float
    force_d_n: float
    seed: int

    @property
    def cost_n2(self) -> float:
        """:func:`penalised_variance` of this episode [N²]."""
        return penalised_variance(self)


def penalised_variance(s: EpisodeScore) -> float:
    """The cost of one episode [N²]: the variance, or ``F_d²·(2 − coverage)`` when the episode
    ended in a safety termination or counted no sample (worse than any tracked variance)."""
    if s.terminated or s.var_n2 is None or not math.isfinite(s.var_n2):
        return float(s.force_d_n) ** 2 * (2.0 - float(s.coverage))
    return float(s.var_n2)


def build_tuner(kind: str, doc: Mapping[str, Any]) -> Any:
    """The tuner of a controller document (``kind`` in :data:`TUNER_KINDS`).

    Raises:
        CmaError: an unknown kind; ScheduleError/RuleError: a malformed document.
    """
    if kind not in TUNER_KINDS:
        raise CmaError(f"unknown controller kind {kind!r}; valid: {', '.join(TUNER_KINDS)}")
    from surftrack_env.tuners import load_tuner

    return load_tuner(doc, kind=kind)


_ENVS: OrderedDict[str, Any] = OrderedDict()


def close_envs() -> None:
    """Close the envs this process keeps for :func:`score_episode` (also run at exit, while
    PyBullet can still disconnect cleanly)."""
    while _ENVS:
        _ENVS.popitem()[1].close()


atexit.register(close_envs)


def _env_for(kwargs: dict[str, Any]) -> Any:
    """A cached env for these kwargs (one per profile and settings; least recently used out)."""
    prof = kwargs["profile"]
    key = repr((prof.sha256, sorted((k, repr(v)) for k, v in kwargs.items() if k != "profile")))
    env = _ENVS.get(key)
    if env is None:
        import gymnasium as gym

        import surftrack_env  # noqa: F401  (registers SurfTrack-v0)

        env = gym.make("SurfTrack-v0", **kwargs)
        _ENVS[key] = env
        while len(_ENVS) > _ENV_CACHE_SIZE:
            _ENVS.popitem(last=False)[1].close()
    _ENVS.move_to_end(key)
    return env


def score_episode(task: EpisodeTask) -> EpisodeScore:
    """Run one episode of the task's controller and score it (see the module docstring)."""
    from ..evaluation.metrics import episode_metrics
    from ..evaluation.rollout import make_env_kwargs, run_episode

    tuner = build_tuner(task.kind, task.doc)
    kwargs = make_env_kwargs(dict(task.env_kwargs), tuner, task.profile)
    env = _env_for(kwargs)
    res = run_episode(env, tuner, int(task.seed))
    m = episode_metrics(res.log, task.profile, res.force_d_n)
    return EpisodeScore(
        var_n2=m.var_n2,
        mean_n=m.mean_n,
        terminated=bool(res.terminated),
        coverage=float(m.coverage),
        force_d_n=float(res.force_d_n),
        seed=int(task.seed),
    )


class EpisodePool:
    """Scores episodes in this process (``jobs=1``), in ``jobs`` spawned worker processes or
    on a Ray cluster (``ray``: see :class:`agents.pools.ExecutorSpec`).

    Use as a context manager; :meth:`map` keeps the order of the tasks; :attr:`executor` says
    where they ran.
    """

    def __init__(self, jobs: int = 1, ray: str | None = None) -> None:
        if not (isinstance(jobs, int) and jobs >= 1):
            raise CmaError(f"jobs must be an integer ≥ 1, got {jobs!r}")
        self.jobs = jobs
        self.ray = ray
        self._executor: Executor | None = None
        self.executor: dict[str, Any] = {}
        self.n_episodes = 0

    def __enter__(self) -> EpisodePool:
        try:
            self._executor = open_executor(ExecutorSpec(jobs=self.jobs, ray=self.ray))
        except ExecutorError as exc:
            raise CmaError(str(exc)) from None
        self.executor = self._executor.provenance
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if self._executor is not None:
            self._executor.close(failed=exc_type is not None)
            self._executor = None
        close_envs()  # the envs of this process (jobs=1)

    def map(self, tasks: Sequence[EpisodeTask]) -> list[EpisodeScore]:
        """Scores of ``tasks``, in order (one task per episode: each worker keeps its envs)."""
        self.n_episodes += len(tasks)
        if self._executor is None:
            return [score_episode(t) for t in tasks]
        return self._executor.map(score_episode, tasks)


# ---------------------------------------------------------------------------------------------
# CMA-ES
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CmaSettings:
    """Settings of one search.

    Attributes:
        budget: candidate evaluations at most (rounded up to whole generations).
        popsize: candidates per generation (None: ``cma``'s default 4 + ⌊3 ln n⌋).
        sigma0: initial step size in the normalised coordinates (each parameter spans [−1, 1]).
        seed: ``cma``'s random seed (≥ 1: 0 would mean "from the clock").
    """

    budget: int
    popsize: int | None = None
    sigma0: float = 0.25
    seed: int = 1

    def __post_init__(self) -> None:
        if not (isinstance(self.budget, int) and self.budget >= 1):
            raise CmaError(
                f"budget must be an integer ≥ 1 (candidate evaluations), got {self.budget!r}"
            )
        if self.popsize is not None and not (isinstance(self.popsize, int) and self.popsize >= 2):
            raise CmaError(f"popsize must be an integer ≥ 2 or None, got {self.popsize!r}")
        if not (isinstance(self.sigma0, int | float) and 0.0 < self.sigma0 <= 2.0):
            raise CmaError(
                f"sigma0 must be in (0, 2] (normalised coordinates), got {self.sigma0!r}"
            )
        if not (isinstance(self.seed, int) and self.seed >= 1):
            raise CmaError(f"the CMA seed must be an integer ≥ 1, got {self.seed!r}")


@dataclass
class CmaState:
    """A search after some generations (what the checkpoint holds).

    Attributes:
        es: the ``cma.CMAEvolutionStrategy``.
        generation: completed generations; evals: candidates evaluated.
        best_x: the best candidate evaluated so far (normalised coordinates; the start when its
            cost was given and nothing beat it); best_f: its cost.
        best_generation: the generation it came from (0: the start).
        history: one dict per generation (``generation``, ``evals``, ``best_f``, ``gen_best_f``,
            ``gen_median_f``, ``sigma``, ``wall_s``).
        stop: ``cma``'s termination reasons (empty while it would continue).
    """

    es: Any
    generation: int = 0
    evals: int = 0
    best_x: np.ndarray | None = None
    best_f: float = math.inf
    best_generation: int = 0
    history: list[dict[str, Any]] = field(default_factory=list)
    stop: dict[str, Any] = field(default_factory=dict)

    @property
    def mean_x(self) -> np.ndarray:
        """The distribution mean (``cma``'s ``xfavorite``), normalised coordinates."""
        return np.clip(np.asarray(self.es.result.xfavorite, dtype=float), -1.0, 1.0)


def _save_checkpoint(path: Path, state: CmaState, key: Mapping[str, Any]) -> None:
    doc = {"format": CHECKPOINT_FORMAT, "key": to_jsonable(dict(key)), "state": state}
    with atomic_path(path) as tmp:
        tmp.write_bytes(pickle.dumps(doc))


def _load_checkpoint(path: Path, key: Mapping[str, Any]) -> CmaState:
    try:
        doc = pickle.loads(path.read_bytes())
    except Exception as exc:
        raise CmaError(
            f"{path}: cannot read the checkpoint ({type(exc).__name__}: {exc})"
        ) from None
    if not isinstance(doc, dict) or doc.get("format") != CHECKPOINT_FORMAT:
        raise CmaError(f"{path}: not a {CHECKPOINT_FORMAT} file")
    want = to_jsonable(dict(key))
    if doc.get("key") != want:
        diff = sorted(k for k in set(want) | set(doc["key"]) if want.get(k) != doc["key"].get(k))
        raise CmaError(
            f"{path} belongs to another search (differs in {', '.join(diff)}); resume with the "
            "same settings, or use a new --out folder"
        )
    return doc["state"]


def run_cma(
    objective: Callable[[list[np.ndarray]], list[float]],
    x0: np.ndarray,
    settings: CmaSettings,
    checkpoint: Path,
    key: Mapping[str, Any],
    *,
    resume: bool = False,
    progress: bool = True,
    on_generation: Callable[[CmaState, bool], None] | None = None,
    f0: float | None = None,
) -> CmaState:
    """Minimise ``objective`` (candidates → costs) from ``x0`` by CMA-ES within [−1, 1]^n.

    Args:
        objective: the costs of a generation's candidates (normalised coordinates).
        x0: the start (clipped to [−1, 1]).
        settings: budget, population, step size, seed.
        checkpoint: the pickle written after every generation.
        key: what defines the search (profile, parametrisation, seeds…): a checkpoint with
            another key is refused on resume.
        resume: continue from ``checkpoint`` when it exists.
        progress: show a progress bar (candidates evaluated).
        on_generation: called after every generation with the state and whether the best
            improved (the caller saves its best-so-far file there).
        f0: the cost of ``x0`` when known: the start is then the best so far (generation 0)
            until a candidate beats it, so the result is never worse than the start.

    Returns:
        The final state (``state.stop`` says why ``cma`` stopped, if it did before the budget).

    Raises:
        KeyboardInterrupt: passed on; the checkpoint holds the last completed generation.
        CmaError: an unreadable or foreign checkpoint.
    """
    import cma

    x0 = np.clip(np.asarray(x0, dtype=float).reshape(-1), -1.0, 1.0)
    if checkpoint.exists() and resume:
        state = _load_checkpoint(checkpoint, key)
        log.info(
            "resuming from %s: generation %d, %d evaluations, best %.6g",
            checkpoint,
            state.generation,
            state.evals,
            state.best_f,
        )
    else:
        opts: dict[str, Any] = {"bounds": [-1.0, 1.0], "seed": settings.seed, "verbose": -9}
        if settings.popsize is not None:
            opts["popsize"] = settings.popsize
        state = CmaState(es=cma.CMAEvolutionStrategy(x0.tolist(), settings.sigma0, opts))
        if f0 is not None:
            state.best_x, state.best_f = x0.copy(), float(f0)
    es = state.es
    from tqdm.auto import tqdm

    bar = tqdm(
        total=settings.budget,
        initial=min(state.evals, settings.budget),
        desc="cma-es",
        unit="cand",
        disable=not progress,
    )
    t0 = time.perf_counter()
    try:
        while state.evals < settings.budget:
            stop = dict(es.stop())
            if stop:
                state.stop = to_jsonable(stop)
                log.info("cma-es stopped after %d generations: %s", state.generation, stop)
                break
            xs = [np.clip(np.asarray(x, dtype=float), -1.0, 1.0) for x in es.ask()]
            fs = [float(f) for f in objective(xs)]
            es.tell(xs, fs)
            state.generation += 1
            state.evals += len(xs)
            i = int(np.argmin(fs))
            improved = fs[i] < state.best_f
            if improved:
                state.best_x, state.best_f, state.best_generation = xs[i], fs[i], state.generation
            state.history.append(
                {
                    "generation": state.generation,
                    "evals": state.evals,
                    "best_f": state.best_f,
                    "gen_best_f": fs[i],
                    "gen_median_f": float(np.median(fs)),
                    "sigma": float(es.sigma),
                    "wall_s": time.perf_counter() - t0,
                }
            )
            _save_checkpoint(checkpoint, state, key)
            if on_generation is not None:
                on_generation(state, improved)
            bar.update(len(xs))
            bar.set_postfix_str(f"gen {state.generation} best {state.best_f:.4g}", refresh=False)
    finally:
        bar.close()
    return state


# ---------------------------------------------------------------------------------------------
# shared command-line options and files
# ---------------------------------------------------------------------------------------------


def add_cma_arguments(p: argparse.ArgumentParser, default_budget: int) -> None:
    """The options both optimisation commands share."""
    g = p.add_argument_group("CMA-ES")
    g.add_argument(
        "--budget",
        type=int,
        default=default_budget,
        help="candidate evaluations at most (each runs every episode of the objective)",
    )
    g.add_argument("--popsize", type=int, default=None, help="candidates per generation")
    g.add_argument(
        "--sigma0", type=float, default=0.25, help="initial step (parameters in [-1, 1])"
    )
    g.add_argument("--cma-seed", type=int, default=1, help="CMA-ES random seed (≥ 1)")
    add_executor_arguments(g, default_jobs=1)
    g.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pkl")
    add_key_value_option(
        g, "--env-kwargs", "SurfTrack-v0 kwarg, value as YAML, e.g. 'realism:ideal' (repeatable)"
    )
    add_plant_argument(g, default="servo")
    g.add_argument("--no-progress", action="store_true", help="no progress bar")


def settings_from_args(args: argparse.Namespace) -> CmaSettings:
    """:class:`CmaSettings` of the parsed options."""
    return CmaSettings(
        budget=args.budget, popsize=args.popsize, sigma0=args.sigma0, seed=args.cma_seed
    )


def search_main(
    prog: str,
    parser: argparse.ArgumentParser,
    argv: list[str] | None,
    config: Callable[[argparse.Namespace], Any],
    optimize: Callable[..., dict[str, Any]],
    out_of: Callable[[argparse.Namespace], Path],
    errors: tuple[type[Exception], ...],
    best_file: str,
    test_summary: Callable[[dict[str, Any]], str],
) -> int:
    """The body both optimisation commands share: parse ``argv``, set up logging, run
    ``optimize(config(args), out, …)`` and map bad input (``errors``) to exit status 2, Ctrl-C
    to 130 (saying where the best so far, ``best_file``, is); on success print
    ``test_summary(result)`` when the result has an out-of-sample check, then the path of
    ``best_file``.

    Returns:
        The exit status.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    configure_logging_from(args, timestamps=False)
    command = shlex.join(["python", f"train/{prog}", *argv])
    out = out_of(args)
    try:
        with sigterm_as_interrupt():
            res = optimize(
                config(args),
                out,
                jobs=args.jobs,
                ray=args.ray,
                progress=not args.no_progress,
                resume=args.resume,
                command=command,
            )
    except errors as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        what = best_file.removesuffix(".json")
        print(
            f"\ninterrupted: the best {what} so far is {out / best_file}; continue with --resume",
            file=sys.stderr,
        )
        return 130
    if res.get("test"):
        print(test_summary(res))
    print(out / best_file)
    return 0


def append_jsonl(path: Path, record: Mapping[str, Any]) -> None:
    """Append one JSON line (the per-generation progress file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a", encoding="utf-8") as fh:
        fh.write(json.dumps(to_jsonable(dict(record)), allow_nan=False) + "\n")


def write_json(path: Path, doc: Mapping[str, Any]) -> None:
    """Write a JSON document atomically."""
    atomic_write_text(path, json.dumps(to_jsonable(dict(doc)), indent=2, allow_nan=False) + "\n")


def best_start(
    start_eps: float | None,
    start_grid: Sequence[float],
    costs_of: Callable[[list[float]], list[float]],
    cost_key: str,
    note: str,
) -> dict[str, Any]:
    """The start of a search: the best fixed ε of ``start_grid`` (or ``start_eps`` alone), its
    cost under ``cost_key`` and the whole grid (``costs_of`` gives the costs of a list of ε)."""
    grid = [start_eps] if start_eps is not None else list(start_grid)
    costs = costs_of(grid)
    i = int(np.argmin(costs))
    return {
        "eps": float(grid[i]),
        cost_key: costs[i],
        "grid": [{"eps": float(e), cost_key: c} for e, c in zip(grid, costs, strict=True)],
        "note": note,
    }


class SearchOptions(TypedDict, total=False):
    """How an optimisation runs: the keywords of :func:`run_search` and of the optimisers built
    on it (each optional).

    Keys:
        jobs: worker processes for the episodes (1, the default: in this process).
        ray: run the episodes on Ray (:class:`agents.pools.ExecutorSpec`; default None: no).
        progress: show a progress bar over the generations (default True).
        resume: continue from the checkpoint in the output folder (default False).
        command: the command line, recorded in the result and the best file (default "").
    """

    jobs: int
    ray: str | None
    progress: bool
    resume: bool
    command: str


@dataclass(frozen=True)
class SearchRun:
    """One optimisation in progress, as :func:`run_search` hands it to the search.

    Attributes:
        pool: the episode pool.
        result: the result document, for the search to fill (written whatever happens).
        out_dir: the output folder, which holds the files below.
        best_path: the best candidate so far (``rule.json``, ``schedule.json``).
        progress, resume, command: the run's :class:`SearchOptions`.
    """

    pool: EpisodePool
    result: dict[str, Any]
    out_dir: Path
    best_path: Path
    progress: bool
    resume: bool
    command: str

    @property
    def checkpoint_path(self) -> Path:
        """The CMA-ES checkpoint (written per generation)."""
        return self.out_dir / CHECKPOINT_FILE

    @property
    def progress_path(self) -> Path:
        """One JSON line per generation."""
        return self.out_dir / PROGRESS_FILE

    @property
    def result_path(self) -> Path:
        """The result document."""
        return self.out_dir / RESULT_FILE

    @property
    def resuming(self) -> bool:
        """The search continues from a checkpoint (``resume`` and there is one)."""
        return self.resume and self.checkpoint_path.exists()


def run_search(
    out_dir: Path,
    result_format: str,
    objective: str,
    details: Mapping[str, Any],
    best_file: str,
    search: Callable[[SearchRun], None],
    *,
    jobs: int = 1,
    ray: str | None = None,
    progress: bool = True,
    resume: bool = False,
    command: str = "",
) -> dict[str, Any]:
    """The frame of an optimisation in `out_dir` (:mod:`agents.searches.rule_opt`,
    :mod:`agents.searches.schedule_opt`): the result document — format, status, command, objective,
    `details` and the names of its files — with the start of the run being continued when
    resuming, then ``search(run)`` (a :class:`SearchRun` over a pool of `jobs` workers), which
    fills it; the document is written with its status and wall time however the search ends
    (:func:`recorded_run`).

    Args:
        best_file: the name of the best candidate's file (its stem names it in ``files``).

    Returns:
        The result document.
    """
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    result: dict[str, Any] = {
        "format": result_format,
        "status": "running",
        "command": command,
        "objective": objective,
        **details,
        "files": {
            Path(best_file).stem: best_file,
            "checkpoint": CHECKPOINT_FILE,
            "progress": PROGRESS_FILE,
        },
    }
    result_path = out_dir / RESULT_FILE
    restore_start(result, result_path, resume)
    with EpisodePool(jobs, ray) as pool, recorded_run(result, result_path, t0):
        result["executor"] = pool.executor  # where the episodes ran (provenance)
        search(SearchRun(pool, result, out_dir, out_dir / best_file, progress, resume, command))
    return result


def cma_record(
    state: CmaState, episodes_per_eval: int, best_key: str, *, sigma: bool = False
) -> dict[str, Any]:
    """The result document's ``cma`` entry: generations, evaluations, episodes, the best cost
    (under `best_key`) and its generation, CMA-ES's final step size (with `sigma`) and why it
    stopped."""
    rec: dict[str, Any] = {
        "generations": state.generation,
        "evals": state.evals,
        "episodes": state.evals * episodes_per_eval,
        best_key: state.best_f,
        "best_generation": state.best_generation,
    }
    if sigma:
        rec["sigma"] = float(state.es.sigma)
    rec["stop"] = state.stop
    return rec


def restore_start(result: dict[str, Any], result_path: Path, resume: bool) -> None:
    """On ``resume``, take the start of the run being continued from its ``result.json``."""
    if resume and result_path.exists():
        result["start"] = json.loads(result_path.read_text()).get("start")


def best_saver(
    make: Callable[..., Any], path: Path, cost_key: str, command: str, objective: str, **source: Any
) -> Callable[[np.ndarray, float, int], None]:
    """``save(x, cost, generation)``: write ``make(x, **provenance)`` (a rule or a schedule) to
    ``path``, the provenance being the command, the objective, the cost under ``cost_key``, the
    generation and ``source``."""

    def save(x: np.ndarray, cost: float, generation: int) -> None:
        prov = {"command": command, "objective": objective, cost_key: cost}
        make(x, **prov, generation=generation, **source).save(path)

    return save


def generation_recorder(
    save: Callable[[np.ndarray, float, int], None],
    result: dict[str, Any],
    progress_path: Path,
    result_path: Path,
) -> Callable[[CmaState, bool], None]:
    """The ``on_generation`` of :func:`run_cma`: ``save`` the best when it improved, append the
    generation to ``progress.jsonl`` and rewrite ``result.json``."""

    def on_generation(state: CmaState, improved: bool) -> None:
        if improved:
            save(state.best_x, state.best_f, state.best_generation)
        h = state.history[-1]
        append_jsonl(progress_path, h)
        result["cma"] = {**h, "best_generation": state.best_generation}
        write_json(result_path, result)

    return on_generation


@contextmanager
def recorded_run(result: dict[str, Any], result_path: Path, t0: float) -> Iterator[None]:
    """Mark ``result`` finished when the block returns, interrupted on Ctrl-C (re-raised), and
    write it with its wall time (since ``perf_counter()`` ``t0``) whatever happens."""
    try:
        yield
        result["status"] = "finished"
    except KeyboardInterrupt:
        result["status"] = "interrupted"
        raise
    finally:
        result["wall_s"] = time.perf_counter() - t0
        write_json(result_path, result)


def scores_summary(scores: Sequence[EpisodeScore]) -> dict[str, Any]:
    """Per-seed variances, costs and their mean, terminations (for result files)."""
    costs = [s.cost_n2 for s in scores]
    return {
        "seeds": [s.seed for s in scores],
        "var_n2": [s.var_n2 for s in scores],
        "mean_n": [s.mean_n for s in scores],
        "cost_n2": costs,
        "mean_cost_n2": float(np.mean(costs)) if costs else None,
        "terminated": sum(s.terminated for s in scores),
    }


def to_dict(obj: Any) -> dict[str, Any]:
    """A dataclass as a JSON-able dict."""
    return to_jsonable(dataclasses.asdict(obj))
