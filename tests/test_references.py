"""The committed reference tuners (assets/references): they load, match their parts, and the main
job evaluates every one of them."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import pytest

from surftrack_env.tuners.rule import FEATURES, GainRule
from surftrack_env.tuners.schedule import GainSchedule
from train.main_job import REFERENCES, _reference_args

SCHEDULES = sorted(REFERENCES.glob("schedule_*.json"))


def test_the_references_exist():
    assert (REFERENCES / "README.md").is_file()
    assert (REFERENCES / "rule.json").is_file()
    assert {p.stem for p in SCHEDULES} >= {"schedule_exp1", "schedule_exp2"}


@pytest.mark.parametrize("path", SCHEDULES, ids=lambda p: p.stem)
def test_each_schedule_is_for_the_part_it_is_named_after(path: Path, caplog):
    part = path.stem.removeprefix("schedule_")
    with caplog.at_level(logging.WARNING):
        sched = GainSchedule.load(path, profile=part)  # refuses another part's checksum
    assert not caplog.records  # its CSV copy is beside it and agrees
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


def _schedules_given(args: list[str]) -> list[Path]:
    return [Path(args[i + 1]) for i, a in enumerate(args) if a == "--schedule"]


def test_the_main_job_evaluates_every_reference(tmp_path):
    args = _reference_args(str(REFERENCES), "exp1,exp2,heldout")
    assert args[args.index("--rule") + 1] == str(REFERENCES / "rule.json")
    assert _schedules_given(args) == SCHEDULES
    # a schedule only where its part is evaluated (evaluate.py refuses it elsewhere)
    only = _reference_args(str(REFERENCES), "heldout,exp2")
    assert _schedules_given(only) == [REFERENCES / "schedule_exp2.json"] and "--rule" in only
    assert _reference_args("", "exp1") == [] and _reference_args(str(tmp_path), "exp1") == []
    with pytest.raises(SystemExit, match="no such folder"):
        _reference_args(str(tmp_path / "missing"), "exp1")
