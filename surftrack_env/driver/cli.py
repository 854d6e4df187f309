"""``surftrack-drive``: run a profile on the real cell (or the virtual one) with the paper's
controller at 10 ms.

Examples::

    # rehearsal: read force and joints, compute and log, send no motion
    surftrack-drive --profile exp1 --host 192.168.0.254 --dry-run

    # the paper's Experiment I with fixed gains (ε 0.12), asks for confirmation
    surftrack-drive --profile exp1 --sensor-host 192.168.1.1 --robot-host 192.168.0.254

    # against the virtual cell (surftrack-virtual-cell prints its ports)
    surftrack-drive --profile exp1 --host 127.0.0.1 --sensor-port P --motion-port M \\
        --state-port S --schedule schedules/exp1.json --yes --log runs/drive/exp1.csv

Without ``--log`` the log goes to ``runs/drive/<profile>_<UTC time>.csv`` (the folder is
created), never into the current directory itself.

Gains: ``--schedule`` (a ``surftrack-gain-schedule/1`` JSON, looked up at x_d every cycle),
``--onnx`` (an exported policy with its sidecar; decides every ``decision_interval`` cycles on
the env's observation), ``--rule`` (a ``surftrack-gain-rule/1`` curvature rule, deciding on the
same observation's CAD features), or fixed ``--eps/--kp/--ki/--kd`` (default: the paper's gains of
``--settings``, ε 0.12 for exp1, 0.15 for exp2).

Identification pass (``--identify``, docs/driver.md "The identification pass"): at most 60 s
of robot time at the profile's contact start — the guarded approach, a standstill, F_d steps of
±20 %, a relay on the force error with its amplitude ramped up, then a short tracking stretch at
fixed gains (``--eps/--kp/--ki/--kd``; default the pass's safe point,
:func:`surftrack_env.ident_pass.default_track_gains`; a schedule, policy or rule is refused).
The same monitor, limits, watchdogs, ``--dry-run`` and ``--max-duration`` as any drive; the log
defaults to ``runs/drive/identify_<profile>_<UTC time>.csv``::

    surftrack-drive --profile exp1 --host 192.168.0.254 --identify --dry-run

Limits from the hardware (:mod:`surftrack_env.setpoint`): ``--force-d-n`` in [0.5, 80] N and
``--max-force`` (default 2.5 F_d) at most 200 N, the HEX-70's rated range; a value outside is
refused with a message naming the flag.

Exit status: 0 the profile was completed (or the dry run ran its time), 1 the run was stopped
(a safety rule, a fault, Ctrl-C: the reason is printed and in the log), 2 bad arguments or files.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import signal
import sys
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from ..common.cli import checked_number, command_parser, configure_logging_from
from ..common.files import slug
from ..controller import ControllerGains
from ..experiments import experiment, settings_for
from ..guard import GuardConfig
from ..ident_pass import IdentPassConfig, default_track_gains
from ..observation import obs_dim
from ..paper import DX_MM
from ..profiles import Profile, ProfileError, get_profile
from ..setpoint import (
    FORCE_STOP_FACTOR,
    add_set_point_options,
    check_force_d,
    check_force_stop,
    force_stop_n,
)
from ..tuners import load_tuner
from .errors import DriverConfigError
from .gains import FixedGains, GainSource, gain_source
from .loop import DEFAULT_P_B_WORKPIECE_M, DriveConfig, Driver
from .rdt import RDT_PORT
from .realtime import set_realtime_priority
from .robot_client import SimpleMessageRobotLink
from .safety import SafetyLimits, StopReason, WorkspaceBox
from .sensor_client import NetFTClient
from .simple_message import MOTION_PORT, STATE_PORT

__all__ = ["main"]

log = logging.getLogger(__name__)

#: where a drive log goes without ``--log``: ``<folder>/<profile>_<UTC time>.csv``
DEFAULT_LOG_DIR = Path("runs") / "drive"


class UsageError(ValueError):
    """A command-line argument or file cannot be used (exit status 2)."""


#: the tuner files the driver runs (``--<kind> PATH``, one at a time), each built by
#: :func:`surftrack_env.tuners.load_tuner` as that kind
TUNER_FILES: dict[str, str] = {
    "schedule": "gain schedule JSON",
    "onnx": "exported ONNX policy (+ .json)",
    "rule": "curvature rule JSON (train/optimize_rule.py)",
    "backoff": "back-off rule JSON (surftrack-backoff-rule/1): a fixed setting that reduces its "
    "PID gains when the force rings",
}


def _given(limit: Any) -> Any:
    """The range of a flag's value from the range of the field it sets: an optional field's
    "not set" (None) is the flag's absence, never a value typed."""
    return dataclasses.replace(limit, optional=False)


