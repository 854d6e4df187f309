"""One command from an identification pass's logs to the files a cell drives
(``surftrack-tune-cell``, issue 33 item 5): identify, refuse a no-go, tune for the identified
cell, export, and predict the variance on it as an 80 % interval.

Steps, each written into the output folder ``DIR`` (docs/identification.md, "From the logs to
deployable files"):

1. **posterior** — ``surftrack-identify LOG…`` (:mod:`agents.identify`, into ``DIR/identify/``)
   or a given posterior file (``--posterior FILE``); either is copied to ``DIR/posterior.json``.
   A no-go posterior (:meth:`~surftrack_env.posterior_file.Posterior.require_go`) is refused
   here, before anything is written (:class:`NoGoError`: its verdict and the safe setting per
   part, :func:`safe_setting_advice`); so is a ``DIR`` that holds another posterior's tuning.
2. **select** — per part (``profiles``), the **robust fixed setting on posterior draws**: the
   grid ``eps_grid`` × ``kp_grid`` on ``select_cells`` cells drawn from the posterior (each one
   whole sample, :meth:`Posterior.draws`, seed ``cell_seed``) × ``seeds`` episode seeds, through
   the evaluation's executor and episodes (:class:`agents.evaluation.pipeline.Runner`,
   :func:`agents.evaluation.cells.cell_jobs`), chosen by
   :func:`agents.evaluation.cells.robust_choice` (the fewest stops, then the lowest worst
   seed-mean variance over the draws). A part on which no grid point survives every draw gets no
   file (it cannot be backed). Written: ``DIR/fixed_<part>.json`` (+ ``.csv``), the setting as
   a constant ``surftrack-gain-schedule/1`` (``surftrack-drive --schedule``; the same numbers as
   ``--eps/--kp/--ki/--kd``, given in the README).
3. **schedule** (``schedule=True``) — per part the CMA-ES knot schedule
   (:func:`agents.searches.schedule_opt.optimize_schedule`), each candidate scored on
   ``schedule_cells`` posterior draws; its work folder ``DIR/work/cma_<part>/`` keeps the CMA
   checkpoint, so an interrupted search resumes. Written: ``DIR/schedule_<part>.json`` (+ ``.csv``).
4. **finetune** (``finetune=RUN``) — the learned tuner fine-tuned on the posterior's cells
   (:func:`agents.training.run.train` with ``randomization: posterior:DIR/posterior.json``, the
   run's parts kept; ``DIR/work/finetune_<key>/``, an interrupted run resumed), its best model exported
   per part as ``DIR/policy_<part>.onnx`` + ``.json`` (:func:`agents.export.export_onnx`; the
   gain mapping is the part's settings').
5. **predict** — every exported file run on ``predict_cells`` *other* posterior draws (seed
   ``cell_seed + 1``; draw i with its own episode seeds, so sensor noise varies too) and on the
   MAP cell, through the same evaluation pipeline; per part and file the 10th–90th percentile of
   the episodes' track-phase variance of F_n (:func:`predicted_interval`), the stops apart.
   Written: ``DIR/prediction.json`` (:data:`PREDICTION_SCHEMA`) and ``DIR/README.md`` (what to
   drive, the ``surftrack-drive`` command lines, the intervals).

**Idempotent and resumable.** Each step records ``DIR/steps/<step>.json`` after its files are
complete (every file atomic, :func:`~surftrack_env.common.files.atomic_path`), with the hash of
what it was computed from (the posterior's sha256, the step's settings, the profiles' and the
upstream files' sha256) and each output's sha256. A re-run skips a step whose record matches and
whose files are intact; a step whose inputs changed runs again (its old files removed first, and
the prediction with it). Ctrl-C keeps the finished steps (and a CMA search's checkpoint, a
fine-tuning's checkpoint, the identification's simulations); a re-run resumes.

**Cost** (the knobs' defaults; 2 shared cores, servo plant): ``eps_grid`` 7 × ``kp_grid`` 3 ×
``select_cells`` 8 × 1 seed × 2 parts = 336 episodes of ≈ 0.2–0.25 s on an idle core, ``predict_cells`` 16 (+ the
MAP cell's 3 seeds) per file and part; the whole default command (no schedule, no fine-tuning)
took 2 min 35 s with ``jobs=2`` on the loaded development machine. ``schedule`` adds
≈ ``schedule_budget`` (rounded up to whole generations) × ``schedule_cells`` episodes per part,
``finetune`` ``finetune_timesteps`` decisions of PPO; with both the estimate is ≈ 9–10 min
(docs/identification.md, "From the logs to deployable files").
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import logging
import math
import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from surftrack_env.cells import CELL_DRAW_SEED
from surftrack_env.common.files import atomic_write_bytes, atomic_write_text, sha256_file, slug
from surftrack_env.common.jsonio import to_jsonable
from surftrack_env.common.limits import COUNT, Interval, Limit, LimitedConfig
from surftrack_env.experiments import settings_for
from surftrack_env.posterior_file import Posterior, PosteriorFileError, read_posterior_file
from surftrack_env.profiles import Profile
from surftrack_env.tuners.fixed import GainPoint
from surftrack_env.tuning import TuningLimits

log = logging.getLogger(__name__)

__all__ = [
    "DEFAULT_FINETUNE_RUN",
    "PREDICTION_SCHEMA",
    "STEPS",
    "NoGoError",
    "StepBook",
    "StepFailedError",
    "TuneCellConfig",
    "TuneCellError",
    "TuneCellResult",
    "predicted_interval",
    "safe_setting_advice",
    "tune_cell",
]

#: prediction.json's schema
PREDICTION_SCHEMA = "surftrack-tune-cell/1"
#: a step record's schema (``DIR/steps/<step>.json``)
STEP_SCHEMA = "surftrack-tune-cell-step/1"
#: folded into every step's key: raise it when a step computes something else from the same
#: inputs, so that an output folder of the older code is recomputed, not skipped
STEP_VERSION = 2
#: the steps, in order
STEPS: tuple[str, ...] = ("posterior", "select", "schedule", "finetune", "predict")
#: the shipped tuner (a run folder: config.yml, model.zip, vecnormalize.pkl) ``--finetune``
#: starts from when given without a run
DEFAULT_FINETUNE_RUN = Path(__file__).resolve().parents[1] / "assets" / "tuners" / "ppo_plausible"
#: the first episode seed of the prediction (apart from the selection's 0 … seeds − 1)
PREDICT_SEED = 1000
#: episode seeds on the MAP cell in the prediction
MAP_SEEDS = 3
#: the interval's coverage: the 10th to the 90th percentile
LEVEL = 0.8
#: env kwargs the command sets itself
RESERVED_ENV_KEYS = ("profile", "action_mode", "randomize", "randomization", "tuning_limits")
#: the label of each exported kind in the prediction and the README
KIND_LABELS = {"fixed": "robust fixed", "schedule": "CMA schedule", "policy": "fine-tuned tuner"}


class TuneCellError(ValueError):
    """Bad input to ``surftrack-tune-cell`` (files, options, an output folder of another cell),
    or a step that cannot finish; the message says what to do."""


class StepFailedError(TuneCellError):
    """A step could not finish on valid input (no setting survives, an export or a search
    failed); the finished steps are kept."""


class NoGoError(TuneCellError):
    """The posterior is a no-go: nothing deployable is emitted; the message gives its verdict
    and the safe setting per part."""


_POSITIVE_COUNT = Interval(1, 100_000, integer=True)


@dataclass(frozen=True)
class TuneCellConfig(LimitedConfig, error=TuneCellError, prefix="TuneCellConfig."):
    """What ``surftrack-tune-cell`` does (module docstring); the counts are its budget knobs.

    Attributes:
        profiles: the parts to tune for (profile specs: ``exp1``, ``exp2``, a CSV path,
            ``validation:3`` …; a set's name gives its parts).
        eps_grid, kp_grid: the fixed grid of the robust choice (ε absolute; K_p × the part's
            base gain; K_i, K_d at the base), inside :class:`~surftrack_env.tuning.TuningLimits`.
        select_cells: posterior draws the robust fixed setting is chosen on.
        predict_cells: other posterior draws the prediction runs on (its interval's samples ×
            ``seeds``).
        seeds: episode seeds per cell (selection: 0 … seeds − 1; prediction: seeds of its own).
        cell_seed: the seed of the selection's draws (the prediction's: ``cell_seed + 1``).
        schedule: also search the CMA schedule per part; schedule_budget: candidate evaluations
            per part; schedule_cells: posterior draws each candidate is scored on; knots: the
            schedule's knots; popsize: candidates per generation (None: cma's default).
        finetune: the run folder (or model ``.zip``) of a trained tuner to fine-tune on the
            posterior (None: no fine-tuning; the run's parts kept); finetune_timesteps: its
            decisions; finetune_eval_cells: posterior draws its best model is selected on,
            with the parts tuned for (``profiles``).
        identify_simulations: the identification's training simulations (None: its default,
            :class:`agents.identify.pipeline.IdentifyConfig`); sims: its simulation stores'
            folder (None: its default, ``runs/identify/sims``: shared, so a further log reuses
            them).
        plant: ``servo`` (fast, the default) or ``pybullet``.
        jobs: worker processes of the episodes.
        env_kwargs: further ``SurfTrack-v0`` kwargs (``dx_mm``, ``cell`` …; not those of
            :data:`RESERVED_ENV_KEYS`).
    """

    LIMITS: ClassVar[Mapping[str, Limit]] = {
        "select_cells": _POSITIVE_COUNT,
        "predict_cells": Interval(2, 100_000, integer=True),
        "seeds": _POSITIVE_COUNT,
        "cell_seed": COUNT,
        "schedule_budget": _POSITIVE_COUNT,
        "schedule_cells": _POSITIVE_COUNT,
        "knots": Interval(2, 50, integer=True),
        "finetune_timesteps": _POSITIVE_COUNT,
        "finetune_eval_cells": _POSITIVE_COUNT,
        "identify_simulations": Interval(50, 10**6, integer=True, optional=True),
        "jobs": _POSITIVE_COUNT,
    }

    profiles: tuple[str, ...] = ("exp1", "exp2")
    eps_grid: tuple[float, ...] = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6)
    kp_grid: tuple[float, ...] = (0.7, 0.85, 1.0)
    select_cells: int = 8
    predict_cells: int = 16
    seeds: int = 1
    cell_seed: int = CELL_DRAW_SEED
    schedule: bool = False
    schedule_budget: int = 60
    schedule_cells: int = 4
    knots: int = 8
    popsize: int | None = None
    finetune: str | None = None
    finetune_timesteps: int = 8000
    finetune_eval_cells: int = 2
    identify_simulations: int | None = None
    sims: str | None = None
    plant: str = "servo"
    jobs: int = 1
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.profiles or not all(str(p).strip() for p in self.profiles):
            raise TuneCellError("--profiles: give one or more parts (exp1, exp2, a CSV path …)")
        lim = TuningLimits()
        for name, values, (lo, hi) in (
            ("--grid", self.eps_grid, lim.eps),
            ("--kp-grid", self.kp_grid, lim.kp_scale),
        ):
            if not values:
                raise TuneCellError(f"{name}: give at least one value")
            bad = [v for v in values if not (math.isfinite(v) and lo <= v <= hi)]
            if bad:
                raise TuneCellError(
                    f"{name}: {bad} outside the tuning limit [{lo:g}, {hi:g}] "
                    "(surftrack_env/tuning.py TuningLimits): a setting there cannot be written "
                    "as a schedule the driver accepts"
                )
        if len(self.eps_grid) * len(self.kp_grid) < 2:
            raise TuneCellError("--grid × --kp-grid: give at least two settings to choose from")
        bad = sorted(k for k in RESERVED_ENV_KEYS if k in self.env_kwargs)
        if bad:
            raise TuneCellError(
                f"--env-kwargs may not set {bad}: the parts are --profiles, the cells the "
                "posterior's, the limits the declared ones"
            )
        if self.plant not in ("servo", "pybullet"):
            raise TuneCellError(f"--plant must be servo or pybullet, got {self.plant!r}")
        if self.popsize is not None and not (isinstance(self.popsize, int) and self.popsize >= 2):
            raise TuneCellError(f"--popsize must be an integer ≥ 2, got {self.popsize!r}")

    @property
    def points(self) -> list[GainPoint]:
        """The grid of the robust choice (sorted)."""
        return sorted({GainPoint(e, k) for e in self.eps_grid for k in self.kp_grid})

    def env(self) -> dict[str, Any]:
        """The env kwargs of every episode (``plant`` set)."""
        return {**dict(self.env_kwargs), "plant": self.plant}


# ------------------------------------------------------------------------------ step records


def _digest(obj: Any) -> str:
    text = json.dumps(to_jsonable(obj), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


class StepBook:
    """The step records of one output folder (``DIR/steps/<step>.json``).

    A record holds the hash of the step's inputs (``key``), its outputs (paths relative to
    ``DIR``, with their sha256), a free ``record`` and the step's wall time; it is written
    (atomically) only once every output is complete.
    """

    def __init__(self, out_dir: Path) -> None:
        self.out_dir = Path(out_dir)
        self.dir = self.out_dir / "steps"

    def path(self, step: str) -> Path:
        """The record file of ``step``."""
        return self.dir / f"{step}.json"

    def read(self, step: str) -> dict[str, Any] | None:
        """The record of ``step`` as written, None if absent or unreadable."""
        try:
            doc = json.loads(self.path(step).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        return doc if isinstance(doc, dict) and doc.get("schema") == STEP_SCHEMA else None

    def done(self, step: str, key: Mapping[str, Any]) -> dict[str, Any] | None:
        """The record of ``step`` if it was computed from ``key`` and every output it lists
        is there with its sha256; else None."""
        doc = self.read(step)
        if doc is None or doc.get("key_sha256") != _digest({"version": STEP_VERSION, **key}):
            return None
        for rel, sha in (doc.get("outputs") or {}).items():
            p = self.out_dir / rel
            if not p.is_file() or sha256_file(p) != sha:
                log.warning("step %s: %s is missing or changed since it was written", step, rel)
                return None
        return doc

    def invalidate(self, step: str) -> None:
        """Remove the record of ``step`` and the outputs it lists (before it runs again)."""
        doc = self.read(step)
        self.path(step).unlink(missing_ok=True)
        for rel in (doc or {}).get("outputs") or {}:
            (self.out_dir / rel).unlink(missing_ok=True)

    def finish(
        self,
        step: str,
        key: Mapping[str, Any],
        outputs: Sequence[Path],
        record: Mapping[str, Any],
        wall_s: float,
    ) -> dict[str, Any]:
        """Write the record of ``step`` (its outputs complete) and return it."""
        doc = {
            "schema": STEP_SCHEMA,
            "step": step,
            "finished": _now(),
            "wall_s": round(float(wall_s), 2),
            "key_sha256": _digest({"version": STEP_VERSION, **key}),
            "key": to_jsonable(key),
            "outputs": {
                str(Path(p).resolve().relative_to(self.out_dir.resolve())): sha256_file(p)
                for p in outputs
            },
            "record": to_jsonable(record),
        }
        atomic_write_text(self.path(step), json.dumps(doc, indent=2, allow_nan=False) + "\n")
        return doc


# ------------------------------------------------------------------------------ the result


@dataclass
class TuneCellResult:
    """What :func:`tune_cell` did.

    Attributes:
        out_dir: the output folder.
        posterior: the posterior tuned for (``DIR/posterior.json``).
        steps: step → ``{"status": "done" | "skipped" | "off", "wall_s"}``.
        prediction: the ``prediction.json`` document.
        files: the deployable files written (paths).
    """

    out_dir: Path
    posterior: Posterior
    steps: dict[str, dict[str, Any]]
    prediction: dict[str, Any]
    files: list[Path]


@dataclass(frozen=True)
class _Part:
    """One part to tune for: the spec it was named by (a CSV path absolute) and its profile."""

    spec: str
    profile: Profile

    @property
    def name(self) -> str:
        return self.profile.name

    @property
    def slug(self) -> str:
        return slug(self.profile.name)


def _resolve_parts(specs: Sequence[str]) -> list[_Part]:
    """The parts of ``specs`` (comma-separated specs; a set gives its members as ``set:i``)."""
    from surftrack_env.profiles import ProfileError

    from .evaluation.pipeline import resolve_profiles

    out: list[_Part] = []
    seen: set[str] = set()
    for group in specs:
        for tok in (t.strip() for t in str(group).split(",")):
            if not tok:
                continue
            try:
                profs = resolve_profiles([tok])
            except ProfileError as exc:
                raise TuneCellError(f"--profiles: {exc}") from None
            several = len(profs) > 1
            for i, p in enumerate(profs):
                spec = f"{tok}:{i}" if several else tok
                if Path(tok).suffix.lower() == ".csv":
                    spec = str(Path(tok).resolve())
                if p.sha256 in seen:
                    continue
                seen.add(p.sha256)
                out.append(_Part(spec, p))
    if len({p.slug for p in out}) < len(out):
        raise TuneCellError(
            f"--profiles: two parts share a file name ({[p.name for p in out]}); rename one"
        )
    return out


def _settings(cfg: TuneCellConfig, part: _Part) -> str:
    return settings_for(str(cfg.env_kwargs.get("settings", "auto")), part.name)


# ------------------------------------------------------------------------------ advice


def safe_setting_advice(profiles: Sequence[str]) -> str:
    """What to drive without a cell's tuning (a no-go, or a part no setting survives): per part
    the shipped tuner trained across the plausible set (under the force guard), or the plausible
    set's fair robust fixed choice (``surftrack-evaluate``), as command lines."""
    onnx = DEFAULT_FINETUNE_RUN / "policy.onnx"
    lines = [
        "the safe setting (chosen for every plausible cell, not for this one):",
    ]
    for p in profiles:
        lines.append(f"  surftrack-drive --profile {p} --onnx {onnx} --dry-run")
    joined = ",".join(profiles)
    lines.append(
        "  or the plausible set's fair robust fixed choice, row 'robust fixed[other cells]' of: "
        f"surftrack-evaluate --profiles {joined} --grid 0:0.6:0.1 --kp-grid 0.7,0.85,1 "
        "--cells 8 --cell-set plausible --plant servo --out runs/eval_plausible"
    )
    return "\n".join(lines)


