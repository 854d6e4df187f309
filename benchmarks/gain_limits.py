"""The K_p a tuner must reach: exp1 and exp2 on a set's hardest cell, over K_p multipliers.

Item "Gain limits the physics needs" (issue 32): the tuner's limits (surftrack_env/tuning.py
``TuningLimits.kp_scale``) must hold the stiffest plausible cell at the longest plausible
latency. This runs the paper's two experiments (F_d, K_i, K_d as published; K_p × each
multiplier; fixed ε) on :meth:`surftrack_env.cells.CellSet.stiffest` — the highest stiffness and
latency, the lowest damping, the rest the settings' own (``--hardest``: every unknown at its
hardest end, :meth:`~surftrack_env.cells.CellSet.hardest`) — on the servo plant, and prints
per (part, ε, K_p ×) whether the episode finished without a safety stop, its track variance and
peak force::

    python benchmarks/gain_limits.py --kp 0.1,0.15,0.2,0.25,0.3,0.4 --eps 0,0.3,0.6

``--json PATH`` writes the rows. Set ``--cell-set training_v1`` for the narrow set's corner.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agents.evaluation.cells import unguarded  # noqa: E402
from agents.evaluation.metrics import track_mask  # noqa: E402
from surftrack_env.cells import CellDraw, cell_set  # noqa: E402
from surftrack_env.controller import ControllerGains  # noqa: E402
from surftrack_env.env import SurfTrackEnv  # noqa: E402
from surftrack_env.experiments import settings_for  # noqa: E402
from surftrack_env.tuning import TuningLimits  # noqa: E402


def run_one(part: str, cell: CellDraw, eps: float, kp: float, seed: int, plant: str) -> dict:
    """One episode of ``part`` on ``cell`` at ε and K_p × ``kp`` (paper K_i, K_d)."""
    limits = TuningLimits(kp_scale=(min(0.01, kp), max(1.2, kp)))
    env = SurfTrackEnv(
        profile=part,
        action_mode="eps_gains",
        plant=plant,
        tuning_limits=limits,
        cell=cell.options(settings_for("auto", part)),
        **unguarded(),  # the loop itself, no force guard under it
    )
    try:
        env.reset(seed=seed)
        b = env.tuning.base
        a = np.asarray(
            env.tuning.action_for(ControllerGains(eps=eps, kp=b.kp * kp, ki=b.ki, kd=b.kd)),
            dtype=np.float32,
        )
        term = trunc = False
        info: dict[str, Any] = {}
        while not (term or trunc):
            _, _, term, trunc, info = env.step(a)
        lg = env.episode_log()
        f_all = np.asarray(lg["force_meas_n"])
        f = f_all[track_mask(lg, env.profile)]
        return {
            "part": part,
            "eps": eps,
            "kp_scale": kp,
            "stopped": bool(term),
            "reason": info.get("termination_reason") if term else None,
            "var_n2": float(f.var()) if f.size and not term else None,
            "peak_n": float(f_all.max()),
            "force_d_n": float(env.force_d_n),
        }
    finally:
        env.close()


def main(argv: list[str] | None = None) -> int:
    """Print the table; 0."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cell-set", default="plausible", help="the set whose corner is run")
    p.add_argument("--parts", default="exp1,exp2", help="parts (exp1, exp2)")
    p.add_argument("--kp", default="0.1,0.15,0.2,0.25,0.3,0.4", help="K_p multipliers")
    p.add_argument("--eps", default="0,0.3,0.6", help="fixed ε values")
    p.add_argument("--seed", type=int, default=0, help="episode seed")
    p.add_argument("--plant", default="servo", help="servo or pybullet")
    p.add_argument("--json", default=None, help="write the rows here")
    p.add_argument(
        "--hardest", action="store_true", help="every unknown at its hardest end, not the stiffest"
    )
    a = p.parse_args(argv)
    s = cell_set(a.cell_set)
    cell = s.hardest() if a.hardest else s.stiffest()
    print(f"corner of {a.cell_set!r}: {cell.to_dict()}")
    rows = []
    t0 = time.perf_counter()
    for part in a.parts.split(","):
        for eps in (float(x) for x in a.eps.split(",")):
            for kp in (float(x) for x in a.kp.split(",")):
                r = run_one(part, cell, eps, kp, a.seed, a.plant)
                rows.append(r)
                v = "—" if r["var_n2"] is None else f"{r['var_n2']:.4f}"
                print(
                    f"{part:5} ε {eps:<4g} K_p × {kp:<5g} "
                    f"{'STOP ' + str(r['reason']) if r['stopped'] else 'ok':<22} var {v:>9} N²  "
                    f"peak {r['peak_n']:6.1f} N (F_d {r['force_d_n']:g})",
                    flush=True,
                )
    print(f"{len(rows)} episodes in {time.perf_counter() - t0:.0f} s")
    if a.json:
        Path(a.json).write_text(json.dumps({"cell": cell.to_dict(), "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