def _parser() -> argparse.ArgumentParser:
    p = command_parser(
        "surftrack-drive",
        "Track a profile at constant normal force on the TX90 + HEX-70 cell "
        "(Net F/T RDT sensor, Staubli VAL3 simple_message robot) with the paper's 10 ms "
        "prior-velocity controller. Every cycle is logged; safety rules stop the arm.",
    )
    p.add_argument("--profile", required=True, help="exp1 | exp2 | heldout:<i> | CSV path")
    g = p.add_argument_group("cell addresses (the robot moves unless --dry-run)")
    g.add_argument("--host", default=None, help="address of both the sensor and the robot")
    g.add_argument("--sensor-host", default=None, help="force sensor DAQ address")
    g.add_argument("--robot-host", default=None, help="robot controller (VAL3 server) address")
    g.add_argument("--sensor-port", type=int, default=RDT_PORT, help="RDT UDP port")
    g.add_argument("--motion-port", type=int, default=MOTION_PORT, help="motion TCP port")
    g.add_argument("--state-port", type=int, default=STATE_PORT, help="state TCP port")
    g.add_argument(
        "--counts-per-n", type=float, default=10_000.0, help="sensor force scaling [counts/N]"
    )
    g.add_argument(
        "--counts-per-nm", type=float, default=100_000.0, help="sensor torque scaling [counts/N·m]"
    )
    s = p.add_argument_group("gains (one source)")
    src = s.add_mutually_exclusive_group()
    for kind, what in TUNER_FILES.items():
        src.add_argument(f"--{kind}", type=Path, default=None, help=what)
    s.add_argument("--eps", type=float, default=None, help="fixed ε (default: the paper's)")
    s.add_argument("--kp", type=float, default=None, help="fixed K_p [(mm/s)/N]")
    s.add_argument("--ki", type=float, default=None, help="fixed K_i [(mm/s)/N per cycle]")
    s.add_argument("--kd", type=float, default=None, help="fixed K_d [(mm/s)·s/N]")
    s.add_argument(
        "--settings",
        choices=("auto", "exp1", "exp2"),
        default="auto",
        help="the paper's F_d and base gains (auto: exp2 for the profile exp2, else exp1)",
    )
    s.add_argument(
        "--decision-interval", type=int, default=None, help="ONNX/rule: cycles per decision"
    )
    r = p.add_argument_group("run")
    add_set_point_options(
        r,
        dx_limit=DriveConfig.LIMITS["dx_mm"],
        dx_default=DX_MM,
        force_default="the schedule's or policy's, else the paper's of --settings",
    )
    r.add_argument(
        "--identify",
        action="store_true",
        help="run the identification pass (≤ 60 s at the contact start: F_d steps, a relay, "
        "a short tracking stretch at fixed gains) instead of the profile",
    )
    r.add_argument("--dry-run", action="store_true", help="read and compute only, no motion")
    r.add_argument("--yes", action="store_true", help="do not ask before moving the robot")
    r.add_argument(
        "--log",
        type=Path,
        default=None,
        help=f"drive log (.csv or .jsonl; default {DEFAULT_LOG_DIR}/<profile>_<UTC time>.csv, "
        "the folder created)",
    )
    r.add_argument(
        "--max-duration",
        type=float,
        default=None,
        action=checked_number(_given(DriveConfig.LIMITS["max_duration_s"]).check),
        help="hard time limit [s] (default: the profile's track time + the episode's "
        "timeouts; 5 s in a dry run)",
    )
    r.add_argument(
        "--workpiece",
        type=float,
        nargs=3,
        metavar=("X", "Y", "Z"),
        default=list(DEFAULT_P_B_WORKPIECE_M),
        help="workpiece origin {P} in the robot base frame [m]",
    )
    sa = p.add_argument_group("safety")
    sa.add_argument(
        "--max-force",
        type=float,
        default=None,
        action=checked_number(check_force_stop),
        help=f"force stop |F| [N], at most the sensor's rated range (default: "
        f"{FORCE_STOP_FACTOR:g} F_d)",
    )
    sa.add_argument(
        "--workspace",
        type=float,
        nargs=6,
        metavar=("XMIN", "XMAX", "YMIN", "YMAX", "ZMIN", "ZMAX"),
        default=None,
        help="tool ball-centre box in the workpiece frame [mm] (default: the profile's contact "
        "range ± 5 mm, y ± 5 mm, 3 mm below to 25 mm above the surface)",
    )
    sa.add_argument(
        "--reply-timeout",
        type=float,
        default=None,
        action=checked_number(_given(DriveConfig.LIMITS["reply_timeout_s"]).check),
        help="how late a robot reply may be [s] (default: the link budget, 5 cycles = 0.05)",
    )
    sa.add_argument(
        "--max-joint-speed",
        type=float,
        default=0.3,
        action=checked_number(DriveConfig.LIMITS["velocity_fraction"].check),
        help="joint speed limit [fraction of max]",
    )
    sa.add_argument(
        "--max-tracking-error",
        type=float,
        default=3.0,
        action=checked_number(SafetyLimits.LIMITS["max_tracking_error_mm"].check),
        help="tool tracking limit [mm]",
    )
    sa.add_argument(
        "--no-guard",
        action="store_true",
        help="run the tuner without the force guard under it (surftrack_env/guard.py: a "
        "ringing force cuts K_p, K_i, K_d before the force stop)",
    )
    r.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        help="run the loop under SCHED_FIFO at this priority (1..99; Linux, needs the right); "
        "0 = the normal scheduler",
    )
    o = p.add_argument_group("output")
    o.add_argument("--json", action="store_true", help="print the result as one JSON line")
    return p


