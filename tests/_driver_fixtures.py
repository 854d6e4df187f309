"""Shared helpers of the driver and virtual-cell tests (and the benchmarks): short profiles, a
virtual cell on ephemeral loopback ports, a driver wired to it, fault injection at the right
moment, checks on what the robot server received and on the drive log, a reference run of the
in-process simulator, and tiny gain schedules / ONNX policies (these two from the library,
:mod:`surftrack_env.devices.reference`, which the benchmarks use too).

Everything real-time is bounded: servers get ``lifetime_s``, drivers ``max_duration_s``, threads
are joined with timeouts.
"""

from __future__ import annotations

import contextlib
import math
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from surftrack_env.controller import ControllerGains
from surftrack_env.devices.reference import (  # noqa: F401  (the tests import them from here)
    make_schedule,
    sim_log,
    sim_track_stats,
    write_dummy_policy,
)
from surftrack_env.driver.gains import GainSource
from surftrack_env.driver.loop import DriveConfig, Driver, DriveResult, read_drive_log
from surftrack_env.driver.robot_client import SimpleMessageRobotLink
from surftrack_env.driver.safety import CycleFlag, SafetyLimits, WorkspaceBox
from surftrack_env.driver.sensor_client import NetFTClient
from surftrack_env.profiles import Profile, SegmentBuilder

LIFETIME_S = 60.0
# The test box is 2 cores shared with other jobs (at times 100 % busy): the timing rules get more
# slack than the driver's defaults (the 50 ms link budget for a reply, joint state ≤ 70 ms old,
# ≤ 50 % of 100 cycles overrun), so a scheduler stall of a few tens of ms does not stop a run. The fault
# tests inject faults far beyond these.
TEST_REPLY_TIMEOUT_S = 0.1
TEST_MAX_STATE_AGE_S = 0.3
TEST_MAX_OVERRUN_FRACTION = 0.8
# driver default 20 % of the last 100 cycles; a loaded box repeats samples on scheduling stalls.
# The packet-loss fault test drops every 2nd packet (50 %), still far beyond this.
TEST_SENSOR_LOSS_FRACTION = 0.4
GAINS = ControllerGains.paper_exp1(eps=0.12)


def short_profile(track_mm: float = 4.0, name: str = "short") -> Profile:
    """Flat, a gentle 3° crest and valley, flat: contact from 2 mm over ``track_mm`` mm."""
    turn = math.radians(3.0)
    b = SegmentBuilder().flat(3.0).convex_arc(-turn, radius_mm=30.0)
    b = b.concave_arc(0.0, radius_mm=30.0).flat(max(track_mm - 1.0, 1.0) + 2.0)
    return b.build(
        name,
        contact_start_mm=2.0,
        contact_end_mm=2.0 + track_mm,
        trim_windows_mm=((2.0, 2.3),),
    )


@contextlib.contextmanager
def virtual_cell(profile: Profile, **kw: Any) -> Iterator[Any]:
    """A started :class:`VirtualCell` on ephemeral loopback ports (closed on exit)."""
    from surftrack_env.devices.virtual_cell import VirtualCell

    kw.setdefault("seed", 0)
    kw.setdefault("lifetime_s", LIFETIME_S)
    cell = VirtualCell(profile, **kw)
    try:
        cell.start()
        yield cell
    finally:
        cell.close()


def make_driver(
    profile: Profile,
    cell: Any,
    gains: GainSource,
    log_path: Path | None,
    *,
    limits: SafetyLimits | None = None,
    **config: Any,
) -> Driver:
    """A :class:`Driver` on the cell's ports (its links not opened yet)."""
    ports = cell.ports
    if limits is None:
        limits = workspace_limits(profile, max_force_n=2.5 * config.get("force_d_n", 15.0))
    config.setdefault("reply_timeout_s", TEST_REPLY_TIMEOUT_S)
    config.setdefault("max_duration_s", 30.0)
    cfg = DriveConfig(**config)
    sensor = NetFTClient(ports.host, ports.sensor, timeout_s=0.5)
    robot = SimpleMessageRobotLink(
        ports.host, ports.motion, ports.state, timeout_s=1.0, state_timeout_s=0.25
    )
    return Driver(profile, sensor, robot, gains, cfg, limits, log_path, kinematics=cell.cell.kin)


def run_driver(
    driver: Driver,
    inject: Callable[[], None] | None = None,
    *,
    when_phase: str = "track",
    after_s: float = 0.3,
    timeout_s: float = 40.0,
) -> DriveResult:
    """Run ``driver`` in a thread; call ``inject()`` once it has been in ``when_phase`` for
    ``after_s``; return its result (the thread is joined within ``timeout_s``)."""
    out: dict[str, Any] = {}

    def target() -> None:
        try:
            out["result"] = driver.run()
        except BaseException as exc:  # surfaced below
            out["error"] = exc

    th = threading.Thread(target=target, name="driver", daemon=True)
    th.start()
    if inject is not None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and th.is_alive():
            if driver.progress["phase"] == when_phase:
                time.sleep(after_s)
                if th.is_alive():
                    inject()
                break
            time.sleep(0.01)
    th.join(timeout_s)
    if th.is_alive():
        driver.request_stop()
        th.join(5.0)
        raise AssertionError("the driver did not finish in time")
    if "error" in out:
        raise out["error"]
    return out["result"]


