"""Configuration text: YAML for files and for command-line ``key:value`` items
(``train.py --hyperparams/--env-kwargs``, ``evaluate.py --env-kwargs``), with numbers in exponent
notation (``1e-4``) read as floats as YAML 1.2 does (PyYAML's YAML 1.1 would read them as
strings).
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from typing import Any

import yaml

__all__ = [
    "ConfigValueError",
    "add_key_value_option",
    "load_yaml",
    "parse_key_values",
    "parse_value",
]


class ConfigValueError(ValueError):
    """A configuration text (YAML file or ``key:value`` item) that cannot be read."""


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
