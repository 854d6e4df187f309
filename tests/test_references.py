"""The committed reference tuners (assets/references): they load, match their parts, and the main
job evaluates every one of them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from agents.rule import FEATURES, GainRule
from agents.schedule import GainSchedule
from train.main_job import REFERENCES, _reference_args

SCHEDULES = sorted(REFERENCES.glob("schedule_*.json"))


def test_the_references_exist():
    assert (REFERENCES / "README.md").is_file()
    assert (REFERENCES / "rule.json").is_file()
    assert {p.stem for p in SCHEDULES} >= {"schedule_exp1", "schedule_exp2"}


@pytest.mark.parametrize("path", SCHEDULES, ids=lambda p: p.stem)
def test_each_schedule_is_for_the_part_it_is_named_after(path: Path):
    part = path.stem.removeprefix("schedule_")
    sched = GainSchedule.load(path, profile=part)  # refuses another part's checksum
    assert sched.profile_name == part
    src = json.loads(path.read_text())["source"]
    assert src["method"] == "cma-es" and "optimize_schedule.py" in src["export_command"]


def test_the_rule_was_optimised_on_training_parts_only():
    rule = GainRule.load(REFERENCES / "rule.json")
    assert set(rule.features) <= set(FEATURES)
    src = json.loads((REFERENCES / "rule.json").read_text())["source"]
    names = [p["name"] for p in src["training_profiles"]]
    assert names and all(n.startswith("train:") for n in names)
    assert "optimize_rule.py" in src["command"]


def test_the_main_job_evaluates_every_reference(tmp_path):
    args = _reference_args(str(REFERENCES))
    assert args[args.index("--rule") + 1] == str(REFERENCES / "rule.json")
    given = [Path(args[i + 1]) for i, a in enumerate(args) if a == "--schedule"]
    assert given == SCHEDULES
    assert _reference_args("") == [] and _reference_args(str(tmp_path)) == []
    with pytest.raises(SystemExit, match="no such folder"):
        _reference_args(str(tmp_path / "missing"))
