"""Speed benchmark: control cycles per second of SurfTrack-v0 against raw PyBullet stepping.

``python -m surftrack_env.bench [--profile exp1] [--eps 0.12] [--json out.json]`` (also
``surftrack-bench``) runs, in this one process (one core):

1. a full episode of ``SurfTrack-v0`` on the profile with a fixed ε (reset included), timing the
   env's control cycles;
2. raw ``stepSimulation`` of the same scene (the TX90 pressed on the part, motors holding; the
   ideal cell's contact planes in place — the as-printed cell has none, its contact is solved per
   cycle outside the engine): the physics alone, per control cycle (``physics_hz/control_hz``
   steps);

and reports cycles/s, the real-time factor (simulated s per wall s), the env's overhead over the
physics (everything that is not ``stepSimulation``: controller, kinematics, sensor, contact
geometry, logging, the Gymnasium wrapper) and the peak resident memory.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time

import numpy as np
import pybullet as p

from .controller import ControllerGains
from .env import SurfTrackEnv


def run_benchmark(
    profile: str = "exp1", eps: float = 0.12, raw_cycles: int = 3000, realism: str = "as_printed"
) -> dict:
    """Measure and return the figures (see the module docstring)."""
    env = SurfTrackEnv(profile=profile, action_mode="eps", realism=realism)
    t0 = time.perf_counter()
    env.reset(seed=0)
    t_reset = time.perf_counter() - t0
    cell = env.cell
    base = env.tuning.base
    a = env.tuning.action_for(ControllerGains(eps=eps, kp=base.kp, ki=base.ki, kd=base.kd))
    a = a.astype(np.float32)
    n0 = cell.n_cycles
    t0 = time.perf_counter()
    while True:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            break
    t_env = time.perf_counter() - t0
    cycles = cell.n_cycles - n0
    sim_s = cycles * cell.config.dt_s

    # raw physics of the same scene: put the arm back in contact mid-profile and step only
    env.reset(seed=0)
    for _ in range(50):
        env.step(a)
    cid = cell.world.client._client
    sub = cell.config.substeps
    t0 = time.perf_counter()
    for _ in range(raw_cycles * sub):
        p.stepSimulation(physicsClientId=cid)
    t_raw = time.perf_counter() - t0
    env.close()

    env_us = t_env / cycles * 1e6
    raw_us = t_raw / raw_cycles * 1e6
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {
        "profile": profile,
        "realism": realism,
        "episode_cycles": cycles,
        "simulated_s": sim_s,
        "env_wall_s": t_env,
        "reset_wall_s": t_reset,
        "env_cycles_per_s": cycles / t_env,
        "real_time_factor": sim_s / t_env,
        "raw_physics_cycles_per_s": raw_cycles / t_raw,
        "env_us_per_cycle": env_us,
        "physics_us_per_cycle": raw_us,
        "overhead_pct_of_physics": 100.0 * (env_us - raw_us) / raw_us,
        "peak_rss_mb": peak_kb / 1024.0,
        "physics_hz": cell.config.world.physics_hz,
        "control_hz": cell.config.control_hz,
        "python": sys.version.split()[0],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--profile", default="exp1", help="profile spec (default exp1)")
    ap.add_argument("--eps", type=float, default=0.12, help="fixed ε of the run (default 0.12)")
    ap.add_argument("--raw-cycles", type=int, default=3000, help="cycles of raw stepping")
    ap.add_argument("--realism", default="as_printed", choices=("as_printed", "ideal"))
    ap.add_argument("--json", help="also write the figures to this JSON file")
    args = ap.parse_args(argv)
    r = run_benchmark(args.profile, args.eps, args.raw_cycles, args.realism)
    print(
        f"SurfTrack-v0 ({r['realism']}) on {r['profile']}: {r['episode_cycles']} control cycles "
        f"({r['simulated_s']:.1f} s simulated) in {r['env_wall_s']:.2f} s wall"
    )
    print(
        f"  env:      {r['env_cycles_per_s']:8.0f} cycles/s  {r['env_us_per_cycle']:6.1f} µs/cycle"
        f"  real-time factor {r['real_time_factor']:.1f}x"
    )
    print(
        f"  physics:  {r['raw_physics_cycles_per_s']:8.0f} cycles/s  "
        f"{r['physics_us_per_cycle']:6.1f} µs/cycle (raw stepSimulation, same scene)"
    )
    print(
        f"  overhead: {r['overhead_pct_of_physics']:.0f} % of the physics time; "
        f"peak RSS {r['peak_rss_mb']:.0f} MB; reset {r['reset_wall_s'] * 1e3:.0f} ms"
    )
    if args.json:
        from .util import atomic_write_text

        atomic_write_text(args.json, json.dumps(r, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
