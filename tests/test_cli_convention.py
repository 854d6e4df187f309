"""One command-line convention (docs/interfaces.md, "Command lines"; surftrack_env/common/cli.py):
every command's parser is walked — one flag per quantity (``--force-d-n``, ``--dx-mm``, the old
spellings hidden and warning), one ``key:value`` syntax (JSON accepted), a help line with one
default at most, and an error that names the flag the user typed."""

from __future__ import annotations

import argparse
import ast
import logging
import re
from collections.abc import Callable
from pathlib import Path

import pytest
from conftest import REPO

from surftrack_env.common.cli import DefaultsHelpFormatter, command_parser
from surftrack_env.common.config_text import parse_key_values

#: the canonical flag of each quantity and the spellings it replaced (or that a new command
#: might invent); the latter may be declared only as a hidden deprecated alias
QUANTITY_FLAGS: dict[str, tuple[str, tuple[str, ...]]] = {
    "force_d_n": ("--force-d-n", ("--force-d", "--fd", "--force-d-N", "--set-point")),
    "dx_mm": ("--dx-mm", ("--dx", "--feed", "--dx-per-cycle")),
    "no_progress": ("--no-progress", ("--no-progress-bar",)),
}
OLD_SPELLINGS = {old for _, olds in QUANTITY_FLAGS.values() for old in olds}


def _commands() -> dict[str, tuple[Callable[[], argparse.ArgumentParser], list[str]]]:
    """command → (parser builder, its required arguments)."""
    from surftrack_env.devices import virtual_cell
    from surftrack_env.driver import cli as drive
    from surftrack_env.profiles import cli as profiles
    from train import (
        evaluate,
        export,
        identify,
        main_job,
        optimize_rule,
        optimize_schedule,
        train,
        tune_cell,
    )

    return {
        "surftrack-drive": (drive._parser, ["--profile", "exp1"]),
        "surftrack-virtual-cell": (virtual_cell._parser, []),
        "surftrack-evaluate": (evaluate.build_parser, []),
        "surftrack-export": (export.build_parser, ["run", "--profile", "exp1"]),
        "main_job.py": (main_job.build_parser, []),
        "optimize_rule.py": (optimize_rule.build_parser, []),
        "optimize_schedule.py": (optimize_schedule.build_parser, ["--profile", "exp1"]),
        "train.py": (train.build_parser, []),
        "surftrack-identify": (identify.build_parser, ["pass.csv", "--out", "o"]),
        "surftrack-tune-cell": (tune_cell.build_parser, ["--posterior", "p.json", "--out", "o"]),
        "python -m surftrack_env.profiles": (profiles.build_parser, ["--verify"]),
    }


COMMANDS = sorted(_commands())
#: the commands without an env to configure
NO_ENV_KWARGS = {
    "surftrack-identify",
    "surftrack-drive",
    "surftrack-virtual-cell",
    "main_job.py",
    "python -m surftrack_env.profiles",
}


