"""The identification pass in the simulated cell: the same
:class:`~surftrack_env.episode_runner.EpisodeRunner` and :class:`~surftrack_env.ident_pass.
IdentProgram` as ``surftrack-drive --identify``, on :class:`~.cell.PolishingCell`.

:func:`simulate_identification_pass` runs one pass on a cell given by its flat options (the
table's, :meth:`surftrack_env.cells.CellDraw.options`, as ``CellConfig.with_overrides`` takes
them) and returns its pass log as :func:`surftrack_env.pass_log.read_pass_log` would read it
back (:class:`~surftrack_env.pass_log.PassLog`, in memory; ``path=`` writes the file too), so
the summaries an identification computes on a simulated pass and on a driver's log file are the
same computation on the same numbers.

What the run adds around the runner, as the driver does: the force guard under the tracking
stretch (:class:`~surftrack_env.guard.ForceGuard`, the default thresholds), the force limit
(|F| of the sample a cycle reads above 2.5 F_d, :func:`~surftrack_env.setpoint.force_stop_n`:
retract from that cycle on, the driver's ``check_end``), and the time limit (the pass's bound,
:meth:`~surftrack_env.ident_pass.IdentPassConfig.check_bound`: retract). The simulated cell has
no link, no watchdogs and no dry run: those are the driver's.

Speed: the servo plant (``plant="servo"``) runs the default pass's ≈ 2500 cycles (≈ 25 s of
robot time) in ≈ 0.15 s, ≈ 0.07 s with ``file_precision=False`` (2-core test box; the first call
of a configuration ≈ 0.5 s, which builds the cell); the cell is kept between calls with the same
configuration (one per process), so a simulation-based inference's thousands of calls pay the
build once per cell, not per call.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..controller import ControllerGains
from ..episode import Phase
from ..experiments import experiment
from ..guard import ForceGuard, GuardConfig
from ..ident_pass import IdentPassConfig, IdentProgram, default_track_gains
from ..kinematics import TX90Kinematics
from ..pass_log import IDENT_COLUMNS, PassLog, pass_log_data, sim_pass_columns, write_pass_log
from ..profiles import Profile, get_profile
from ..setpoint import check_force_stop, force_stop_n
from .cell import PolishingCell
from .plant import PLANTS, CellConfig, split_cell_options
from .world import SimConfigError

__all__ = ["simulate_identification_pass"]

log = logging.getLogger(__name__)


@functools.lru_cache(maxsize=1)
def _kinematics() -> TX90Kinematics:
    return TX90Kinematics()


@functools.lru_cache(maxsize=8)
def _profile(name: str) -> Profile:
    return get_profile(name)


_CELL: dict[str, Any] = {"key": None, "cell": None}


def _cell_for(profile: Profile, cfg: CellConfig, ctrl: dict[str, Any]) -> PolishingCell:
    """The cell of this configuration: the kept one when it is the same, else a new one (the
    previous one closed)."""
    key = (profile.sha256, repr(cfg), repr(sorted(ctrl.items())))
    if _CELL["key"] == key:
        return _CELL["cell"]
    old = _CELL["cell"]
    if old is not None:
        old.close()
    _CELL["key"], _CELL["cell"] = None, None
    cell = PolishingCell(profile, cfg, controller=ctrl, kinematics=_kinematics())
    _CELL["key"], _CELL["cell"] = key, cell
    return cell


def simulate_identification_pass(
    cell: Mapping[str, Any] | None = None,
    *,
    settings: str = "exp1",
    profile: str | Profile = "exp1",
    seed: int = 0,
    plant: str = "servo",
    config: IdentPassConfig | None = None,
    gains: ControllerGains | None = None,
    path: str | os.PathLike[str] | None = None,
    file_precision: bool = True,
    max_force_n: float | None = None,
) -> PassLog:
    """One identification pass in the simulated cell; its pass log.

    Args:
        cell: flat cell options (``CellDraw.options(settings)``; ``stiffness_n_mm`` in N/mm,
            ``cmd_latency_cycles``, ``sensor_noise_scale``, …; the controller's own such as
            ``state_feedback`` too; or the table's ``stiffness_scale`` instead of
            ``stiffness_n_mm``: × the settings' nominal 19 or 39 N/mm); ``None``/empty: the
            settings' nominal cell.
        settings: the paper's settings (``"exp1"``/``"exp2"``): F_d, the base gains of the
            guarded approach and the standstill segments, the nominal series stiffness.
        profile: the part (a name for :func:`~surftrack_env.profiles.get_profile`, or a
            ``Profile``); the pass stands at its contact start.
        seed: the run's seed (the sensor's noise; the printed part is the cell's
            ``part_seed`` option).
        plant: ``"servo"`` (fast, the inference's) or ``"pybullet"``.
        config: the pass (default :class:`IdentPassConfig()`).
        gains: the tracking stretch's gains (default
            :func:`~surftrack_env.ident_pass.default_track_gains` of ``settings``).
        path: also write the log there (atomically; ``.csv``).
        file_precision: round every number to the file's 9 significant digits (the values a
            driver's log file reads back as; ``False`` saves ≈ 0.05 s).
        max_force_n: the force limit on |F| [N] (default 2.5 F_d, the driver's; as its
            ``--max-force``, in (0, 200] N).

    Returns:
        The :class:`~surftrack_env.pass_log.PassLog` (``source`` ``"sim"``; ``path`` None
        unless written): the pass log's columns with ``segment`` and ``relay_mm_s``; its
        summary's ``reason`` is ``"completed"``, ``"force_limit"`` or ``"max_duration"``.

    Raises:
        SimConfigError: an unknown settings, plant or cell option, or a value out of range.
        IdentPassError: the pass's bound on this cell's episode rules exceeds 60 s.
    """
    if plant not in PLANTS:
        raise SimConfigError(f"plant must be one of {PLANTS}, got {plant!r}")
    try:
        exp = experiment(settings)
    except ValueError as exc:
        raise SimConfigError(str(exc)) from None
    cfg_pass = config or IdentPassConfig()
    if not isinstance(cfg_pass, IdentPassConfig):
        raise SimConfigError(f"config must be an IdentPassConfig, got {config!r}")
    prof = profile if isinstance(profile, Profile) else _profile(str(profile))
    given = dict(cell or {})
    if "stiffness_scale" in given:  # the table's ratio → the settings' N/mm (CellDraw.options)
        if "stiffness_n_mm" in given:
            raise SimConfigError("give stiffness_scale or stiffness_n_mm, not both")
        scale = given.pop("stiffness_scale")
        try:
            given["stiffness_n_mm"] = float(scale) * exp.series_stiffness_n_mm
        except (TypeError, ValueError):
            raise SimConfigError(f"stiffness_scale must be a number, got {scale!r}") from None
    opts, ctrl_opts = split_cell_options(given)
    try:
        cfg = CellConfig.for_experiment(settings, "as_printed", plant=plant).with_overrides(**opts)
    except ValueError as exc:
        raise SimConfigError(f"cell option out of range: {exc}") from exc
    fd = exp.force_d_n
    ctrl = {"force_d_n": fd, **ctrl_opts}
    track_gains = gains or default_track_gains(settings)
    sim = _cell_for(prof, cfg, ctrl)
    program = IdentProgram(cfg_pass, fd)
    sim.reset(
        seed=int(seed),
        gains=track_gains,
        base=exp.gains,
        guard=ForceGuard(GuardConfig(), fd),
        program=program,
    )
    runner = sim.runner
    bound_s = cfg_pass.check_bound(runner.sequencer.config)
    if max_force_n is None:
        limit_n = force_stop_n(fd)
    else:
        try:
            limit_n = check_force_stop("max_force_n", max_force_n)
        except ValueError as exc:
            raise SimConfigError(str(exc)) from None
    rules = runner.sequencer.config
    # the driver's time limit: the bound less the retract that follows it
    n_max = math.ceil((bound_s - rules.retract_s) / sim.controller_config.dt_s)
    n_rows = n_max + math.ceil(rules.retract_s / sim.controller_config.dt_s) + 10
    segments = np.zeros(n_rows, dtype=int)
    relay = np.zeros(n_rows)
    reason = "completed"
    peak = 0.0
    n = 0
    seq = runner.sequencer
    while not sim.done:
        if seq.phase is Phase.APPROACH or seq.phase is Phase.TRACK:
            mag = float(np.linalg.norm(sim.next_force_S_n[:3]))
            peak = max(peak, mag)
            if mag > limit_n:
                reason = "force_limit"
                seq.retract(sim.t_s)
            elif n >= n_max:
                reason = "max_duration"
                seq.retract(sim.t_s)
        sim.step_cycle()
        segments[n] = int(runner.segment)
        relay[n] = runner.relay_output_mm_s
        n += 1
    cols = sim_pass_columns(sim.log_columns())
    cols[IDENT_COLUMNS[0]] = segments[:n]
    cols[IDENT_COLUMNS[1]] = relay[:n]
    meta = {
        **sim.pass_log_meta(),
        "identification": cfg_pass.to_dict(),
        "settings": settings,
        "cell_options": {k: v for k, v in dict(cell or {}).items()},
        "seed": int(seed),
        "plant": plant,
        "gains": {
            "track": dataclasses.asdict(track_gains),
            "base": dataclasses.asdict(exp.gains),
            "approach": dataclasses.asdict(runner.approach),
        },
        "limits": {"max_force_n": limit_n, "bound_s": bound_s},
    }
    summary = {
        "reason": reason,
        "completed": reason == "completed",
        "done": bool(sim.done),
        "cycles": n,
        "guard_interventions": runner.guard_interventions,
        "peak_force_n": peak,
        **program.summary(),
    }
    if reason != "completed":
        log.warning("simulated identification pass stopped: %s", reason)
    if path is not None:
        write_pass_log(Path(path), cols, "sim", meta, summary)
    return pass_log_data(cols, "sim", meta, summary, file_precision=file_precision)
