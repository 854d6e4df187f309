"""Configuration text: YAML for files and for command-line ``key:value`` items
(``--env-kwargs`` of every command, ``train.py --hyperparams``, ``evaluate.py --cell-ranges``,
``optimize_rule.py --generator``), with numbers in exponent notation (``1e-4``) read as floats as
YAML 1.2 does (PyYAML's YAML 1.1 would read them as strings).

One syntax for every such option (:func:`add_key_value_option`): items ``key:value`` with the
value as YAML, or a whole mapping in YAML or JSON flow syntax (``'{decision_interval: 25}'``,
``'{"decision_interval": 25}'``: JSON is YAML), several after one flag or the flag repeated.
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


def add_key_value_option(parser: Any, flag: str, help: str, *aliases: str) -> None:
    """Add the ``key:value`` option ``flag`` (and its `aliases`, e.g. ``-params``; metavar
    ``K:V``) to an argparse parser or argument group: one or more items after the flag, the flag
    repeatable (``--env-kwargs a:1 b:2`` = ``--env-kwargs a:1 --env-kwargs b:2``), each item
    ``key:value`` or a YAML/JSON mapping; read its items with :func:`parse_key_values`."""
    parser.add_argument(
        *aliases, flag, action="extend", nargs="+", default=None, metavar="K:V", help=help
    )


def parse_key_values(
    items: Iterable[str] | None, what: str = "--hyperparams", merge_mappings: bool = False
) -> dict[str, Any]:
    """``["key:value", ...]`` → ``{key: parse_value(value)}`` (rl-zoo's syntax; the value may
    contain ``:``, e.g. ``profile:validation:0``); an item that is a whole mapping in YAML or
    JSON flow syntax (``{a: 1, b: x}``, ``{"a": 1}``) gives each of its keys.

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
        for key, val in _item_pairs(str(item), what):
            if merge_mappings and isinstance(val, dict) and isinstance(out.get(key), dict):
                val = {**out[key], **val}
            out[key] = val
    return out


def _item_pairs(item: str, what: str) -> list[tuple[str, Any]]:
    """The (key, value) pairs of one item of a ``key:value`` option: one for ``key:value``,
    each key's for a mapping ``{...}``."""
    bad = ConfigValueError(
        f"{what}: {item!r} is not key:value (e.g. learning_rate:0.0003, "
        "profile:validation:0 or 'cell:{stiffness_n_mm: 18}') nor a mapping "
        "('{decision_interval: 25}')"
    )
    if item.lstrip().startswith("{"):
        try:
            doc = parse_value(item)
        except ConfigValueError as exc:
            raise ConfigValueError(f"{what} {item!r}: {exc}") from None
        if not isinstance(doc, dict) or not all(
            isinstance(k, str) and k.isidentifier() for k in doc
        ):
            raise bad
        return list(doc.items())
    key, sep, text = item.partition(":")
    key = key.strip()
    if not sep or not key.isidentifier():
        raise bad
    try:
        return [(key, parse_value(text))]
    except ConfigValueError as exc:
        raise ConfigValueError(f"{what} {item!r}: {exc}") from None
