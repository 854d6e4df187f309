"""The commands' one convention (surftrack_env/common/cli.py): every command takes
``--log-level`` (checked when parsed, so a typo is an error, not silently INFO) and, but for
train.py whose ``--verbose`` is SB3's, ``-v`` for DEBUG."""

from __future__ import annotations

import argparse
import logging
import os
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from conftest import REPO, short_flat_profile, wait_for

from surftrack_env.common.logs import configure_logging


def _parsers() -> dict[str, tuple[Callable[[], argparse.ArgumentParser], list[str], bool]]:
    """command → (parser builder, its required arguments, whether -v means DEBUG)."""
    from surftrack_env.devices import virtual_cell
    from surftrack_env.driver import cli as drive
    from surftrack_env.profiles import cli as profiles
    from train import evaluate, export, main_job, optimize_rule, optimize_schedule, train

    return {
        "surftrack-drive": (drive._parser, ["--profile", "exp1"], True),
        "surftrack-virtual-cell": (virtual_cell._parser, [], True),
        "surftrack-evaluate": (evaluate.build_parser, [], True),
        "surftrack-export": (export.build_parser, ["run", "--profile", "exp1"], True),
        "optimize_rule.py": (optimize_rule.build_parser, [], True),
        "optimize_schedule.py": (optimize_schedule.build_parser, ["--profile", "exp1"], True),
        "train.py": (train.build_parser, [], False),
        "main_job.py": (main_job.build_parser, [], True),
        "python -m surftrack_env.profiles": (profiles.build_parser, ["--verify"], True),
    }


@pytest.mark.parametrize("command", sorted(_parsers()))
def test_every_command_takes_one_log_level_option(
    command: str, capsys: pytest.CaptureFixture[str]
) -> None:
    build, required, has_v = _parsers()[command]
    parser = build()
    assert parser.parse_args(required).log_level == "INFO"
    assert parser.parse_args([*required, "--log-level", "warning"]).log_level == "WARNING"
    if has_v:
        assert parser.parse_args([*required, "-v"]).log_level == "DEBUG"
    with pytest.raises(SystemExit) as exc:
        parser.parse_args([*required, "--log-level", "DEBG"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "unknown log level 'DEBG'" in err and "WARNING" in err


def test_train_keeps_its_sb3_verbosity() -> None:
    from train import train

    args = train.build_parser().parse_args(["--verbose", "1"])
    assert (args.verbose, args.log_level) == (1, "INFO")


def test_configure_logging_refuses_an_unknown_level() -> None:
    with pytest.raises(ValueError, match="unknown log level 'loud'"):
        configure_logging("loud")
    configure_logging(logging.INFO)  # a number is taken as it is


# ---------------------------------------------------------------------------------------------
# SIGTERM is Ctrl-C: a killed job keeps what it did and stops its workers
# ---------------------------------------------------------------------------------------------


def _children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (from /proc)."""
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            kids.append(int(stat.parent.name))
    return kids


def _running(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="finds the workers through /proc (Linux)")
def test_sigterm_stops_an_evaluation_and_its_workers_as_ctrl_c_does(tmp_path: Path) -> None:
    csv = tmp_path / "short.csv"
    short_flat_profile().to_csv(csv)
    out = tmp_path / "out"
    cmd = [sys.executable, str(REPO / "train" / "evaluate.py"), "--profiles", str(csv)]
    cmd += ["--eps", "0,0.1,0.2,0.3,0.4,0.5", "--seeds", "20", "--jobs", "2", "--no-progress"]
    cmd += ["--env-kwargs", "dx_mm:0.048", "--out", str(out)]
    log = tmp_path / "stderr.txt"  # a file, not a pipe: orphaned workers would hold a pipe open
    with log.open("w") as err_file:
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=err_file)
    partial = out / "results.partial.jsonl"
    workers: list[int] = []
    try:
        wait_for(
            lambda: partial.exists() and partial.read_text().strip(),
            timeout_s=300,
            what="a finished episode",
        )
        workers = _children(proc.pid)
        assert workers, "the evaluation runs no worker processes"
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=120)
        assert proc.returncode == 130 and "interrupted" in log.read_text()
        assert partial.read_text().strip() and not (out / "results.json").exists()
        wait_for(
            lambda: not any(_running(p) for p in workers), timeout_s=60, what="the workers to stop"
        )
    finally:  # a failed run leaves nothing behind
        for pid in [proc.pid, *workers]:
            if _running(pid):
                os.kill(pid, signal.SIGKILL)


def test_the_main_job_passes_a_sigterm_on_to_its_step(tmp_path: Path) -> None:
    """A kill of the main job reaches the step it runs, which ends on its own interrupt path
    (here: writes ``kept``) before the job stops with 130."""
    step = tmp_path / "step.py"
    step.write_text(
        "import sys, time\n"
        "from pathlib import Path\n"
        "from surftrack_env.common.cli import sigterm_as_interrupt\n"
        "with sigterm_as_interrupt():\n"
        "    try:\n"
        "        Path(sys.argv[1]).write_text('ready')\n"
        "        time.sleep(120)\n"
        "    except KeyboardInterrupt:\n"
        "        Path(sys.argv[2]).write_text('kept')\n"
        "        sys.exit(130)\n"
    )
    ready, kept = tmp_path / "ready", tmp_path / "kept"
    job = (
        "import sys\n"
        "from surftrack_env.common.cli import sigterm_as_interrupt\n"
        "from train.main_job import _run\n"
        "with sigterm_as_interrupt():\n"
        "    try:\n"
        f"        _run([sys.executable, {str(step)!r}, {str(ready)!r}, {str(kept)!r}])\n"
        "    except KeyboardInterrupt:\n"
        "        sys.exit(130)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", job], cwd=REPO)
    try:
        wait_for(ready.exists, timeout_s=120, what="the step to start")
        os.kill(proc.pid, signal.SIGTERM)  # the job alone, not its process group
        assert proc.wait(timeout=60) == 130
    finally:
        if proc.poll() is None:
            proc.kill()
    assert kept.read_text() == "kept"
