"""The files of an evaluation across cells: report.md (written last), results.json, results.csv
and plots/variance_vs_stiffness.png, all atomic (:mod:`agents.evaluation.cells` computes them)."""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from surftrack_env.common.files import atomic_write_text
from surftrack_env.common.jsonio import to_jsonable

from .cells import (
    BACKOFF,
    BEST_NOMINAL,
    ENGINEER,
    ORACLE,
    ROBUST,
    ROBUST_FAIR,
    CellEvalResult,
    cell_table,
    stiffness_points,
)
from .pipeline import EvalConfig
from .plots import plot_file_lines
from .report import _csv_text, _f, _table, _where

log = logging.getLogger(__name__)

__all__ = ["write_cell_outputs"]

_WHAT = {
    ENGINEER: "per part, the best ε × K_p of the grid on the nominal cell, run unchanged",
    ROBUST: "per part, the grid point with the lowest worst-case variance over the drawn cells "
    "(chosen on them: optimistic)",
    ROBUST_FAIR: "per part, the grid point with the best worst case over cells drawn with "
    "another seed from the same set (fewest stops, then the lowest worst-case variance): what an "
    "engineer who knows the ranges but not the cell would pick (fair)",
    ORACLE: "per part and cell, the best grid point on those very episodes (optimistic)",
    BACKOFF: "the engineer's choice with gain reduction on detected force ripple",
    BEST_NOMINAL: "per part, the best fixed ε (paper gains) on the nominal cell",
}


def _render(
    res: CellEvalResult, cfg: EvalConfig, meta: Mapping[str, Any], plots: Sequence[Path], out: Path
) -> str:
    s = res.summary
    lines = [
        "# SurfTrack evaluation across cells",
        "",
        f"- command: `{meta.get('command', '')}`",
        f"- created {meta.get('created')} · git {str(meta.get('git', {}).get('commit') or 'n/a')[:10]}"
        + (" (uncommitted changes)" if meta.get("git", {}).get("dirty") else "")
        + f" · wall {res.wall_s:.0f} s for {res.n_episodes} episodes "
        f"({_where(res.executor, cfg.jobs)})",
        f"- {len(cfg.profiles)} parts × seeds {', '.join(map(str, cfg.seeds))} × the nominal cell "
        f"and {len(res.cells)} drawn cells ({meta.get('cell_set', '')})",
        *(f"- cells: {line}" for line in meta.get("cell_sources") or ()),
        "- ratio = the controller's seed-mean normal-force variance over the reference's on the "
        "same part and cell; geo-mean and 95th percentile over the drawn (part, cell) pairs; "
        "terminations are safety stops (force above 2.5 F_d or contact lost) over all episodes "
        "on the drawn cells.",
        "",
        "## Controllers across the drawn cells",
        "",
    ]
    head = [
        "controller",
        "× engineer's choice (geo-mean)",
        "p95 × engineer's",
        "× oracle[part,cell]",
        "terminated episodes",
        "pairs it terminates, engineer's survives",
        "nominal cell × best-eps[oracle]",
    ]
    body = []
    for lab in res.controllers:
        m = s.get(lab)
        if not m or not m["n_pairs"]:
            continue
        body.append(
            [
                f"**{lab}**" if lab in _WHAT else lab,
                _f(m["geo_vs_engineer"], 3),
                _f(m["p95_vs_engineer"], 3),
                _f(m["geo_vs_oracle"], 3),
                f"{m['terminated']}/{m['n_episodes']}",
                str(m["terminates_where_engineer_survives"]),
                _f(m["nominal_vs_best_eps"], 3),
            ]
        )
    lines += [_table(head, body), ""]
    what = dict(_WHAT)
    src = meta.get("robust_cells_from")
    if src and str(src).startswith("posterior:"):
        what[ROBUST_FAIR] = (
            "per part, the grid point with the best worst case over cells drawn with another "
            f"seed from the posterior ({src}; fewest stops, then the lowest worst-case "
            "variance): the fixed setting chosen for the identified cell, without its "
            "evaluated cells"
        )
    lines += [f"- **{k}**: {v}." for k, v in what.items() if k != ROBUST_FAIR or res.robust_cells]
    ns = res.no_survivor
    if ns:
        lines += [
            "",
            "## Where no fixed setting survives",
            "",
            f"- (part, cell) pairs on which no grid point finishes every seed without a safety "
            f"stop: **{ns['n_pairs']} of {ns['n_pairs_total']}**"
            + (": " + ", ".join(f"{p}@{c}" for p, c in ns["pairs"]) if ns["pairs"] else ""),
            f"- cells with no surviving grid point on any part (none at all): "
            f"**{len(ns['cells_all_parts'])} of {ns['n_cells']}**"
            + (f" ({', '.join(ns['cells_all_parts'])})" if ns["cells_all_parts"] else "")
            + f"; on some part: {len(ns['cells_some_part'])} of {ns['n_cells']}",
        ]
    lines += ["", "## Per drawn cell (geo-mean over parts, × the engineer's choice)", ""]
    shown = [lab for lab in res.controllers if s.get(lab, {}).get("n_pairs")]
    head = ["cell", "k × nominal", "cmd latency", "friction", "noise ×", "interp.", *shown]
    body = []
    for c in res.cells:
        body.append(
            [
                c.label,
                f"{c.stiffness_scale:.3f}",
                str(c.cmd_latency_cycles),
                _f(c.friction),
                _f(c.sensor_noise_scale),
                str(c.cmd_interpolation or "—"),
                *(_f(s[lab]["per_cell_vs_engineer"].get(c.label), 2) for lab in shown),
            ]
        )
    lines += [_table(head, body), ""]
    if res.shares:
        lines += [
            "## Exported schedules against the policy they came from",
            "",
            "A schedule tabulates the policy's gains along x on the nominal cell: it cannot adapt "
            "to a cell. share = ln(schedule × engineer's) / ln(policy × engineer's), the part of "
            "the policy's gain over the engineer's choice that the schedule keeps.",
            "",
        ]
        body = []
        for e in res.shares:
            for where in ("drawn", "nominal"):
                m = e[where]
                body.append(
                    [
                        e["schedule"],
                        ", ".join(e["parts"]),
                        where,
                        _f(m["schedule_vs_engineer"], 3),
                        _f(m["policy_vs_engineer"], 3),
                        _f(m["share"], 2),
                    ]
                )
        lines += [
            _table(["schedule", "part", "cells", "schedule ×", "policy ×", "share"], body),
            "",
        ]
    lines += ["## What was selected", ""]
    for lab in (ENGINEER, ROBUST, ROBUST_FAIR, BEST_NOMINAL):
        sel = res.selections.get(lab, {})
        if sel:
            lines.append(f"- {lab}: " + ", ".join(f"{p} {v}" for p, v in sel.items()))
    lines += [
        "",
        "## Files",
        "",
        "- `results.json`, `results.csv`: one row per controller × part × "
        "seed × cell (column `cell`); the draws are in results.json `meta.cells`",
    ]
    lines += plot_file_lines(plots, out)
    return "\n".join(lines) + "\n"


