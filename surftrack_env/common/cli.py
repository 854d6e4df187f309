"""The command lines' one convention (docs/interfaces.md, "Command lines"):

- a parser that shows each option's default once (:func:`command_parser`: none where the help
  states its own or the default is None, False or empty);
- one way to choose how much is logged (``--log-level LEVEL``, ``-v`` for ``DEBUG``), checked
  when parsed;
- a number checked when parsed, with a message naming the flag the user typed
  (:func:`checked_number`);
- a renamed flag kept as a hidden, deprecated alias that logs a warning
  (:func:`add_deprecated_alias`), so that a user's script does not break silently;
- SIGTERM taken as Ctrl-C (:func:`sigterm_as_interrupt`), so that a job stopped by a scheduler
  or a ``kill`` keeps what was done and stops its worker processes as Ctrl-C does.

Names: one quantity has one flag on every command, with its unit as the code's names have it
(``--force-d-n``, ``--dx-mm``: :func:`surftrack_env.setpoint.add_set_point_options`);
``key:value`` options (``--env-kwargs``) take one syntax everywhere
(:func:`~surftrack_env.common.config_text.add_key_value_option`).
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from .logs import LEVELS, configure_logging, level_name

__all__ = [
    "DefaultsHelpFormatter",
    "Terminated",
    "add_deprecated_alias",
    "add_logging_options",
    "checked_number",
    "command_parser",
    "configure_logging_from",
    "sigterm_as_interrupt",
]


log = logging.getLogger("surftrack.cli")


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


class DefaultsHelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Each option's help line with its default once: ``(default: X)`` is added unless the help
    already states a default (it contains "default") or there is none to show (None, False,
    an empty value, suppressed, or a flag that takes no value: ``--no-drive``'s True says
    nothing a reader needs)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        d = action.default
        nothing = (
            d is None
            or d is False
            or d is argparse.SUPPRESS
            or (isinstance(d, str | list | tuple | dict) and not d)
            or action.nargs == 0
        )
        if nothing or "default" in text.lower():
            return action.help
        return super()._get_help_string(action)


def command_parser(
    prog: str, description: str, *, verbose_flag: bool = True
) -> argparse.ArgumentParser:
    """The parser of one of the project's commands: ``prog``, ``description``, defaults shown in
    ``--help`` once (:class:`DefaultsHelpFormatter`) and the logging options
    (:func:`add_logging_options`)."""
    parser = argparse.ArgumentParser(
        prog=prog,
        description=description,
        formatter_class=DefaultsHelpFormatter,
    )
    add_logging_options(parser, verbose_flag=verbose_flag)
    return parser


#: a check of one value: ``check(name, value, error)`` returns the value or raises ``error``
#: naming ``name`` (:meth:`~.limits.Interval.check` and the checks built on it)
Check = Callable[[str, Any, type[Exception]], Any]


def checked_number(check: Check) -> type[argparse.Action]:
    """An argparse action (``add_argument(..., type=float, action=checked_number(check))``) that
    stores the parsed value after ``check(flag, value, ValueError)``, with ``flag`` the option
    string the user typed; a value it refuses is the parser's error, exit status 2, e.g.
    ``surftrack-drive: error: --force-d-n must be in [0.5, 80], got -3.0: …``."""

    class _Checked(argparse.Action):
        def __call__(
            self,
            parser: argparse.ArgumentParser,
            namespace: argparse.Namespace,
            values: Any,
            option_string: str | None = None,
        ) -> None:
            try:
                value = check(option_string or self.dest, values, ValueError)
            except ValueError as exc:
                parser.error(str(exc))
            setattr(namespace, self.dest, value)

    return _Checked


def add_deprecated_alias(parser: argparse._ActionsContainer, old: str, new: str) -> None:
    """Keep the old spelling `old` of the option `new` (already added to `parser`; one that
    takes a value, or a ``store_true``/``store_false`` switch): it sets the same destination
    through the same type and check, is hidden from ``--help``, and logs a warning that names
    the new spelling each time it is used.

    Raises:
        ValueError: `new` is not an option of `parser`, or a switch of another kind.
    """
    target = parser._option_string_actions.get(new)
    switch = isinstance(target, argparse._StoreTrueAction | argparse._StoreFalseAction)
    if target is None or (target.nargs == 0 and not switch):
        raise ValueError(f"{new} is not an option of this parser that takes a value or a switch")
    base: type[argparse.Action] = type(target)

    class _Deprecated(base):  # type: ignore[valid-type, misc]
        def __call__(
            self,
            parser: argparse.ArgumentParser,
            namespace: argparse.Namespace,
            values: Any,
            option_string: str | None = None,
        ) -> None:
            log.warning("%s is deprecated and will be removed: use %s", option_string, new)
            super().__call__(parser, namespace, values, option_string)

    value = (
        {}
        if switch
        else {
            "type": target.type,
            "nargs": target.nargs,
            "choices": target.choices,
            "metavar": target.metavar,
        }
    )
    parser.add_argument(
        old,
        dest=target.dest,
        default=argparse.SUPPRESS,
        action=_Deprecated,
        help=argparse.SUPPRESS,
        **value,
    )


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
