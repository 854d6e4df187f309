"""load_tuner, the one dispatch of tuner kinds: the reference files load by their schema, and a
file of no tuner kind is a TunerError that says what it is and how to name the kind."""

from __future__ import annotations

from pathlib import Path

import pytest

from surftrack_env.tuners import TunerError, load_tuner
from surftrack_env.tuners.loader import kind_of_file

REFERENCES = Path(__file__).resolve().parents[1] / "assets" / "references"


@pytest.mark.parametrize(
    ("name", "kind"), [("schedule_exp1.json", "schedule"), ("rule.json", "rule")]
)
def test_reference_files_are_read_by_their_schema(name, kind) -> None:
    assert kind_of_file(REFERENCES / name) == kind
    assert load_tuner(REFERENCES / name) is not None


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("{not json", "not a .onnx graph nor valid JSON"),
        ('{"schema": "surftrack-gain-table/9"}', "schema 'surftrack-gain-table/9' is none of"),
        ('{"schema": ["surftrack-gain-rule/1"]}', r"schema \['surftrack-gain-rule/1'\] is none of"),
        ("[1, 2]", "schema None is none of"),
    ],
)
def test_a_file_of_no_tuner_kind_is_a_tuner_error(tmp_path, text, match) -> None:
    path = tmp_path / "tuner.json"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(TunerError, match=match) as info:
        load_tuner(path)
    if "schema" in match:
        assert "name the kind" in str(info.value)


def test_a_missing_file_is_a_tuner_error(tmp_path) -> None:
    with pytest.raises(TunerError, match="cannot read it"):
        load_tuner(tmp_path / "absent.json")


@pytest.mark.parametrize("schema", [["surftrack-gain-rule/1"], None, "surftrack-gain-table/9"])
def test_a_document_of_no_tuner_kind_is_a_tuner_error(schema) -> None:
    with pytest.raises(TunerError, match="none of"):
        load_tuner({"schema": schema})


@pytest.mark.parametrize("given", ["policy.onnx", "policy.json"])
def test_a_missing_onnx_file_is_reported_as_a_missing_onnx_file(tmp_path, given) -> None:
    from surftrack_env.tuners.onnx_policy import OnnxPolicyError

    (tmp_path / "policy.json").write_text('{"schema": "surftrack-onnx-policy/1"}')  # no graph
    with pytest.raises(OnnxPolicyError, match="does not exist: no ONNX policy file") as info:
        load_tuner(tmp_path / given, kind="onnx")
    assert info.value.field == "onnx.file" and str(tmp_path / "policy.onnx") in str(info.value)
    with pytest.raises(OnnxPolicyError, match="is a folder, not ONNX policy file"):
        load_tuner(tmp_path, kind="onnx")


def test_a_schedules_csv_where_its_json_belongs_gets_a_hint() -> None:
    from surftrack_env.tuners.schedule import ScheduleError

    csv = REFERENCES / "schedule_exp1.csv"
    hint = f"this looks like the schedule's CSV table; pass the .json beside it: {csv.with_suffix('.json')}"
    with pytest.raises(ScheduleError, match="not valid JSON") as info:
        load_tuner(csv, kind="schedule")  # the driver's --schedule, evaluate's schedule:PATH
    assert hint in str(info.value)
    with pytest.raises(TunerError, match=r"not a \.onnx graph nor valid JSON") as info:
        load_tuner(csv)  # a bare path: the kind read from the file
    assert hint in str(info.value)


def test_a_file_that_is_not_a_schedules_csv_gets_no_hint(tmp_path) -> None:
    from surftrack_env.tuners.schedule import ScheduleError

    path = tmp_path / "part.csv"
    path.write_text("x_mm,z_mm\n0,0\n")  # a profile, not a schedule table
    with pytest.raises(ScheduleError) as info:
        load_tuner(path, kind="schedule")
    assert "looks like" not in str(info.value)