def _plot(res: CellEvalResult, out: Path) -> list[Path]:
    from .plots import plot_variance_vs_stiffness

    path = plot_variance_vs_stiffness(
        stiffness_points(res), out / "plots" / "variance_vs_stiffness.png"
    )
    return [path] if path else []


def write_cell_outputs(
    res: CellEvalResult, cfg: EvalConfig, meta: dict[str, Any], out: Path
) -> dict[str, Path]:
    """Write plots, results.csv, results.json and (last) report.md into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    try:
        plots = _plot(res, out)
    except Exception:  # a plotting problem must not lose the numbers
        log.exception("plotting failed; writing the results without plots")
        plots = []
    meta = {
        **meta,
        "cells": cell_table(res.cells),
        "robust_cells": cell_table(res.robust_cells),
        "no_survivor": res.no_survivor,
        "selections": res.selections,
        "summary": res.summary,
        "schedule_shares": res.shares,
        "controllers": list(res.controllers),
        "wall_s": res.wall_s,
        "n_episodes": res.n_episodes,
        "executor": res.executor,
    }
    rows = [to_jsonable(r) for r in res.rows]
    paths = {"csv": out / "results.csv", "json": out / "results.json", "report": out / "report.md"}
    atomic_write_text(paths["csv"], _csv_text(rows))
    doc = {"kind": "cells_evaluation", "meta": to_jsonable(meta), "rows": rows}
    atomic_write_text(paths["json"], json.dumps(doc, indent=1, allow_nan=False) + "\n")
    atomic_write_text(paths["report"], _render(res, cfg, meta, plots, out))
    return paths
