"""Soak benchmark: N consecutive full runs of exp1 and exp2 through the virtual cell (not a test).

``python benchmarks/soak_virtual_cell.py [--runs N] [--profiles exp1 exp2] [--gains paper schedule]
[--schedule exp1=PATH ...] [--load-procs K | --load-cmd "make run"] [--json out.json]``

What it does, per profile: starts one ``surftrack-virtual-cell`` process (free ports,
``--reset-on-disconnect``: the arm goes back to the start pose after each session, as a soak of
one long-lived server) and, beside it, a *bare 10 ms sleep loop* process (the same
``sleep_until`` deadline sleep, nothing else: what this machine's scheduler gives any 10 ms
loop); then runs ``surftrack-drive`` as a user does (its own process, default limits and link
budget, ``--yes --json``) N times with each gain source:

* ``paper``: the paper's gains for the profile (the CLI's default);
* ``schedule``: a gain schedule JSON — the one given with ``--schedule PROFILE=PATH`` (e.g. what
  ``make run`` exported), else one built here from fixed values (the paper's gains at every x,
  ``surftrack_env.tuners.GainSchedule`` saved and loaded through its file format).

Then it prints completed/total, each run's track variance against the in-process cell (the
paper's gains: :class:`~surftrack_env.sim.cell.PolishingCell` over ``--sim-seeds`` seeds; a
schedule: the env run by :class:`surftrack_env.tuners.ScheduleTuner`), and timing percentiles
(p50/p99/p99.9/max lateness [ms]) of the driver, the virtual cell's tick loop and the bare loop.

A full exp1 run takes ~115 s of real time, exp2 ~135 s. ``--load-procs K`` adds K CPU-bound
processes for the whole soak (a synthetic training load); ``--load-cmd`` runs a shell command
instead (e.g. ``make run``) and stops it at the end. Report the machine's load (``uptime``) with
the numbers: on a shared box they say as much about the neighbours as about the code.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from surftrack_env.paper import DX_MM  # noqa: E402


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


# ---------------------------------------------------------------------------------------------
# the bare loop and the load


def bare_loop(out: Path, spin_s: float, rt_priority: int = 0) -> int:
    """A 10 ms ``sleep_until`` loop until SIGINT/SIGTERM; writes its lateness stats to ``out``."""
    from surftrack_env.driver.realtime import (
        TimingRecorder,
        freeze_gc,
        set_realtime_priority,
        sleep_until,
    )

    if rt_priority:
        set_realtime_priority(rt_priority)

    stop = {"now": False}

    def _stop(signum: int, frame: Any) -> None:
        stop["now"] = True

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    rec = TimingRecorder(("lateness",), capacity=1 << 19)
    freeze_gc()
    dt = 0.01
    t0 = time.perf_counter() + dt
    k = 0
    while not stop["now"]:
        deadline = t0 + k * dt
        sleep_until(deadline, spin_s)
        late = time.perf_counter() - deadline
        rec.record(late * 1e3)
        k += 1
        if late > 3 * dt:  # as the virtual cell: restart the clock instead of a burst
            t0, k = time.perf_counter() + dt, 0
    stats = {"ticks": rec.count, **rec.percentiles("lateness")}
    out.write_text(json.dumps(stats))
    return 0


def burn() -> int:  # pragma: no cover - a load process
    x = 0
    while True:
        x = (x * 1103515245 + 12345) & 0x7FFFFFFF


# ---------------------------------------------------------------------------------------------
# gains and the in-process reference


def fixed_schedule(profile: Any, path: Path) -> Path:
    """A ``surftrack-gain-schedule/1`` JSON with the paper's gains at every x (fixed values)."""
    from surftrack_env.devices.reference import constant_schedule
    from surftrack_env.experiments import experiment, settings_for

    exp = experiment(settings_for("auto", profile.name))
    base, eps, fd = exp.gains, exp.eps_paper, exp.force_d_n
    command = "benchmarks/soak_virtual_cell.py fixed_schedule (paper gains at every x)"
    sched = constant_schedule(profile, base, eps, fd, DX_MM, command)
    sched.save(path)
    return path


def _track_var(log: dict[str, np.ndarray], profile: Any) -> dict[str, float]:
    """n, mean [N], var [N²] of the measured F_n over the samples the evaluation counts."""
    from surftrack_env.devices.reference import track_stats

    return track_stats(log, profile)


