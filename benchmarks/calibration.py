"""Calibration of the simulated cell against the paper's fixed-ε results, and its sensitivity.

Runs full episodes of the paper's controller with fixed ε and the paper's settings (exp1: F_d 15 N,
Table 1 gains; exp2: F_d 6 N, Table 4 gains) and prints the trimmed statistics of the measured
normal force beside the paper's. Used for docs/physics.md:

    python benchmarks/calibration.py --table                 # the five numbers + ±25 % sensitivity
    python benchmarks/calibration.py --profile exp1 --stiffness 17,19,20 --eps 0,0.12   # a sweep
    python benchmarks/calibration.py --realism ideal --profile exp1 --stiffness 19 --eps 0,0.12

``--table`` runs the default (as-printed) cell at the calibrated values and then each unknown at
−25 % and +25 %: the series stiffness of each experiment, the friction coefficient, the sensor's
noise and every mechanism of the printed part together (all ranges scaled).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from typing import Any

from surftrack_env.paper import published_rows

#: The paper's Tables 2 and 5 (surftrack_env/paper.py): (profile, ε) → published row.
PAPER = published_rows()


def run_one(job: dict[str, Any]) -> dict[str, Any]:
    """One episode → statistics (runs in a worker process).

    ``job``: profile, eps, seed, realism, and optional overrides stiffness_n_mm, friction,
    noise_scale, part_scale, cmd_latency.
    """
    import numpy as np

    from agents.evaluation.metrics import track_mask
    from surftrack_env.experiments import EXPERIMENTS
    from surftrack_env.profiles import get_profile
    from surftrack_env.sim.cell import CellConfig, PolishingCell

    prof = get_profile(job["profile"])
    exp = EXPERIMENTS["exp2" if job["profile"] == "exp2" else "exp1"]
    base = CellConfig.ideal() if job.get("realism") == "ideal" else CellConfig()
    k = job.get("stiffness_n_mm")
    if k is None:
        k = (
            base.contact.stiffness_n_mm
            if job.get("realism") == "ideal"
            else exp.series_stiffness_n_mm
        )
    contact = replace(base.contact, stiffness_n_mm=float(k))
    if "friction" in job:
        contact = replace(contact, friction=float(job["friction"]))
    cfg = replace(
        base,
        contact=contact,
        sensor=base.sensor.scaled_noise(float(job.get("noise_scale", 1.0))),
        part=base.part.scaled(float(job.get("part_scale", 1.0))),
        robot=replace(base.robot, cmd_latency_cycles=int(job.get("cmd_latency", 1))),
    )
    gains = replace(exp.gains, eps=float(job["eps"]))
    cell = PolishingCell(prof, cfg, gains, controller={"force_d_n": exp.force_d_n})
    cell.reset(seed=int(job.get("seed", 0)))
    log = cell.run()
    cell.close()
    m = track_mask(log, prof)
    x, f = log["m_x_mm"][m], log["force_meas_n"][m]
    out = dict(job)
    out.update(
        k_n_mm=float(k),
        mean_n=float(f.mean()),
        var_n2=float(f.var()),
        min_n=float(f.min()),
        max_n=float(f.max()),
        k_n_range=(float(log["contact_k_n_mm"][m].min()), float(log["contact_k_n_mm"][m].max())),
    )
    inside = np.zeros(x.shape, dtype=bool)
    for r in prof.regions:
        sel = (x >= r.x0_mm) & (x <= r.x1_mm)
        inside |= sel
        out[f"var_{r.kind}_n2"] = float(f[sel].var()) if sel.any() else None
    out["var_other_n2"] = float(f[~inside].var())
    return out


_FIVE = tuple(PAPER)


def _table_jobs(seeds: int) -> list[dict[str, Any]]:
    from surftrack_env.experiments import EXPERIMENTS
    from surftrack_env.sim.contact import ContactConfig

    variants: list[tuple[str, dict[str, Any]]] = [("calibrated", {})]
    for f in (0.75, 1.25):
        variants.append((f"series k ×{f}", {"k_scale": f}))  # per experiment, resolved below
        variants.append((f"μ ×{f}", {"friction": ContactConfig().friction * f}))
        variants.append((f"sensor noise ×{f}", {"noise_scale": f}))
        variants.append((f"part mechanisms ×{f}", {"part_scale": f}))
    jobs = []
    for label, v in variants:
        for (prof, eps), seed in itertools.product(_FIVE, range(seeds)):
            job: dict[str, Any] = {"variant": label, "profile": prof, "eps": eps, "seed": seed}
            job.update({k: val for k, val in v.items() if k != "k_scale"})
            if "k_scale" in v:
                job["stiffness_n_mm"] = EXPERIMENTS[prof].series_stiffness_n_mm * v["k_scale"]
            jobs.append(job)
    return jobs


def _print_table(rows: list[dict[str, Any]]) -> None:
    import numpy as np

    by: dict[tuple[str, str, float], list[dict[str, Any]]] = {}
    for r in rows:
        by.setdefault((r["variant"], r["profile"], r["eps"]), []).append(r)
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    head = " | ".join(f"{p} ε {e:g}" for p, e in _FIVE)
    print(f"| variant | {head} |")
    print("|---|" + "---|" * len(_FIVE))
    print(
        "| paper | "
        + " | ".join(
            f"{PAPER[pe].var_n2:.4f} ({PAPER[pe].min_n:.1f}–{PAPER[pe].max_n:.1f})" for pe in _FIVE
        )
        + " |"
    )
    for v in variants:
        cells = []
        for p, e in _FIVE:
            rs = by.get((v, p, e), [])
            if not rs:
                cells.append("—")
                continue
            var = float(np.mean([r["var_n2"] for r in rs]))
            lo = min(r["min_n"] for r in rs)
            hi = max(r["max_n"] for r in rs)
            ratio = var / PAPER[(p, e)].var_n2
            cells.append(f"{var:.4f} ×{ratio:.2f} ({lo:.1f}–{hi:.1f})")
        print(f"| {v} | " + " | ".join(cells) + " |")
    print("\ncells: seed-mean variance [N²], ×ratio to the paper, (min–max [N]) over the seeds")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--table", action="store_true", help="the calibration table + sensitivity")
    ap.add_argument("--profile", default="exp1")
    ap.add_argument("--realism", default="as_printed", choices=("as_printed", "ideal"))
    ap.add_argument("--stiffness", default="", help="comma list [N/mm] (default: calibrated)")
    ap.add_argument("--friction", default="", help="comma list of μ (default: the cell's)")
    ap.add_argument("--latency", default="1", help="comma list of command latencies [cycles]")
    ap.add_argument("--eps", default="0,0.12", help="comma list of ε")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", help="write all rows to this file")
    a = ap.parse_args(argv)
    if a.table:
        jobs = _table_jobs(a.seeds)
    else:
        ks = [float(v) for v in a.stiffness.split(",")] if a.stiffness else [None]
        mus = [float(v) for v in a.friction.split(",")] if a.friction else [None]
        jobs = []
        for k, mu, lat, eps, seed in itertools.product(
            ks,
            mus,
            [int(v) for v in a.latency.split(",")],
            [float(v) for v in a.eps.split(",")],
            range(a.seeds),
        ):
            job: dict[str, Any] = {
                "variant": "sweep",
                "profile": a.profile,
                "realism": a.realism,
                "eps": eps,
                "seed": seed,
                "cmd_latency": lat,
            }
            if k is not None:
                job["stiffness_n_mm"] = k
            if mu is not None:
                job["friction"] = mu
            jobs.append(job)
    rows = []
    from tqdm import tqdm

    with ProcessPoolExecutor(a.jobs) as ex:
        for r in tqdm(ex.map(run_one, jobs), total=len(jobs), desc="episodes"):
            rows.append(r)
            if not a.table:
                tqdm.write(
                    " ".join(
                        f"{k}={v:.4f}" if isinstance(v, float) and math.isfinite(v) else f"{k}={v}"
                        for k, v in r.items()
                    )
                )
    if a.table:
        _print_table(rows)
    if a.json:
        from surftrack_env.common.files import atomic_write_text

        atomic_write_text(a.json, json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