# ------------------------------------------------------------------------------ step 1


def _read_posterior(path: Path, where: str) -> Posterior:
    if not path.exists():
        raise TuneCellError(f"{where} {path}: no such file; give a surftrack-posterior/1 file")
    try:
        return read_posterior_file(path)
    except PosteriorFileError as exc:
        raise TuneCellError(f"{where}: {exc}") from None


def _identify(logs: Sequence[Path], out: Path, cfg: TuneCellConfig, command: str) -> Path:
    """Run the identification (``surftrack-identify``: :func:`agents.identify.pipeline.identify`
    and :func:`agents.identify.report.write_outputs`) on ``logs`` into ``out``; its posterior
    file's path (written whatever the verdict; the go check is the caller's)."""
    from dataclasses import replace

    from .identify.pipeline import IdentifyConfig, IdentifyInputError, identify
    from .identify.report import write_outputs
    from .pools import ExecutorError, ExecutorSpec, open_executor

    icfg = IdentifyConfig()
    if cfg.identify_simulations is not None:
        icfg = replace(icfg, simulations=cfg.identify_simulations)
    if cfg.sims is not None:
        icfg = replace(icfg, root=Path(cfg.sims))
    try:
        ident = identify(
            [str(p) for p in logs], icfg, lambda: open_executor(ExecutorSpec(jobs=cfg.jobs))
        )
        paths = write_outputs(ident, out, command=command, ppc=icfg.ppc)
    except (IdentifyInputError, ExecutorError, ValueError) as exc:
        # the identification's bad input (a log of another pass, without contact, truncated …)
        raise TuneCellError(f"LOG: {exc}") from None
    path = Path(paths["posterior"])
    if not path.is_file():
        raise StepFailedError(f"the identification wrote no posterior file ({path})")
    log.info("posterior: %s (report %s)", path, paths.get("report"))
    return path


