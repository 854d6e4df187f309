"""The command lines' log lines on stderr (:func:`configure_logging`)."""

from __future__ import annotations

import logging
import sys

__all__ = ["LEVELS", "configure_logging", "level_name"]

#: the level names a command line accepts
LEVELS: tuple[str, ...] = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")


def level_name(text: str) -> str:
    """``text`` as one of :data:`LEVELS` (any case, spaces ignored); ValueError otherwise."""
    name = str(text).strip().upper()
    if name not in LEVELS:
        raise ValueError(f"unknown log level {text!r}: use one of {', '.join(LEVELS)}")
    return name


def configure_logging(
    level: str | int = "INFO", *, timestamps: bool = True, datefmt: str | None = None
) -> None:
    """:func:`logging.basicConfig` on stderr with the project's line
    ``[asctime ]LEVEL logger: message``.

    Args:
        level: one of :data:`LEVELS` (any case) or a level number.
        timestamps: start each line with the time (``datefmt``, default logging's).

    Raises:
        ValueError: an unknown level name.
    """
    if isinstance(level, str):
        level = getattr(logging, level_name(level))
    fmt = "%(levelname)s %(name)s: %(message)s"
    logging.basicConfig(
        level=level,
        format=f"%(asctime)s {fmt}" if timestamps else fmt,
        datefmt=datefmt,
        stream=sys.stderr,
    )