def _gain_source(
    args: argparse.Namespace, profile: Profile, settings: str
) -> tuple[GainSource, float | None, float | None]:
    """The gain source and the F_d [N] / Δx [mm] it was made for (``None`` = any)."""
    fixed_given = any(v is not None for v in (args.eps, args.kp, args.ki, args.kd))
    files = [(k, getattr(args, k)) for k in TUNER_FILES if getattr(args, k) is not None]
    if files and fixed_given:
        raise UsageError(
            f"--eps/--kp/--ki/--kd are fixed gains: do not combine with --{files[0][0]}"
        )
    base = experiment(settings).gains
    if files and args.identify:
        raise UsageError(
            f"--identify runs its tracking stretch at fixed gains: --{files[0][0]} is a tuner; "
            "give --eps/--kp/--ki/--kd (or none: the pass's safe point) instead"
        )
    if args.identify and not fixed_given:  # the pass's safe point (the simulated pass's too)
        return FixedGains(default_track_gains(settings), base=base), None, None
    if files:
        kind, path = files[0]
        try:
            tuner = load_tuner(Path(path), kind=kind, profile=profile, name=f"{kind}:{path}")
        except ImportError as exc:  # onnxruntime missing from the environment
            raise UsageError(f"--{kind} needs the package {exc.name!r}: {exc}") from exc
        except ValueError as exc:
            raise UsageError(f"{kind} {path}: {exc}") from exc
        version = tuner.env_kwargs.get("observation_version")
        shape = getattr(tuner, "observation_shape", None)
        if version is not None and shape is not None and tuple(shape) != (obs_dim(version),):
            raise UsageError(
                f"{kind} {path} takes observations of shape {tuple(shape)}; the driver "
                f"builds ({obs_dim(version)},) for its observation version {version} "
                "(surftrack_env.observation)"
            )
        try:
            # a schedule looked up at x_d every cycle; a policy or the curvature rule deciding on
            # the observation the driver builds (the rule's multipliers scale ``base``)
            source = gain_source(tuner, base, decision_interval=args.decision_interval)
        except DriverConfigError as exc:
            raise UsageError(f"{kind} {path}: {exc}") from exc
        # what a schedule was made for (F_d [N], Δx [mm]); None = any
        return source, tuner.env_kwargs.get("force_d_n"), tuner.env_kwargs.get("dx_mm")
    try:
        gains = ControllerGains(
            eps=experiment(settings).eps_paper if args.eps is None else args.eps,
            kp=base.kp if args.kp is None else args.kp,
            ki=base.ki if args.ki is None else args.ki,
            kd=base.kd if args.kd is None else args.kd,
        )
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    return FixedGains(gains, base=base), None, None


def _base_kp(source: GainSource, profile: Profile) -> float:
    """The run's base K_p [(mm/s)/N], what the guarded approach is made of (as
    ``CycleStages``: the source's base gains, else its first)."""
    base = getattr(source, "base", None) or source.initial(profile.contact_start_mm)
    return float(base.kp)