def _posterior_step(
    book: StepBook,
    cfg: TuneCellConfig,
    parts: Sequence[_Part],
    logs: Sequence[Path],
    posterior: Path | None,
    command: str,
) -> tuple[Posterior, str]:
    """Step 1 (module docstring): the posterior, go-checked, as ``DIR/posterior.json``."""
    out = book.out_dir
    target = out / "posterior.json"
    t0 = time.perf_counter()
    if posterior is not None:
        post = _read_posterior(Path(posterior), "--posterior")
        key = {"source": "file", "sha256": post.sha256}
    else:
        missing = [str(p) for p in logs if not Path(p).is_file()]
        if missing:
            raise TuneCellError(f"LOG: no such file: {', '.join(missing)}")
        key = {
            "source": "logs",
            "logs": sorted(sha256_file(p) for p in logs),
            "simulations": cfg.identify_simulations,
            "sims": cfg.sims,
        }
        prev = book.done("posterior", key)
        if prev is not None and target.is_file():
            post = _read_posterior(target, str(target))
        else:
            path = _identify(logs, out / "identify", cfg, command)
            post = _read_posterior(path, "surftrack-identify")
    try:
        post.require_go("surftrack-tune-cell")
    except PosteriorFileError as exc:
        raise NoGoError(
            f"{exc}\nNothing deployable was written. Drive "
            + safe_setting_advice([p.spec for p in parts])
        ) from None
    if target.is_file():
        have = sha256_file(target)
        if have != post.sha256:
            raise TuneCellError(
                f"--out {out}: it holds the tuning of another posterior ({target}, sha256 "
                f"{have[:12]}… vs {str(post.sha256)[:12]}…); give another --out, or remove "
                "the folder to tune it again"
            )
    status = "skipped" if book.done("posterior", key) is not None else "done"
    if status == "done":
        if not target.is_file():
            src = post.path if post.path is not None else target
            atomic_write_bytes(target, Path(src).read_bytes())
        book.finish("posterior", key, [target], post.record(), time.perf_counter() - t0)
    return read_posterior_file(target), status


