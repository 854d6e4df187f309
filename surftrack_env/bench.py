"""Speed benchmark: control cycles per second of SurfTrack-v0 against the raw physics of the scene.

``python -m surftrack_env.bench [--profile exp1] [--eps 0.12] [--reps 3] [--breakdown]
[--json out.json]`` (also ``surftrack-bench``; pin it to one core with ``taskset -c 0``) runs, in
this one process:

1. **env**: full episodes of ``SurfTrack-v0`` on the profile at a fixed ε (after the reset),
   timing every control cycle the env runs;
2. **physics replay** (the raw physics of the same scene): the engine alone, driven with the
   episode's own inputs — per control cycle the joint targets that reached the servo and the
   contact force on the arm, recorded from the episode, set through the engine's API
   (``setJointMotorControlArray``, ``applyExternalForce``) and stepped (``stepSimulation``), with
   no env code in between. Moving targets cost the engine ≈ 7 µs a cycle more than held ones, so
   the replay, not stepping a frozen scene, is the physics the episode asked for;
3. **static stepping** (the former reference): ``stepSimulation`` of the scene with the targets
   held, for comparison with earlier figures.

Each measurement is repeated ``--reps`` times, interleaved, and the fastest repetition is kept (a
shared machine only ever adds time). Reported: cycles/s, the real-time factor, the env's overhead
over the physics replay (controller, kinematics, contact, sensor, logging, the Gymnasium wrapper:
everything that is not the engine), peak memory. ``--breakdown`` adds µs per part of the cycle,
timed around each stage over one more episode (the timers add ≈ 0.1 µs per stage).
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from collections import defaultdict
from typing import Any

import numpy as np
import pybullet as p

from .controller import ControllerGains
from .env import SurfTrackEnv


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
    """The engine's inputs per control cycle of one episode: (servo targets, contact force)."""
    env.reset(seed=0)
    cell = env.cell
    robot, world = cell.robot, cell.world
    inputs: list[tuple[list[float], Any]] = []
    apply_target, step = robot._apply_target, world.step
    target: list[list[float]] = [[]]

    def rec_target(q: np.ndarray) -> None:
        target[0] = np.asarray(q, dtype=float).tolist()
        apply_target(q)

    def rec_step(n: int = 1, external_force: tuple | None = None) -> None:
        inputs.append((target[0], external_force))
        step(n, external_force)

    robot._apply_target = rec_target  # type: ignore[method-assign]
    world.step = rec_step  # type: ignore[method-assign]
    try:
        while True:
            _, _, term, trunc, _ = env.step(action)
            if term or trunc:
                break
    finally:
        del robot._apply_target, world.step
    return inputs


def _replay(env: SurfTrackEnv, inputs: list[tuple[list[float], Any]]) -> float:
    """Wall s of the engine alone on the recorded inputs, from the same start state."""
    env.reset(seed=0)
    cell = env.cell
    robot = cell.robot
    cid = cell.world.client._client
    calls = cell.config.substeps // cell.world.engine_substeps
    body, joints, mode = robot.body, robot.joints, p.POSITION_CONTROL
    forces, pg, vg = robot._forces, robot._pg, robot._vg
    set_motors, apply, step, frame = (
        p.setJointMotorControlArray,
        p.applyExternalForce,
        p.stepSimulation,
        p.WORLD_FRAME,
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
            physicsClientId=cid,
        )
        for _ in range(calls):
            if f_ext is not None:
                apply(f_ext[0], f_ext[1], f_ext[2], f_ext[3], frame, physicsClientId=cid)
            step(physicsClientId=cid)
    return time.perf_counter() - t0


def _static(env: SurfTrackEnv, action: np.ndarray, cycles: int) -> float:
    """Wall s of `cycles` control periods of stepping with the targets held (mid-profile)."""
    env.reset(seed=0)
    for _ in range(50):
        env.step(action)
    cell = env.cell
    cid = cell.world.client._client
    calls = cell.config.substeps // cell.world.engine_substeps
    t0 = time.perf_counter()
    for _ in range(cycles * calls):
        p.stepSimulation(physicsClientId=cid)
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
        (cell.world, "step", "engine (stepSimulation + contact force)"),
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


