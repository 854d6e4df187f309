"""``surftrack-virtual-cell``: the PyBullet polishing cell behind the real wire protocols.

A :class:`VirtualCell` serves, on loopback by default,

* a **force sensor** — :class:`~.val3.NetFTServer` (ATI Net F/T RDT over UDP, as the OptoForce
  / OnRobot DAQ) fed by the simulated sensor: the :class:`~surftrack_env.sensor.ForceSensorModel`
  output (per-axis noise, offset and drift, the DAQ's 15 Hz filter, its counts) of the cell's true
  tool wrench. The server runs with ``filtering="source"`` (the model filters; the server only
  records the filter code a client sets and the cell switches the model's filter to it) and
  ``clock="external"`` (one record per physics tick, sent when that tick's measurement is due);
  the client's bias command zeroes the reading (the model is not tared: until then the tool's
  weight and the sensor offset show, as on the real DAQ);
* a **robot** — :class:`~.val3.SimpleMessageServer` (Stäubli VAL3 ROS-Industrial
  simple_message over TCP: motion port with JOINT_TRAJ_PT service requests, state port with
  JOINT_POSITION at 50 Hz and STATUS at 10 Hz) whose robot object, :class:`VirtualRobot`, drives
  the simulated TX90 (:class:`~surftrack_env.sim.external.ExternallyDrivenCell`: the simulated
  cell's physics — :class:`~surftrack_env.sim.robot.SimRobot` servo and, by default, the
  as-printed part behind the sensor's compliance (``--realism ideal``: the CAD part and
  PyBullet's contact) with the series stiffness of the profile's experiment (``--settings``) —
  without its controller).

Real time: one physics thread paced by ``time.perf_counter`` deadlines steps ``substeps`` (10)
physics steps per 10 ms tick. The tick is computed one period ahead and *released* at its
boundary: at boundary k the state simulated for time k is published (joint angles to the state
stream, the sensor record to the UDP client), then the newest joint target received is taken and
the next period is simulated. So nothing the client sees comes from its future.

Latency, matched to the in-process simulator (:class:`~surftrack_env.sim.cell.PolishingCell`):
there a cycle reads a force sample ``sensor_latency_cycles`` (1) old and its command reaches the
servo ``cmd_latency_cycles`` (1) later — 2 periods from measurement to action. Here a command
received during period k is applied from boundary k+1 on: that is one period of command latency
already, so the simulated robot gets ``cmd_latency_cycles − 1`` more; the sensor record released
at boundary k carries the sample of boundary k − ``sensor_latency_cycles``. A driver that reads
the newest record just after boundary k and answers within the period then sees exactly the
simulator's 2 periods, whatever the phase of its clock (the driver waits briefly for a record due
any moment, see :mod:`.loop`). Loopback transport adds ~0.1 ms. The joint state stream is the
true joints at the last boundary, sampled at 50 Hz (its age is the stream's, 0–20 ms).

Motion queue: the VAL3 server's 10-point queue executes points back to back on absolute
deadlines; ``blend_fraction`` (default 0.5) lets a point that arrives a little early start
before the previous one has run its full duration (VAL3 blending), so a 10 ms stream of 10 ms
points does not accumulate queue lag from clock jitter. :class:`VirtualRobot` takes each point as
its position-servo target (as the simulator sends its target every cycle; the SimRobot servo's
~5 ms lag smooths it).

Not modelled: the DAQ's internal 1 kHz sampling (records are produced at the physics tick, a
client speed other than 10 ms is served by decimation or at the tick rate); the sensor's
saturation status bit (the record status is the fault hook's); VAL3 trajectory interpolation
(the servo target jumps to each point); the robot's own joint-speed supervision.

Fault injection: the servers' hooks (:attr:`VirtualCell.sensor_server` ``.faults``,
:attr:`VirtualCell.robot_server` ``.faults`` and ``drop_connections()``).
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import gc
import json
import logging
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..cell_file import CellFileError, read_cell_file
from ..common.cli import command_parser, configure_logging_from
from ..driver.errors import DriverConfigError
from ..driver.rdt import cutoff_for_filter_code
from ..driver.realtime import TimingRecorder, freeze_gc, set_realtime_priority, sleep_until
from ..experiments import EXPERIMENTS
from ..profiles import Profile, get_profile
from .netft import NETFT_PORT, NetFTServer
from .service import ThreadedService
from .val3 import MOTION_PORT, STATE_PORT, SimpleMessageServer

__all__ = ["VirtualCell", "VirtualCellPorts", "VirtualRobot", "main"]

log = logging.getLogger(__name__)


class VirtualRobot:
    """The :class:`~.val3.SimulatedRobot` that :class:`~.val3.SimpleMessageServer` drives:
    it hands joint targets to the physics thread and the released joint angles back.

    Thread-safe (server threads call it, the physics thread reads and writes it).

    Args:
        q0_rad: the start pose [rad] (the target and the measured joints until the first tick).
    """

    def __init__(self, q0_rad: np.ndarray) -> None:
        self._lock = threading.Lock()
        self.reset(q0_rad)

    def reset(self, q0_rad: np.ndarray) -> None:
        """Back to a pose at rest, no pending target."""
        q = np.array(q0_rad, dtype=float)
        with self._lock:
            self._q_meas = q.copy()
            self._target: np.ndarray | None = None
            self.commands = 0
            self.stops = 0

    # ---- server side

    def get_joint_positions(self) -> np.ndarray:
        """Joint angles at the last released tick [rad]."""
        with self._lock:
            return self._q_meas.copy()

    def command(self, q_rad: np.ndarray, velocity_fraction: float, duration_s: float) -> bool:
        """Take ``q_rad`` [rad] as the servo target from the next tick on (always accepted: the
        server has checked the limits)."""
        with self._lock:
            self._target = np.array(q_rad, dtype=float)
            self.commands += 1
        return True

    def stop(self) -> None:
        """Halt: hold the joints where they are now."""
        with self._lock:
            self._target = self._q_meas.copy()
            self.stops += 1

    # ---- physics side

    def take_target(self) -> np.ndarray | None:
        """The newest target since the last call (``None`` = none new: keep the old one)."""
        with self._lock:
            t, self._target = self._target, None
            return t

    def release(self, q_rad: np.ndarray) -> None:
        """Publish the joint angles of the tick now due [rad]."""
        with self._lock:
            self._q_meas = np.array(q_rad, dtype=float)


@dataclass(frozen=True, slots=True)
class VirtualCellPorts:
    """Where the virtual cell listens: one host, three ports."""

    host: str
    sensor: int
    motion: int
    state: int

    def to_dict(self) -> dict[str, Any]:
        return {
            "host": self.host,
            "sensor": self.sensor,
            "motion": self.motion,
            "state": self.state,
        }


class VirtualCell(ThreadedService):
    """The simulated cell served over the real protocols in real time (module docstring).

    Args:
        profile: the workpiece's CAD profile.
        config: the :class:`~surftrack_env.sim.cell.CellConfig` (default: the calibrated cell).
        force_d_n: the force the part is worked at [N] (the as-printed part's Hertz patch width);
            default: the experiment's (exp2's for the profile "exp2", exp1's otherwise).
        host: address to bind (loopback by default).
        sensor_port, motion_port, state_port: ports to bind; 0 = a free one (see :attr:`ports`).
        seed: seed of the sensor model's noise and offset.
        blend_fraction: the robot server's blending (see the module docstring).
        joint_rate_hz, status_rate_hz: state streaming rates [Hz] (VAL3: ~50 and ~10).
        reset_on_disconnect: put the arm back at the start pose when a client session ends.
        spin_s: busy-wait before each tick [s].
        max_catchup_ticks: a tick later than this many periods restarts the clock (counted in
            :attr:`overruns`) instead of simulating the missed ticks in a burst.
        lifetime_s: stop by itself after this long [s] (``None`` = until :meth:`close`).
        record_limit: JOINT_TRAJ_PT kept in ``robot_server.points_received`` (preallocated).
        freeze_gc: call :func:`~surftrack_env.driver.realtime.freeze_gc` (process-wide) once the
            world is built, so no full garbage collection pauses the tick loop (see
            :mod:`surftrack_env.driver.realtime`).
    """

    def __init__(
        self,
        profile: Profile,
        config: Any = None,
        force_d_n: float | None = None,
        *,
        host: str = "127.0.0.1",
        sensor_port: int = 0,
        motion_port: int = 0,
        state_port: int = 0,
        seed: int | None = 0,
        blend_fraction: float = 0.5,
        joint_rate_hz: float = 50.0,
        status_rate_hz: float = 10.0,
        reset_on_disconnect: bool = False,
        spin_s: float = 0.0003,
        max_catchup_ticks: int = 3,
        lifetime_s: float | None = None,
        record_limit: int = 100_000,
        freeze_gc: bool = True,
    ) -> None:
        from ..sim.cell import CellConfig
        from ..sim.external import ExternallyDrivenCell

        cfg = config or CellConfig.for_experiment("exp2" if profile.name == "exp2" else "exp1")
        self.config = cfg
        lat = cfg.robot.cmd_latency_cycles
        if lat < 1:
            log.warning(
                "cmd_latency_cycles = 0 cannot be served in real time: a target received during "
                "a tick is applied from the next one (1 cycle)"
            )
        # the tick boundary provides one cycle of command latency (module docstring)
        phys_cfg = replace(
            cfg,
            robot=replace(cfg.robot, cmd_latency_cycles=max(0, lat - 1), state_latency_cycles=0),
        )
        self.profile = profile
        if force_d_n is None:
            force_d_n = EXPERIMENTS["exp2" if profile.name == "exp2" else "exp1"].force_d_n
        self.cell = ExternallyDrivenCell(profile, phys_cfg, controller={"force_d_n": force_d_n})
        self.seed = seed
        self.dt_s = cfg.dt_s
        self.sensor_latency_cycles = cfg.sensor_latency_cycles
        self.spin_s = spin_s
        self.max_catchup_ticks = max_catchup_ticks
        self.reset_on_disconnect = reset_on_disconnect
        self.lifetime_s = lifetime_s
        super().__init__()
        self.robot = VirtualRobot(self.cell.q_start)
        self._published = np.zeros(6)
        self._lock = threading.Lock()
        self.sensor_server = NetFTServer(
            (host, sensor_port),
            source=self._latest_wrench,
            period_ms=round(self.dt_s * 1000),
            filter_code=_code_for(cfg.sensor.filter_cutoff_hz),
            filtering="source",
            clock="external",
            lifetime_s=lifetime_s,
        )
        self.robot_server = SimpleMessageServer(
            host,
            motion_port,
            state_port,
            self.robot,
            joint_limits_rad=list(
                zip(self.cell.kin.q_min_rad.tolist(), self.cell.kin.q_max_rad.tolist(), strict=True)
            ),
            joint_rate_hz=joint_rate_hz,
            status_rate_hz=status_rate_hz,
            blend_fraction=blend_fraction,
            lifetime_s=lifetime_s,
            record_limit=record_limit,
        )
        self._reset_pending = threading.Event()
        if reset_on_disconnect:
            self.robot_server.on_session_end = self._request_reset
        self.freeze_gc = freeze_gc
        self._timing = TimingRecorder(("lateness", "busy"))
        self._gc_count = [0, 0, 0]  # collections per generation while serving
        self._gc_max_s = 0.0
        self._gc_t0: float | None = None
        self.ticks = 0
        """Physics ticks run."""
        self.overruns = 0
        """Times the physics fell more than ``max_catchup_ticks`` behind and restarted its clock."""
        self.resets = 0
        self.latest = None
        """The newest released :class:`~surftrack_env.sim.external.PhysicsSample`."""

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> VirtualCell:
        """Build the world at the start pose, bind the servers and start the physics thread."""
        if self.started:
            return self
        self._reset_world()
        self.sensor_server.start()
        self.robot_server.start()
        if self.freeze_gc:
            freeze_gc()
        gc.callbacks.append(self._gc_watch)
        self._start_threads((self._run, "VirtualCell-physics"))
        log.info("virtual cell on %s (profile %s)", self.ports, self.profile.name)
        return self

    def close(self) -> None:
        """Stop the physics thread and both servers (idempotent)."""
        self._stop_threads()
        with contextlib.suppress(ValueError):
            gc.callbacks.remove(self._gc_watch)
        self.robot_server.close()
        self.sensor_server.close()
        self.cell.close()

    @property
    def ports(self) -> VirtualCellPorts:
        """The bound host and ports."""
        host, sp = self.sensor_server.address
        return VirtualCellPorts(
            host, sp, self.robot_server.motion_address[1], self.robot_server.state_address[1]
        )

    @property
    def q_start(self) -> np.ndarray:
        """The start pose [rad]: ball over the contact start, ``approach_gap_mm`` above it."""
        return self.cell.q_start.copy()

    def timing(self) -> dict[str, float]:
        """Tick timing [ms] and counters: ``lateness`` (wake-up after the tick's deadline) and
        ``busy`` (wake-up to the end of the tick's work: release, sensor record, physics) as
        p50, p99, p99.9 and max over the newest 2¹⁸ ticks; ``ticks``, ``overruns``; the garbage
        collections in this process since :meth:`start` (``gc_collections``,
        ``gc_full_collections``) and the longest one, ``gc_max_pause_ms``."""
        if self._timing.count == 0:
            return {"ticks": 0}
        out: dict[str, float] = {"ticks": self.ticks}
        for name in self._timing.names:
            for k, v in self._timing.percentiles(name).items():
                out[f"{name}_{k}_ms"] = v
        out["overruns"] = self.overruns
        out["gc_collections"] = sum(self._gc_count)
        out["gc_full_collections"] = self._gc_count[2]
        out["gc_max_pause_ms"] = self._gc_max_s * 1e3
        return out

    def _gc_watch(self, phase: str, info: dict[str, int]) -> None:
        """gc callback: count collections and keep the longest pause (any thread's)."""
        if phase == "start":
            self._gc_t0 = time.perf_counter()
        elif self._gc_t0 is not None:
            self._gc_max_s = max(self._gc_max_s, time.perf_counter() - self._gc_t0)
            self._gc_count[info.get("generation", 0)] += 1
            self._gc_t0 = None

    def lateness_ms(self) -> np.ndarray:
        """Every kept tick's lateness after its deadline [ms], oldest first."""
        return self._timing.values("lateness")

    # ------------------------------------------------------------------ physics

    def _latest_wrench(self) -> np.ndarray:
        with self._lock:
            return self._published.copy()

    def _request_reset(self) -> None:
        """A session ended (robot server thread): hold new clients until the physics thread has
        put the world back at the start pose, so the next session never sees the old pose."""
        self.robot_server.accept_gate.clear()
        self._reset_pending.set()

    def _reset_world(self) -> None:
        cell = self.cell
        cell.reset(seed=self.seed)
        self.robot.reset(cell.q_start)
        self._filter_code = _code_for(cell.sensor.config.filter_cutoff_hz)
        first = cell.step_physics(None)
        self._sensor_queue = collections.deque([first.wrench_meas_S] * self.sensor_latency_cycles)
        with self._lock:
            self._published = first.wrench_meas_S.copy()
        self._held = first
        self.latest = first

    def _maybe_follow_sensor_settings(self) -> int:
        """Follow the filter code a client set; return records per tick decimation."""
        code = self.sensor_server.filter_code
        if code != self._filter_code:
            self._filter_code = code
            self.cell.set_sensor_filter(cutoff_for_filter_code(code))
            log.info("sensor filter code %d set by the client", code)
        period_ms = self.sensor_server.period_ms
        tick_ms = self.dt_s * 1000.0
        every = max(1, round(period_ms / tick_ms))
        if period_ms < tick_ms and not getattr(self, "_warned_rate", False):
            self._warned_rate = True
            log.warning(
                "client asked for a %d ms record period; the virtual cell serves one record per "
                "%.0f ms physics tick",
                period_ms,
                tick_ms,
            )
        return every

    def _run(self) -> None:
        dt = self.dt_s
        end = math.inf if self.lifetime_s is None else time.perf_counter() + self.lifetime_s
        t0 = time.perf_counter() + dt
        k = 0
        try:
            while not self._stop.is_set():
                deadline = t0 + k * dt
                if deadline >= end:
                    break
                sleep_until(deadline, self.spin_s)
                now = time.perf_counter()
                late = now - deadline
                # 1. release the state simulated for this boundary
                held = self._held
                self.robot.release(held.q_rad)
                q = self._sensor_queue
                q.append(held.wrench_meas_S)
                with self._lock:
                    self._published = q.popleft()
                self.latest = held
                every = self._maybe_follow_sensor_settings()
                if self.ticks % every == 0:
                    self.sensor_server.publish()
                # 2. a session ended: back to the start pose if asked (the robot server
                #    accepts no new client until this is done)
                if self._reset_pending.is_set():
                    log.info("client session ended: resetting the cell to the start pose")
                    self._reset_world()
                    if self.freeze_gc:
                        freeze_gc()
                    self.resets += 1
                    self._reset_pending.clear()
                    self.robot_server.accept_gate.set()
                    t0, k = time.perf_counter() + dt, 0
                    continue
                # 3. simulate the next period with the newest target
                self._held = self.cell.step_physics(self.robot.take_target())
                self._timing.record(late * 1e3, (time.perf_counter() - now) * 1e3)
                self.ticks += 1
                k += 1
                if time.perf_counter() - (t0 + k * dt) > self.max_catchup_ticks * dt:
                    self.overruns += 1
                    log.warning("virtual cell fell %.0f ms behind: clock restarted", late * 1e3)
                    t0, k = time.perf_counter() + dt, 0
        except Exception:  # pragma: no cover - logged; clients see the streams stop
            log.exception("virtual cell physics thread failed")
        finally:
            log.info("virtual cell physics stopped after %d ticks", self.ticks)


def _code_for(cutoff_hz: float | None) -> int:
    """The OptoForce filter code of a model cut-off (0 when none or not one of the DAQ's)."""
    from ..driver.rdt import FILTER_CUTOFF_HZ

    for code, hz in FILTER_CUTOFF_HZ.items():
        if hz == cutoff_hz:
            return code
    return 0


# =============================================================================================
# CLI


def _parser() -> argparse.ArgumentParser:
    p = command_parser(
        "surftrack-virtual-cell",
        "Serve the simulated polishing cell (PyBullet TX90 + HEX-70) in real time "
        "behind the real protocols: Net F/T RDT (UDP) for the force sensor, ROS-Industrial "
        "simple_message (TCP, Staubli VAL3) for the robot, on the devices' standard ports "
        "(49152/udp, 11000/tcp, 11002/tcp; --free-ports for free ones). Prints one JSON line "
        "with the bound ports, then runs until Ctrl-C / SIGTERM or --duration.",
    )
    p.add_argument("--profile", default="exp1", help="exp1 | exp2 | heldout:<i> | CSV path")
    p.add_argument(
        "--settings",
        default="auto",
        choices=("auto", "exp1", "exp2"),
        help="experiment whose series stiffness the cell has (auto: exp2 for exp2, else exp1)",
    )
    p.add_argument(
        "--realism",
        default="as_printed",
        choices=("as_printed", "ideal"),
        help="the as-printed cell (default) or the ideal one (docs/physics.md)",
    )
    p.add_argument(
        "--plant",
        default="pybullet",
        choices=("pybullet", "servo"),
        help="what integrates the arm: PyBullet (default) or the servo model without the engine "
        "(as-printed only; docs/physics.md, 'The servo plant')",
    )
    p.add_argument(
        "--cell",
        type=Path,
        default=None,
        metavar="FILE",
        help="a cell file (surftrack-cell/1, surftrack_env/cell_file.py: the flat cell options "
        "of the table of the cell's unknowns) applied to the cell of --settings (auto: the "
        "file's settings where it has them); the flags below override its values",
    )
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default loopback)")
    p.add_argument(
        "--sensor-port",
        type=int,
        default=None,
        help=f"RDT UDP port (default {NETFT_PORT}, the DAQ's; 0 = a free one)",
    )
    p.add_argument(
        "--motion-port",
        type=int,
        default=None,
        help=f"motion TCP port (default {MOTION_PORT}, the VAL3 server's; 0 = a free one)",
    )
    p.add_argument(
        "--state-port",
        type=int,
        default=None,
        help=f"state TCP port (default {STATE_PORT}, the VAL3 server's; 0 = a free one)",
    )
    p.add_argument(
        "--free-ports",
        action="store_true",
        help="bind free ports instead of the standard ones (for tests; read them from the "
        "printed line or --ports-file); an explicit --*-port still wins",
    )
    p.add_argument("--seed", type=int, default=0, help="sensor noise/offset seed")
    p.add_argument("--duration", type=float, default=None, help="stop after this long [s]")
    p.add_argument(
        "--reset-on-disconnect",
        action="store_true",
        help="put the arm back at the start pose after each client session",
    )
    p.add_argument("--ports-file", type=Path, default=None, help="also write the ports as JSON")
    p.add_argument("--cmd-latency-cycles", type=int, default=None, help="robot link latency")
    p.add_argument("--sensor-latency-cycles", type=int, default=None, help="sensor latency")
    p.add_argument(
        "--stiffness-n-mm",
        type=float,
        default=None,
        help="series stiffness [N/mm] (as-printed: besides the sensor; ideal: the whole contact)",
    )
    p.add_argument("--friction", type=float, default=None, help="Coulomb friction of the part")
    p.add_argument(
        "--workpiece",
        type=float,
        nargs=3,
        metavar=("X", "Y", "Z"),
        default=None,
        help="workpiece origin {P} in the robot base frame [m] (default 0.46 0.05 0.30)",
    )
    p.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        help="run the tick loop and the servers under SCHED_FIFO at this priority (1-99; "
        "0 = normal scheduling), as the driver's --rt-priority",
    )
    return p


def _port(given: int | None, standard: int, free: bool) -> int:
    """The port to bind: the one given, else 0 with ``--free-ports``, else the standard one."""
    if given is not None:
        return given
    return 0 if free else standard


def build_cell_config(args: argparse.Namespace) -> Any:
    """The CellConfig of the CLI options (defaults: the calibrated as-printed cell, with the
    series stiffness of the experiment of ``--settings``): the ``--cell`` file's options, then the
    flags over them, are flat cell options, set by
    :meth:`~surftrack_env.sim.plant.CellConfig.with_overrides` as the env's ``cell={...}``.

    Raises:
        CellFileError: the ``--cell`` file is unreadable, unknown or out of range (naming the
            key and the file), or holds controller options.
    """
    from ..sim.cell import CellConfig

    file_options: dict[str, Any] = {}
    file_settings = None
    if getattr(args, "cell", None) is not None:
        cell_file = read_cell_file(args.cell)
        file_options, file_settings = dict(cell_file.options), cell_file.settings
        ctrl = sorted({"state_feedback", "contact_point"} & set(file_options))
        if ctrl:
            raise CellFileError(
                f"the cell file {args.cell}: {ctrl} configure the controller, which the driver "
                "runs, not the plant the virtual cell serves: remove them from its 'cell'"
            )
    settings = args.settings
    if settings == "auto":
        settings = file_settings or ("exp2" if args.profile == "exp2" else "exp1")
    elif file_settings is not None and file_settings != settings:
        log.warning(
            "the cell file %s was written for %s's cell; serving it on --settings %s's",
            args.cell,
            file_settings,
            settings,
        )
    options = {
        "cmd_latency_cycles": args.cmd_latency_cycles,
        "stiffness_n_mm": args.stiffness_n_mm,
        "friction": args.friction,
        "sensor_latency_cycles": args.sensor_latency_cycles,
        "p_B_workpiece_m": args.workpiece,
    }
    base = CellConfig.for_experiment(settings, args.realism, plant=args.plant)
    if file_options:
        try:
            base = base.with_overrides(**file_options)
        except ValueError as exc:  # e.g. an option the ideal cell lacks
            raise CellFileError(f"the cell file {args.cell}: {exc}") from None
    return base.with_overrides(**{k: v for k, v in options.items() if v is not None})


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``surftrack-virtual-cell``."""
    args = _parser().parse_args(argv)
    configure_logging_from(args)
    sys.setswitchinterval(0.0005)  # the physics thread shares the GIL with the server threads
    try:
        profile = get_profile(args.profile)
        cfg = build_cell_config(args)
        cell = VirtualCell(
            profile,
            cfg,
            host=args.host,
            sensor_port=_port(args.sensor_port, NETFT_PORT, args.free_ports),
            motion_port=_port(args.motion_port, MOTION_PORT, args.free_ports),
            state_port=_port(args.state_port, STATE_PORT, args.free_ports),
            seed=args.seed,
            reset_on_disconnect=args.reset_on_disconnect,
        )
    except (ValueError, DriverConfigError) as exc:
        print(f"surftrack-virtual-cell: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def _on_signal(signum: int, frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    if args.rt_priority:
        set_realtime_priority(args.rt_priority)  # before start(): its threads inherit it
    try:
        cell.start()
    except OSError as exc:
        print(
            f"surftrack-virtual-cell: cannot bind: {exc}; another virtual cell or device "
            "emulator may hold the standard ports (49152/udp, 11000/tcp, 11002/tcp): stop it, or "
            "use --free-ports",
            file=sys.stderr,
        )
        cell.close()
        return 2
    ports = cell.ports
    info = {"profile": profile.name, **ports.to_dict(), "q_start_rad": cell.q_start.tolist()}
    line = json.dumps(info)
    if args.ports_file is not None:  # before the line on stdout: a reader of either finds both
        tmp = args.ports_file.with_suffix(args.ports_file.suffix + ".tmp")
        tmp.write_text(line + "\n")
        tmp.replace(args.ports_file)
    print(line, flush=True)
    end = math.inf if args.duration is None else time.monotonic() + args.duration
    try:
        while not stop.is_set() and time.monotonic() < end and cell.running:
            stop.wait(0.2)
    finally:
        timing = cell.timing()
        cell.close()
    print(json.dumps({"stopped": True, **timing}), flush=True)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