# ------------------------------------------------------------------------------ step 2


def _eval_config(cfg: TuneCellConfig, parts: Sequence[_Part], out: Path) -> Any:
    from .evaluation.pipeline import EvalConfig

    return EvalConfig(
        profiles=[p.profile for p in parts],
        controllers=[],
        env_kwargs=cfg.env(),
        jobs=cfg.jobs,
        out_dir=out / "work",
    )


def _run_jobs(
    cfg: TuneCellConfig,
    parts: Sequence[_Part],
    out: Path,
    jobs: Sequence[Any],
    desc: str,
    progress: bool,
) -> dict[tuple[str, str, str], list[Any]]:
    """Run evaluation jobs; (part, cell label, controller label) → the rows, one per seed."""
    from .evaluation.pipeline import Runner

    ecfg = _eval_config(cfg, parts, out)
    partial = out / "work" / f"{slug(desc)}.partial.jsonl"
    by: dict[tuple[str, str, str], list[Any]] = {}
    with Runner(ecfg, partial, progress) as runner:
        runner.run(jobs, desc)
        for j in jobs:
            row = runner.result(j).row.replace(controller=j.spec.label, role=j.spec.role)
            by.setdefault((j.profile.name, str(j.cell), j.spec.label), []).append(row)
    failed = [r for rows in by.values() for r in rows if r.error]
    if failed:  # counted as stops (never chosen, never predicted), but said apart
        log.warning(
            "%s: %d of %d episodes failed (counted as stops), e.g. %s on %s: %s",
            desc, len(failed), len(jobs), failed[0].controller, failed[0].profile, failed[0].error,
        )  # fmt: skip
    partial.unlink(missing_ok=True)
    return by


def _stops(rows: Sequence[Any]) -> int:
    return sum(bool(r.terminated) or r.var_n2 is None for r in rows) if rows else 1


def _worst(rows_per_cell: Sequence[Sequence[Any]]) -> float | None:
    vals = [
        float(np.mean([r.var_n2 for r in rows]))
        for rows in rows_per_cell
        if rows and not _stops(rows)
    ]
    return max(vals) if vals else None


def _fixed_schedule(
    cfg: TuneCellConfig, part: _Part, point: GainPoint, command: str, post: Posterior
) -> Any:
    """The constant gain schedule of ``point`` on ``part`` (its settings' base gains, F_d and
    feed as the env sets them)."""
    from surftrack_env.tuners.schedule import GainSchedule

    from .searches.cma_search import to_dict
    from .searches.schedule_opt import probe_cell

    limits = TuningLimits()
    info = probe_cell(
        part.profile,
        {**cfg.env(), "randomize": False, "tuning_limits": to_dict(limits)},
        "eps_gains",
    )
    b = info.base
    prof = part.profile
    mode = "eps" if point.unit_gains else "eps_gains"
    two = np.ones(2)
    digest = hashlib.sha256(
        json.dumps({"point": to_jsonable(point), "posterior": post.sha256}).encode()
    ).hexdigest()
    return GainSchedule(
        x_mm=np.array([prof.contact_start_mm, prof.contact_end_mm]),
        eps=two * point.eps,
        kp=two * b.kp * (point.kp_scale if mode == "eps_gains" else 1.0),
        ki=two * b.ki * (point.ki_scale if mode == "eps_gains" else 1.0),
        kd=two * b.kd * (point.kd_scale if mode == "eps_gains" else 1.0),
        action_mode=mode,
        base_gains=b,
        limits=limits,
        profile_name=prof.name,
        profile_sha256=prof.sha256,
        force_d_n=info.force_d_n,
        dx_mm=info.dx_mm,
        dt_s=info.dt_s,
        decision_interval=info.decision_interval,
        contact_mm=(prof.contact_start_mm, prof.contact_end_mm),
        source_model_sha256=digest,
        export_command=command,
        processing={
            "method": "robust fixed setting on posterior draws (surftrack-tune-cell)",
            "point": point.label,
            "reduction": "constant over the contact range",
        },
        source={
            "method": "surftrack-tune-cell select",
            "model_sha256_is": "sha256 of the point and the posterior's sha256",
            "posterior_sha256": post.sha256,
            "point": to_jsonable(point),
        },
    )


