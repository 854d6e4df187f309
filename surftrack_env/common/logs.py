"""The command lines' log lines on stderr (:func:`configure_logging`)."""

from __future__ import annotations

import logging
import sys

__all__ = ["configure_logging"]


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