def check_commands(cell: Any, limits: SafetyLimits, dt_s: float = 0.01) -> int:
    """Every JOINT_TRAJ_PT the robot server received is inside the joint limits (less the
    monitor's margin), moves each joint at most the monitor's speed from the previous one and
    keeps the tool in the workspace; returns how many motion points there were."""
    kin = cell.cell.kin
    lo = kin.q_min_rad + limits.joint_limit_margin_rad
    hi = kin.q_max_rad - limits.joint_limit_margin_rad
    dq_max = limits.max_joint_speed_fraction * kin.v_max_rad_s * dt_s
    prev = cell.q_start
    pw = np.asarray(cell.config.p_B_workpiece_m)
    n = 0
    for pt in list(cell.robot_server.points_received):
        if pt.sequence < 0:
            continue
        q = np.asarray(pt.joints_rad[:6], dtype=float)
        assert np.all(np.isfinite(q)), pt
        assert np.all(q >= lo - 1e-6) and np.all(q <= hi + 1e-6), f"point {pt.sequence}: {q}"
        # float32 on the wire: allow its rounding
        assert np.all(np.abs(q - prev) <= dq_max + 1e-5), f"point {pt.sequence} too fast"
        assert 0 < pt.velocity_fraction <= 1 and math.isclose(pt.duration_s, dt_s, rel_tol=1e-6)
        if limits.workspace is not None:
            p, _ = kin.tool_pose(q)
            p_mm = (p - pw) * 1e3
            assert limits.workspace.violation(p_mm) is None, (pt.sequence, p_mm)
        prev = q
        n += 1
    return n


def check_log(path: Path, result: DriveResult) -> list[dict[str, Any]]:
    """The log is a whole pass log (surftrack_env.pass_log): a header, one row per cycle 1..N
    (N = the result's cycles), the last row flagged STOP with the stop reason as event, and a
    summary; returns the rows."""
    from surftrack_env.pass_log import PASS_LOG_SCHEMA, read_pass_log

    header, rows, summary = read_drive_log(path)
    assert header.get("schema") == PASS_LOG_SCHEMA
    assert read_pass_log(path).n_cycles == len(rows)  # a whole pass log
    assert [r["cycle"] for r in rows] == list(range(1, result.cycles + 1))
    last = rows[-1]
    assert int(last["flags"]) & CycleFlag.STOP
    assert last["event"] == result.reason.value, (last["event"], result.reason)
    assert summary is not None and summary["reason"] == result.reason.value
    return rows


def check_transition_labels(
    phase: np.ndarray, x_d_mm: np.ndarray, profile: Profile, dx_mm: float = 0.012
) -> None:
    """The one labelling convention (``surftrack_env.episode``: a cycle is labelled with the
    phase after its update) in a log's ``phase`` (Phase integers) and ``x_d_mm`` columns: the
    phases in order; the first TRACK cycle is the one on which the feed starts (it ran with
    Δx = 0, the next one advances x_d by Δx); the first RETRACT cycle is the one on which x_d
    reaches the contact end; a completed run's last cycle is DONE."""
    from surftrack_env.episode import Phase

    phase = np.asarray(phase)
    assert np.all(np.diff(phase) >= 0), "phases out of order"
    assert phase[0] == Phase.APPROACH and phase[-1] == Phase.DONE
    assert np.count_nonzero(phase == Phase.DONE) == 1
    first_track = int(np.argmax(phase == Phase.TRACK))
    assert x_d_mm[first_track] == x_d_mm[first_track - 1]  # no feed yet in that cycle
    assert abs(x_d_mm[first_track + 1] - x_d_mm[first_track] - dx_mm) < 1e-6
    first_retract = int(np.argmax(phase == Phase.RETRACT))
    end = profile.contact_end_mm
    assert x_d_mm[first_retract - 1] < end <= x_d_mm[first_retract] + 1e-6


def workspace_limits(profile: Profile, **kw: Any) -> SafetyLimits:
    """Default limits (|F| ≤ 2.5 × 15 N, the profile's box) with the tests' timing slack and
    overrides."""
    kw.setdefault("max_force_n", 37.5)
    kw.setdefault("workspace", WorkspaceBox.around_profile(profile))
    kw.setdefault("max_state_age_s", TEST_MAX_STATE_AGE_S)
    kw.setdefault("max_overrun_fraction", TEST_MAX_OVERRUN_FRACTION)
    kw.setdefault("sensor_loss_fraction", TEST_SENSOR_LOSS_FRACTION)
    return SafetyLimits(**kw)


def drive_cli(*args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess:
    """``python -m surftrack_env.driver.cli ARGS`` (stdin closed, output captured)."""
    return subprocess.run(
        [sys.executable, "-m", "surftrack_env.driver.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        stdin=subprocess.DEVNULL,
    )


def dry_run_tuner_file(
    tmp_path: Path, flag: str, path: Path, bad_path: Path
) -> tuple[subprocess.CompletedProcess, dict, dict]:
    """``surftrack-drive FLAG`` on a short profile: once with ``bad_path`` (refused before any
    connection) and once with ``path``, a 0.5 s dry run against a virtual cell.

    Returns:
        (the refused run, the dry run's drive-log header, its summary); the dry run must exit 0.
    """
    profile = short_profile(4.0)
    csv = tmp_path / "short.csv"
    profile.to_csv(csv)
    refused = drive_cli("--profile", str(csv), "--host", "127.0.0.1", flag, str(bad_path),
                        "--dry-run")  # fmt: skip
    log_path = tmp_path / "cli.jsonl"
    with virtual_cell(profile) as cell:
        p = cell.ports
        out = drive_cli(
            *("--profile", str(csv), "--host", p.host, "--sensor-port", str(p.sensor)),
            *("--motion-port", str(p.motion), "--state-port", str(p.state), "--dry-run"),
            *("--max-duration", "0.5", "--log", str(log_path), "--reply-timeout", "0.05"),
            *(flag, str(path)),
        )
    assert out.returncode == 0, out.stderr
    header, _, summary = read_drive_log(log_path)
    return refused, header, summary