def _select_step(
    book: StepBook,
    cfg: TuneCellConfig,
    parts: Sequence[_Part],
    post: Posterior,
    command: str,
    progress: bool,
) -> tuple[dict[str, Any], str]:
    """Step 2 (module docstring): the robust fixed setting per part; ``DIR/fixed_<part>.json``."""
    from .evaluation.cells import cell_jobs, robust_choice
    from .evaluation.controllers import ControllerSpec

    key = {
        "posterior": post.sha256,
        "parts": {p.name: p.profile.sha256 for p in parts},
        "points": [pt.label for pt in cfg.points],
        "select_cells": cfg.select_cells,
        "seeds": cfg.seeds,
        "cell_seed": cfg.cell_seed,
        "env": cfg.env(),
    }
    prev = book.done("select", key)
    if prev is not None:
        return prev, "skipped"
    book.invalidate("select")
    book.invalidate("predict")
    t0 = time.perf_counter()
    out = book.out_dir
    points = cfg.points
    cells = post.draws(cfg.select_cells, cfg.cell_seed, tag="select")
    specs = [ControllerSpec.fixed(pt, role="grid", label=f"grid:{pt.label}") for pt in points]
    seeds = list(range(cfg.seeds))
    ecfg = _eval_config(cfg, parts, out)
    jobs = [j for c in cells for j in cell_jobs(ecfg, [p.profile for p in parts], specs, seeds, c)]
    log.info(
        "select: %d settings × %d posterior draws × %d seed(s) × %d part(s) = %d episodes",
        len(points),
        len(cells),
        len(seeds),
        len(parts),
        len(jobs),
    )
    by = _run_jobs(cfg, parts, out, jobs, "select", progress)
    labels = [c.label for c in cells]
    chosen: dict[str, Any] = {}
    outputs: list[Path] = []
    for part in parts:
        pt = robust_choice(by, part.name, points, labels)
        table = {
            q.label: {
                "stops": sum(_stops(by.get((part.name, c, f"grid:{q.label}"), [])) for c in labels),
                "worst_var_n2": _worst(
                    [by.get((part.name, c, f"grid:{q.label}"), []) for c in labels]
                ),
            }
            for q in points
        }
        rec: dict[str, Any] = {"spec": part.spec, "settings": _settings(cfg, part), "grid": table}
        if pt is None or table[pt.label]["stops"]:
            rec["refused"] = (
                "no setting of the grid finishes on every posterior draw: none can be backed "
                "for this part; give a softer grid (--kp-grid 0.4,0.55,0.7) or drive the safe "
                "setting"
            )
            log.warning("select: %s: %s", part.name, rec["refused"])
        else:
            sched = _fixed_schedule(cfg, part, pt, command, post)
            path = out / f"fixed_{part.slug}.json"
            sched.save(path)
            outputs += [path, path.with_suffix(".csv")]
            b = sched.base_gains
            rec.update(
                point=to_jsonable(pt),
                label=pt.label,
                file=path.name,
                gains={
                    "eps": pt.eps,
                    "kp": b.kp * pt.kp_scale,
                    "ki": b.ki * pt.ki_scale,
                    "kd": b.kd * pt.kd_scale,
                },
                base_gains={"kp": b.kp, "ki": b.ki, "kd": b.kd},
                force_d_n=sched.force_d_n,
                dx_mm=sched.dx_mm,
            )
            log.info(
                "select: %s: %s (worst variance %.4g N² over %d posterior draws)",
                part.name,
                pt.label,
                table[pt.label]["worst_var_n2"],
                len(labels),
            )
        chosen[part.name] = rec
    if not outputs:
        raise StepFailedError(
            "no part has a fixed setting that finishes on every posterior draw; nothing can be "
            "backed. Drive " + safe_setting_advice([p.spec for p in parts])
        )
    record = {
        "parts": chosen,
        "cells": [c.to_dict() | {"label": c.label} for c in cells],
        "cell_samples": post.draw_indices(cfg.select_cells, cfg.cell_seed),
        "episodes": len(jobs),
    }
    return book.finish("select", key, outputs, record, time.perf_counter() - t0), "done"


# ------------------------------------------------------------------------------ step 3


def _schedule_step(
    book: StepBook,
    cfg: TuneCellConfig,
    parts: Sequence[_Part],
    post: Posterior,
    select: Mapping[str, Any],
    command: str,
    progress: bool,
) -> tuple[dict[str, Any] | None, str]:
    """Step 3 (module docstring): the CMA schedule per part on posterior draws."""
    if not cfg.schedule:
        return None, "off"
    from surftrack_env.tuners.schedule import GainSchedule

    from .searches.cma_search import CmaError, CmaSettings
    from .searches.schedule_opt import ScheduleOptConfig, ScheduleOptError, optimize_schedule

    todo = [p for p in parts if "file" in select["record"]["parts"][p.name]]
    key = {
        "posterior": post.sha256,
        "parts": {p.name: p.profile.sha256 for p in todo},
        "budget": cfg.schedule_budget,
        "cells": cfg.schedule_cells,
        "knots": cfg.knots,
        "popsize": cfg.popsize,
        "seeds": cfg.seeds,
        "cell_seed": cfg.cell_seed,
        "eps_grid": list(cfg.eps_grid),
        "env": cfg.env(),
    }
    prev = book.done("schedule", key)
    if prev is not None:
        return prev, "skipped"
    book.invalidate("schedule")
    book.invalidate("predict")
    t0 = time.perf_counter()
    out = book.out_dir
    cells = tuple(post.draws(cfg.schedule_cells, cfg.cell_seed, tag="posterior"))
    test = tuple(c.tagged("test") for c in post.draws(cfg.schedule_cells, cfg.cell_seed + 1))
    outputs: list[Path] = []
    record: dict[str, Any] = {"parts": {}}
    for part in todo:
        work = out / "work" / f"cma_{part.slug}"
        ocfg = ScheduleOptConfig(
            profile=part.spec,
            n_knots=cfg.knots,
            seeds=tuple(range(cfg.seeds)),
            test_seeds=tuple(PREDICT_SEED + i for i in range(cfg.seeds)),
            start_grid=tuple(cfg.eps_grid),
            settings=CmaSettings(budget=cfg.schedule_budget, popsize=cfg.popsize),
            env_kwargs=dict(cfg.env()),
            cells=cells,
            test_cells=test,
            cell_set=post.set_name,
        )
        resume = (work / "checkpoint.pkl").is_file()
        log.info(
            "schedule: %s: CMA-ES, %d evaluations%s",
            part.name,
            cfg.schedule_budget,
            " (resuming its checkpoint)" if resume else "",
        )
        try:
            res = optimize_schedule(
                ocfg, work, jobs=cfg.jobs, progress=progress, resume=resume, command=command
            )
        except (CmaError, ScheduleOptError) as exc:
            if not resume:
                raise TuneCellError(f"--schedule: {part.name}: {exc}") from None
            log.warning(
                "schedule: %s: the checkpoint does not resume (%s); starting again", part.name, exc
            )
            shutil.rmtree(work)
            res = optimize_schedule(ocfg, work, jobs=cfg.jobs, progress=progress, command=command)
        if res.get("status") != "finished":
            raise StepFailedError(f"--schedule: {part.name}: the search ended {res.get('status')}")
        sched = GainSchedule.load(work / "schedule.json", profile=part.profile)
        path = out / f"schedule_{part.slug}.json"
        sched.save(path)
        outputs += [path, path.with_suffix(".csv")]
        record["parts"][part.name] = {
            "file": path.name,
            "test": res.get("test"),
            "start": res.get("start"),
        }
    return book.finish("schedule", key, outputs, record, time.perf_counter() - t0), "done"