def reference(profile: Any, gains: str, schedule: Path | None, seeds: int) -> dict[str, Any]:
    """Track statistics of the in-process cell for the same gains, mean over ``seeds``."""
    runs = []
    if gains == "paper":
        from dataclasses import replace

        from surftrack_env.experiments import experiment, settings_for
        from surftrack_env.sim.cell import CellConfig, PolishingCell

        exp = experiment(settings_for("auto", profile.name))
        g, fd = replace(exp.gains, eps=exp.eps_paper), exp.force_d_n
        for s in range(seeds):
            cfg = CellConfig.for_experiment(exp.name)
            cell = PolishingCell(
                profile, cfg, gains=g, controller={"force_d_n": fd, "dx_mm": DX_MM}
            )
            try:
                cell.reset(seed=s)
                runs.append(_track_var(cell.run(), profile))
            finally:
                cell.close()
        how = "PolishingCell, fixed gains"
    else:
        import gymnasium as gym

        import surftrack_env  # noqa: F401 - registers SurfTrack-v0
        from agents.evaluation.rollout import make_env_kwargs, run_episode
        from surftrack_env.tuners.schedule import ScheduleTuner

        tuner = ScheduleTuner.load(schedule, profile=profile)
        env = gym.make("SurfTrack-v0", **make_env_kwargs({"randomize": False}, tuner, profile))
        try:
            for s in range(seeds):
                runs.append(_track_var(run_episode(env, tuner, seed=s).log, profile))
        finally:
            env.close()
        how = "SurfTrack-v0 env, ScheduleTuner"
    return {
        "how": how,
        "runs": runs,
        "var_n2": float(np.mean([r["var_n2"] for r in runs])),
        "mean_n": float(np.mean([r["mean_n"] for r in runs])),
    }


# ---------------------------------------------------------------------------------------------
# one profile: cell + bare loop, N drives per gain source


def _drive(
    ports: dict, profile: str, schedule: Path | None, log: Path, rt_priority: int
) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "surftrack_env.driver.cli", "--profile", profile]
    cmd += ["--host", ports["host"], "--sensor-port", str(ports["sensor"])]
    cmd += ["--motion-port", str(ports["motion"]), "--state-port", str(ports["state"])]
    cmd += ["--yes", "--json", "--log", str(log), "--log-level", "WARNING"]
    if schedule is not None:
        cmd += ["--schedule", str(schedule)]
    if rt_priority:
        cmd += ["--rt-priority", str(rt_priority)]
    t0 = time.monotonic()
    p = subprocess.run(cmd, capture_output=True, text=True, env=_env(), timeout=900)
    wall = time.monotonic() - t0
    try:
        res = json.loads(p.stdout.strip().splitlines()[-1])
    except (IndexError, json.JSONDecodeError):
        res = {"completed": False, "reason": "no_result", "detail": p.stderr[-2000:]}
    res["wall_s"] = wall
    res["stderr_tail"] = p.stderr[-1500:]
    return res


