"""The executor's scaling and Ray's overhead per episode against the local process pool.

Runs the same evaluation episodes (:func:`agents.evaluation.pipeline.run_job`, a fixed ε on a short flat
profile at 4× the paper's feed, one seed per episode) through :mod:`agents.pools`' executor:

- the spawn pool with 1 and with 2 workers, and a local Ray cluster with 1 and 2 CPUs;
- each after a warm-up round (every worker has imported the simulator and built its env), timed
  over ``--episodes`` episodes, the order of the four runs repeated ``--repeats`` times and the
  fastest of each kept (the other load on the machine only slows a run down).

Prints (and with ``--out`` writes) a JSON document: seconds per episode of each run, the 1 → 2
worker speed-up of each backend, and Ray's overhead per episode against the pool with the same
workers as a fraction of the pool's episode time. Not a test::

    nice .venv/bin/python benchmarks/executor_overhead.py --episodes 16 --repeats 2
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path
from typing import Any

log = logging.getLogger("surftrack.executor_overhead")


def _jobs(n: int, first_seed: int, dx_mm: float, length_mm: float) -> list[Any]:
    from agents.evaluation.baselines import GainPoint
    from agents.evaluation.controllers import ControllerSpec
    from agents.evaluation.pipeline import Job
    from surftrack_env.profiles import SegmentBuilder

    prof = (
        SegmentBuilder()
        .flat(length_mm)
        .build(
            f"flat{length_mm:g}",
            contact_start_mm=2.5,
            contact_end_mm=length_mm - 2.0,
            trim_windows_mm=((2.5, 2.8),),
        )
    )
    spec = ControllerSpec.fixed(GainPoint(0.12))
    return [Job(prof, spec, first_seed + i, {"dx_mm": dx_mm}) for i in range(n)]


def _timed(backend: str, workers: int, args: argparse.Namespace, seed0: int) -> dict[str, Any]:
    """Seconds per episode of one backend and worker count (after its warm-up round)."""
    from agents.evaluation.pipeline import run_job
    from agents.pools import ExecutorSpec, open_executor

    # one worker is one worker process, not this process: like for like
    spec = ExecutorSpec(jobs=workers, ray="" if backend == "ray" else None, inline_single=False)
    t0 = time.perf_counter()
    with open_executor(spec) as ex:
        start_s = time.perf_counter() - t0
        warm = ex.map(run_job, _jobs(2 * workers, 10_000 + seed0, args.dx_mm, args.length_mm))
        t1 = time.perf_counter()
        res = ex.map(run_job, _jobs(args.episodes, seed0, args.dx_mm, args.length_mm))
        wall = time.perf_counter() - t1
        where = ex.provenance
    bad = [r.row.error for r in warm + res if r.row.error]
    if bad:
        raise RuntimeError(f"episodes failed: {bad[:3]}")
    return {
        "backend": backend,
        "workers": workers,
        "episodes": args.episodes,
        "wall_s": wall,
        "s_per_episode": wall / args.episodes,
        "episode_s_in_worker": sum(r.row.wall_s for r in res) / len(res),
        "start_s": start_s,
        "executor": where,
        "var_n2": [r.row.var_n2 for r in res],
    }


def main(argv: list[str] | None = None) -> int:
    """Entry point; prints the JSON document."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=16, help="timed episodes per run")
    p.add_argument("--repeats", type=int, default=2, help="rounds of the four runs (best kept)")
    p.add_argument("--dx-mm", type=float, default=0.048, help="feed per cycle [mm]")
    p.add_argument("--length-mm", type=float, default=22.0, help="profile length [mm]")
    p.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    runs: dict[tuple[str, int], dict[str, Any]] = {}
    for rep in range(args.repeats):
        for backend, workers in (("pool", 1), ("ray", 1), ("pool", 2), ("ray", 2)):
            r = _timed(backend, workers, args, seed0=0)
            log.warning("round %d %s×%d: %.3f s/episode", rep, backend, workers, r["s_per_episode"])
            best = runs.get((backend, workers))
            if best is None or r["wall_s"] < best["wall_s"]:
                runs[(backend, workers)] = r
    same = all(runs[k]["var_n2"] == runs[("pool", 1)]["var_n2"] for k in runs)
    spe = {k: v["s_per_episode"] for k, v in runs.items()}
    doc = {
        "kind": "executor_overhead",
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "command": " ".join(["python", "benchmarks/executor_overhead.py", *(argv or sys.argv[1:])]),
        "runs": [{k: v for k, v in r.items() if k != "var_n2"} for r in runs.values()],
        "identical_results": same,
        "speedup_1_to_2": {b: spe[(b, 1)] / spe[(b, 2)] for b in ("pool", "ray")},
        "ray_overhead_per_episode": {
            str(w): (spe[("ray", w)] - spe[("pool", w)]) / spe[("pool", w)] for w in (1, 2)
        },
    }
    text = json.dumps(doc, indent=2)
    print(text)
    if args.out is not None:
        from surftrack_env.common.files import atomic_write_text

        atomic_write_text(args.out, text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
