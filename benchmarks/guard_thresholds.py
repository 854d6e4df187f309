"""Choose the force guard's trip level: safety stops and force variance with and without it.

Runs fixed settings (ε, K_p multiplier of the paper's gains) on the validation parts (never a
test part) × cells drawn from the plausible set (``surftrack_env.cells.PLAUSIBLE``, a seed of
its own, not the evaluation's), on the servo plant, once without the guard and once per
candidate (``GuardConfig``'s trip level, ringing level and growth; the others at their defaults),
and prints per candidate: the stops (and those without the guard), the stops the guard turned
into finished runs, the geo-mean variance over the runs both finish (× the unguarded), the
trips; then the nominal cell with the paper's table (exp1, exp2 at ε 0, 0.12, 0.15, 0.5): trips
and variance change, which must be 0 and ≤ 2 %.

    python benchmarks/guard_thresholds.py                      # ≈ 5 min on one core
    python benchmarks/guard_thresholds.py --parts 6 --cells 4  # a quick look

Output quoted in docs/training.md ("The force guard").
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import time
from typing import Any

import numpy as np

from surftrack_env.cells import PLAUSIBLE, draw_cells
from surftrack_env.devices.reference import track_stats
from surftrack_env.env import SurfTrackEnv
from surftrack_env.episode import Phase
from surftrack_env.experiments import settings_for
from surftrack_env.guard import GuardConfig
from surftrack_env.profiles import get_profile

#: the validation draw of cells: its own seed (the evaluation's test draws use CELL_DRAW_SEED)
VALIDATION_CELL_SEED = 7


def run_one(
    profile: str, eps: float, kp_scale: float, cell: dict[str, Any], guard: GuardConfig | None
) -> dict[str, Any]:
    """One episode of a fixed setting; its stop, track variance [N²], peak [× F_d], trips."""
    env = SurfTrackEnv(
        profile=profile, plant="servo", action_mode="eps_gains", cell=cell, guard=guard or False
    )
    try:
        env.reset(seed=0)
        base = env.tuning.base
        a = np.asarray(
            env.tuning.action_for(dataclasses.replace(base, eps=eps, kp=base.kp * kp_scale)),
            dtype=np.float32,
        )
        term = trunc = False
        info: dict[str, Any] = {}
        while not (term or trunc):
            _, _, term, trunc, info = env.step(a)
        log = env.episode_log()
        st = track_stats(log, env.profile) if np.any(log["phase"] == Phase.TRACK) else {"n": 0}
        track = log["phase"] == Phase.TRACK
        peak = float(log["force_meas_n"][track].max()) if np.any(track) else math.nan
        return {
            "stop": bool(term),
            "var": st.get("var_n2", math.nan) if st["n"] else math.nan,
            "peak": peak / env.force_d_n,
            "trips": int(info.get("guard_interventions", 0)),
            "reason": info.get("termination_reason", ""),
        }
    finally:
        env.close()


def _geo(x: list[float]) -> float:
    return float(np.exp(np.mean(np.log(x)))) if x else math.nan


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--parts", type=int, default=12, help="validation parts 0..N-1")
    p.add_argument("--cells", type=int, default=6, help="cells drawn from the plausible set")
    p.add_argument("--cell-seed", type=int, default=VALIDATION_CELL_SEED)
    p.add_argument(
        "--candidates",
        default="0.9:5:9,0.9:0.3:1.6,0.9:0.25:1.4,0.8:0.2:1.3",
        help="candidate guards trip_fraction:ring_fraction:growth (× F_d; 2:9 = no ringing "
        "detector), comma-separated; the other thresholds at GuardConfig's defaults",
    )
    p.add_argument(
        "--settings",
        default="0:1,0.15:1,0.3:1.2,0.3:0.6",
        help="fixed settings ε:K_p-multiplier, comma-separated",
    )
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    t0 = time.perf_counter()
    specs = [tuple(float(x) for x in c.split(":")) for c in args.candidates.split(",")]
    settings = [tuple(float(x) for x in s.split(":")) for s in args.settings.split(",")]
    cells = draw_cells(args.cells, args.cell_seed, PLAUSIBLE.ranges)
    parts = [f"validation:{i}" for i in range(args.parts)]
    candidates: list[tuple[str, GuardConfig | None]] = [("off", None)]
    candidates += [
        (f"{t:g}:{r:g}:{g:g}", GuardConfig(trip_fraction=t, ring_fraction=r, growth=g))
        for t, r, g in specs
    ]
    res: dict[str, list[dict[str, Any]]] = {name: [] for name, _ in candidates}
    for part in parts:
        sett = settings_for("auto", get_profile(part).name)
        for c in cells:
            opts = c.options(sett)
            for eps, kps in settings:
                for name, g in candidates:
                    res[name].append(run_one(part, eps, kps, opts, g))
    n = len(res["off"])
    print(
        f"{len(parts)} validation parts × {len(cells)} plausible cells (seed {args.cell_seed}) × "
        f"{len(settings)} fixed settings {args.settings} = {n} runs per candidate, servo plant"
    )
    print(
        "| guard | stops | stops saved | new stops | var × off (geo, both finish) | trips | "
        "tripped where off finished |"
    )
    print("|---|---|---|---|---|---|---|")
    off = res["off"]
    for name, _ in candidates:
        rows = res[name]
        stops = sum(r["stop"] for r in rows)
        saved = sum(o["stop"] and not r["stop"] for o, r in zip(off, rows, strict=True))
        new = sum(r["stop"] and not o["stop"] for o, r in zip(off, rows, strict=True))
        ratios = [
            r["var"] / o["var"]
            for o, r in zip(off, rows, strict=True)
            if not (o["stop"] or r["stop"]) and o["var"] > 0
        ]
        nt = sum(r["trips"] for r in rows)
        tripped = sum(r["trips"] > 0 for o, r in zip(off, rows, strict=True) if not o["stop"])
        finished = sum(not o["stop"] for o in off)
        print(
            f"| {name} | {stops}/{n} | {saved} | {new} | {_geo(ratios):.4f} | {nt} | "
            f"{tripped}/{finished} |"
        )
    peaks = [r["peak"] for r in off if not r["stop"] and math.isfinite(r["peak"])]
    if peaks:
        print(
            f"unguarded finished runs: track peak × F_d median {np.median(peaks):.2f}, "
            f"p90 {np.percentile(peaks, 90):.2f}, max {max(peaks):.2f}"
        )
    print("\nnominal cell, the paper's table (exp1, exp2 × ε 0, 0.12, 0.15, 0.5; K_p × 1):")
    print("| guard | trips | max var change |")
    print("|---|---|---|")
    nominal_off = {
        (prof, eps): run_one(prof, eps, 1.0, {}, None)
        for prof in ("exp1", "exp2")
        for eps in (0.0, 0.12, 0.15, 0.5)
    }
    pk = max(r["peak"] for r in nominal_off.values())
    for name, g in candidates[1:]:
        nt = 0
        worst = 0.0
        for (prof, eps), o in nominal_off.items():
            r = run_one(prof, eps, 1.0, {}, g)
            nt += r["trips"]
            worst = max(worst, abs(r["var"] / o["var"] - 1.0))
        print(f"| {name} | {nt} | {worst:.2%} |")
    print(f"(unguarded nominal peak: {pk:.2f} F_d)")
    print(f"\n{time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
