"""Calibration sweep of the simulated cell: force variance vs contact stiffness, latency and ε.

Runs full episodes of the paper's controller with fixed ε and the paper's settings (exp1: F_d 15 N,
Table 1 gains; exp2: F_d 6 N, Table 4 gains) and prints the trimmed statistics of the measured
normal force, overall and per region. Used for docs/physics.md:

    python benchmarks/calibration.py --profile exp1 --stiffness 17,18,18.5,19,19.5,20 --eps 0,0.12
    python benchmarks/calibration.py --profile exp2 --stiffness 17,19,20 --eps 0,0.15,0.5
"""

from __future__ import annotations

import argparse
import itertools
import json
from concurrent.futures import ProcessPoolExecutor


def run_one(job: tuple[str, float, int, float, int]) -> dict:
    """One episode → statistics (runs in a worker process)."""
    from agents.metrics import track_mask
    from surftrack_env.env import paper_settings
    from surftrack_env.profiles import get_profile
    from surftrack_env.sim.cell import CellConfig, PolishingCell
    from surftrack_env.sim.contact import ContactConfig
    from surftrack_env.sim.robot import RobotConfig

    prof_name, k, latency, eps, seed = job
    prof = get_profile(prof_name)
    force_d, gains = paper_settings("exp2" if prof_name == "exp2" else "exp1")
    cfg = CellConfig(
        contact=ContactConfig(stiffness_n_mm=k), robot=RobotConfig(cmd_latency_cycles=latency)
    )
    gains = type(gains)(eps=eps, kp=gains.kp, ki=gains.ki, kd=gains.kd)
    cell = PolishingCell(prof, cfg, gains, controller={"force_d_n": force_d})
    cell.reset(seed=seed)
    log = cell.run()
    cell.close()
    m = track_mask(log, prof)
    x, f = log["x_d_mm"][m], log["force_meas_n"][m]
    out = {
        "profile": prof_name,
        "k_n_mm": k,
        "cmd_latency": latency,
        "eps": eps,
        "seed": seed,
        "mean_n": float(f.mean()),
        "var_n2": float(f.var()),
        "min_n": float(f.min()),
        "max_n": float(f.max()),
    }
    inside = 0 * x > 1
    for r in prof.regions:
        sel = (x >= r.x0_mm) & (x <= r.x1_mm)
        inside |= sel
        out[f"var_{r.kind}_n2"] = float(f[sel].var()) if sel.any() else None
    out["var_other_n2"] = float(f[~inside].var())
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--profile", default="exp1")
    ap.add_argument("--stiffness", default="19", help="comma list [N/mm]")
    ap.add_argument("--latency", default="1", help="comma list of command latencies [cycles]")
    ap.add_argument("--eps", default="0,0.12", help="comma list of ε")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", help="write all rows to this file")
    a = ap.parse_args(argv)
    jobs = list(
        itertools.product(
            [a.profile],
            [float(v) for v in a.stiffness.split(",")],
            [int(v) for v in a.latency.split(",")],
            [float(v) for v in a.eps.split(",")],
            range(a.seeds),
        )
    )
    rows = []
    with ProcessPoolExecutor(a.jobs) as ex:
        for r in ex.map(run_one, jobs):
            rows.append(r)
            print(
                " ".join(
                    f"{k}={v:.4f}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items()
                ),
                flush=True,
            )
    if a.json:
        from surftrack_env.util import atomic_write_text

        atomic_write_text(a.json, json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
