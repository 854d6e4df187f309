"""Checks of configured numbers: :func:`positive_number` (finite, > 0 or ≥ 0, raising the caller's
error type with the caller's name of the field), and :class:`Interval`, :func:`check_limits`,
:class:`LimitedConfig`: the range checks of a configuration dataclass's fields, declared once as a
table (``LIMITS``) and run by one ``__post_init__``.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

__all__ = ["Interval", "Limit", "LimitedConfig", "check_limits", "positive_number"]


def positive_number(
    name: str,
    value: Any,
    *,
    allow_zero: bool = False,
    error: type[Exception] = ValueError,
) -> float:
    """`value` as a float when it is a finite real number > 0 (≥ 0 with `allow_zero`).

    Raises:
        error: "`name` must be a finite number > 0, got `value`" (``≥ 0`` with `allow_zero`);
            a string or None is not a number.
    """
    v = float(value) if isinstance(value, numbers.Real) else math.nan
    if not (math.isfinite(v) and (v >= 0 if allow_zero else v > 0)):
        bound = "≥ 0" if allow_zero else "> 0"
        raise error(f"{name} must be a finite number {bound}, got {value!r}")
    return v


@dataclasses.dataclass(frozen=True, slots=True)
class Interval:
    """The allowed values of one configured number: from `lo` to `hi` (each end included unless
    `lo_open` / `hi_open`; ±inf for no bound), a whole number where `integer`.

    ``str(interval)`` is the interval as a message writes it: ``[0.1, 10000.0]``, ``(0, 1]``.
    """

    lo: float
    hi: float
    lo_open: bool = False
    hi_open: bool = False
    integer: bool = False

    def __str__(self) -> str:
        left = "(" if self.lo_open else "["
        right = ")" if self.hi_open else "]"
        return f"{left}{self.lo}, {self.hi}{right}"

    def contains(self, value: Any) -> bool:
        """`value` is a real number (an integer where :attr:`integer`) within the interval; NaN
        and strings are not."""
        kinds = (int, np.integer) if self.integer else (numbers.Real,)
        if not isinstance(value, kinds):
            return False
        v = float(value)
        above = v > self.lo if self.lo_open else v >= self.lo
        below = v < self.hi if self.hi_open else v <= self.hi
        return above and below


#: ``Interval(lo, hi)`` or the pair ``(lo, hi)`` (both ends included).
Limit = Interval | tuple[float, float]


def check_limits(
    obj: Any,
    limits: Mapping[str, Limit],
    error: type[Exception] = ValueError,
    prefix: str = "",
) -> None:
    """Check each attribute of `obj` named in `limits` against its interval, in table order.

    Args:
        limits: attribute name → :class:`Interval` (or ``(lo, hi)``, both ends included).
        error: the caller's exception type.
        prefix: put before the name in the message (e.g. ``"EpisodeConfig."``).

    Raises:
        error: "`prefix``name` must be in [lo, hi], got `value`" (``must be an integer in`` for an
            integer interval) for the first attribute outside its interval.
    """
    for name, limit in limits.items():
        interval = limit if isinstance(limit, Interval) else Interval(*limit)
        v = getattr(obj, name)
        if not interval.contains(v):
            kind = "an integer in" if interval.integer else "in"
            raise error(f"{prefix}{name} must be {kind} {interval}, got {v!r}")


class LimitedConfig:
    """Base of a configuration dataclass whose fields' ranges are the class's ``LIMITS`` table
    (see :func:`check_limits`), checked on construction.

    The class statement names the error type and the message prefix::

        @dataclass(frozen=True)
        class RobotConfig(LimitedConfig, error=SimConfigError):
            LIMITS: ClassVar[dict[str, Limit]] = {"velocity_gain": (0.0, 1.0)}
            velocity_gain: float = 1.0

    A subclass with further checks (between fields, of other types) extends ``__post_init__``
    and calls ``super().__post_init__()`` first.
    """

    __slots__ = ()

    LIMITS: ClassVar[Mapping[str, Limit]] = {}
    _limit_error: ClassVar[type[Exception]] = ValueError
    _limit_prefix: ClassVar[str] = ""

    def __init_subclass__(
        cls, *, error: type[Exception] | None = None, prefix: str | None = None, **kwargs: Any
    ) -> None:
        # unset keywords keep the base's (a ``slots=True`` dataclass is re-created without them)
        super().__init_subclass__(**kwargs)
        if error is not None:
            cls._limit_error = error
        if prefix is not None:
            cls._limit_prefix = prefix

    def __post_init__(self) -> None:
        check_limits(self, self.LIMITS, self._limit_error, self._limit_prefix)
