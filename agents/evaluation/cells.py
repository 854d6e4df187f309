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
5. **summary** per controller over the drawn (part, cell) pairs: the geometric mean and the 95th
   percentile of its seed-mean variance over the engineer's choice's, the geometric mean over
   the oracle's, its terminated episodes, the pairs where it terminates and the engineer's
   choice does not, and on the nominal cell the geometric mean over ``best-eps[oracle]``.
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

from surftrack_env.cells import NOMINAL_CELL, CellDraw
from surftrack_env.experiments import settings_for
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
    "CellEvalResult",
    "backoff_label",
    "cell_jobs",
    "run_cell_evaluation",
    "schedule_shares",
    "summarise_cells",
]

ENGINEER = "engineer's choice"
BEST_NOMINAL = "best-eps[oracle]"
ORACLE = "oracle[part,cell]"
ROBUST = "robust fixed"
BACKOFF = "backoff[engineer's choice]"
#: the report order of the selections and the rule, before the learned controllers
SELECTED = (ENGINEER, ROBUST, ORACLE, BACKOFF)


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
) -> CellEvalResult:
    """Run the stages of the module docstring on ``cfg`` (its grid is the engineer's, the
    oracle's and the robust choice's candidate set) and the drawn ``cells``; the back-off rule
    runs once per ripple threshold of ``backoff_thresholds`` (to choose one on validation
    parts).

    Raises:
        ValueError: no cells, or no fixed grid to choose from.
        KeyboardInterrupt: passed on after the executor has shut down (the partial file keeps
            the finished rows).
    """
    if not cells:
        raise ValueError("an evaluation across cells needs at least one drawn cell (--cells N)")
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
        runner.run(jobs, f"{len(cells)} drawn cells")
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
    out = list(rows)
    selections: dict[str, dict[str, str]] = {ENGINEER: {}, ROBUST: {}, BEST_NOMINAL: {}, ORACLE: {}}
    for prof in profiles:
        p = prof.name
        for label, chosen, where in (
            (ENGINEER, engineer, ["nominal", *drawn]),
            (ROBUST, robust, ["nominal", *drawn]),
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
        *SELECTED[:3],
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
    )


def _rows(runner: Runner, jobs: Sequence[Job]) -> list[ResultRow]:
    return [_row_for(j.spec, runner.result(j).row) for j in jobs]


def _relabel(rows: Sequence[ResultRow], label: str, pt: GainPoint) -> list[ResultRow]:
    role = {ENGINEER: "engineer", ROBUST: "robust", ORACLE: "oracle"}.get(label, "best_eps")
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
