"""The engine's settings against the force statistics: which physics can be made cheaper.

    python benchmarks/physics_settings.py [--seeds 2] [--eps 0.12] [--json out.json]

For each engine setting (one process, one core) runs exp1 and exp2 on the as-printed cell at a
fixed ε with the paper's gains and prints the track-phase force variance and mean (seeds 0..N−1,
the same sensor noise and part for every setting), their change against the default, and the wall
time per control cycle of the whole episode. Settings: the default (1 kHz, 20 solver iterations,
the period's 10 steps in one engine call), the same physics stepped one engine call per step
(the former loop), 10 and 50 solver iterations, 500 Hz and 2 kHz physics.

A setting is kept only where the statistics stay the same: docs/physics.md ("Speed") has the table
and the choice.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.evaluation.metrics import episode_metrics
from surftrack_env.common.files import atomic_write_text
from surftrack_env.controller import ControllerGains
from surftrack_env.env import SurfTrackEnv

SETTINGS: dict[str, dict[str, Any]] = {
    "default (1 kHz, 20 it., batched)": {},
    "one engine call per step": {"batch_substeps": False},
    "10 solver iterations": {"solver_iterations": 10},
    "50 solver iterations": {"solver_iterations": 50},
    "500 Hz physics": {"physics_hz": 500.0},
    "2 kHz physics": {"physics_hz": 2000.0},
}


def run(profile: str, cell: dict[str, Any], eps: float, seed: int) -> tuple[float, float, float]:
    """(variance [N²], mean [N], µs per control cycle) of one fixed-ε episode."""
    env = SurfTrackEnv(profile=profile, action_mode="eps", cell=cell)
    env.reset(seed=seed)
    base = env.tuning.base
    a = env.tuning.action_for(ControllerGains(eps=eps, kp=base.kp, ki=base.ki, kd=base.kd))
    n0 = env.cell.n_cycles
    t0 = time.perf_counter()
    while True:
        _, _, term, trunc, _ = env.step(a.astype(np.float32))
        if term or trunc:
            break
    us = (time.perf_counter() - t0) / (env.cell.n_cycles - n0) * 1e6
    m = episode_metrics(env.episode_log(), env.profile, env.force_d_n)
    env.close()
    return float(m.var_n2), float(m.mean_n), us


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--eps", type=float, default=0.12)
    ap.add_argument("--json", help="also write the table to this JSON file")
    args = ap.parse_args(argv)
    table: dict[str, dict[str, Any]] = {}
    for name, cell in SETTINGS.items():
        row: dict[str, Any] = {}
        for prof in ("exp1", "exp2"):
            res = [run(prof, cell, args.eps, s) for s in range(args.seeds)]
            row[prof] = {
                "var_n2": [r[0] for r in res],
                "mean_n": [r[1] for r in res],
                "us_per_cycle": float(np.median([r[2] for r in res])),
            }
        table[name] = row
        print(f"done: {name}", file=sys.stderr)
    ref = table[next(iter(SETTINGS))]
    print("| setting | exp1 var [N²] (Δ) | exp2 var [N²] (Δ) | exp1 mean | µs/cycle (exp1) |")
    print("|---|---|---|---|---|")
    for name, row in table.items():
        cells = []
        for prof in ("exp1", "exp2"):
            v = np.mean(row[prof]["var_n2"])
            d = 100.0 * (v / np.mean(ref[prof]["var_n2"]) - 1.0)
            cells.append(f"{v:.5f} ({d:+.2f} %)")
        mean1 = np.mean(row["exp1"]["mean_n"])
        print(
            f"| {name} | {cells[0]} | {cells[1]} | {mean1:.4f} | "
            f"{row['exp1']['us_per_cycle']:.0f} |"
        )
    if args.json:
        atomic_write_text(args.json, json.dumps(table, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