def build_driver(args: argparse.Namespace) -> Driver:
    """The :class:`Driver` of the parsed arguments (raises :class:`UsageError`)."""
    sensor_host = args.sensor_host or args.host
    robot_host = args.robot_host or args.host
    if sensor_host is None or robot_host is None:
        raise UsageError(
            "no cell address: give --host H (sensor and robot on one address) or both "
            "--sensor-host and --robot-host. Without --dry-run THE ROBOT MOVES; run with "
            "--dry-run first to check the links, the bias and the timing without motion. "
            "For a virtual cell start `surftrack-virtual-cell` and use --host 127.0.0.1 with "
            "the ports it prints."
        )
    try:
        profile = get_profile(args.profile)
    except ProfileError as exc:
        raise UsageError(str(exc)) from exc
    settings = settings_for(args.settings, profile.name)
    source, sched_fd, sched_dx = _gain_source(args, profile, settings)
    force_d = args.force_d_n
    if force_d is None and sched_fd is not None:  # the tuner's F_d, in the sensor's range too
        force_d = check_force_d(f"F_d of {source.name} (force_d_n)", sched_fd, UsageError)
    elif force_d is None:
        force_d = experiment(settings).force_d_n
    elif sched_fd is not None and not math.isclose(force_d, sched_fd):
        raise UsageError(f"the schedule was made for F_d = {sched_fd} N, not {force_d} N")
    dx = args.dx_mm
    if sched_dx is not None and not math.isclose(dx, sched_dx):
        raise UsageError(f"the schedule was made for Δx = {sched_dx} mm, not {dx} mm")
    try:
        config = DriveConfig(
            force_d_n=force_d,
            dx_mm=dx,
            p_B_workpiece_m=tuple(args.workpiece),
            dry_run=args.dry_run,
            max_duration_s=args.max_duration,
            reply_timeout_s=args.reply_timeout,
            velocity_fraction=args.max_joint_speed,
            guard=None if args.no_guard else GuardConfig(),
            identify=IdentPassConfig() if args.identify else None,
        )
        if config.identify is not None:  # refuse a pass over 60 s before anything connects
            config.identification_bound_s(_base_kp(source, profile))
        if args.workspace is not None:
            w = args.workspace
            box = WorkspaceBox((w[0], w[1]), (w[2], w[3]), (w[4], w[5]))
        else:
            box = WorkspaceBox.around_profile(profile, config.ball_radius_mm)
        limits = SafetyLimits(
            max_force_n=args.max_force if args.max_force is not None else force_stop_n(force_d),
            max_joint_speed_fraction=args.max_joint_speed,
            max_tracking_error_mm=args.max_tracking_error,
            workspace=box,
        )
        sensor = NetFTClient(
            sensor_host,
            args.sensor_port,
            counts_per_n=args.counts_per_n,
            counts_per_nm=args.counts_per_nm,
            timeout_s=0.5,
        )
        robot = SimpleMessageRobotLink(
            robot_host,
            args.motion_port,
            args.state_port,
            timeout_s=config.connect_timeout_s,
            state_timeout_s=0.25,
        )
    except DriverConfigError as exc:
        raise UsageError(str(exc)) from exc
    log_path = args.log or default_log(profile, identify=config.identify is not None)
    return Driver(profile, sensor, robot, source, config, limits, log_path)


def default_log(profile: Profile, now: datetime | None = None, *, identify: bool = False) -> Path:
    """The drive log of a run without ``--log``: ``runs/drive/<profile>_<UTC time>.csv``
    (:data:`DEFAULT_LOG_DIR`, relative to the current directory as every command's ``runs/``;
    the log creates the folder), e.g. ``runs/drive/exp1_20261224T021500Z.csv``; an
    identification pass's ``runs/drive/identify_<profile>_<UTC time>.csv``."""
    t = (now or datetime.now(timezone.utc)).astimezone(timezone.utc)
    prefix = "identify_" if identify else ""
    return DEFAULT_LOG_DIR / f"{prefix}{slug(profile.name)}_{t.strftime('%Y%m%dT%H%M%SZ')}.csv"


