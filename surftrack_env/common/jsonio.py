"""JSON documents: one sanitiser of results and configurations (:func:`to_jsonable`), one read
with the caller's error (:func:`read_json`; :func:`read_document` also builds the object and
names the file in a field's error) and one typed key of a document (:func:`json_field`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

__all__ = ["json_field", "read_document", "read_json", "to_jsonable"]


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


T = TypeVar("T")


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


def read_document(
    path: str | os.PathLike[str], parse: Callable[[Any], T], error: type[Exception]
) -> tuple[T, Any]:
    """``(parse(doc), doc)`` of the JSON document in `path`, every failure as an `error`
    naming the file.

    Args:
        parse: builds the object from the document; raises `error` (constructed
            ``error(field, detail)``, with those attributes) on an invalid field.
        error: the caller's exception class: ``error("(file)", …)`` when the file cannot be read
            or is not JSON; `parse`'s own with `` (in PATH)`` after its detail.
    """
    doc = read_json(path, lambda msg: error("(file)", msg))
    try:
        return parse(doc), doc
    except error as exc:
        raise error(exc.field, f"{exc.detail} (in {path})") from None  # type: ignore[attr-defined]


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
