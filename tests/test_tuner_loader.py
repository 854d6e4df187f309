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
