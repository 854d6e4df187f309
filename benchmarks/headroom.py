"""Headroom of a per-part choice of ε (and K_p) over one fixed ε for all parts, from an evaluation.

Run an evaluation with a fine ε grid as baselines and a coarse (ε, K_p) grid, then read it:

    python train/evaluate.py --profiles exp1,exp2,heldout --eps 0:0.6:0.05 \\
        --grid 0:0.6:0.2 --kp-grid 0.7,1.3 --seeds 1 --jobs 2 --out runs/headroom
    python benchmarks/headroom.py runs/headroom/results.json

Prints, per profile: the best fixed ε with the paper's gains (oracle: chosen on the episodes it is
scored on), the best of the coarse (ε, K_p) grid, the one ε that is best for all profiles together
(lowest geometric mean of the variance; a setting that trips a safety termination anywhere is
never chosen), and the ratios. A terminated episode counts as not completed.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from collections import defaultdict
from pathlib import Path


def _geo(xs: list[float]) -> float:
    return math.exp(sum(math.log(x) for x in xs) / len(xs)) if xs else math.nan


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("results", type=Path, help="results.json (or results.partial.jsonl)")
    a = ap.parse_args(argv)
    text = a.results.read_text()
    if a.results.suffix == ".jsonl":
        rows = [json.loads(line) for line in text.splitlines() if line.strip()]
    else:
        rows = json.loads(text)["rows"]
    # per profile, per fixed-ε baseline: mean variance over seeds (None if any seed terminated)
    eps_var: dict[str, dict[float, float | None]] = defaultdict(dict)
    grid_best: dict[str, tuple[float, str]] = {}
    acc: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for r in rows:
        if r.get("error"):
            continue
        acc[(r["profile"], r["controller"])].append(r)
    for (prof, ctrl), rs in acc.items():
        bad = any(r["terminated"] for r in rs)
        var = sum(r["var_n2"] for r in rs) / len(rs)
        m = re.fullmatch(r"eps=([0-9.]+)", ctrl)
        if m:
            eps_var[prof][float(m.group(1))] = None if bad else var
        if ctrl.startswith("best-eps+gains") and not bad:
            grid_best[prof] = (var, ctrl)
    profiles = sorted(eps_var, key=lambda p: (not p.startswith("exp"), p))
    if not profiles:
        print("no fixed-ε rows found", file=sys.stderr)
        return 2
    grid = sorted({e for p in profiles for e in eps_var[p]})
    ok = [e for e in grid if all(eps_var[p].get(e) is not None for p in profiles)]
    if not ok:
        print("every ε terminates on some profile: no single ε for all", file=sys.stderr)
        return 2
    one = min(ok, key=lambda e: _geo([eps_var[p][e] for p in profiles]))
    print(f"one fixed ε for all {len(profiles)} profiles: ε = {one:g} (paper gains)\n")
    print(
        "| profile | ε=0 | one ε for all | best ε per profile | ratio | best (ε, K_p) grid | ratio |"
    )
    print("|---|---|---|---|---|---|---|")
    r_eps, r_grid = [], []
    for p in profiles:
        done = {e: v for e, v in eps_var[p].items() if v is not None}
        be = min(done, key=done.get)
        v1 = eps_var[p][one]
        ratio = done[be] / v1
        r_eps.append(ratio)
        v0 = eps_var[p].get(0.0)
        g = grid_best.get(p)
        gcell, gr = "—", ""
        if g is not None:
            best = min(g[0], done[be])
            r_grid.append(best / v1)
            gcell, gr = f"{g[0]:.4f}", f"{best / v1:.2f}"
        v0s = "terminated" if v0 is None else f"{v0:.4f}"
        print(
            f"| {p} | {v0s} | {v1:.4f} | {done[be]:.4f} (ε {be:g}) | {ratio:.2f} | {gcell} | {gr} |"
        )
    print(
        f"\ngeo-mean ratio, per-profile best ε / one ε: {_geo(r_eps):.3f}; with the (ε, K_p) grid:"
        f" {_geo(r_grid):.3f} ({len(r_grid)} profiles)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
