"""Benchmark: the driver's computation per 10 ms cycle, against the budget (target p99 < 2 ms).

``python benchmarks/driver_cycle.py [--cycles 6000] [--json out.json]``

What is timed, per cycle, exactly as :class:`surftrack_env.driver.loop.Driver` does it between
"inputs ready" and "log row written" (no sockets: the inputs are replayed from an in-process
simulation of exp1, so the numbers are the PC's computation, not the network's):

* the safety monitor's input checks (sensor, tracking error with two forward kinematics),
* the gain source: fixed, a gain schedule lookup at x_d (``surftrack_env.tuners.GainSchedule``), or an
  ONNX policy (``surftrack_env.tuners.OnnxPolicy``, an SB3-sized 2×256 tanh MLP) that builds the
  observation (:class:`surftrack_env.observation.ObservationBuilder`) and runs every 25 cycles,
* :meth:`PriorVelocityController.step` (eqs. (3)–(28), kinematics included),
* the monitor's command check (limits, speed, workspace with forward kinematics),
* formatting and writing the CSV log row (flushed).

Reported: p50 / p99 / max over all cycles, and for the ONNX policy the decision cycles alone.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from surftrack_env.controller import ControllerConfig, ControllerGains, PriorVelocityController
from surftrack_env.devices.reference import make_schedule, write_dummy_policy
from surftrack_env.driver.gains import FixedGains, GainSource, PolicyGains, ScheduleGains
from surftrack_env.driver.loop import DEFAULT_P_B_WORKPIECE_M, DriveLog
from surftrack_env.driver.safety import SafetyLimits, SafetyMonitor, WorkspaceBox
from surftrack_env.observation import ObservationBuilder
from surftrack_env.profiles import get_profile

GAINS = ControllerGains.paper_exp1(eps=0.12)


def record_inputs(
    profile, cycles: int
) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray], list[bool]]:
    """(q_start, per-cycle measured joints, sensor forces, whether the feed is on) from the
    simulated cell (whose controller is the same, so the replay follows the same path)."""
    from surftrack_env.sim.cell import Phase, PolishingCell

    cell = PolishingCell(profile, gains=GAINS)
    cell.reset(seed=0)
    qs, fs, feed = [], [], []
    try:
        for _ in range(cycles):
            if cell.phase not in (Phase.APPROACH, Phase.TRACK):
                break
            qs.append(cell.robot.read_q())
            fs.append(np.array(cell._sensor_q[0][:3]))
            feed.append(cell.phase is Phase.TRACK)
            cell.step_cycle()
        return cell.q_start.copy(), qs, fs, feed
    finally:
        cell.close()


def time_source(profile, source: GainSource, q0, qs, fs, feed, log_path: Path) -> dict:
    """Per-cycle computation times [ms] of one gain source on the recorded inputs."""
    from surftrack_env.kinematics import TX90Kinematics

    kin = TX90Kinematics()
    cfg = ControllerConfig(
        p_B_workpiece_m=np.array(DEFAULT_P_B_WORKPIECE_M),
        R_B_tool_desired=np.diag([1.0, -1.0, -1.0]),
        state_feedback="commanded",
    )
    mon = SafetyMonitor(
        SafetyLimits(max_force_n=37.5, workspace=WorkspaceBox.around_profile(profile)),
        kin,
        DEFAULT_P_B_WORKPIECE_M,
        0.01,
        enforce_tracking=False,  # the replayed joints are not this controller's
    )
    ctrl = PriorVelocityController(kin, profile, source.initial(profile.contact_start_mm), cfg)
    ctrl.reset(q0, x_start_mm=profile.contact_start_mm)
    dlog = DriveLog(log_path)
    dlog.header({"benchmark": source.name})
    interval = source.decision_interval
    window: list[float] = []
    observe = ObservationBuilder(source.observation_version)
    q_prev = q0
    times, decision_times = [], []
    for n, (q, f, on) in enumerate(zip(qs, fs, feed, strict=True), start=1):
        ctrl.dx_mm = 0.012 if on else 0.0
        t0 = time.perf_counter()
        mon.check_sensor(True, f, 0, n)
        mon.check_tracking(q, q_prev, n)
        mon.force_exceeded(f)
        g = source.per_cycle(ctrl.x_d_mm)
        if g is not None:
            ctrl.set_gains(g)
        res = ctrl.step(q, f)
        p = mon.check_command(res.q_cmd_rad, q_prev, n)
        q_prev = res.q_cmd_rad
        decided = False
        if interval is not None:
            window.append(res.force_n_n)
            if len(window) == interval:
                x, _, z = mon.tool_position_mm(q)
                obs = observe(np.asarray(window), x, z, profile, source.action, 15.0, 0.012)
                ctrl.set_gains(source.decide(obs))
                window = []
                decided = True
        gn = ctrl.gains
        row = {
            "cycle": n,
            "t_s": n * 0.01,
            "phase": "track",
            "x_d_mm": res.x_d_mm,
            "x_c_mm": res.x_c_mm,
            "z_c_mm": res.z_c_mm,
            "force_n": res.force_n_n,
            "fx_n": float(f[0]),
            "fy_n": float(f[1]),
            "fz_n": float(f[2]),
            "eps": gn.eps,
            "kp": gn.kp,
            "ki": gn.ki,
            "kd": gn.kd,
            **{f"q_meas_{i + 1}": float(v) for i, v in enumerate(q)},
            **{f"q_cmd_{i + 1}": float(v) for i, v in enumerate(res.q_cmd_rad)},
            "tool_x_mm": p[0],
            "tool_y_mm": p[1],
            "tool_z_mm": p[2],
            "flags": 0,
        }
        dlog.row(row)
        dt_ms = (time.perf_counter() - t0) * 1e3
        times.append(dt_ms)
        if decided:
            decision_times.append(dt_ms)
    dlog.close()
    out = {"source": source.name, "cycles": len(times), **_stats(times)}
    if decision_times:
        out["decision_cycles"] = {"n": len(decision_times), **_stats(decision_times)}
    return out


def _stats(v: list[float]) -> dict:
    a = np.asarray(v)
    return {
        "p50_ms": float(np.percentile(a, 50)),
        "p99_ms": float(np.percentile(a, 99)),
        "max_ms": float(a.max()),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=6000, help="cycles replayed per source")
    ap.add_argument("--json", type=Path, default=None, help="write the results here")
    args = ap.parse_args(argv)
    profile = get_profile("exp1")
    q0, qs, fs, feed = record_inputs(profile, args.cycles)
    sources: list[GainSource] = [FixedGains(GAINS)]
    try:
        sources.append(ScheduleGains(make_schedule(profile)))
    except ImportError as exc:
        print(f"(no schedule: {exc})")
    with tempfile.TemporaryDirectory() as tmp:
        try:
            from surftrack_env.tuners.onnx_policy import OnnxPolicy

            a = np.array([-0.6, 0.0, 0.0, 0.0])
            path = write_dummy_policy(Path(tmp), a, hidden=(256, 256), weight_scale=0.02)
            sources.append(PolicyGains(OnnxPolicy.load(path), name="onnx:mlp-2x256"))
        except ImportError as exc:
            print(f"(no ONNX policy: {exc})")
        results = [
            time_source(profile, s, q0, qs, fs, feed, Path(tmp) / "log.csv") for s in sources
        ]
    budget_ms = 10.0
    print(f"driver computation per cycle on exp1 inputs ({len(qs)} cycles, budget {budget_ms} ms):")
    print(f"  {'source':<44}{'p50':>8}{'p99':>8}{'max':>8}  [ms]")
    ok = True
    for r in results:
        print(f"  {r['source']:<44}{r['p50_ms']:>8.3f}{r['p99_ms']:>8.3f}{r['max_ms']:>8.3f}")
        if "decision_cycles" in r:
            d = r["decision_cycles"]
            print(
                f"  {'  decision cycles only (' + str(d['n']) + ')':<44}"
                f"{d['p50_ms']:>8.3f}{d['p99_ms']:>8.3f}{d['max_ms']:>8.3f}"
            )
        ok &= r["p99_ms"] < 2.0 and r.get("decision_cycles", {}).get("p99_ms", 0.0) < 2.0
    print("target p99 < 2 ms:", "met" if ok else "NOT met")
    if args.json is not None:
        args.json.write_text(json.dumps({"budget_ms": budget_ms, "results": results}, indent=2))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