def run_benchmark(
    profile: str = "exp1",
    eps: float = 0.12,
    raw_cycles: int = 3000,
    realism: str = "as_printed",
    reps: int = 3,
    with_breakdown: bool = False,
) -> dict:
    """Measure and return the figures (see the module docstring)."""
    env = SurfTrackEnv(profile=profile, action_mode="eps", realism=realism)
    t0 = time.perf_counter()
    env.reset(seed=0)
    t_reset = time.perf_counter() - t0
    base = env.tuning.base
    a = env.tuning.action_for(ControllerGains(eps=eps, kp=base.kp, ki=base.ki, kd=base.kd))
    a = a.astype(np.float32)
    _episode(env, a)  # warm-up: compiled kernels loaded, caches filled
    inputs = _record_inputs(env, a)
    t_env, t_replay, t_static = [], [], []
    cycles = 0
    for _ in range(max(1, reps)):
        t, cycles = _episode(env, a)
        t_env.append(t)
        t_replay.append(_replay(env, inputs))
        t_static.append(_static(env, a, raw_cycles))
    parts = breakdown(env, a) if with_breakdown else None
    cell = env.cell
    sim_s = cycles * cell.config.dt_s
    env_us = min(t_env) / cycles * 1e6
    replay_us = min(t_replay) / len(inputs) * 1e6
    static_us = min(t_static) / raw_cycles * 1e6
    env.close()
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    result: dict[str, Any] = {
        "profile": profile,
        "realism": realism,
        "reps": reps,
        "episode_cycles": cycles,
        "simulated_s": sim_s,
        "env_wall_s": min(t_env),
        "reset_wall_s": t_reset,
        "env_cycles_per_s": 1e6 / env_us,
        "real_time_factor": sim_s / min(t_env),
        "env_us_per_cycle": env_us,
        "physics_us_per_cycle": replay_us,
        "physics_cycles_per_s": 1e6 / replay_us,
        "overhead_pct_of_physics": 100.0 * (env_us - replay_us) / replay_us,
        "static_physics_us_per_cycle": static_us,
        "overhead_pct_of_static_physics": 100.0 * (env_us - static_us) / static_us,
        "peak_rss_mb": peak_kb / 1024.0,
        "physics_hz": cell.config.world.physics_hz,
        "engine_substeps": cell.world.engine_substeps,
        "solver_iterations": cell.config.world.solver_iterations,
        "control_hz": cell.config.control_hz,
        "python": sys.version.split()[0],
    }
    if parts is not None:
        result["breakdown_us"] = parts
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--profile", default="exp1", help="profile spec (default exp1)")
    ap.add_argument("--eps", type=float, default=0.12, help="fixed ε of the run (default 0.12)")
    ap.add_argument("--raw-cycles", type=int, default=3000, help="cycles of static stepping")
    ap.add_argument("--realism", default="as_printed", choices=("as_printed", "ideal"))
    ap.add_argument("--reps", type=int, default=3, help="interleaved repetitions (fastest kept)")
    ap.add_argument("--breakdown", action="store_true", help="also µs per part of the cycle")
    ap.add_argument("--json", help="also write the figures to this JSON file")
    args = ap.parse_args(argv)
    if args.reps < 1 or args.raw_cycles < 1:
        ap.error("--reps and --raw-cycles must be >= 1")
    r = run_benchmark(
        args.profile, args.eps, args.raw_cycles, args.realism, args.reps, args.breakdown
    )
    print(
        f"SurfTrack-v0 ({r['realism']}) on {r['profile']}: {r['episode_cycles']} control cycles "
        f"({r['simulated_s']:.1f} s simulated) in {r['env_wall_s']:.2f} s wall "
        f"(fastest of {r['reps']})"
    )
    print(
        f"  env:       {r['env_cycles_per_s']:8.0f} cycles/s  {r['env_us_per_cycle']:6.1f} µs/cycle"
        f"  real-time factor {r['real_time_factor']:.1f}x"
    )
    print(
        f"  physics:   {r['physics_cycles_per_s']:8.0f} cycles/s  "
        f"{r['physics_us_per_cycle']:6.1f} µs/cycle (the engine replaying the episode's inputs)"
    )
    print(
        f"  overhead:  {r['overhead_pct_of_physics']:.0f} % of the physics time "
        f"(static stepping {r['static_physics_us_per_cycle']:.1f} µs/cycle: "
        f"{r['overhead_pct_of_static_physics']:.0f} %)"
    )
    print(
        f"  engine: {r['physics_hz']:.0f} Hz, {r['engine_substeps']} substeps per call, "
        f"{r['solver_iterations']} solver iterations; peak RSS {r['peak_rss_mb']:.0f} MB; "
        f"reset {r['reset_wall_s'] * 1e3:.0f} ms"
    )
    for label, us in r.get("breakdown_us", {}).items():
        print(f"    {label:48s} {us:7.1f} µs/cycle")
    if args.json:
        from .util import atomic_write_text

        atomic_write_text(args.json, json.dumps(r, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
