"""The prior-trained tuner against the issue's bar (issue 32, "Done when"), from evaluation files.

Reads an evaluation across cells (``train/evaluate.py --cells N --grid ... --kp-grid ...``,
its ``results.json``) and scores every controller in it the way the issue scores:

- a (part, cell) pair *finishes* for a controller when no seed of it stopped (a stopped episode
  scores as a stop, not by the variance it had up to the stop); its value is then the seed-mean
  normal-force variance;
- the **oracle** of a pair is the grid point (``role == "grid"``: ε × K_p) with the lowest
  seed-mean variance among those that finish every seed on it;
- ratios are geo-means (and the 95th percentile) over the pairs where both controllers finish;
  stops are counted apart: the **safety criterion** is the pairs a controller stops on where the
  oracle survives (the approach included: the env's guarded approach is force-checked);
- the drawn cells are scored twice: all of them, and the **paper-consistent** subset — the cells
  on which the paper's five runs finish (``agents.evaluation.cells.paper_consistent``,
  simulated here on the servo plant unless ``--paper-consistent LABELS`` names them).

Optional inputs: ``--nominal RESULTS.json`` (an evaluation on the nominal cell with a fixed-ε
grid at the paper's gains, e.g. the 26 parts on PyBullet) scores each learned tuner against the
per-part best fixed ε; ``--unguarded RESULTS.json`` (the same evaluation with ``--no-guard``)
gives the guard's cost on the nominal cell (each fixed ε guarded / unguarded); ``--compare
RESULTS.json`` (the same evaluation across cells on another plant, e.g. 2 cells on PyBullet)
gives the plant agreement per controller on the pairs both files hold, beside the seed spread.

    python benchmarks/prior_tuner.py --results runs/s32/cells/results.json \\
        --nominal runs/s32/nominal/results.json --unguarded runs/s32/nominal_noguard/results.json \\
        --compare runs/s32/cells_pyb/results.json --out runs/s32/score.json

Prints a markdown table; ``--out`` writes the numbers as JSON.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Iterable, Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agents.evaluation.metrics import geo_mean  # noqa: E402
from surftrack_env.cells import CellDraw  # noqa: E402

Pair = tuple[str, str]  # (part, cell label)
#: the roles of the controllers an evaluation chooses from its own episodes
SELECTED = ("engineer", "robust", "oracle", "best_eps", "best_gains")


def _load(path: Path) -> dict[str, Any]:
    d = json.loads(Path(path).read_text())
    if not isinstance(d, dict) or "rows" not in d:
        raise SystemExit(f"{path}: not an evaluation's results.json (no 'rows')")
    return d


def _by_controller(rows: Iterable[Mapping[str, Any]]) -> dict[str, dict[Pair, list[Mapping]]]:
    out: dict[str, dict[Pair, list[Mapping]]] = {}
    for r in rows:
        key = (str(r["profile"]), str(r.get("cell") or "nominal"))
        out.setdefault(str(r["controller"]), {}).setdefault(key, []).append(r)
    return out


def _value(rows: Sequence[Mapping[str, Any]]) -> float | None:
    """The pair's seed-mean variance, or None where a seed stopped (or none has a variance)."""
    if not rows or any(r.get("terminated") for r in rows):
        return None
    v = [float(r["var_n2"]) for r in rows if r.get("var_n2") is not None]
    return float(np.mean(v)) if len(v) == len(rows) else None


def _p95(x: Sequence[float]) -> float | None:
    return float(np.percentile(x, 95)) if x else None


def oracle_values(
    by: Mapping[str, Mapping[Pair, list[Mapping]]], grid: Sequence[str]
) -> dict[Pair, float | None]:
    """Per pair, the best finishing grid point's value (None: no grid point finishes)."""
    pairs = {p for g in grid for p in by[g]}
    out: dict[Pair, float | None] = {}
    for p in pairs:
        vals = [v for g in grid if (v := _value(by[g].get(p, []))) is not None]
        out[p] = min(vals) if vals else None
    return out


def score(
    by: Mapping[str, Mapping[Pair, list[Mapping]]],
    oracle: Mapping[Pair, float | None],
    cells: Sequence[str],
    fair: str | None,
    labels: Sequence[str] | None = None,
) -> dict[str, dict[str, Any]]:
    """Per controller, on the pairs of ``cells``: the geo-mean and p95 × the oracle, the geo-mean
    × the fair robust choice, the stops where the oracle survives and the episodes stopped
    (``labels``: only these controllers, default all)."""
    cs = set(cells)
    out: dict[str, dict[str, Any]] = {}
    for lab, pairs in by.items():
        if labels is not None and lab not in labels:
            continue
        r_orc, r_fair = [], []
        stops_orc_survives = stop_pairs = episodes = stopped = n = 0
        for pair, rows in pairs.items():
            if pair[1] not in cs:
                continue
            n += 1
            episodes += len(rows)
            stopped += sum(bool(r.get("terminated")) for r in rows)
            v = _value(rows)
            o = oracle.get(pair)
            if v is None:
                stop_pairs += 1
                if o is not None:
                    stops_orc_survives += 1
                continue
            if o:
                r_orc.append(v / o)
            if fair is not None:
                vf = _value(by.get(fair, {}).get(pair, []))
                if vf:
                    r_fair.append(v / vf)
        out[lab] = {
            "pairs": n,
            "geo_vs_oracle": geo_mean(r_orc),
            "p95_vs_oracle": _p95(r_orc),
            "geo_vs_fair_robust": geo_mean(r_fair),
            "stop_pairs": stop_pairs,
            "stops_where_oracle_survives": stops_orc_survives,
            "episodes": episodes,
            "episodes_stopped": stopped,
        }
    return out


