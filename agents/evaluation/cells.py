"""Evaluation across cells (``train/evaluate.py --cells N``): every controller on the nominal cell
and on N drawn cells, judged against what an engineer would carry to the robot.

The real cell's stiffness, damping, friction, latency and noise are unknown
(:mod:`surftrack_env.cells`). A fixed setting picked in simulation on the nominal cell is what an
engineer would deploy; this evaluation measures what it, and every tuner, does on cells drawn
from the plausible set. Stages, on one executor (:class:`~agents.evaluation.pipeline.Runner`):

1. **nominal cell**: the fixed grid (``--grid`` × ``--kp-grid``, and the ``--eps`` baselines) and
   every learned controller on every part and seed;
2. **the engineer's choice**: per part, the grid point with the lowest seed-mean variance on the
   nominal cell (ε and gains; a safety termination never wins); and the per-part best fixed ε
   with the paper's gains (``best-eps[oracle]``, the reference of the nominal-cell ratio);
3. **drawn cells**: the grid, the learned controllers and the **back-off rule** (gain reduction on
   detected oscillation, :mod:`surftrack_env.tuners.backoff`, guarding each part's engineer's
   choice) on every part, seed and drawn cell;
4. **selections on the drawn cells**: the per-(part, cell) **oracle** (the best grid point on
   those very episodes) and, per part, the **robust fixed** choice: the grid point whose worst
   seed-mean variance over the drawn cells is lowest (a point that terminates anywhere loses to
   one that never does). Both are chosen on the evaluated cells themselves, so they are
   optimistic baselines: a tuner that beats them beats what no engineer could pick beforehand;
   beside them the **fair robust fixed** choice (``robust_cells``): per part, the grid point with
   the best worst case over cells drawn with *another* seed from the same set — what an engineer
   who knows the ranges, but not the cell, would pick: the fewest stopped episodes first (a stop
   scores as a stop), then the lowest worst seed-mean variance over those cells; it is scored on
   the evaluated cells like every controller. The (part, cell) pairs and the cells on which no
   grid point survives every seed are counted (``no_survivor``);
5. **summary** per controller over the drawn (part, cell) pairs: the geometric mean and the 95th
   percentile of its seed-mean variance over the engineer's choice's, the geometric mean over
   the oracle's, its terminated episodes, the pairs where it terminates and the engineer's
   choice does not, and on the nominal cell the geometric mean over ``best-eps[oracle]``.

The cells may be drawn from a set of the table, from an identified cell's posterior
(``--cell-set posterior:PATH``: each cell one whole sample, its fair robust choice's cells
another seed's samples of the same file; :mod:`surftrack_env.posterior_file`) or given by a
cell file (``--cell FILE``, a :class:`~surftrack_env.cells.GivenCell` labelled ``file:<name>``);
every stage treats them alike.

:func:`paper_consistent` keeps, of drawn cells, those on which the paper's five runs (exp. I at
ε 0 and 0.12, exp. II at ε 0, 0.15 and 0.5, with its gains, no force guard: the paper had none)
finish without a safety stop, approach included: the cells the paper could have run on
(``--cell-set paper_consistent``).
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from surftrack_env.cells import CELL_DRAW_SEED, NOMINAL_CELL, PLAUSIBLE, CellDraw, CellSet
from surftrack_env.experiments import settings_for
from surftrack_env.paper import published_rows
from surftrack_env.profiles import Profile
from surftrack_env.tuners import BackoffRule, BackoffTuner

from .baselines import GainPoint, best_point
from .controllers import ControllerSpec
from .metrics import geo_mean
from .pipeline import EvalConfig, Job, Runner, _grid_spec, _row_for, resolve_controllers
from .rows import ResultRow

log = logging.getLogger(__name__)

__all__ = [
    "BACKOFF",
    "BEST_NOMINAL",
    "ENGINEER",
    "ORACLE",
    "ROBUST",
    "ROBUST_FAIR",
    "CellEvalResult",
    "PaperConsistency",
    "backoff_label",
    "cell_jobs",
    "draw_paper_consistent",
    "no_survivor",
    "paper_consistent",
    "paper_runs",
    "robust_choice",
    "run_cell_evaluation",
    "schedule_shares",
    "summarise_cells",
    "unguarded",
]

ENGINEER = "engineer's choice"
BEST_NOMINAL = "best-eps[oracle]"
ORACLE = "oracle[part,cell]"
ROBUST = "robust fixed"
ROBUST_FAIR = "robust fixed[other cells]"
BACKOFF = "backoff[engineer's choice]"
#: the report order of the selections and the rule, before the learned controllers
SELECTED = (ENGINEER, ROBUST, ROBUST_FAIR, ORACLE, BACKOFF)


@dataclass
class CellEvalResult:
    """Rows of every controller × part × seed × cell (grid rows with role "grid"), the cells,
    the selections (label → part → point label), the per-controller summary, and the run's
    provenance."""

    rows: list[ResultRow]
    cells: list[CellDraw]
    controllers: list[str]
    selections: dict[str, dict[str, str]]
    summary: dict[str, dict[str, Any]]
    wall_s: float
    n_episodes: int
    executor: dict[str, Any] = field(default_factory=dict)
    #: each exported schedule against the policy it came from (:func:`schedule_shares`)
    shares: list[dict[str, Any]] = field(default_factory=list)
    #: the cells the fair robust choice was made on (drawn with another seed)
    robust_cells: list[CellDraw] = field(default_factory=list)
    #: the (part, cell) pairs and cells where no grid point survives (:func:`no_survivor`)
    no_survivor: dict[str, Any] = field(default_factory=dict)


def cell_jobs(
    cfg: EvalConfig,
    profiles: Sequence[Profile],
    specs: Sequence[ControllerSpec],
    seeds: Sequence[int],
    cell: CellDraw,
) -> list[Job]:
    """Every spec on every part and seed on ``cell``: the cell's options (its stiffness scaled
    to the part's settings) over the user's ``cell`` env kwargs. A spec made for one part (a
    gain schedule) runs only on that part."""
    out = []
    for p in profiles:
        settings = settings_for(str(cfg.env_kwargs.get("settings", "auto")), p.name)
        kw = dict(cfg.env_kwargs)
        kw["cell"] = {**dict(kw.get("cell") or {}), **cell.options(settings)}
        for spec in specs:
            if spec.profile_sha256 is not None and spec.profile_sha256 != p.sha256:
                continue
            out += [Job(p, spec, int(s), kw, cell=cell.label) for s in seeds]
    return out


def _backoff_spec(point: GainPoint, threshold: float, label: str) -> ControllerSpec:
    t = BackoffTuner(BackoffRule(point, ripple_threshold=threshold))
    return ControllerSpec(
        kind="backoff",
        point=point,
        params=(("ripple_threshold", float(threshold)),),
        role="adaptive_rule",
        label=label,
        action_mode=t.action_mode,
        env_kwargs=dict(t.env_kwargs),
    )


def backoff_label(threshold: float, several: bool) -> str:
    """The report name of the back-off rule of ``threshold`` (its value shown when several
    thresholds run side by side)."""
    return f"{BACKOFF} ripple>{threshold:g}" if several else BACKOFF


def _mean_var(rows: Sequence[ResultRow]) -> float:
    """Seed-mean variance [N²] of rows; +inf when any terminated or failed (for selections)."""
    if not rows or any(r.terminated or r.var_n2 is None for r in rows):
        return math.inf
    return float(np.mean([r.var_n2 for r in rows]))


def run_cell_evaluation(
    cfg: EvalConfig,
    cells: Sequence[CellDraw],
    progress: bool = True,
    partial_path: Path | None = None,
    backoff_thresholds: Sequence[float] = (BackoffRule.ripple_threshold,),
    robust_cells: Sequence[CellDraw] = (),
) -> CellEvalResult:
    """Run the stages of the module docstring on ``cfg`` (its grid is the engineer's, the
    oracle's and the robust choices' candidate set) and the drawn ``cells``; the back-off rule
    runs once per ripple threshold of ``backoff_thresholds`` (to choose one on validation
    parts); the grid runs on ``robust_cells`` too (cells drawn with another seed, labels apart
    from ``cells``') for the fair robust choice (none: no fair robust choice).

    Raises:
        ValueError: no cells, or no fixed grid to choose from.
        KeyboardInterrupt: passed on after the executor has shut down (the partial file keeps
            the finished rows).
    """
    if not cells:
        raise ValueError("an evaluation across cells needs at least one drawn cell (--cells N)")
    sel_labels = [c.label for c in robust_cells]
    if set(sel_labels) & {c.label for c in cells} or len(set(sel_labels)) < len(sel_labels):
        raise ValueError(
            "the fair robust choice's cells need labels of their own (CellDraw.tagged): "
            f"{sel_labels} against {[c.label for c in cells]}"
        )
    t0 = time.perf_counter()
    plan = resolve_controllers(cfg)
    points = plan.points
    if len(points) < 2:
        raise ValueError("--cells needs a fixed grid to choose from: give --grid (and --kp-grid)")
    grid = [_grid_spec(p) for p in points]
    learned = plan.learned
    profiles = cfg.profiles
    seeds = cfg.seeds
    with Runner(cfg, partial_path, progress) as runner:
        jobs = cell_jobs(cfg, profiles, grid + learned, seeds, NOMINAL_CELL)
        runner.run(jobs, "nominal cell")
        nominal_rows = _rows(runner, jobs)
        engineer = _select(nominal_rows, points, "nominal")
        best_eps = _select(nominal_rows, [p for p in points if p.unit_gains], "nominal")
        several = len(backoff_thresholds) > 1
        rules = [(t, backoff_label(t, several)) for t in backoff_thresholds]
        backoff = {p: [_backoff_spec(pt, t, lab) for t, lab in rules] for p, pt in engineer.items()}
        for cell in (NOMINAL_CELL, *cells):
            for prof in profiles:
                if prof.name in backoff:
                    jobs += cell_jobs(cfg, [prof], backoff[prof.name], seeds, cell)
            if not cell.nominal:
                jobs += cell_jobs(cfg, profiles, grid + learned, seeds, cell)
        for cell in robust_cells:
            jobs += cell_jobs(cfg, profiles, grid, seeds, cell)
        runner.run(
            jobs,
            f"{len(cells)} drawn cells"
            + (f" + {len(robust_cells)} for the fair robust choice" if robust_cells else ""),
        )
        n_episodes = len(runner.done)
        executor = runner.executor
    rows = _rows(runner, jobs)
    by = _index(rows)
    drawn = [c.label for c in cells]
    robust = {}
    for prof in profiles:
        worst = {
            pt: max(_mean_var(by.get((prof.name, c, f"grid:{pt.label}"), [])) for c in drawn)
            for pt in points
        }
        finite = {pt: w for pt, w in worst.items() if math.isfinite(w)}
        if finite:
            robust[prof.name] = min(sorted(finite), key=lambda pt: finite[pt])
        else:  # every point terminates somewhere: the one with the fewest terminations
            robust[prof.name] = min(
                points,
                key=lambda pt: sum(
                    r.terminated is True
                    for c in drawn
                    for r in by.get((prof.name, c, f"grid:{pt.label}"), [])
                ),
            )
    fair = {}
    if robust_cells:
        for prof in profiles:
            pt = robust_choice(by, prof.name, points, sel_labels)
            if pt is not None:
                fair[prof.name] = pt
    out = list(rows)  # the fair choice's own cells' grid rows too: what it was chosen on
    selections: dict[str, dict[str, str]] = {
        ENGINEER: {},
        ROBUST: {},
        ROBUST_FAIR: {},
        BEST_NOMINAL: {},
        ORACLE: {},
    }
    for prof in profiles:
        p = prof.name
        for label, chosen, where in (
            (ENGINEER, engineer, ["nominal", *drawn]),
            (ROBUST, robust, ["nominal", *drawn]),
            (ROBUST_FAIR, fair, ["nominal", *drawn]),
            (BEST_NOMINAL, best_eps, ["nominal"]),
        ):
            pt = chosen.get(p)
            if pt is None:
                continue
            selections[label][p] = pt.label
            for c in where:
                out += _relabel(by.get((p, c, f"grid:{pt.label}"), []), label, pt)
        for c in ["nominal", *drawn]:
            cand = [r for pt in points for r in by.get((p, c, f"grid:{pt.label}"), [])]
            b = best_point(cand, points)
            if b is not None:
                selections[ORACLE][f"{p}@{c}"] = b[0].label
                out += _relabel(by.get((p, c, f"grid:{b[0].label}"), []), ORACLE, b[0])
    baselines = [c.label for c in plan.baselines]
    for spec in plan.baselines:  # the --eps baselines under their own names
        pt = spec.point
        for r in rows:
            if r.controller == f"grid:{pt.label}":
                out.append(r.replace(controller=spec.label, role=spec.role))
    labels = [
        *(lab for lab in SELECTED[:4] if lab != ROBUST_FAIR or fair),
        *(lab for _, lab in rules),
        BEST_NOMINAL,
        *baselines,
        *(c.label for c in learned),
    ]
    return CellEvalResult(
        rows=out,
        cells=list(cells),
        controllers=labels,
        selections=selections,
        summary=summarise_cells(out, labels, drawn),
        shares=schedule_shares(out, learned, drawn),
        wall_s=time.perf_counter() - t0,
        n_episodes=n_episodes,
        executor=executor,
        robust_cells=list(robust_cells),
        no_survivor=no_survivor(by, [p.name for p in profiles], points, drawn),
    )


def _stops(rows: Sequence[ResultRow]) -> int:
    """Stopped (or failed) episodes of rows; a (part, cell) with no rows counts one."""
    if not rows:
        return 1
    return sum(r.terminated is True or r.var_n2 is None for r in rows)


def robust_choice(
    by: Mapping[tuple[str, str, str], Sequence[ResultRow]],
    part: str,
    points: Sequence[GainPoint],
    cells: Sequence[str],
) -> GainPoint | None:
    """Per ``part``, the grid point with the best worst case over ``cells``: the fewest stopped
    episodes first (a stop scores as a stop, not by its variance up to the stop), then the lowest
    worst seed-mean variance over the cells where it survived every seed; ties to the grid's
    order. None without cells or points."""
    if not cells or not points:
        return None

    def key(pt: GainPoint) -> tuple[int, float]:
        stops, worst = 0, 0.0
        for c in cells:
            rows = by.get((part, c, f"grid:{pt.label}"), [])
            n = _stops(rows)
            stops += n
            if not n:
                worst = max(worst, _mean_var(rows))
        return stops, worst

    return min(points, key=key)


def no_survivor(
    by: Mapping[tuple[str, str, str], Sequence[ResultRow]],
    parts: Sequence[str],
    points: Sequence[GainPoint],
    cells: Sequence[str],
) -> dict[str, Any]:
    """The (part, cell) pairs on which no grid point survives every seed, and the cells where
    that holds for every part (no surviving setting at all) or for some part: ``{"pairs":
    [[part, cell], ...], "n_pairs", "n_pairs_total", "cells_all_parts", "cells_some_part",
    "n_cells"}``."""
    pairs = [
        [p, c]
        for c in cells
        for p in parts
        if not any(
            (rows := by.get((p, c, f"grid:{pt.label}"), [])) and not _stops(rows) for pt in points
        )
    ]
    per_cell: dict[str, int] = {}
    for _, c in pairs:
        per_cell[c] = per_cell.get(c, 0) + 1
    return {
        "pairs": pairs,
        "n_pairs": len(pairs),
        "n_pairs_total": len(parts) * len(cells),
        "cells_all_parts": [c for c in cells if per_cell.get(c, 0) == len(parts)],
        "cells_some_part": [c for c in cells if per_cell.get(c, 0)],
        "n_cells": len(cells),
    }


# ------------------------------------------------------------------ the paper-consistent cells


def paper_runs() -> list[tuple[str, float]]:
    """The paper's five runs, (experiment, ε), each with its published gains."""
    return sorted(published_rows())


@dataclass(frozen=True)
class PaperConsistency:
    """Which cells the paper's five runs finish on.

    Attributes:
        kept: the cells on which every run finishes without a safety stop.
        stops: cell label → the runs ``"exp1@0.12"`` … that stopped on it (the first stop ends
            a cell's runs, so it lists that one).
        seed, plant: of the runs.
    """

    kept: list[CellDraw]
    stops: dict[str, list[str]]
    seed: int
    plant: str


def unguarded() -> dict[str, Any]:
    """The env keywords of a run without the force guard under the tuner (the paper's runs had
    none): ``{"guard": False}`` where the env has a guard, else nothing."""
    import inspect

    from surftrack_env.env import SurfTrackEnv

    return {"guard": False} if "guard" in inspect.signature(SurfTrackEnv).parameters else {}


def _paper_run_stops(cell: CellDraw, experiment: str, eps: float, seed: int, plant: str) -> bool:
    """Whether the paper's run (its F_d and gains, fixed ε, no guard) stops on ``cell``."""
    from surftrack_env.controller import ControllerGains
    from surftrack_env.env import SurfTrackEnv

    env = SurfTrackEnv(
        profile=experiment,
        action_mode="eps",
        plant=plant,
        cell=cell.options(settings_for("auto", experiment)),
        **unguarded(),
    )
    try:
        env.reset(seed=int(seed))
        b = env.tuning.base
        a = np.asarray(
            env.tuning.action_for(ControllerGains(eps=eps, kp=b.kp, ki=b.ki, kd=b.kd)),
            dtype=np.float32,
        )
        terminated = truncated = False
        while not (terminated or truncated):
            _, _, terminated, truncated, _ = env.step(a)
        return bool(terminated)
    finally:
        env.close()


def paper_consistent(
    cells: Sequence[CellDraw], seed: int = 0, plant: str = "servo"
) -> PaperConsistency:
    """The ``cells`` on which the paper's five runs (:func:`paper_runs`) finish without a safety
    stop, each run one episode of ``seed`` on ``plant`` (the servo plant by default: fast).
    A cell's runs end at its first stop."""
    kept, stops = [], {}
    for c in cells:
        for exp, eps in paper_runs():
            if _paper_run_stops(c, exp, eps, seed, plant):
                stops[c.label] = [f"{exp}@{eps:g}"]
                break
        else:
            kept.append(c)
    log.info(
        "paper-consistent: %d of %d cells (%s plant, seed %d)", len(kept), len(cells), plant, seed
    )
    return PaperConsistency(kept=kept, stops=stops, seed=int(seed), plant=plant)


def draw_paper_consistent(
    n: int,
    seed: int = CELL_DRAW_SEED,
    cell_set: CellSet = PLAUSIBLE,
    ranges: Mapping[str, Sequence[Any]] | None = None,
    max_draws: int | None = None,
    plant: str = "servo",
) -> tuple[list[CellDraw], PaperConsistency]:
    """The first ``n`` paper-consistent cells of the draw (``cell_set``, or ``ranges``, seeded
    ``seed``), in the order drawn (each keeps its draw index, so its label names the draw), and
    the check of every cell drawn for them.

    Raises:
        ValueError: fewer than ``n`` among ``max_draws`` (default 20 n) cells drawn.
    """
    from surftrack_env.cells import draw_cells

    max_draws = 20 * n if max_draws is None else int(max_draws)
    drawn = draw_cells(max_draws, seed, ranges if ranges is not None else cell_set.ranges)
    kept: list[CellDraw] = []
    stops: dict[str, list[str]] = {}
    for c in drawn:
        if len(kept) >= n:
            break
        chk = paper_consistent([c], plant=plant)
        kept += chk.kept
        stops.update(chk.stops)
    if len(kept) < n:
        raise ValueError(
            f"only {len(kept)} of {max_draws} drawn cells are paper-consistent; ask for fewer "
            "(--cells) or another set"
        )
    return kept, PaperConsistency(kept=kept, stops=stops, seed=0, plant=plant)


def _rows(runner: Runner, jobs: Sequence[Job]) -> list[ResultRow]:
    return [_row_for(j.spec, runner.result(j).row) for j in jobs]


def _relabel(rows: Sequence[ResultRow], label: str, pt: GainPoint) -> list[ResultRow]:
    role = {ENGINEER: "engineer", ROBUST: "robust", ROBUST_FAIR: "robust", ORACLE: "oracle"}.get(
        label, "best_eps"
    )
    return [r.replace(controller=label, role=role, selected_from=pt.label) for r in rows]


def _index(rows: Sequence[ResultRow]) -> dict[tuple[str, str, str], list[ResultRow]]:
    """(part, cell, controller) → its rows (one per seed)."""
    out: dict[tuple[str, str, str], list[ResultRow]] = {}
    for r in rows:
        out.setdefault((r.profile, str(r.cell), r.controller), []).append(r)
    return out


def _select(rows: Sequence[ResultRow], cands: Sequence[GainPoint], cell: str) -> dict:
    """Per part, the candidate with the lowest seed-mean variance on ``cell``."""
    out = {}
    parts = dict.fromkeys(r.profile for r in rows)
    for p in parts:
        b = best_point([r for r in rows if r.profile == p and r.cell == cell], cands)
        if b is not None:
            out[p] = b[0]
    return out


def _seed_mean(rows: Sequence[ResultRow]) -> float | None:
    v = [r.var_n2 for r in rows if r.var_n2 is not None]
    return float(np.mean(v)) if v else None


def summarise_cells(
    rows: Sequence[ResultRow], labels: Sequence[str], drawn: Sequence[str]
) -> dict[str, dict[str, Any]]:
    """Per controller (module docstring, stage 5): ``geo_vs_engineer``, ``p95_vs_engineer``,
    ``geo_vs_oracle``, ``n_pairs``, ``terminated`` (episodes, drawn cells), ``n_episodes``,
    ``terminates_where_engineer_survives`` (pairs), ``nominal_vs_best_eps`` (geo-mean over
    parts), ``per_cell_vs_engineer`` (cell → geo-mean over parts)."""
    by = _index(rows)
    parts = list(dict.fromkeys(r.profile for r in rows))
    out: dict[str, dict[str, Any]] = {}
    for lab in labels:
        r_eng: list[float] = []
        r_orc: list[float] = []
        per_cell: dict[str, list[float]] = {}
        term = n_ep = survive = n_pairs = 0
        for p in parts:
            for c in drawn:
                mine = by.get((p, c, lab), [])
                if not mine:
                    continue
                n_pairs += 1
                n_ep += len(mine)
                t = sum(r.terminated is True for r in mine)
                term += t
                eng = by.get((p, c, ENGINEER), [])
                if t and not any(r.terminated for r in eng):
                    survive += 1
                v, ve, vo = (
                    _seed_mean(mine),
                    _seed_mean(eng),
                    _seed_mean(by.get((p, c, ORACLE), [])),
                )
                if v is not None and ve:
                    r_eng.append(v / ve)
                    per_cell.setdefault(c, []).append(v / ve)
                if v is not None and vo:
                    r_orc.append(v / vo)
        nom = []
        for p in parts:
            v = _seed_mean(by.get((p, "nominal", lab), []))
            ref = _seed_mean(by.get((p, "nominal", BEST_NOMINAL), []))
            if v is not None and ref:
                nom.append(v / ref)
        finite = [x for x in r_eng if math.isfinite(x)]
        out[lab] = {
            "geo_vs_engineer": geo_mean(r_eng),
            "p95_vs_engineer": float(np.percentile(finite, 95)) if finite else None,
            "geo_vs_oracle": geo_mean(r_orc),
            "n_pairs": n_pairs,
            "terminated": term,
            "n_episodes": n_ep,
            "terminates_where_engineer_survives": survive,
            "nominal_vs_best_eps": geo_mean(nom),
            "per_cell_vs_engineer": {c: geo_mean(v) for c, v in per_cell.items()},
        }
    return out


def _geo_over(by: Mapping, lab: str, ref: str, parts: Sequence[str], cells: Sequence[str]):
    ratios = []
    for p in parts:
        for c in cells:
            v, r = _seed_mean(by.get((p, c, lab), [])), _seed_mean(by.get((p, c, ref), []))
            if v is not None and r:
                ratios.append(v / r)
    return geo_mean(ratios)


def schedule_shares(
    rows: Sequence[ResultRow], learned: Sequence[ControllerSpec], drawn: Sequence[str]
) -> list[dict[str, Any]]:
    """Each exported gain schedule against the policy it was exported from (its
    ``source.model_path``, when that policy was evaluated too), on the schedule's part: the
    geo-mean over the engineer's choice of both on the drawn cells and on the nominal cell, and
    the schedule's **share** of the policy's gain, ln(schedule ratio) / ln(policy ratio) (None
    when the policy does not beat the engineer's choice)."""
    by = _index(rows)
    out = []
    for s in learned:
        if s.kind != "schedule" or not s.path:
            continue
        try:
            src = json.loads(Path(s.path).read_text(encoding="utf-8"))["source"]["model_path"]
        except (OSError, ValueError, KeyError, TypeError):
            continue
        src_path = Path(src).resolve()
        policy = next(
            (
                p
                for p in learned
                if p.kind == "sb3"
                and p.path
                and Path(p.path).resolve() in (src_path, src_path.parent)
            ),
            None,
        )
        if policy is None:
            continue
        parts = sorted({r.profile for r in rows if r.controller == s.label})
        entry: dict[str, Any] = {"schedule": s.label, "policy": policy.label, "parts": parts}
        for where, cells in (("drawn", list(drawn)), ("nominal", ["nominal"])):
            g_s = _geo_over(by, s.label, ENGINEER, parts, cells)
            g_p = _geo_over(by, policy.label, ENGINEER, parts, cells)
            share = None
            if g_s and g_p and g_p < 1.0:
                share = math.log(g_s) / math.log(g_p)
            entry[where] = {"schedule_vs_engineer": g_s, "policy_vs_engineer": g_p, "share": share}
        out.append(entry)
    return out


def stiffness_points(
    res: CellEvalResult,
) -> dict[str, list[tuple[float, int | None, float]]]:
    """controller → [(stiffness scale, latency [cycles], geo-mean variance over parts [N²])] per
    drawn cell, for the plot of variance against the drawn stiffness."""
    by = _index(res.rows)
    parts = list(dict.fromkeys(r.profile for r in res.rows))
    out: dict[str, list[tuple[float, int | None, float]]] = {}
    for lab in res.controllers:
        pts = []
        for c in res.cells:
            vs = [_seed_mean(by.get((p, c.label, lab), [])) for p in parts]
            vs = [v for v in vs if v]
            if vs:
                pts.append((c.stiffness_scale, c.cmd_latency_cycles, geo_mean(vs) or math.nan))
        out[lab] = pts
    return out


def cell_table(cells: Sequence[CellDraw]) -> list[Mapping[str, Any]]:
    """The drawn cells as rows (for the report and results.json)."""
    return [c.to_dict() | {"label": c.label} for c in cells]
