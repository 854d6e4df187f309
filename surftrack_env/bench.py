"""Speed benchmark: control cycles per second of SurfTrack-v0 on both plants, and the engine alone.

``python -m surftrack_env.bench [--profile exp1] [--eps 0.12] [--reps 3] [--breakdown]
[--plants pybullet,servo] [--json out.json]`` (also ``surftrack-bench``; pin it to one core with
``taskset -c 0``) runs, in this one process:

1. **env**, per plant: full episodes of ``SurfTrack-v0`` on the profile at a fixed ε (after the
   reset), timing every control cycle the env runs, on the PyBullet plant (the reference) and on
   the servo plant (``plant="servo"``: the same servo without the engine, sim/servo.py); the
   ratio of their cycles per second is the servo plant's speed-up;
2. **physics replay** (the PyBullet plant's raw physics): the engine alone, driven with the
   episode's own inputs — per control cycle the joint targets that reached the servo and the
   contact force on the arm, recorded from the episode through the robot's and the world's public
   calls, set through the engine's API (``setJointMotorControlArray``, ``applyExternalForce``)
   and stepped (``stepSimulation``), with no env code in between.

Each measurement is repeated ``--reps`` times, interleaved across the plants, and the fastest
repetition is kept (a shared machine only ever adds time). Reported per plant: cycles/s, the
real-time factor, µs per cycle; for PyBullet also the env's overhead over the physics replay
(controller, kinematics, contact, sensor, logging, the Gymnasium wrapper: everything that is not
the engine); peak memory. ``--breakdown`` adds µs per part of the cycle, per plant, timed around
each stage over one more episode (the timers add ≈ 0.1 µs per stage). The JSON's top-level
figures are the PyBullet plant's (as before the servo plant existed); ``plants`` holds both and
``servo_speedup`` their ratio.
"""

from __future__ import annotations

import argparse
import json
import resource
import shlex
import sys
import time
from collections import defaultdict
from datetime import datetime, timezone
from typing import Any

import numpy as np

from .common.files import atomic_write_text
from .common.provenance import git_state
from .controller import ControllerGains
from .env import SurfTrackEnv
from .sim.cell import PLANTS


def _episode(env: SurfTrackEnv, action: np.ndarray) -> tuple[float, int]:
    """Reset (seed 0) and run one episode at a fixed action: (wall s of the cycles, cycles)."""
    env.reset(seed=0)
    cell = env.cell
    n0 = cell.n_cycles
    t0 = time.perf_counter()
    while True:
        _, _, term, trunc, _ = env.step(action)
        if term or trunc:
            break
    return time.perf_counter() - t0, cell.n_cycles - n0


def _record_inputs(env: SurfTrackEnv, action: np.ndarray) -> list[tuple[list[float], Any]]:
    """The engine's inputs per control cycle of one episode (PyBullet plant): (the servo target
    that reached the motors, the contact force on the arm), through the public ``robot.send``
    and ``world.step``: the target that reaches the servo is the one sent
    ``cmd_latency_cycles`` cycles earlier (the start pose before that)."""
    env.reset(seed=0)
    cell = env.cell
    robot, world = cell.robot, cell.world
    lat = cell.config.robot.cmd_latency_cycles
    sent: list[list[float]] = [cell.q_start.tolist()] * lat
    inputs: list[tuple[list[float], Any]] = []
    send, step = robot.send, world.step

    def rec_send(q: np.ndarray) -> None:
        sent.append(np.asarray(q, dtype=float).tolist())
        send(q)

    def rec_step(n: int = 1, external_force: tuple | None = None) -> None:
        inputs.append((sent[-1 - lat], external_force))
        step(n, external_force)

    robot.send = rec_send  # type: ignore[method-assign]
    world.step = rec_step  # type: ignore[method-assign]
    try:
        while True:
            _, _, term, trunc, _ = env.step(action)
            if term or trunc:
                break
    finally:
        del robot.send, world.step
    return inputs


def _replay(env: SurfTrackEnv, inputs: list[tuple[list[float], Any]]) -> float:
    """Wall s of the engine alone on the recorded inputs, from the same start state."""
    env.reset(seed=0)
    cell = env.cell
    robot, client = cell.robot, cell.world.client
    calls = cell.config.substeps // cell.world.engine_substeps
    body, joints = robot.body, robot.joints
    forces, pg, vg = robot.motor_settings
    mode, frame = client.POSITION_CONTROL, client.WORLD_FRAME
    set_motors, apply, step = (
        client.setJointMotorControlArray,
        client.applyExternalForce,
        client.stepSimulation,
    )
    t0 = time.perf_counter()
    for target, f_ext in inputs:
        set_motors(
            body,
            joints,
            mode,
            targetPositions=target,
            forces=forces,
            positionGains=pg,
            velocityGains=vg,
        )
        for _ in range(calls):
            if f_ext is not None:
                apply(f_ext[0], f_ext[1], f_ext[2], f_ext[3], frame)
            step()
    return time.perf_counter() - t0