def nominal_vs_best_eps(nom: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """Per non-fixed controller of an evaluation on the nominal cell: the geo-mean over parts of
    its variance / the part's best fixed ε (the lowest finishing seed-mean among ``kind ==
    "fixed"`` rows of ε only, the paper's gains), and the parts it stops on."""
    by = _by_controller(nom["rows"])
    fixed = [
        c
        for c, pairs in by.items()
        if all(r.get("kind") == "fixed" for rs in pairs.values() for r in rs)
        and not c.startswith("best-eps")
        and all(
            abs(float(r.get("kp_scale") or 1.0) - 1.0) < 1e-9 for rs in pairs.values() for r in rs
        )
    ]
    parts = sorted({p for c in fixed for p in by[c]})
    best = {
        p: min((v for c in fixed if (v := _value(by[c].get(p, []))) is not None), default=None)
        for p in parts
    }
    out = {}
    for c, pairs in by.items():
        if c in fixed or c.startswith("best-eps"):
            continue
        ratios = []
        stops = 0
        per_part = {}
        for p in parts:
            v = _value(pairs.get(p, []))
            if v is None:
                stops += int(bool(pairs.get(p)))
                continue
            if best[p]:
                ratios.append(v / best[p])
                per_part[p[0]] = v / best[p]
        out[c] = {
            "parts": len(ratios),
            "geo_vs_best_eps": geo_mean(ratios),
            "worst": max(per_part.items(), key=lambda kv: kv[1]) if per_part else None,
            "stops": stops,
        }
    return out


def guard_cost(guarded: Mapping[str, Any], unguarded: Mapping[str, Any]) -> dict[str, Any]:
    """The guard's cost on the nominal cell: per fixed controller present in both, the geo-mean
    over parts of guarded / unguarded variance, and over all of them."""
    a, b = _by_controller(guarded["rows"]), _by_controller(unguarded["rows"])
    per, allr = {}, []
    for c in sorted(set(a) & set(b)):
        rs = []
        for p, rows in a[c].items():
            va, vb = _value(rows), _value(b[c].get(p, []))
            if va is not None and vb:
                rs.append(va / vb)
        if rs:
            per[c] = geo_mean(rs)
            allr += rs
    return {"per_controller": per, "geo": geo_mean(allr), "max": max(allr) if allr else None}


def agreement(res: Mapping[str, Any], other: Mapping[str, Any]) -> dict[str, Any]:
    """Per controller present in both that runs one setting or tuner everywhere (not a choice
    each file makes from its own episodes, :data:`SELECTED`): the geo-mean over shared finishing
    pairs of the other plant's variance / this one's, its largest and smallest ratio, and the
    median seed spread (std/mean of the seeds) here."""
    a, b = _by_controller(res["rows"]), _by_controller(other["rows"])
    out = {}
    # a choice made from each file's own episodes (engineer's, robust, oracle) is not the same
    # setting in both: only what runs the same setting or tuner everywhere is compared
    same = {
        c
        for c, pairs in a.items()
        if not any(r.get("role") in SELECTED for rs in pairs.values() for r in rs)
    }
    for c in sorted(set(a) & set(b) & same):
        rs, spread = [], []
        for p, rows in b[c].items():
            va, vb = _value(a[c].get(p, [])), _value(rows)
            if va and vb is not None:
                rs.append(vb / va)
                vs = [float(r["var_n2"]) for r in a[c][p]]
                if len(vs) > 1:
                    spread.append(float(np.std(vs, ddof=1) / np.mean(vs)))
        if rs:
            out[c] = {
                "pairs": len(rs),
                "geo_other_over_this": geo_mean(rs),
                "min": min(rs),
                "max": max(rs),
                "seed_spread_median": float(np.median(spread)) if spread else None,
            }
    return out


def _cells(meta: Mapping[str, Any]) -> list[CellDraw]:
    names = {f.name for f in dataclasses.fields(CellDraw)}
    return [CellDraw(**{k: v for k, v in c.items() if k in names}) for c in meta["cells"]]


def _fmt(x: Any, nd: int = 3) -> str:
    return "—" if x is None else (f"{x:.{nd}f}" if isinstance(x, float) else str(x))


def _table(title: str, s: Mapping[str, Mapping[str, Any]], order: Sequence[str]) -> str:
    lines = [
        f"### {title}",
        "",
        "| controller | pairs | × oracle (geo) | p95 × oracle | × fair robust | stop pairs "
        "| stops where the oracle survives | episodes stopped |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for c in order:
        if c not in s:
            continue
        r = s[c]
        lines.append(
            f"| {c} | {r['pairs']} | {_fmt(r['geo_vs_oracle'])} | {_fmt(r['p95_vs_oracle'])} "
            f"| {_fmt(r['geo_vs_fair_robust'])} | {r['stop_pairs']} "
            f"| {r['stops_where_oracle_survives']} | {r['episodes_stopped']}/{r['episodes']} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Score, print the tables; 0."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--results", type=Path, required=True, help="evaluation across cells")
    p.add_argument("--nominal", type=Path, default=None, help="nominal-cell fixed-ε evaluation")
    p.add_argument("--unguarded", type=Path, default=None, help="--nominal's run with --no-guard")
    p.add_argument("--compare", type=Path, default=None, help="the same across cells, other plant")
    p.add_argument(
        "--paper-consistent",
        default=None,
        help="comma-separated cell labels (default: simulate the paper's runs on the cells)",
    )
    p.add_argument("--out", type=Path, default=None, help="write the numbers here (JSON)")
    a = p.parse_args(argv)

    res = _load(a.results)
    by = _by_controller(res["rows"])
    grid = [
        c
        for c, pairs in by.items()
        if any(r.get("role") == "grid" for rs in pairs.values() for r in rs)
    ]
    if not grid:
        raise SystemExit(f"{a.results}: no grid rows; evaluate with --grid and --kp-grid")
    oracle = oracle_values(by, grid)
    cells = _cells(res["meta"])
    drawn = [c.label for c in cells]
    if a.paper_consistent is not None:
        pc = [s.strip() for s in a.paper_consistent.split(",") if s.strip()]
    else:
        from agents.evaluation.cells import paper_consistent

        pc = [c.label for c in paper_consistent(cells).kept]
    order = [c for c in by if c not in grid and not c.startswith("best-eps")]
    fair = "robust fixed[other cells]" if "robust fixed[other cells]" in by else None
    no_survivor = sorted(p for p, v in oracle.items() if v is None and p[1] in drawn)
    from surftrack_env.common.provenance import git_state

    argv_now = sys.argv[1:] if argv is None else list(argv)
    out: dict[str, Any] = {
        "kind": "prior_tuner_score",
        "meta": {
            "command": " ".join(["python benchmarks/prior_tuner.py", *argv_now]),
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
            "git": git_state(),
            "evaluation_command": res["meta"].get("command"),
            "evaluation_git": res["meta"].get("git"),
        },
        "results": str(a.results),
        "cell_seed": res["meta"].get("cell_seed"),
        "cells": [c.to_dict() for c in cells],
        "paper_consistent": pc,
        "pairs_without_survivor": [list(p) for p in no_survivor],
        "drawn": score(by, oracle, drawn, fair, order),
        "paper_consistent_cells": score(by, oracle, pc, fair, order),
        "nominal_cell": score(by, oracle, ["nominal"], fair, order),
    }
    print(
        f"# {a.results}: {len(drawn)} drawn cells (seed {out['cell_seed']}), "
        f"paper-consistent {len(pc)}: {', '.join(pc) or 'none'}; pairs with no surviving grid "
        f"point: {len(no_survivor)}\n"
    )
    print(_table("All drawn cells", out["drawn"], order) + "\n")
    print(_table("Paper-consistent cells", out["paper_consistent_cells"], order) + "\n")
    print(_table("Nominal cell (ε × K_p grid oracle)", out["nominal_cell"], order) + "\n")
    if a.nominal:
        nom = _load(a.nominal)
        out["nominal_vs_best_eps"] = nominal_vs_best_eps(nom)
        print("### On the nominal cell, × the per-part best fixed ε (paper gains)\n")
        print(
            "| controller | parts | × best fixed ε (geo) | worst part | stops |\n|---|---|---|---|---|"
        )
        for c, r in out["nominal_vs_best_eps"].items():
            w = r["worst"]
            print(
                f"| {c} | {r['parts']} | {_fmt(r['geo_vs_best_eps'])} | "
                f"{'—' if w is None else f'{w[0]} {w[1]:.2f}'} | {r['stops']} |"
            )
        print()
        if a.unguarded:
            out["guard_cost_nominal"] = guard_cost(nom, _load(a.unguarded))
            g = out["guard_cost_nominal"]
            print(
                f"Guard's cost on the nominal cell (guarded / unguarded variance, fixed ε): "
                f"geo {_fmt(g['geo'], 4)}, worst {_fmt(g['max'], 4)}\n"
            )
    if a.compare:
        out["plant_agreement"] = agreement(res, _load(a.compare))
        print("### Plant agreement (other plant / this one, shared finishing pairs)\n")
        print(
            "| controller | pairs | ratio (geo) | seed spread (median std/mean) |\n|---|---|---|---|"
        )
        for c, r in out["plant_agreement"].items():
            print(
                f"| {c} | {r['pairs']} | {_fmt(r['geo_other_over_this'])} | "
                f"{_fmt(r['seed_spread_median'])} |"
            )
    if a.out:
        from surftrack_env.common.files import atomic_path

        with atomic_path(a.out) as tmp:
            Path(tmp).write_text(json.dumps(out, indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
