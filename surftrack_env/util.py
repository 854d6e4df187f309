"""Small shared helpers: one atomic write, one JSON/YAML sanitiser, one ``key:value`` parser, one
check of a configured number.

- :func:`atomic_path` / :func:`atomic_write_bytes` / :func:`atomic_write_text`: every file the
  project writes (run folders, reports, exported policies, plots, logs) goes through these, so a
  reader never sees a half-written file; :func:`sha256_file`: the checksum recorded for a file;
- :func:`to_jsonable`: the one conversion of results and configurations to plain JSON/YAML types;
  :func:`read_json`: a JSON document read with the caller's error for a missing or broken file,
  :func:`json_field`: one typed key of it;
- :func:`load_yaml`, :func:`parse_value`, :func:`parse_key_values`: YAML typing for files and for
  command-line ``key:value`` items (``train.py --hyperparams/--env-kwargs``,
  ``evaluate.py --env-kwargs``), with numbers in exponent notation (``1e-4``) read as floats as
  YAML 1.2 does (PyYAML's YAML 1.1 would read them as strings);
- :func:`positive_number`: the check of a configured quantity (finite, > 0 or ≥ 0), raising the
  caller's error type with the caller's name of the field;
- :class:`Interval`, :func:`check_limits`, :class:`LimitedConfig`: the range checks of a
  configuration dataclass's fields, declared once as a table (``LIMITS``) and run by one
  ``__post_init__``;
- :func:`configure_logging`: the command lines' log lines on stderr.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import logging
import math
import numbers
import os
import re
import sys
import tempfile
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import yaml

__all__ = [
    "ConfigValueError",
    "Interval",
    "LimitedConfig",
    "add_key_value_option",
    "atomic_path",
    "atomic_write_bytes",
    "atomic_write_text",
    "check_limits",
    "configure_logging",
    "json_field",
    "load_yaml",
    "parse_key_values",
    "parse_value",
    "positive_number",
    "read_json",
    "sha256_file",
    "to_jsonable",
]


class ConfigValueError(ValueError):
    """A configuration text (YAML file or ``key:value`` item) that cannot be read."""


# ---------------------------------------------------------------------------------------------
# atomic writes
# ---------------------------------------------------------------------------------------------


def _default_mode() -> int:
    """Permissions a plain ``open(path, "w")`` would give (0o666 less the umask)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside `path` to write to; on success it is fsynced and renamed
    to `path`, on an exception removed (the old file, or none, stays).

    The temporary name keeps `path`'s suffix, so savers that append one when it is missing
    (``np.savez``, SB3's ``model.save``, matplotlib's ``savefig``) write exactly there::

        with atomic_path(run / "model.zip") as tmp:
            model.save(tmp)
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(
        prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=path.parent
    )
    os.close(fd)
    tmp = Path(name)
    try:
        # mkstemp creates 0600; keep an existing file's mode, else what open() would give
        os.chmod(tmp, path.stat().st_mode & 0o7777 if path.exists() else _default_mode())
        yield tmp
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write `data` to `path` atomically (see :func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """UTF-8 text version of :func:`atomic_write_bytes`."""
    atomic_write_bytes(path, text.encode("utf-8"))


def sha256_file(path: str | os.PathLike[str]) -> str:
    """SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


# ---------------------------------------------------------------------------------------------
# plain values for JSON and YAML
# ---------------------------------------------------------------------------------------------


def to_jsonable(v: Any) -> Any:
    """A copy of `v` in plain JSON/YAML types.

    Mappings → dicts with str keys, tuples/lists/arrays → lists, numpy scalars → Python numbers,
    dataclass instances → dicts of their fields, paths (and str subclasses) → str, NaN/±inf →
    None (JSON has no such numbers); any other object → ``str(v)``.
    """
    if isinstance(v, Mapping):
        return {str(k): to_jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [to_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return to_jsonable(v.tolist())
    if isinstance(v, np.generic):
        v = v.item()
    if v is None or isinstance(v, bool | int):
        return v
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, str | Path):
        return str(v)
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return to_jsonable({f.name: getattr(v, f.name) for f in dataclasses.fields(v)})
    return str(v)


def read_json(path: str | os.PathLike[str], fail: Callable[[str], Exception]) -> Any:
    """The JSON document in `path` (UTF-8).

    Raises:
        Exception: ``fail(message)`` when the file cannot be read ("cannot read PATH: …") or is
            not JSON ("PATH is not valid JSON: …").
    """
    p = Path(path)
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise fail(f"cannot read {p}: {exc}") from None
    except json.JSONDecodeError as exc:
        raise fail(f"{p} is not valid JSON: {exc}") from None


def json_field(
    doc: Any,
    key: str,
    types: type | tuple[type, ...],
    where: str,
    fail: Callable[[str, str], Exception],
    fix: str,
) -> Any:
    """``doc[key]`` of one of `types` (a bool counts only where `types` names bool).

    Args:
        where: the path of `doc` in the document ("" at the top), for the field's name
            ``where.key``.
        fail: the caller's error, ``fail(field, detail)``.
        fix: what to do when the key is missing (e.g. "re-export the schedule").

    Raises:
        Exception: ``fail(...)`` when `doc` is no mapping, lacks `key` or holds another type.
    """
    name = f"{where}.{key}" if where else key
    if not isinstance(doc, Mapping) or key not in doc:
        raise fail(name, f"required key is missing; {fix}")
    v = doc[key]
    t = types if isinstance(types, tuple) else (types,)
    if not isinstance(v, t) or (isinstance(v, bool) and bool not in t):
        raise fail(name, f"must be {' or '.join(x.__name__ for x in t)}, got {v!r}")
    return v


# ---------------------------------------------------------------------------------------------
# YAML and key:value items
# ---------------------------------------------------------------------------------------------


class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads ``1e-4`` / ``3E5`` (no dot) as floats, as YAML 1.2 does."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def load_yaml(text: str, where: str = "<string>") -> Any:
    """Parse YAML `text` safely (no Python objects), with exponent numbers as floats.

    Raises:
        ConfigValueError: invalid YAML (the message names `where`).
    """
    try:
        return yaml.load(text, Loader=_Loader)  # _Loader is a SafeLoader
    except yaml.YAMLError as exc:
        raise ConfigValueError(f"{where}: invalid YAML ({exc})") from exc


def parse_value(text: str) -> Any:
    """One command-line value as YAML: ``0.99`` and ``1e-4`` → float, ``64`` → int, ``true`` /
    ``True`` → bool, ``exp1`` / ``'exp1'`` → str, ``[64, 64]`` → list, ``{a: 1}`` → dict,
    ``null`` or nothing → None.

    Raises:
        ConfigValueError: invalid YAML.
    """
    return load_yaml(text, where=f"value {text!r}")


def add_key_value_option(parser: Any, flag: str, help: str) -> None:
    """Add a repeatable ``key:value`` option ``flag`` (metavar ``K:V``) to an argparse parser or
    argument group; read its items with :func:`parse_key_values`."""
    parser.add_argument(flag, action="append", metavar="K:V", help=help)


def parse_key_values(
    items: Iterable[str] | None, what: str = "--hyperparams", merge_mappings: bool = False
) -> dict[str, Any]:
    """``["key:value", ...]`` → ``{key: parse_value(value)}`` (rl-zoo's syntax; the value may
    contain ``:``, e.g. ``profile:validation:0``).

    Args:
        items: the items, in order (a later key replaces an earlier one).
        what: the option's name, for messages.
        merge_mappings: a key given twice with mapping values merges them
            (``cell:{a: 1} cell:{b: 2}`` → ``cell: {a: 1, b: 2}``).

    Raises:
        ConfigValueError: an item without ``:``, a key that is not an identifier, or invalid
            YAML.
    """
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, text = str(item).partition(":")
        key = key.strip()
        if not sep or not key.isidentifier():
            raise ConfigValueError(
                f"{what}: {item!r} is not key:value (e.g. learning_rate:0.0003, "
                "profile:validation:0 or 'cell:{stiffness_n_mm: 18}')"
            )
        try:
            val = parse_value(text)
        except ConfigValueError as exc:
            raise ConfigValueError(f"{what} {item!r}: {exc}") from None
        if merge_mappings and isinstance(val, dict) and isinstance(out.get(key), dict):
            val = {**out[key], **val}
        out[key] = val
    return out


# ---------------------------------------------------------------------------------------------
# configured numbers
# ---------------------------------------------------------------------------------------------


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


# ---------------------------------------------------------------------------------------------
# logging of the command lines
# ---------------------------------------------------------------------------------------------


def configure_logging(
    level: str | int = "INFO", *, timestamps: bool = True, datefmt: str | None = None
) -> None:
    """:func:`logging.basicConfig` on stderr with the project's line
    ``[asctime ]LEVEL logger: message``.

    Args:
        level: a level name (any case; an unknown one means INFO) or number.
        timestamps: start each line with the time (``datefmt``, default logging's).
    """
    if isinstance(level, str):
        level = getattr(logging, level.upper(), logging.INFO)
    fmt = "%(levelname)s %(name)s: %(message)s"
    logging.basicConfig(
        level=level,
        format=f"%(asctime)s {fmt}" if timestamps else fmt,
        datefmt=datefmt,
        stream=sys.stderr,
    )