def _visible(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    return [a for a in parser._actions if a.help is not argparse.SUPPRESS]


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_is_built_on_the_one_parser(command: str) -> None:
    build, required = _commands()[command]
    parser = build()
    assert parser.formatter_class is DefaultsHelpFormatter
    assert parser.parse_args(required).log_level == "INFO"


@pytest.mark.parametrize("command", COMMANDS)
def test_a_help_line_never_shows_two_defaults(command: str) -> None:
    parser = _commands()[command][0]()
    formatter = parser._get_formatter()
    for action in _visible(parser):
        text = formatter._expand_help(action) if action.help else ""
        assert text.lower().count("default") <= 1, f"{command} {action.option_strings}: {text}"
        assert "(default: None)" not in text and "(default: False)" not in text


def test_the_formatter_adds_a_default_only_where_the_help_has_none() -> None:
    p = command_parser("demo", "demo")
    p.add_argument("--a", type=int, default=3, help="a count")
    p.add_argument("--b", default=None, help="a path (default: the run's)")
    p.add_argument("--c", default=None, help="a path")
    p.add_argument("--d", action="store_true", help="a switch")
    p.add_argument("--e", type=int, default=0, help="a priority")
    p.add_argument("--f", default="x", help="a name (default x)")
    f = p._get_formatter()
    helps = {a.dest: f._expand_help(a) for a in p._actions if a.dest in "abcdef"}
    assert helps == {
        "a": "a count (default: 3)",
        "b": "a path (default: the run's)",
        "c": "a path",
        "d": "a switch",
        "e": "a priority (default: 0)",  # 0 is a default to show, unlike False
        "f": "a name (default x)",
    }


@pytest.mark.parametrize("command", COMMANDS)
def test_one_flag_for_one_quantity(command: str) -> None:
    parser = _commands()[command][0]()
    for action in _visible(parser):
        assert not OLD_SPELLINGS & set(action.option_strings), (command, action.option_strings)
        if action.dest in QUANTITY_FLAGS:
            assert action.option_strings == [QUANTITY_FLAGS[action.dest][0]], command


def test_the_commands_that_take_the_set_point_take_it_alike() -> None:
    takers = {
        c for c in COMMANDS if any(a.dest == "force_d_n" for a in _visible(_commands()[c][0]()))
    }
    assert takers == {"surftrack-drive", "surftrack-export"}
    for c in takers:
        parser = _commands()[c][0]()
        kinds = {
            type(parser._option_string_actions[f]).__name__ for f in ("--force-d-n", "--dx-mm")
        }
        assert kinds == {"_Checked"}, c  # checked when parsed, as the other's


def _add_argument_flags(path: Path) -> list[tuple[str, str, int]]:
    """(called function, flag, line) of every string literal starting with ``--`` passed to a
    call of ``add_argument`` / ``add_deprecated_alias`` / ``add_key_value_option`` in `path`."""
    out = []
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            for arg in node.args:
                if isinstance(arg, ast.Constant) and str(arg.value).startswith("--"):
                    out.append((name, str(arg.value), node.lineno))
    return out


def test_no_source_declares_an_old_spelling_but_as_a_deprecated_alias() -> None:
    found = []
    for room in ("surftrack_env", "train", "agents", "benchmarks"):
        for path in sorted((REPO / room).rglob("*.py")):
            for called, flag, line in _add_argument_flags(path):
                if flag in OLD_SPELLINGS and called != "add_deprecated_alias":
                    found.append(f"{path.relative_to(REPO)}:{line} {called}({flag!r})")
    assert not found


def test_an_old_spelling_still_works_hidden_and_warns(caplog: pytest.LogCaptureFixture) -> None:
    from surftrack_env.driver import cli as drive

    parser = drive._parser()
    with caplog.at_level(logging.WARNING, logger="surftrack.cli"):
        args = parser.parse_args(["--profile", "exp1", "--force-d", "10", "--dx", "0.01"])
    assert (args.force_d_n, args.dx_mm) == (10.0, 0.01)
    text = caplog.text
    assert "--force-d is deprecated" in text and "use --force-d-n" in text
    assert "--dx is deprecated" in text and "use --dx-mm" in text
    assert not re.search(r"--force-d(?!-n)|--dx(?!-mm)", parser.format_help())
    caplog.clear()
    new = parser.parse_args(["--profile", "exp1", "--force-d-n", "10", "--dx-mm", "0.01"])
    assert vars(new) == vars(args) and not caplog.records


def test_an_old_switch_still_works_hidden_and_warns(caplog: pytest.LogCaptureFixture) -> None:
    from train import train

    parser = train.build_parser()
    with caplog.at_level(logging.WARNING, logger="surftrack.cli"):
        assert parser.parse_args(["--no-progress-bar"]).no_progress is True
    assert "--no-progress-bar is deprecated" in caplog.text and "use --no-progress" in caplog.text
    assert parser.parse_args([]).no_progress is False
    assert "--no-progress-bar" not in parser.format_help()


@pytest.mark.parametrize(
    ("command", "argv", "message"),
    [
        ("surftrack-drive", ["--force-d-n", "-3"], "--force-d-n must be in [0.5, 80], got -3.0"),
        ("surftrack-drive", ["--force-d", "-3"], "--force-d must be in [0.5, 80], got -3.0"),
        ("surftrack-drive", ["--force-d-n", "nan"], "--force-d-n must be finite in [0.5, 80]"),
        ("surftrack-drive", ["--dx-mm", "0"], "--dx-mm must be in (0, inf), got 0.0"),
        ("surftrack-drive", ["--max-force", "500"], "--max-force must be in (0, 200], got 500"),
        ("surftrack-drive", ["--max-duration", "-1"], "--max-duration must be in (0, inf), got -1"),
        ("surftrack-drive", ["--max-joint-speed", "2"], "--max-joint-speed must be in (0, 1]"),
        ("surftrack-export", ["--force-d-n", "500"], "--force-d-n must be in [0.5, 80], got 500"),
        ("surftrack-export", ["--dx-mm", "0.5"], "--dx-mm must be in [0, 0.2], got 0.5"),
    ],
)
def test_an_error_names_the_flag_typed(
    command: str, argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    build, required = _commands()[command]
    with pytest.raises(SystemExit) as exc:
        build().parse_args([*required, *argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f"{command}: error: {message}" in err
    assert "DriveConfig." not in err and "argument --" not in err


@pytest.mark.parametrize("command", COMMANDS)
def test_every_key_value_option_takes_one_syntax(command: str) -> None:
    build, required = _commands()[command]
    parser = build()
    options = [a for a in _visible(parser) if a.metavar == "K:V"]
    flags = {f for a in options for f in a.option_strings if f.startswith("--")}
    for a in _visible(parser):  # every option of keyword items is one of them
        if any("kwargs" in f or f in ("--hyperparams", "--cell-ranges") for f in a.option_strings):
            assert a in options, (command, a.option_strings)
    if command in NO_ENV_KWARGS:
        assert "--env-kwargs" not in flags
        return
    assert "--env-kwargs" in flags, command
    for a in options:
        assert isinstance(a, argparse._ExtendAction) and a.nargs == "+", (command, a.dest)
    items = ["dx_mm:0.048", '{"decision_interval": 25}', "--env-kwargs", "{cell: {friction: 0.2}}"]
    args = parser.parse_args([*required, "--env-kwargs", *items])
    got = parse_key_values(args.env_kwargs, "--env-kwargs", merge_mappings=True)
    assert got == {"dx_mm": 0.048, "decision_interval": 25, "cell": {"friction": 0.2}}


def test_export_reports_a_bad_env_kwarg_by_its_flag(capsys: pytest.CaptureFixture[str]) -> None:
    from train import export

    status = export.main(["no_such_run", "--profile", "exp1", "--env-kwargs", "[1, 2]"])
    assert status == 2
    assert "--env-kwargs: '[1, 2]' is not key:value" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["train.py", "surftrack-evaluate", "surftrack-export"])
def test_every_command_refuses_a_set_point_beyond_the_sensors_range(
    command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """F_d = 100 N (accepted by the env before) puts the 2.5 F_d stop beyond the HEX-70's
    ±200 N: every command refuses it, by the one range (the driver: test_driver_loop.py)."""
    from train import evaluate, export, train

    out = str(tmp_path / "out")
    if command == "train.py":
        status = train.main(["--log-folder", out, "--no-progress", "--env-kwargs", "force_d_n:100"])
    elif command == "surftrack-evaluate":
        argv = ["--profiles", "exp1", "--eps", "0", "--env-kwargs", "force_d_n:100", "--out", out]
        status = evaluate.main(argv)
    else:
        with pytest.raises(SystemExit) as exc:
            export.main(["run", "--profile", "exp1", "--force-d-n", "100"])
        status = exc.value.code
    assert status == 2
    err = capsys.readouterr().err
    # the keyword the user wrote (force_d_n in --env-kwargs) or the flag (--force-d-n)
    assert re.search(r"force[_-]d[_-]n must be in \[0\.5, 80\]( or None)?, got 100", err), err
    assert not (tmp_path / "out").exists()  # refused before anything ran
