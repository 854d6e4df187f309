"""The one way a configuration is validated: the allowed values of each field declared once, as a
table (``LIMITS``) of :class:`Interval` (a range of numbers), :class:`Choice` (named options) and
:class:`Span` (a (low, high) pair), and checked by one ``__post_init__`` (:class:`LimitedConfig`,
:func:`check_limits`). A single value outside a dataclass is checked with the same objects
(``Interval(...).check(name, value, error)``; :func:`positive_number`). Every message names the field, its allowed values and the value given.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

__all__ = [
    "COUNT",
    "FINITE",
    "NON_NEGATIVE",
    "OPEN_FRACTION",
    "POSITIVE",
    "Choice",
    "Interval",
    "Limit",
    "LimitedConfig",
    "Span",
    "check_limits",
    "positive_number",
]


def positive_number(
    name: str,
    value: Any,
    *,
    allow_zero: bool = False,
    error: type[Exception] = ValueError,
) -> float:
    """`value` as a float when it is a finite real number > 0 (≥ 0 with `allow_zero`).

    Raises:
        error: "`name` must be in (0, inf), got `value`" (``[0, inf)`` with `allow_zero`;
            "must be finite in …" for NaN or inf, "must be a real number in …" for a string or
            None).
    """
    interval = NON_NEGATIVE if allow_zero else POSITIVE
    return float(interval.check(name, value, error))


@dataclasses.dataclass(frozen=True, slots=True)
class Interval:
    """The allowed values of one configured number: from `lo` to `hi` (each end included unless
    `lo_open` / `hi_open`; ±inf for no bound), a whole number where `integer`.

    ``optional``: ``None`` is allowed too (the field's "not set").

    ``str(interval)`` is the interval as a message writes it: ``[0.1, 10000]``, ``(0, 1]``,
    ``[0, inf)``.
    """

    lo: float
    hi: float
    lo_open: bool = False
    hi_open: bool = False
    integer: bool = False
    optional: bool = False

    def __str__(self) -> str:
        left = "(" if self.lo_open else "["
        right = ")" if self.hi_open else "]"
        return f"{left}{_number_text(self.lo)}, {_number_text(self.hi)}{right}"

    def contains(self, value: Any) -> bool:
        """`value` is a real number (an integer where :attr:`integer`) within the interval; NaN,
        strings and booleans are not (``True`` is no count or length)."""
        kinds = (int, np.integer) if self.integer else (numbers.Real,)
        if isinstance(value, bool | np.bool_) or not isinstance(value, kinds):
            return False
        v = float(value)
        above = v > self.lo if self.lo_open else v >= self.lo
        below = v < self.hi if self.hi_open else v <= self.hi
        return above and below

    def check(self, name: str, value: Any, error: type[Exception] = ValueError) -> Any:
        """`value` when it is within the interval (or None where :attr:`optional`), as a float
        (an int where :attr:`integer`); else `error` naming `name`.

        Raises:
            error: "`name` must be in `interval`, got `value`" ("must be an integer in" for an
                integer interval; "must be finite in" for NaN or an excluded ±inf; "must be a
                real number in" for a string, None or another non-number).
        """
        if value is None and self.optional:
            return None
        if self.contains(value):
            return int(value) if self.integer else float(value)
        kind = "an integer in" if self.integer else "in"
        if not isinstance(value, numbers.Real):
            kind = "an integer in" if self.integer else "a real number in"
        elif not math.isfinite(float(value)):
            kind = "finite in"
        suffix = " or None" if self.optional else ""
        raise error(f"{name} must be {kind} {self}{suffix}, got {value!r}")


@dataclasses.dataclass(frozen=True, slots=True)
class Choice:
    """The allowed values of one configured option: one of `options` (``None`` too where
    `optional`)."""

    options: tuple[Any, ...]
    optional: bool = False

    def check(self, name: str, value: Any, error: type[Exception] = ValueError) -> Any:
        """`value` when it is one of :attr:`options` (or None where :attr:`optional`).

        Raises:
            error: "`name` must be one of `options`, got `value`".
        """
        if (value is None and self.optional) or value in self.options:
            return value
        suffix = " or None" if self.optional else ""
        raise error(f"{name} must be one of {self.options}{suffix}, got {value!r}")


def _number_text(x: float) -> str:
    """A bound as a message writes it: ``0``, ``1``, ``0.1``, ``inf``."""
    x = float(x)
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return str(int(x)) if x.is_integer() and abs(x) < 1e15 else repr(x)


#: a finite number > 0
POSITIVE = Interval(0.0, math.inf, lo_open=True, hi_open=True)
#: a finite number ≥ 0
NON_NEGATIVE = Interval(0.0, math.inf, hi_open=True)
#: any finite number
FINITE = Interval(-math.inf, math.inf, lo_open=True, hi_open=True)
#: a whole number ≥ 0 (a count; as a fault's period, 0 is "off")
COUNT = Interval(0, math.inf, hi_open=True, integer=True)
#: a fraction strictly between 0 and 1
OPEN_FRACTION = Interval(0.0, 1.0, lo_open=True, hi_open=True)


@dataclasses.dataclass(frozen=True, slots=True)
class Span:
    """The allowed values of one configured range: a pair ``(low, high)`` of numbers, low ≤ high,
    both within `bounds` (any finite number by default), e.g. a randomisation range or a
    generator's (min, max)."""

    bounds: Interval = FINITE

    def check(self, name: str, value: Any, error: type[Exception] = ValueError) -> tuple:
        """`value` as a pair of floats (ints where ``bounds`` is integer) when it is one; else
        `error` naming `name`.

        Raises:
            error: "`name` must be a pair (low, high), low ≤ high, each in `bounds`, got `value`"
                (not a pair, a part that is not a number or outside the bounds, NaN, low > high).
        """
        pair = None if isinstance(value, str | bytes) else _two(value)
        if pair is not None and all(self.bounds.contains(v) for v in pair):
            cast = int if self.bounds.integer else float
            lo, hi = cast(pair[0]), cast(pair[1])
            if lo <= hi:
                return lo, hi
        raise error(
            f"{name} must be a pair (low, high), low ≤ high, each in {self.bounds}, got {value!r}"
        )


def _two(value: Any) -> tuple[Any, Any] | None:
    """`value`'s two items, or None when it is not a sequence of two."""
    try:
        lo, hi = value
    except (TypeError, ValueError):
        return None
    return lo, hi


#: :class:`Interval`, :class:`Choice`, :class:`Span`, or the pair ``(lo, hi)`` (both ends
#: included).
Limit = Interval | Choice | Span | tuple[float, float]


def check_limits(
    obj: Any,
    limits: Mapping[str, Limit],
    error: type[Exception] = ValueError,
    prefix: str = "",
) -> dict[str, Any]:
    """Check each attribute of `obj` named in `limits` against its limit, in table order.

    Args:
        limits: attribute name → :class:`Interval`, :class:`Choice`, :class:`Span` (or ``(lo,
            hi)``, both ends included).
        error: the caller's exception type.
        prefix: put before the name in the message (e.g. ``"EpisodeConfig."``).

    Returns:
        name → the checked value (an interval's as a float, or an int where integer).

    Raises:
        error: the first attribute outside its limit (see :meth:`Interval.check`,
            :meth:`Choice.check`).
    """
    checked: dict[str, Any] = {}
    for name, limit in limits.items():
        rule = limit if isinstance(limit, Interval | Choice | Span) else Interval(*limit)
        checked[name] = rule.check(f"{prefix}{name}", getattr(obj, name), error)
    return checked


class LimitedConfig:
    """Base of a configuration dataclass whose fields' ranges are the class's ``LIMITS`` table
    (see :func:`check_limits`), checked on construction.

    The class statement names the error type and the message prefix::

        @dataclass(frozen=True)
        class RobotConfig(LimitedConfig, error=SimConfigError):
            LIMITS: ClassVar[dict[str, Limit]] = {"velocity_gain": (0.0, 1.0)}
            velocity_gain: float = 1.0

    With ``coerce=True`` in the class statement the checked values are stored back: a number of
    an interval as a float (an int where the interval is integer), so ``force_d_n=15`` is kept as
    ``15.0``.

    A subclass with further checks (between fields, of other types) extends ``__post_init__``
    and calls ``super().__post_init__()`` first.
    """

    __slots__ = ()

    LIMITS: ClassVar[Mapping[str, Limit]] = {}
    _limit_error: ClassVar[type[Exception]] = ValueError
    _limit_prefix: ClassVar[str] = ""
    _limit_coerce: ClassVar[bool] = False

    def __init_subclass__(
        cls,
        *,
        error: type[Exception] | None = None,
        prefix: str | None = None,
        coerce: bool | None = None,
        **kwargs: Any,
    ) -> None:
        # unset keywords keep the base's (a ``slots=True`` dataclass is re-created without them)
        super().__init_subclass__(**kwargs)
        if error is not None:
            cls._limit_error = error
        if prefix is not None:
            cls._limit_prefix = prefix
        if coerce is not None:
            cls._limit_coerce = coerce

    def __post_init__(self) -> None:
        checked = check_limits(self, self.LIMITS, self._limit_error, self._limit_prefix)
        if self._limit_coerce:
            for name, value in checked.items():
                object.__setattr__(self, name, value)
