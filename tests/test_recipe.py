"""The own-part recipe of docs/training.md ("A part of your own"), walked on a generated part:
its CSV, a zero-shot export (schedule and ONNX policy), an evaluation on the servo plant with one
seed, and a dry run of the driver with each exported file against a virtual cell.

The trained run is the export tests' tiny model (``tests/test_export.py``: an untrained PPO on
the env's spaces, 0.05 mm a cycle, so the driver runs with ``--dx-mm 0.05``). Each step is the
command the recipe gives, called in process (the same ``main(argv)`` as the console script).
Every flag of the recipe and of the driver's quick start (docs/driver.md) is checked against
its command's ``--help``, so that a renamed flag fails here before a reader finds it.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from _driver_fixtures import virtual_cell
from test_export import DX_MM, make_run

from surftrack_env.driver.cli import main as drive_main
from surftrack_env.driver.loop import read_drive_log
from surftrack_env.profiles import GeneratorConfig, ProfileGenerator, get_profile
from train.evaluate import main as evaluate_main
from train.export import main as export_main


@pytest.fixture(scope="module")
def my_part(tmp_path_factory) -> Path:
    """A part of one's own: a generated contour written as ``my_part.csv`` (+ its sidecar)."""
    folder = tmp_path_factory.mktemp("part")
    prof = ProfileGenerator(GeneratorConfig(length_mm=(80.0, 90.0))).generate(7)
    csv = folder / "my_part.csv"
    prof.to_csv(csv)
    side = csv.with_suffix(".json")
    doc = json.loads(side.read_text())
    doc["name"] = "my_part"  # a user's part is named after its file
    side.write_text(json.dumps(doc))
    return csv


@pytest.fixture(scope="module")
def exported(my_part: Path, tmp_path_factory) -> Path:
    """Step 1, zero-shot: ``train/export.py RUN --profile my_part.csv --out …``."""
    run = make_run(tmp_path_factory.mktemp("runs") / "ppo_1")
    out = run / "export_my_part"
    assert export_main([str(run), "--profile", str(my_part), "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "policy.json",
        "policy.onnx",
        "schedule_my_part.csv",
        "schedule_my_part.json",
    ]
    return out


def test_evaluate_the_zero_shot_export(my_part: Path, exported: Path, tmp_path) -> None:
    """Step 2: both exported files beside the fixed-ε baselines and the best fixed ε of a grid,
    on the servo plant, one seed: the numbers the fine-tuning rule reads."""
    out = tmp_path / "eval_my_part"
    argv = ["--profiles", str(my_part), "--eps", "0,0.15", "--grid", "0:0.6:0.3",
            "--schedule", str(exported / "schedule_my_part.json"),
            "--onnx", str(exported / "policy.onnx"),
            "--plant", "servo", "--seeds", "1", "--no-progress", "--out", str(out)]  # fmt: skip
    assert evaluate_main(argv) == 0
    rows = {r["controller"]: r for r in json.loads((out / "results.json").read_text())["rows"]}
    sched = f"schedule:{exported / 'schedule_my_part.json'}"
    onnx = f"onnx:{exported / 'policy.onnx'}"
    assert {sched, onnx, "best-eps[oracle]", "eps=0"} <= set(rows), sorted(rows)
    for lab in (sched, onnx):
        assert not rows[lab]["terminated"] and rows[lab]["var_n2"] > 0
        # the rule's figure: the export's variance over the best fixed ε's on this part
        assert rows[lab]["var_change_vs_best_pct"] is not None
    assert (out / "report.md").is_file()


@pytest.mark.parametrize("which", ["schedule", "onnx"])
def test_dry_run_of_the_export_against_a_virtual_cell(
    my_part: Path, exported: Path, tmp_path, which: str
) -> None:
    """Step 4: ``surftrack-drive --dry-run`` with the exported file against a virtual cell of the
    part (links, bias, timing; no motion), as the recipe gives it with a short --max-duration."""
    gains = (
        ["--schedule", str(exported / "schedule_my_part.json")]
        if which == "schedule"
        else ["--onnx", str(exported / "policy.onnx")]
    )
    log = tmp_path / "drive" / f"my_part_{which}_dry.csv"
    with virtual_cell(get_profile(str(my_part)), reset_on_disconnect=True) as cell:
        p = cell.ports
        argv = ["--profile", str(my_part), "--host", p.host, "--sensor-port", str(p.sensor),
                "--motion-port", str(p.motion), "--state-port", str(p.state), *gains,
                "--dx-mm", str(DX_MM), "--dry-run", "--max-duration", "1", "--log", str(log)]  # fmt: skip
        assert drive_main(argv) == 0
    header, rows, summary = read_drive_log(log)
    assert summary is not None and summary["reason"] == "completed", summary
    assert len(rows) >= 50 and header.get("schema") == "surftrack-pass-log/1"


def _commands(doc: Path, heading: str) -> list[list[str]]:
    """The command lines of the bash blocks of ``doc``'s section ``heading`` (continuations
    joined, comments dropped), as tokens."""
    import shlex

    text = doc.read_text(encoding="utf-8")
    start = text.index(heading)
    end = text.find("\n## ", start + len(heading))
    section = text[start : end if end > 0 else None]
    out, env = [], {}
    for block in re.findall(r"```bash\n(.*?)```", section, re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.split(" #")[0].strip()
            if not line or line.startswith("#"):
                continue
            tokens = shlex.split(line.rstrip("&").strip())
            if len(tokens) == 1 and re.fullmatch(r"[A-Z]+=.*", tokens[0]):  # PORTS="…"
                name, _, value = tokens[0].partition("=")
                env["$" + name] = shlex.split(value)
                continue
            out.append([w for t in tokens for w in env.get(t, [t])])
    return out


def _help(tokens: list[str], capsys) -> str | None:
    """The --help text of the project command ``tokens`` starts with (None: not one)."""
    from surftrack_env.devices.virtual_cell import main as cell_main
    from train.train import main as train_main

    mains = {
        "surftrack-drive": drive_main,
        "surftrack-virtual-cell": cell_main,
        "train/export.py": export_main,
        "train/evaluate.py": evaluate_main,
        "train/train.py": train_main,
    }
    key = tokens[1] if tokens[0] == "python" and len(tokens) > 1 else tokens[0]
    if key not in mains:
        return None
    capsys.readouterr()
    with pytest.raises(SystemExit):
        mains[key](["--help"])
    return capsys.readouterr().out


@pytest.mark.parametrize(
    "doc, heading",
    [
        ("docs/driver.md", "## Quick start (virtual cell)"),
        ("docs/training.md", "## A part of your own: from a CSV contour to a drive"),
    ],
)
def test_the_documented_commands_take_their_flags(doc: str, heading: str, capsys) -> None:
    """Every flag of the quick start and of the recipe is one its command has today (the
    commands' flags are renamed now and then: docs/interfaces.md, "Command lines")."""
    root = Path(__file__).resolve().parents[1]
    checked = 0
    for tokens in _commands(root / doc, heading):
        text = _help(tokens, capsys)
        if text is None:
            continue
        for flag in (t.split("=")[0] for t in tokens if t.startswith("--")):
            assert re.search(rf"(?<![\w-]){re.escape(flag)}(?![\w-])", text), (doc, tokens, flag)
        checked += 1
    assert checked >= 4