def breakdown(env: SurfTrackEnv, action: np.ndarray) -> dict[str, float]:
    """µs per control cycle of each stage of the cycle, timed around it over one episode."""
    env.reset(seed=0)
    cell = env.cell
    acc: dict[str, float] = defaultdict(float)
    clock = time.perf_counter

    def timed(obj: Any, name: str, label: str) -> None:
        f = getattr(obj, name)

        def g(*a: Any, **k: Any) -> Any:
            t = clock()
            r = f(*a, **k)
            acc[label] += clock() - t
            return r

        setattr(obj, name, g)

    stages = [
        (cell.controller, "step", "controller (eqs. 3-28, FK, Jacobian, DLS)"),
        (cell.robot, "send", "robot link + servo targets"),
    ]
    if cell.world is not None:
        stages.append((cell.world, "step", "engine (stepSimulation + contact force)"))
    else:
        stages.append((cell.robot, "step_period", "servo (kernels/servo.py)"))
    stages += [
        (cell.robot, "sample_state", "joint state read"),
        (cell.sensor, "sample", "sensor model"),
        (cell.log, "append", "log row"),
    ]
    if cell.contact_model is not None:
        stages.append((cell.contact_model, "step_from_joints", "contact + wrench (as-printed)"))
    else:
        stages.append((cell, "true_wrench_S", "contact wrench (ideal)"))
    for obj, name, label in stages:
        timed(obj, name, label)
    n0 = cell.n_cycles
    t0 = clock()
    while True:
        _, _, term, trunc, _ = env.step(action)
        if term or trunc:
            break
    total = clock() - t0
    n = cell.n_cycles - n0
    out = {label: acc[label] / n * 1e6 for _, _, label in stages}
    out["rest (cell sequencing, records, env wrapper)"] = (total - sum(acc.values())) / n * 1e6
    out["total"] = total / n * 1e6
    return out


def _measure_plant(env: SurfTrackEnv, cycles: int, walls: list[float]) -> dict[str, Any]:
    cell = env.cell
    sim_s = cycles * cell.config.dt_s
    us = min(walls) / cycles * 1e6
    return {
        "episode_cycles": cycles,
        "simulated_s": sim_s,
        "env_wall_s": min(walls),
        "env_cycles_per_s": 1e6 / us,
        "real_time_factor": sim_s / min(walls),
        "env_us_per_cycle": us,
    }


