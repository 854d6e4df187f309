"""The command lines' log lines on stderr (:func:`configure_logging`)."""

from __future__ import annotations

import logging
import sys

__all__ = ["LEVELS", "configure_logging"]

#: the level names a command line accepts
LEVELS: tuple[str, ...] = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")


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
        if level.strip().upper() not in LEVELS:
            raise ValueError(f"unknown log level {level!r}: use one of {', '.join(LEVELS)}")
        level = getattr(logging, level.strip().upper())
    fmt = "%(levelname)s %(name)s: %(message)s"
    logging.basicConfig(
        level=level,
        format=f"%(asctime)s {fmt}" if timestamps else fmt,
        datefmt=datefmt,
        stream=sys.stderr,
    )
