"""The set-point's limits, taken from the hardware: one rule for every command (the env,
evaluate, export, train, the driver).

The force stop — the env's safety termination and the driver's ``--max-force`` — sits at
:data:`FORCE_STOP_FACTOR` × F_d. It must stay inside the force sensor's rated range,
:data:`RATED_FORCE_N` (the HEX-70's Fz ±200 N, the sensor model's
:attr:`~surftrack_env.sensor.SensorConfig.range_force_n`, which takes its default from here):
beyond it the sensor saturates, and a stop set there would never see the force it should catch.
Hence the one set-point range, :data:`FORCE_D_N`: F_d in [0.5 N, 200 N / 2.5 = 80 N], derived
here from the two numbers, never typed again; and the one force-stop range,
:data:`FORCE_STOP_N`: (0, 200] N.

The command-line options of the set-point and the feed (``--force-d-n``, ``--dx-mm``) are
declared here too (:func:`add_set_point_options`), with the convention of
:mod:`surftrack_env.common.cli`, so that every command checks them against the same range and
names the flag in its message. Only :mod:`surftrack_env.common` is imported: the driver uses
this module without the simulator.
"""

from __future__ import annotations

import argparse
from typing import Any

from .common.cli import add_deprecated_alias, checked_number
from .common.limits import Interval

__all__ = [
    "FORCE_D_MIN_N",
    "FORCE_D_N",
    "FORCE_STOP_FACTOR",
    "FORCE_STOP_N",
    "RATED_FORCE_N",
    "add_set_point_options",
    "check_force_d",
    "check_force_stop",
    "force_stop_n",
]

#: The force sensor's rated range [N]: the HEX-70's Fz ±200 N (the paper; the datasheet). The
#: sensor model saturates here (:attr:`~surftrack_env.sensor.SensorConfig.range_force_n`).
RATED_FORCE_N = 200.0
#: The force stop's factor: the env's safety termination (``force_limit_factor``) and the
#: driver's default ``--max-force`` are this × F_d.
FORCE_STOP_FACTOR = 2.5
#: The smallest set-point [N]: below it the sensor's noise (Fz 0.15 N, 1σ) is a large part of
#: the force the controller holds.
FORCE_D_MIN_N = 0.5
#: The set-point F_d [N] of every command: its force stop, :data:`FORCE_STOP_FACTOR` × F_d,
#: stays inside :data:`RATED_FORCE_N` (80 N at the factor 2.5).
FORCE_D_N = Interval(FORCE_D_MIN_N, RATED_FORCE_N / FORCE_STOP_FACTOR)
#: The force stop |F| [N] a command may arm: inside the sensor's rated range.
FORCE_STOP_N = Interval(0.0, RATED_FORCE_N, lo_open=True)

_WHY_FORCE_D = (
    "the set-point F_d [N] keeps its force stop, {factor:g} × F_d, inside the force sensor's "
    f"rated range, ±{RATED_FORCE_N:g} N (HEX-70, Fz)"
)
_WHY_STOP = (
    f"the force stop [N] stays inside the force sensor's rated range, ±{RATED_FORCE_N:g} N "
    "(HEX-70, Fz)"
)


def force_stop_n(force_d_n: float, factor: float = FORCE_STOP_FACTOR) -> float:
    """The force stop [N] of the set-point `force_d_n` [N]: `factor` × F_d."""
    return factor * float(force_d_n)


def _set_point_range(factor: float) -> Interval:
    """:data:`FORCE_D_N`, narrowed where a stop `factor` above :data:`FORCE_STOP_FACTOR` would
    put the stop beyond :data:`RATED_FORCE_N`."""
    if factor <= FORCE_STOP_FACTOR:
        return FORCE_D_N
    return Interval(FORCE_D_N.lo, RATED_FORCE_N / factor)


def check_force_d(
    name: str,
    value: Any,
    error: type[Exception] = ValueError,
    factor: float = FORCE_STOP_FACTOR,
) -> float:
    """`value` as a float when it is a set-point F_d [N] within :data:`FORCE_D_N` whose force
    stop at `factor` × F_d lies inside the sensor's rated range.

    Args:
        name: what the message calls it: the flag (``--force-d-n``) or the keyword
            (``force_d_n``) the user wrote.
        error: the caller's exception type.
        factor: the force stop's factor (the env's ``force_limit_factor``).

    Raises:
        error: "`name` must be in [0.5, 80], got `value`: the set-point F_d [N] keeps its
            force stop, 2.5 × F_d, inside the force sensor's rated range, ±200 N (HEX-70, Fz)".
    """
    try:
        return float(_set_point_range(factor).check(name, value, ValueError))
    except ValueError as exc:
        raise error(f"{exc}: {_WHY_FORCE_D.format(factor=factor)}") from None


def check_force_stop(name: str, value: Any, error: type[Exception] = ValueError) -> float:
    """`value` as a float when it is a force stop |F| [N] within :data:`FORCE_STOP_N`.

    Raises:
        error: "`name` must be in (0, 200], got `value`: the force stop [N] stays inside the
            force sensor's rated range, ±200 N (HEX-70, Fz)".
    """
    try:
        return float(FORCE_STOP_N.check(name, value, ValueError))
    except ValueError as exc:
        raise error(f"{exc}: {_WHY_STOP}") from None


def add_set_point_options(
    group: argparse._ActionsContainer,
    *,
    dx_limit: Interval,
    force_default: str,
    dx_help: str = "feed per 10 ms cycle Δx [mm]",
    dx_default: float | None = None,
) -> None:
    """Add ``--force-d-n N`` (default None: the command's own, `force_default`) and
    ``--dx-mm MM`` to a parser or argument group, each checked when parsed (the set-point by
    :func:`check_force_d`, the feed against `dx_limit`) with a message naming the flag typed;
    the old spellings ``--force-d`` and ``--dx`` still work, hidden, with a deprecation warning.

    Args:
        dx_limit: the feed's range [mm] of the command (the env's or the driver's).
        force_default: what F_d is when the flag is not given, for the help ("the paper's").
        dx_default: the feed's default [mm] (None: the command's own, said in `dx_help`).
    """
    group.add_argument(
        "--force-d-n",
        type=float,
        default=None,
        metavar="N",
        action=checked_number(check_force_d),
        help=f"desired normal force F_d [N], in {FORCE_D_N} (its {FORCE_STOP_FACTOR:g} F_d "
        f"force stop inside the sensor's ±{RATED_FORCE_N:g} N; default: {force_default})",
    )
    group.add_argument(
        "--dx-mm",
        type=float,
        default=dx_default,
        metavar="MM",
        action=checked_number(dx_limit.check),
        help=dx_help,
    )
    add_deprecated_alias(group, "--force-d", "--force-d-n")
    add_deprecated_alias(group, "--dx", "--dx-mm")