def run_benchmark(
    profile: str = "exp1",
    eps: float = 0.12,
    realism: str = "as_printed",
    reps: int = 3,
    with_breakdown: bool = False,
    plants: tuple[str, ...] = PLANTS,
) -> dict:
    """Measure and return the figures (see the module docstring).

    Raises:
        ValueError: an unknown plant, or the servo plant with the ideal cell.
    """
    bad = [pl for pl in plants if pl not in PLANTS]
    if bad or not plants:
        raise ValueError(f"plants must be a non-empty subset of {PLANTS}, got {plants!r}")
    if realism != "as_printed":
        plants = tuple(pl for pl in plants if pl == "pybullet") or ("pybullet",)
    envs: dict[str, SurfTrackEnv] = {}
    actions: dict[str, np.ndarray] = {}
    t_reset: dict[str, float] = {}
    for pl in plants:
        env = envs[pl] = SurfTrackEnv(profile=profile, action_mode="eps", realism=realism, plant=pl)
        t0 = time.perf_counter()
        env.reset(seed=0)
        t_reset[pl] = time.perf_counter() - t0
        base = env.tuning.base
        a = env.tuning.action_for(ControllerGains(eps=eps, kp=base.kp, ki=base.ki, kd=base.kd))
        actions[pl] = a.astype(np.float32)
        _episode(env, actions[pl])  # warm-up: compiled kernels loaded, caches filled
    inputs = _record_inputs(envs["pybullet"], actions["pybullet"]) if "pybullet" in envs else []
    walls: dict[str, list[float]] = {pl: [] for pl in plants}
    cycles: dict[str, int] = {}
    t_replay: list[float] = []
    for _ in range(max(1, reps)):
        for pl in plants:
            t, cycles[pl] = _episode(envs[pl], actions[pl])
            walls[pl].append(t)
        if inputs:
            t_replay.append(_replay(envs["pybullet"], inputs))
    per_plant: dict[str, dict[str, Any]] = {}
    for pl in plants:
        r = per_plant[pl] = _measure_plant(envs[pl], cycles[pl], walls[pl])
        r["reset_wall_s"] = t_reset[pl]
        if with_breakdown:
            r["breakdown_us"] = breakdown(envs[pl], actions[pl])
    ref_env = envs[plants[0]]
    cfg = ref_env.cell.config
    for env in envs.values():
        env.close()
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    result: dict[str, Any] = {
        "profile": profile,
        "realism": realism,
        "reps": reps,
        "plants": per_plant,
        "peak_rss_mb": peak_kb / 1024.0,
        "physics_hz": cfg.world.physics_hz,
        "solver_iterations": cfg.world.solver_iterations,
        "control_hz": cfg.control_hz,
        "python": sys.version.split()[0],
    }
    if "pybullet" in per_plant:
        ref = per_plant["pybullet"]
        result.update({k: v for k, v in ref.items() if k != "breakdown_us"})
        if "breakdown_us" in ref:
            result["breakdown_us"] = ref["breakdown_us"]
        replay_us = min(t_replay) / len(inputs) * 1e6
        result["physics_us_per_cycle"] = replay_us
        result["physics_cycles_per_s"] = 1e6 / replay_us
        result["overhead_pct_of_physics"] = (
            100.0 * (ref["env_us_per_cycle"] - replay_us) / replay_us
        )
    if "pybullet" in per_plant and "servo" in per_plant:
        result["servo_speedup"] = (
            per_plant["servo"]["env_cycles_per_s"] / per_plant["pybullet"]["env_cycles_per_s"]
        )
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--profile", default="exp1", help="profile spec (default exp1)")
    ap.add_argument("--eps", type=float, default=0.12, help="fixed ε of the run (default 0.12)")
    ap.add_argument("--realism", default="as_printed", choices=("as_printed", "ideal"))
    ap.add_argument(
        "--plants",
        default=",".join(PLANTS),
        help="comma-separated plants to measure (default both: pybullet,servo; the ideal cell "
        "runs on pybullet alone)",
    )
    ap.add_argument("--reps", type=int, default=3, help="interleaved repetitions (fastest kept)")
    ap.add_argument("--breakdown", action="store_true", help="also µs per part of the cycle")
    ap.add_argument("--json", help="also write the figures to this JSON file")
    args = ap.parse_args(argv)
    if args.reps < 1:
        ap.error("--reps must be >= 1")
    plants = tuple(pl.strip() for pl in args.plants.split(",") if pl.strip())
    if not plants or any(pl not in PLANTS for pl in plants):
        ap.error(f"--plants must name plants of {PLANTS}, got {args.plants!r}")
    r = run_benchmark(args.profile, args.eps, args.realism, args.reps, args.breakdown, plants)
    print(
        f"SurfTrack-v0 ({r['realism']}) on {r['profile']}, fastest of {r['reps']}; "
        f"{r['control_hz']:.0f} Hz control, {r['physics_hz']:.0f} Hz physics"
    )
    for pl, m in r["plants"].items():
        print(
            f"  {pl:9s} {m['env_cycles_per_s']:8.0f} cycles/s  {m['env_us_per_cycle']:6.1f} "
            f"µs/cycle  real-time factor {m['real_time_factor']:6.1f}x  "
            f"({m['episode_cycles']} cycles, {m['simulated_s']:.1f} s simulated in "
            f"{m['env_wall_s']:.2f} s; reset {m['reset_wall_s'] * 1e3:.0f} ms)"
        )
    if "servo_speedup" in r:
        print(f"  servo plant / PyBullet plant: {r['servo_speedup']:.2f}x the cycles per second")
    if "physics_us_per_cycle" in r:
        print(
            f"  PyBullet engine alone (replay of the episode's inputs): "
            f"{r['physics_cycles_per_s']:.0f} cycles/s, {r['physics_us_per_cycle']:.1f} µs/cycle;"
            f" the env's overhead {r['overhead_pct_of_physics']:.0f} % of it"
        )
    print(f"  peak RSS {r['peak_rss_mb']:.0f} MB")
    for pl, m in r["plants"].items():
        if "breakdown_us" in m:
            print(f"  breakdown, {pl} plant:")
            for label, us in m["breakdown_us"].items():
                print(f"    {label:48s} {us:7.1f} µs/cycle")
    if args.json:
        atomic_write_text(args.json, json.dumps(json_document(r, argv), indent=2))
    return 0


def json_document(figures: dict[str, Any], argv: list[str] | None = None) -> dict[str, Any]:
    """The ``--json`` document: the figures of :func:`run_benchmark` with their provenance —
    ``kind`` ("bench"), ``command`` (this run's command line, as ``benchmarks/results.py`` shows
    it), ``created`` (the UTC time of the run, ISO 8601) and ``git`` (commit, uncommitted
    changes)."""
    args = sys.argv[1:] if argv is None else list(argv)
    return {
        "kind": "bench",
        "command": shlex.join(["python", "-m", "surftrack_env.bench", *args]),
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "git": git_state(),
        **figures,
    }


if __name__ == "__main__":
    raise SystemExit(main())
