"""The command lines' one convention: a parser that shows each option's default, one way to
choose how much is logged (``--log-level LEVEL``, ``-v`` for ``DEBUG``), checked when parsed, and
SIGTERM taken as Ctrl-C (:func:`sigterm_as_interrupt`), so that a job stopped by a scheduler or a
``kill`` keeps what was done and stops its worker processes as Ctrl-C does."""

from __future__ import annotations

import argparse
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from .logs import LEVELS, configure_logging, level_name

__all__ = [
    "Terminated",
    "add_logging_options",
    "command_parser",
    "configure_logging_from",
    "sigterm_as_interrupt",
]


def _level(text: str) -> str:
    try:
        return level_name(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_logging_options(parser: argparse.ArgumentParser, *, verbose_flag: bool = True) -> None:
    """Add ``--log-level`` (and ``-v``/``--verbose`` = ``--log-level DEBUG`` unless
    ``verbose_flag`` is False, for a command whose ``--verbose`` means something else)."""
    g = parser.add_argument_group("logging")
    g.add_argument(
        "--log-level",
        type=_level,
        default="INFO",
        metavar="LEVEL",
        help=f"log lines at LEVEL and above on stderr ({' | '.join(LEVELS)}; default %(default)s)",
    )
    if verbose_flag:
        g.add_argument(
            "-v",
            "--verbose",
            dest="log_level",
            action="store_const",
            const="DEBUG",
            default=argparse.SUPPRESS,
            help="debug logging (--log-level DEBUG)",
        )


def command_parser(
    prog: str, description: str, *, verbose_flag: bool = True
) -> argparse.ArgumentParser:
    """The parser of one of the project's commands: ``prog``, ``description``, defaults shown in
    ``--help`` and the logging options (:func:`add_logging_options`)."""
    parser = argparse.ArgumentParser(
        prog=prog,
        description=description,
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    add_logging_options(parser, verbose_flag=verbose_flag)
    return parser


def configure_logging_from(
    args: argparse.Namespace, *, timestamps: bool = True, datefmt: str | None = None
) -> None:
    """:func:`~.logs.configure_logging` at the level the parsed ``args`` chose."""
    configure_logging(args.log_level, timestamps=timestamps, datefmt=datefmt)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised by :func:`sigterm_as_interrupt`: a :class:`KeyboardInterrupt`, so every
    Ctrl-C path takes it, that says it came from a ``kill`` (which, unlike a terminal's Ctrl-C,
    reached this process alone and not its children)."""


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise Terminated(f"signal {signum}")


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """While inside, SIGTERM raises :class:`Terminated` (a KeyboardInterrupt) in the main thread,
    so a command's Ctrl-C path (checkpoint, partial results, workers stopped, exit status 130)
    also runs when it is terminated; the previous handler comes back on exit. Outside the main
    thread (where Python cannot set handlers) it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