def soak_profile(name: str, args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    from surftrack_env.profiles import get_profile

    profile = get_profile(name)
    scheds: dict[str, Path | None] = {}
    refs: dict[str, Any] = {}
    for gains in args.gains:  # before the cell starts: the timing is measured without them
        sched = None
        if gains == "schedule":
            sched = args.schedule.get(name) or fixed_schedule(profile, tmp / f"{name}.json")
        scheds[gains] = sched
        refs[gains] = reference(profile, gains, sched, args.sim_seeds)
    ports_file = tmp / f"{name}_ports.json"
    cell_cmd = [sys.executable, "-m", "surftrack_env.devices.virtual_cell", "--profile", name]
    cell_cmd += ["--free-ports", "--reset-on-disconnect", "--ports-file", str(ports_file)]
    cell_cmd += ["--log-level", "WARNING", "--seed", str(args.seed)]
    bare_cmd = [sys.executable, __file__, "--bare-loop", str(tmp / f"{name}_bare.json")]
    bare_cmd += ["--spin", str(args.spin)]
    if args.rt_priority:
        cell_cmd += ["--rt-priority", str(args.rt_priority)]
        bare_cmd += ["--rt-priority", str(args.rt_priority)]
    cell = subprocess.Popen(
        cell_cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env()
    )
    bare_out = tmp / f"{name}_bare.json"
    bare = subprocess.Popen(bare_cmd, env=_env())
    runs: list[dict[str, Any]] = []
    try:
        ports = json.loads(cell.stdout.readline())
        for i in range(args.runs):  # interleaved: paper, schedule, paper, …
            for gains in args.gains:
                sched = scheds[gains]
                log = tmp / f"{name}_{gains}_{i}.csv"
                res = _drive(ports, name, sched, log, args.rt_priority)
                res["gains"], res["index"] = gains, i
                var = res.get("track", {}).get("var_n2", math.nan)
                res["variance_ratio"] = var / refs[gains]["var_n2"]
                runs.append(res)
                lat = res.get("timing", {}).get("stats", {}).get("lateness", {})
                print(
                    f"{name} {gains} #{i}: {res.get('reason')} after {res.get('cycles')} cycles, "
                    f"{res['wall_s']:.0f} s; var {var:.5f} N² (x{res['variance_ratio']:.2f} "
                    f"in-process); driver lateness p99.9 {lat.get('p99.9', math.nan):.2f} / max "
                    f"{lat.get('max', math.nan):.2f} ms",
                    flush=True,
                )
                if not res.get("completed"):
                    print(f"  {res.get('detail')}\n  {res['stderr_tail'][-600:]}", flush=True)
    finally:
        bare.send_signal(signal.SIGINT)
        cell.send_signal(signal.SIGINT)
        out, err = cell.communicate(timeout=60)
        bare.wait(timeout=30)
    lines = out.strip().splitlines()
    cell_timing = json.loads(lines[-1]) if lines else {}
    bare_timing = json.loads(bare_out.read_text()) if bare_out.exists() else {}
    return {
        "profile": name,
        "runs": runs,
        "reference": refs,
        "cell_timing": cell_timing,
        "cell_warnings": [ln for ln in err.splitlines() if "WARNING" in ln][-20:],
        "bare_loop": bare_timing,
    }


def _fmt(d: dict, prefix: str = "") -> str:
    keys = ("p50", "p99", "p99.9", "max")
    return " ".join(
        f"{k} {d.get(prefix + k + ('_ms' if prefix else ''), math.nan):.2f}" for k in keys
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20, help="runs per profile and gain source")
    ap.add_argument("--profiles", nargs="+", default=["exp1", "exp2"])
    ap.add_argument("--gains", nargs="+", default=["paper", "schedule"])
    ap.add_argument(
        "--schedule",
        action="append",
        default=[],
        metavar="PROFILE=PATH",
        help="an exported schedule JSON for a profile (default: fixed paper gains)",
    )
    ap.add_argument("--sim-seeds", type=int, default=2, help="in-process reference runs")
    ap.add_argument("--seed", type=int, default=0, help="the virtual cell's sensor seed")
    ap.add_argument("--spin", type=float, default=0.0003, help="bare loop spin [s] (the cell's)")
    ap.add_argument("--load-procs", type=int, default=0, help="CPU-bound load processes")
    ap.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        help="SCHED_FIFO priority for the cell, the driver and the bare loop (0 = normal)",
    )
    ap.add_argument("--load-cmd", default=None, help="shell command run as the load")
    ap.add_argument("--json", type=Path, default=None, help="write every number here")
    ap.add_argument("--bare-loop", type=Path, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--burn", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.bare_loop is not None:
        return bare_loop(args.bare_loop, args.spin, args.rt_priority)
    if args.burn:
        return burn()
    sched: dict[str, Path] = {}
    for item in args.schedule:
        prof, _, path = item.partition("=")
        if not path:
            ap.error(f"--schedule wants PROFILE=PATH, got {item!r}")
        sched[prof] = Path(path)
    args.schedule = sched
    tmp = Path(tempfile.mkdtemp(prefix="soak_vc_"))
    load: list[subprocess.Popen] = []
    for _ in range(args.load_procs):
        load.append(subprocess.Popen([sys.executable, __file__, "--burn"]))
    if args.load_cmd:
        load.append(subprocess.Popen(args.load_cmd, shell=True, start_new_session=True))
    t0 = time.monotonic()
    results = []
    try:
        for name in args.profiles:
            results.append(soak_profile(name, args, tmp))
    finally:
        for p in load:
            with contextlib.suppress(ProcessLookupError):
                if p.args == args.load_cmd:
                    os.killpg(p.pid, signal.SIGTERM)
                else:
                    p.terminate()
            p.wait(timeout=30)
    wall = time.monotonic() - t0
    load_avg = os.getloadavg()
    print(f"\nsoak: {wall / 60:.1f} min, load average now {load_avg}, logs in {tmp}")
    total = done = 0
    for r in results:
        for g in args.gains:
            rr = [x for x in r["runs"] if x["gains"] == g]
            ok = [x for x in rr if x.get("completed")]
            total += len(rr)
            done += len(ok)
            ratios = [x["variance_ratio"] for x in ok]
            ref = r["reference"].get(g, {})
            print(
                f"{r['profile']} {g}: {len(ok)}/{len(rr)} completed; var ratio vs in-process "
                f"({ref.get('how')}, var {ref.get('var_n2', math.nan):.5f}): "
                f"{', '.join(f'{v:.2f}' for v in ratios) or '-'}"
            )
            for x in rr:
                lat = x.get("timing", {}).get("stats", {}).get("lateness", {})
                print(f"    driver #{x['index']} lateness [ms]: {_fmt(lat)}")
        ct, bt = r["cell_timing"], r["bare_loop"]
        print(
            f"  virtual cell tick lateness [ms]: {_fmt(ct, 'lateness_')}, overruns "
            f"{ct.get('overruns')}, ticks {ct.get('ticks')}"
        )
        print(f"  virtual cell tick busy [ms]:     {_fmt(ct, 'busy_')}")
        print(
            f"  virtual cell gc: {ct.get('gc_collections')} collections "
            f"({ct.get('gc_full_collections')} full), longest {ct.get('gc_max_pause_ms', 0):.2f} ms"
        )
        print(f"  bare 10 ms sleep loop [ms]:      {_fmt(bt)}, ticks {bt.get('ticks')}")
        for k in ("p99.9", "max"):
            c, b = ct.get(f"lateness_{k}_ms", math.nan), bt.get(k, math.nan)
            print(f"  cell / bare {k}: {c / b:.2f}" if b else f"  cell / bare {k}: n/a")
    print(f"completed {done}/{total}")
    if args.json is not None:
        summary = {"wall_s": wall, "loadavg_end": load_avg, "argv": sys.argv, "profiles": results}
        args.json.write_text(json.dumps(summary, indent=2, default=str))
    return 0 if done == total else 1


if __name__ == "__main__":
    sys.exit(main())
