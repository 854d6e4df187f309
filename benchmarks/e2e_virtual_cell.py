"""End-to-end benchmark: the real driver through the virtual cell vs the in-process simulator.

``python benchmarks/e2e_virtual_cell.py [--profile exp1] [--cell process|thread] [--json out]``

Runs ``surftrack-drive``'s :class:`~surftrack_env.driver.loop.Driver` (fixed gains, the paper's
exp1 gains with ε 0.12 by default) in real time against the virtual cell — a separate
``surftrack-virtual-cell`` process by default (``--cell thread`` runs it in this process) —
over the real protocols on loopback, then runs the in-process simulator (the env's
``PolishingCell``) with the same gains for several sensor seeds, and compares the normal-force
statistics over the track cycles outside the profile's trim windows. exp1 takes ~100 s of real
time. The issue's target: force variance within 20 % of the simulator's.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from surftrack_env.controller import ControllerGains
from surftrack_env.devices.reference import sim_track_stats
from surftrack_env.driver.gains import FixedGains
from surftrack_env.driver.loop import DriveConfig, Driver
from surftrack_env.driver.robot_client import SimpleMessageRobotLink
from surftrack_env.driver.sensor_client import NetFTClient
from surftrack_env.profiles import get_profile


def _drive(profile, ports: dict, gains: ControllerGains, log_path: Path, reply_timeout_s: float):
    sensor = NetFTClient(ports["host"], ports["sensor"], timeout_s=0.5)
    robot = SimpleMessageRobotLink(
        ports["host"], ports["motion"], ports["state"], timeout_s=1.0, state_timeout_s=0.25
    )
    cfg = DriveConfig(reply_timeout_s=reply_timeout_s)
    return Driver(profile, sensor, robot, FixedGains(gains), cfg, log_path=log_path).run()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="exp1")
    ap.add_argument("--cell", choices=("process", "thread"), default="process")
    ap.add_argument("--eps", type=float, default=0.12)
    ap.add_argument("--seed", type=int, default=0, help="the virtual cell's sensor seed")
    ap.add_argument("--sim-seeds", type=int, default=3, help="simulator runs (seeds 0..n-1)")
    ap.add_argument("--reply-timeout", type=float, default=None, help="robot reply timeout [s]")
    ap.add_argument("--log", type=Path, default=None, help="keep the drive log here")
    ap.add_argument("--json", type=Path, default=None, help="write the results here")
    args = ap.parse_args(argv)
    profile = get_profile(args.profile)
    gains = ControllerGains.paper_exp1(eps=args.eps)
    tmp = Path(tempfile.mkdtemp(prefix="e2e_vc_"))
    log_path = args.log or tmp / "drive.csv"
    cell_timing: dict = {}
    t0 = time.monotonic()
    if args.cell == "process":
        ports_file = tmp / "ports.json"
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "surftrack_env.devices.virtual_cell",
                "--profile",
                args.profile,
                "--seed",
                str(args.seed),
                "--free-ports",
                "--ports-file",
                str(ports_file),
                "--log-level",
                "WARNING",
                "--duration",
                "600",
            ],
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            ports = json.loads(proc.stdout.readline())
            res = _drive(profile, ports, gains, log_path, args.reply_timeout)
        finally:
            proc.send_signal(2)
            out, _ = proc.communicate(timeout=30)
        cell_timing = json.loads(out.strip().splitlines()[-1])
    else:
        from surftrack_env.devices.virtual_cell import VirtualCell

        sys.setswitchinterval(0.0005)
        with VirtualCell(profile, seed=args.seed) as cell:
            res = _drive(profile, cell.ports.to_dict(), gains, log_path, args.reply_timeout)
            cell_timing = cell.timing()
    wall_s = time.monotonic() - t0
    sims = [sim_track_stats(profile, gains, seed=s) for s in range(args.sim_seeds)]
    sim_var = float(np.mean([s["var_n2"] for s in sims]))
    t = res.track
    ratio = t.get("var_n2", float("nan")) / sim_var
    result = {
        "profile": profile.name,
        "cell": args.cell,
        "gains": {"eps": gains.eps, "kp": gains.kp, "ki": gains.ki, "kd": gains.kd},
        "reason": res.reason.value,
        "detail": res.detail,
        "wall_s": wall_s,
        "virtual_cell": t,
        "simulator": sims,
        "variance_ratio": ratio,
        "within_20_percent": bool(1 / 1.2 <= ratio <= 1.2),
        "timing": res.timing.to_dict(),
        "cell_timing": cell_timing,
        "sensor": res.sensor,
        "robot": res.robot,
        "log": str(log_path),
    }
    print(
        f"{profile.name} through the virtual cell ({args.cell}): {res.reason.value}, "
        f"{res.cycles} cycles, {wall_s:.0f} s wall"
    )
    if t.get("n"):
        print(
            f"  virtual cell: F_n mean {t['mean_n']:.3f} N, var {t['var_n2']:.5f} N² (n={t['n']})"
        )
    for s, sim in enumerate(sims):
        print(
            f"  simulator seed {s}: mean {sim['mean_n']:.3f} N, var {sim['var_n2']:.5f} N² (n={sim['n']})"
        )
    print(
        f"  variance ratio (virtual cell / simulator mean): {ratio:.3f}"
        f" -> {'within' if result['within_20_percent'] else 'OUTSIDE'} 20 %"
    )
    print(res.timing.format())
    print(f"  virtual cell physics: {cell_timing}")
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=2, default=str))
    return 0 if res.completed and result["within_20_percent"] else 1


if __name__ == "__main__":
    sys.exit(main())