# ------------------------------------------------------------------------------ step 4


def _finetune_runs(root: Path) -> list[Path]:
    """The run folders under ``root`` with a config.yml, newest first."""
    if not root.is_dir():
        return []
    runs = [p for p in root.iterdir() if (p / "config.yml").is_file()]
    return sorted(runs, key=lambda p: (p / "config.yml").stat().st_mtime, reverse=True)


def _run_status(run: Path) -> tuple[str, int]:
    import yaml

    try:
        cfg = yaml.safe_load((run / "config.yml").read_text(encoding="utf-8")) or {}
    except (OSError, yaml.YAMLError):
        return "unreadable", 0
    tr = cfg.get("training") or {}
    return str(tr.get("status", "")), int(tr.get("num_timesteps") or 0)


def _finetune_step(
    book: StepBook,
    cfg: TuneCellConfig,
    parts: Sequence[_Part],
    post: Posterior,
    select: Mapping[str, Any],
    command: str,
    progress: bool,
) -> tuple[dict[str, Any] | None, str]:
    """Step 4 (module docstring): fine-tune on the posterior, export ONNX per part."""
    if cfg.finetune is None:
        return None, "off"
    from .export import ExportError, export_onnx, load_model
    from .training.run import TrainRequest, train
    from .training.sb3_factory import TrainConfigError
    from .training.sb3_tuner import ModelLoadError

    src = Path(cfg.finetune)
    if not src.exists():
        raise TuneCellError(f"--finetune {src}: no such run folder or model file")
    src_sha = {
        f.name: sha256_file(f)
        for f in (
            [src]
            if src.is_file()
            else sorted(src.glob("*.zip")) + sorted(src.glob("*.pkl")) + sorted(src.glob("*.yml"))
        )
    }
    todo = [p for p in parts if "file" in select["record"]["parts"][p.name]]
    key = {
        "posterior": post.sha256,
        "source": str(src.resolve()),
        "source_sha256": src_sha,
        "timesteps": cfg.finetune_timesteps,
        "eval_cells": cfg.finetune_eval_cells,
        "parts": {p.name: p.profile.sha256 for p in todo},
        "env": cfg.env(),
    }
    prev = book.done("finetune", key)
    if prev is not None:
        return prev, "skipped"
    book.invalidate("finetune")
    book.invalidate("predict")
    t0 = time.perf_counter()
    out = book.out_dir
    root = out / "work" / f"finetune_{_digest(key)[:8]}"
    env_kwargs = {
        **dict(cfg.env_kwargs),
        "randomization": f"posterior:{(out / 'posterior.json').resolve()}",
        "plant": cfg.plant,
    }
    freq = max(1, cfg.finetune_timesteps // 2)
    run_dir: Path | None = None
    for run in _finetune_runs(root):
        status, n = _run_status(run)
        if status == "finished" and n >= cfg.finetune_timesteps:
            run_dir = run
            log.info("finetune: %s finished earlier (%d decisions)", run, n)
            break
        if status == "interrupted":
            log.info("finetune: resuming %s (%d of %d decisions)", run, n, cfg.finetune_timesteps)
            req = TrainRequest(resume=str(run), progress_bar=progress, command=command)
            break
    else:
        req = TrainRequest(
            finetune=str(src),
            env_kwargs=env_kwargs,
            n_timesteps=cfg.finetune_timesteps,
            log_folder=str(root),
            eval_freq=freq,
            save_freq=freq,
            eval_cells=cfg.finetune_eval_cells,
            eval_profiles=[p.spec for p in todo],
            progress_bar=progress,
            command=command,
        )
    if run_dir is None:
        try:
            res = train(req)
        except TrainConfigError as exc:
            raise TuneCellError(f"--finetune: {exc}") from None
        if res.interrupted:
            raise KeyboardInterrupt(f"fine-tuning interrupted; its checkpoint is in {res.run_dir}")
        run_dir = Path(res.run_dir)
    outputs: list[Path] = []
    record: dict[str, Any] = {"run": str(run_dir), "parts": {}}
    try:
        m = load_model(run_dir, prefer_best=(run_dir / "best_model.zip").is_file())
        for part in todo:
            path = out / f"policy_{part.slug}.onnx"
            export_onnx(m, path, part.spec, overrides=dict(cfg.env_kwargs), command=command)
            outputs += [path, path.with_suffix(".json")]
            record["parts"][part.name] = {"file": path.name}
    except (ExportError, ModelLoadError) as exc:
        raise StepFailedError(f"--finetune: the export of {run_dir} failed: {exc}") from None
    record["model"] = str(m.model_path)
    return book.finish("finetune", key, outputs, record, time.perf_counter() - t0), "done"


# ------------------------------------------------------------------------------ step 5


def predicted_interval(values: Sequence[float], level: float = LEVEL) -> dict[str, float] | None:
    """The central ``level`` interval of ``values`` (variances [N²]): ``{"lo", "median",
    "hi"}`` at the (1 − level)/2 and (1 + level)/2 quantiles (linear interpolation); None
    without values."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return None
    a = (1.0 - level) / 2.0
    lo, med, hi = np.quantile(v, [a, 0.5, 1.0 - a])
    return {"lo": float(lo), "median": float(med), "hi": float(hi)}


def _drive_command(
    part: _Part, kind: str, file: Path, sched: Any | None, env_kwargs: Mapping[str, Any]
) -> str:
    """The ``surftrack-drive`` command line of one exported file (a schedule's F_d and feed as
    it records them; a policy's as the env kwargs set them, else the driver's defaults)."""
    from surftrack_env.paper import DX_MM

    flag = "--onnx" if kind == "policy" else "--schedule"
    cmd = f"surftrack-drive --profile {part.spec} {flag} {file}"
    force = sched.force_d_n if sched is not None else env_kwargs.get("force_d_n")
    dx = sched.dx_mm if sched is not None else env_kwargs.get("dx_mm")
    if force is not None:
        cmd += f" --force-d-n {float(force):g}"
    if dx is not None and not math.isclose(float(dx), DX_MM, rel_tol=1e-9):
        cmd += f" --dx-mm {float(dx):g}"
    return cmd


def _predict_step(
    book: StepBook,
    cfg: TuneCellConfig,
    parts: Sequence[_Part],
    post: Posterior,
    done: Mapping[str, Mapping[str, Any] | None],
    steps: Mapping[str, Mapping[str, Any]],
    progress: bool,
) -> tuple[dict[str, Any], list[Path], str]:
    """Step 5 (module docstring): the exported files on other posterior draws and the MAP
    cell; ``DIR/prediction.json`` and ``DIR/README.md``."""
    from surftrack_env.tuners.schedule import GainSchedule

    from .evaluation.cells import cell_jobs
    from .evaluation.controllers import ControllerSpec, preflight

    out = book.out_dir
    files: list[tuple[_Part, str, Path]] = []
    for kind, step in (("fixed", "select"), ("schedule", "schedule"), ("policy", "finetune")):
        doc = done.get(step)
        if doc is None:
            continue
        for part in parts:
            f = doc["record"]["parts"].get(part.name, {}).get("file")
            if f:
                files.append((part, kind, out / f))
    key = {
        "posterior": post.sha256,
        "files": {str(f.name): sha256_file(f) for _, _, f in files},
        "predict_cells": cfg.predict_cells,
        "seeds": cfg.seeds,
        "cell_seed": cfg.cell_seed,
        "env": cfg.env(),
    }
    prev = book.done("predict", key)
    if prev is not None:
        return json.loads((out / "prediction.json").read_text()), [f for *_, f in files], "skipped"
    book.invalidate("predict")
    t0 = time.perf_counter()
    specs = preflight(
        [
            ControllerSpec(
                kind="onnx" if kind == "policy" else "schedule",
                path=str(f),
                role="learned",
                label=f"{kind}:{part.name}",
            )
            for part, kind, f in files
        ]
    )
    draws = post.draws(cfg.predict_cells, cfg.cell_seed + 1, tag="predict")
    map_cell = post.map_cell()
    ecfg = _eval_config(cfg, parts, out)
    jobs = []
    map_seeds = [PREDICT_SEED - 1 - k for k in range(MAP_SEEDS)]
    for (part, _, _), spec in zip(files, specs, strict=True):  # each file on its own part
        for i, c in enumerate(draws):
            seeds = [PREDICT_SEED + i * cfg.seeds + k for k in range(cfg.seeds)]
            jobs += cell_jobs(ecfg, [part.profile], [spec], seeds, c)
        jobs += cell_jobs(ecfg, [part.profile], [spec], map_seeds, map_cell)
    log.info(
        "predict: %d file(s) × (%d posterior draws × %d seed(s) + the MAP cell × %d) = %d episodes",
        len(specs),
        len(draws),
        cfg.seeds,
        MAP_SEEDS,
        len(jobs),
    )
    by = _run_jobs(cfg, parts, out, jobs, "predict", progress)
    labels = [c.label for c in draws]
    sel = done["select"]["record"]["parts"]
    doc_parts: dict[str, Any] = {}
    for part in parts:
        entries = []
        for (p, kind, f), spec in zip(files, specs, strict=True):
            if p is not part:
                continue
            rows = [r for c in labels for r in by.get((part.name, c, spec.label), [])]
            fin = [r.var_n2 for r in rows if not r.terminated and r.var_n2 is not None]
            map_rows = by.get((part.name, map_cell.label, spec.label), [])
            map_fin = [r.var_n2 for r in map_rows if not r.terminated and r.var_n2 is not None]
            sched = GainSchedule.load(f, profile=part.profile) if kind != "policy" else None
            entries.append(
                {
                    "kind": kind,
                    "label": KIND_LABELS[kind],
                    "file": f.name,
                    "sha256": sha256_file(f),
                    "setting": sel[part.name].get("label") if kind == "fixed" else None,
                    "interval_var_n2": predicted_interval(fin),
                    "level": LEVEL,
                    "episodes": len(rows),
                    "stops": len(rows) - len(fin),
                    "map_cell_var_n2": float(np.mean(map_fin)) if map_fin else None,
                    "map_cell_stops": len(map_rows) - len(map_fin),
                    "force_d_n": rows[0].force_d_n if rows else None,
                    "drive": _drive_command(part, kind, f.resolve(), sched, cfg.env_kwargs),
                }
            )
        if not entries:
            doc_parts[part.name] = {"spec": part.spec, "refused": sel[part.name].get("refused")}
            continue
        ok = [e for e in entries if not e["stops"] and e["interval_var_n2"] is not None]
        best = min(ok, key=lambda e: e["interval_var_n2"]["median"]) if ok else None
        doc_parts[part.name] = {
            "spec": part.spec,
            "settings": sel[part.name]["settings"],
            "files": entries,
            "recommended": best["file"] if best else None,
            "fixed_gains": sel[part.name].get("gains"),
        }
    prediction = {
        "schema": PREDICTION_SCHEMA,
        "created": _now(),
        "posterior": post.record() | {"map": post.map},
        "statistic": "track-phase variance of the measured normal force F_n [N²] per episode "
        "(agents/evaluation/metrics.py, the paper's statistic)",
        "interval": f"the {100 * (1 - LEVEL) / 2:g}th to {100 * (1 + LEVEL) / 2:g}th percentile "
        f"over {cfg.predict_cells} posterior draws × {cfg.seeds} seed(s) (cells drawn with seed "
        f"{cfg.cell_seed + 1}, apart from the selection's {cfg.cell_seed}); stopped episodes "
        "counted apart",
        "plant": cfg.plant,
        "predict_cells": [c.to_dict() | {"label": c.label} for c in draws],
        "predict_cell_samples": post.draw_indices(cfg.predict_cells, cfg.cell_seed + 1),
        "parts": doc_parts,
        "steps": {k: v for k, v in steps.items()},
    }
    outputs = [out / "prediction.json", out / "README.md"]
    atomic_write_text(outputs[0], json.dumps(to_jsonable(prediction), indent=2) + "\n")
    atomic_write_text(outputs[1], _readme(prediction, cfg, out))
    rec = {"episodes": len(jobs)}
    book.finish("predict", key, outputs, rec, time.perf_counter() - t0)
    return prediction, [f for *_, f in files], "done"


def _fmt(x: float | None) -> str:
    return "—" if x is None else f"{x:.4g}"


def _readme(pred: Mapping[str, Any], cfg: TuneCellConfig, out: Path) -> str:
    """DIR/README.md: what to drive, the command lines, the intervals."""
    post = pred["posterior"]
    lines = [
        "# The tuning of an identified cell (surftrack-tune-cell)",
        "",
        f"Posterior: `posterior.json` (sha256 `{str(post['sha256'])[:16]}…`; identified with the "
        f"settings {post['settings']}; {post['n_samples']} samples of "
        f"{', '.join(post['unknowns'])}; verdict: {post['verdict'] or 'go'}).",
        f"MAP cell: `{json.dumps(to_jsonable(post['map']))}`.",
        "",
        f"Predicted variance: {pred['interval']}; on the {cfg.plant} plant. The MAP column is "
        f"the mean over {MAP_SEEDS} seeds on the MAP cell.",
        "",
    ]
    for name, part in pred["parts"].items():
        lines += [f"## {name}", ""]
        if "files" not in part:
            lines += [
                f"No setting is backed for this part: {part.get('refused')}",
                "",
                "```",
                safe_setting_advice([part["spec"]]),
                "```",
                "",
            ]
            continue
        lines += [
            "| file | what | predicted variance, 80 % interval [N²] | median | MAP cell | stops |",
            "|---|---|---|---|---|---|",
        ]
        for e in part["files"]:
            iv = e["interval_var_n2"] or {}
            what = e["label"] + (f" ({e['setting']})" if e.get("setting") else "")
            lines.append(
                f"| `{e['file']}` | {what} | [{_fmt(iv.get('lo'))}, {_fmt(iv.get('hi'))}] | "
                f"{_fmt(iv.get('median'))} | {_fmt(e['map_cell_var_n2'])} | "
                f"{e['stops']} of {e['episodes']} |"
            )
        rec = part.get("recommended")
        lines += [""]
        if rec is None:
            lines += ["Every file stopped on some posterior draw: drive the safe setting.", ""]
        else:
            e = next(x for x in part["files"] if x["file"] == rec)
            lines += [
                f"**Drive `{rec}`** (the lowest predicted median without a stop). A dry run "
                "first, then the run (on the robot: `--sensor-host <DAQ> --robot-host <CS8>`; "
                "against `surftrack-virtual-cell`: its `--host/--…-port` flags):",
                "",
                "```bash",
                f"{e['drive']} --sensor-host <DAQ> --robot-host <CS8> --dry-run",
                f"{e['drive']} --sensor-host <DAQ> --robot-host <CS8> --yes",
                "```",
                "",
            ]
        g = part.get("fixed_gains")
        if g:
            lines += [
                "The robust fixed setting as the driver's fixed gains (the same numbers as "
                "`fixed_*.json`): `--eps "
                f"{g['eps']:g} --kp {g['kp']:.6g} --ki {g['ki']:.6g} --kd {g['kd']:.6g}`.",
                "",
            ]
    lines += [
        "## Files",
        "",
        "- `fixed_<part>.json` (+ `.csv`): the robust fixed setting chosen on posterior draws, a "
        "constant `surftrack-gain-schedule/1` (`surftrack-drive --schedule`);",
        "- `schedule_<part>.json` (+ `.csv`): the CMA-ES schedule on posterior draws (with "
        "`--schedule`);",
        "- `policy_<part>.onnx` (+ `.json`): the tuner fine-tuned on the posterior (with "
        "`--finetune`; `surftrack-drive --onnx`);",
        "- `prediction.json`: the intervals and their cells; `steps/`: what each step was "
        "computed from; `work/`: the searches' and the fine-tuning's folders.",
        "",
        f"Made by: `{pred['steps'].get('command', '')}`" if pred["steps"].get("command") else "",
    ]
    return "\n".join(lines).rstrip() + "\n"


# ------------------------------------------------------------------------------ the command


def tune_cell(
    cfg: TuneCellConfig,
    out_dir: str | Path,
    *,
    logs: Sequence[str | Path] = (),
    posterior: str | Path | None = None,
    progress: bool = False,
    command: str = "",
    on_step: Callable[[str, str, float], None] | None = None,
) -> TuneCellResult:
    """Run the steps of the module docstring into ``out_dir``.

    Args:
        logs: identification pass logs (``surftrack-drive --identify``), identified first; or
        posterior: a posterior file (``surftrack-posterior/1``) to tune for.
        progress: progress bars.
        command: the command line (recorded).
        on_step: called with (step, status, wall time [s]) after each step.

    Raises:
        TuneCellError: bad input (before any simulation where it can be told), a folder of
            another posterior, a step that cannot finish; NoGoError: a no-go posterior
            (nothing written).
        KeyboardInterrupt: passed on; the finished steps are kept.
    """
    if (posterior is None) == (not logs):
        raise TuneCellError(
            "give the identification pass's logs (LOG …) or a posterior file (--posterior "
            "FILE), one of the two"
        )
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise TuneCellError(f"--out {out}: not a folder")
    parts = _resolve_parts(cfg.profiles)
    if cfg.finetune is not None and not Path(cfg.finetune).exists():
        raise TuneCellError(f"--finetune {cfg.finetune}: no such run folder or model file")
    book = StepBook(out)
    steps: dict[str, dict[str, Any]] = {}

    def report(step: str, status: str, t0: float) -> None:
        wall = time.perf_counter() - t0
        steps[step] = {"status": status, "wall_s": round(wall, 2)}
        if status == "skipped":
            log.info("step %s: finished earlier, skipped", step)
        elif status == "off":
            log.info("step %s: off", step)
        else:
            log.info("step %s: done in %.1f s", step, wall)
        if on_step is not None:
            on_step(step, status, wall)

    t0 = time.perf_counter()
    log.info("step posterior: %s", "identify the logs" if logs else f"read {posterior}")
    post, status = _posterior_step(
        book,
        cfg,
        parts,
        [Path(p) for p in logs],
        None if posterior is None else Path(posterior),
        command,
    )
    report("posterior", status, t0)
    done: dict[str, Any] = {}
    for step, fn in (("select", None), ("schedule", _schedule_step), ("finetune", _finetune_step)):
        t0 = time.perf_counter()
        log.info("step %s: start", step)
        if fn is None:
            doc, status = _select_step(book, cfg, parts, post, command, progress)
        else:
            doc, status = fn(book, cfg, parts, post, done["select"], command, progress)
        done[step] = doc
        report(step, status, t0)
    t0 = time.perf_counter()
    log.info("step predict: start")
    steps_rec = {k: dict(v) for k, v in steps.items()} | {"command": command}
    prediction, files, status = _predict_step(book, cfg, parts, post, done, steps_rec, progress)
    report("predict", status, t0)
    return TuneCellResult(out, post, steps, prediction, files)