def _plan(driver: Driver) -> str:
    c = driver.config
    p = driver.profile
    lim = driver.limits
    box = lim.workspace
    lines = [
        f"profile {p.name}: contact {p.contact_start_mm:g}..{p.contact_end_mm:g} mm, "
        f"F_d {c.force_d_n:g} N, Δx {c.dx_mm:g} mm/cycle ({c.dx_mm / c.dt_s:g} mm/s)",
        f"gains: {driver.gains.name}",
        f"sensor {driver.sensor.host}:{driver.sensor.port}, robot {driver.robot.host}:"
        f"{driver.robot.motion_port}/{driver.robot.state_port}",
        f"safety: |F| ≤ {lim.max_force_n:g} N, joint speed ≤ {lim.max_joint_speed_fraction:.0%}, "
        f"tracking ≤ {lim.max_tracking_error_mm:g} mm"
        + (
            ""
            if box is None
            else f", workspace x {box.x_mm}, y {box.y_mm}, z {tuple(round(v, 2) for v in box.z_mm)}"
            " mm"
        ),
        *(
            []
            if c.identify is None
            else [
                f"IDENTIFICATION PASS at the contact start: program {c.identify.program_s:g} s "
                f"(standstill, F_d steps ±{c.identify.step_fraction:.0%}, relay "
                f"{c.identify.relay_amplitudes_mm_s[0]:g}..{c.identify.relay_amplitudes_mm_s[-1]:g}"
                f" mm/s, tracking {c.identify.track_s:g} s), run limit "
                f"{c.run_limit_s(p, _base_kp(driver.gains, p)):.1f} s"
            ]
        ),
        f"log: {driver.log_path}",
        "DRY RUN: no motion command will be sent" if c.dry_run else "THE ROBOT WILL MOVE",
    ]
    return "\n".join(lines)


def _confirm(args: argparse.Namespace) -> bool:
    if args.dry_run or args.yes:
        return True
    if not sys.stdin.isatty():
        print(
            "surftrack-drive: refusing to move the robot without confirmation: pass --yes "
            "(non-interactive) or run from a terminal",
            file=sys.stderr,
        )
        return False
    answer = input("Type 'yes' to start (the robot moves): ")
    return answer.strip().lower() == "yes"


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``surftrack-drive``."""
    args = _parser().parse_args(argv)
    configure_logging_from(args)
    try:
        driver = build_driver(args)
    except UsageError as exc:
        print(f"surftrack-drive: {exc}", file=sys.stderr)
        return 2
    print(_plan(driver), flush=True)
    if not _confirm(args):
        return 2
    interrupted = {"n": 0}

    def _on_sigint(signum: int, frame: Any) -> None:
        interrupted["n"] += 1
        if interrupted["n"] == 1:
            print("\nstopping: retract, then stop (Ctrl-C again to abort now)", file=sys.stderr)
            driver.request_stop(StopReason.INTERRUPTED)
        else:
            raise KeyboardInterrupt

    if args.rt_priority:
        set_realtime_priority(args.rt_priority)
    previous = signal.signal(signal.SIGINT, _on_sigint)
    try:
        result = driver.run()
    except DriverConfigError as exc:
        print(f"surftrack-drive: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("surftrack-drive: aborted (stop sent where the link was up)", file=sys.stderr)
        return 1
    finally:
        signal.signal(signal.SIGINT, previous)
    if args.json:
        print(json.dumps(result.to_dict(), default=str))
    else:
        t = result.track
        print(f"\nresult: {result.reason.value} — {result.detail}")
        print(f"cycles {result.cycles}, stop sent: {result.stop_sent}, log: {result.log_path}")
        if t.get("n"):
            print(
                f"track F_n: mean {t['mean_n']:.3f} N, std {t['std_n']:.3f} N, "
                f"var {t['var_n2']:.4f} N², range [{t['min_n']:.2f}, {t['max_n']:.2f}] N "
                f"over {t['n']} cycles"
            )
        ident = result.identification
        if ident is not None:
            ran = "finished" if ident["program_done"] else "cut short"
            stop = ident.get("relay_stop")
            relay = (
                "ran every level"
                if stop is None
                else f"stopped at level {ident['relay_stopped_level']} ({stop})"
            )
            print(
                f"identification: program {ran}, relay {relay}, peak relay error "
                f"{ident['relay_peak_error_n']:.2f} N"
            )
        print(result.timing.format())
        s = result.sensor
        print(
            f"sensor: {s.get('accepted', 0)} records, {s.get('lost', 0)} lost, "
            f"{s.get('stale', 0)} stale, {s.get('malformed', 0)} malformed"
        )
    return 0 if result.completed else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
