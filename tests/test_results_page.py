"""benchmarks/results.py: docs/results.md is generated from run folders, any subset of kinds,
and a kind it has never seen still appears (with its command and date)."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def results():
    spec = importlib.util.spec_from_file_location("results_page", ROOT / "benchmarks/results.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def _eval_run(folder: Path) -> Path:
    rows = [
        {"profile": "exp1", "controller": c, "role": "baseline", "seed": s, "mean_n": 15.0,
         "var_n2": v + 0.001 * s, "var_change_vs_eps0_pct": d, "terminated": False}
        for c, v, d in (("eps=0", 0.0617, 0.0), ("eps=0.12", 0.0368, -40.3))
        for s in (0, 1)
    ]  # fmt: skip
    folder.mkdir()
    doc = {
        "meta": {"created": "2026-12-21T10:00:00+00:00", "command": "surftrack-evaluate --x"},
        "rows": rows,
    }
    (folder / "results.json").write_text(json.dumps(doc))
    return folder


def test_page_from_an_evaluation_a_bench_and_an_unknown_kind(results, tmp_path) -> None:
    ev = _eval_run(tmp_path / "eval")
    bench = tmp_path / "bench.json"
    bench.write_text(json.dumps({"profile": "exp1", "plants": {"pybullet": {"env_cycles_per_s": 5432.1}}, "peak_rss_mb": 310.0}))  # fmt: skip
    soak = tmp_path / "soak"
    soak.mkdir()
    (soak / "soak.json").write_text(
        json.dumps({"kind": "virtual_soak", "command": "python x.py", "stiffness_n_mm": 19.5})
    )
    runs = results.load_runs([ev, bench, soak])
    assert [r.kind for r in runs] == ["evaluation", "bench", "virtual_soak"]
    page = results.render(runs, [str(ev), str(bench), str(soak)])
    assert "surftrack-evaluate --x" in page and "2026-12-21T10:00:00" in page
    assert "| exp1 | eps=0.12 | baseline | 2 | 15.0 | 0.0373 | -40.3 % |" in page  # seed mean
    assert "5432" in page and "python -m surftrack_env.bench --json" in page  # command inferred
    assert "## Virtual soak" in page and "| stiffness_n_mm | 19.5 |" in page  # no renderer
    # any subset of kinds
    assert "## Speed" not in results.render(results.load_runs([ev]), [str(ev)])


def test_a_folder_without_a_measurement_is_an_error(results, tmp_path) -> None:
    (tmp_path / "x.json").write_text("{}")
    with pytest.raises(results.ResultsError, match=r"no results\.json"):
        results.load_runs([tmp_path])
    with pytest.raises(results.ResultsError, match="'kind'"):
        results.load_runs([tmp_path / "x.json"])


def test_the_bench_json_records_its_command_and_date(results, tmp_path) -> None:
    from surftrack_env.bench import json_document

    doc = json_document({"profile": "exp2", "plants": {"servo": {"env_cycles_per_s": 9876.5}}},
                        ["--profile", "exp2", "--json", "b.json"])  # fmt: skip
    assert doc["kind"] == "bench"
    assert doc["command"] == "python -m surftrack_env.bench --profile exp2 --json b.json"
    assert doc["created"][:4].isdigit() and "T" in doc["created"]  # ISO 8601, UTC
    path = tmp_path / "b.json"
    path.write_text(json.dumps(doc))
    (run,) = results.load_runs([path])
    assert run.command_recorded and run.created_recorded
    page = results.render([run], [str(path)])
    assert doc["command"] in page and f"measured: {doc['created']}" in page
    assert "9876" in page and "| command |" not in page  # provenance is not a figure


def test_the_identification_section_shows_the_fit_and_its_residuals(results, tmp_path) -> None:
    doc = {
        "kind": "identification",
        "command": "python benchmarks/identify.py --jobs 2",
        "created": "2026-12-21T19:00:00+00:00",
        "n_trials": 240,
        "plant": "servo",
        "seeds": 2,
        "confirm_seeds": 5,
        "plausible_margin": 1.5,
        "plausible": [{}, {}],
        "best": {
            "cost": 0.218,
            "sim": {"exp1_eps0_var": 0.0414, "exp1_eps0_min": 14.28, "exp1_eps0_max": 15.84},
            "residuals": {"exp1_eps0_lnvar": -0.431},
            "params": {"k1_n_mm": 18.5},
        },
    }
    path = tmp_path / "identification.json"
    path.write_text(json.dumps(doc))
    page = results.render(results.load_runs([path]), [str(path)])
    assert "## Cell identification" in page and "python benchmarks/identify.py --jobs 2" in page
    assert "| exp1_eps0 | 0.0414 | -0.431 | 14.3 | 15.8 |" in page
    assert "| k1_n_mm | 18.5 |" in page and "plausible cells (≤ 1.50 × the best): 2" in page


def test_an_evaluation_across_cells_gets_its_own_section(results, tmp_path):
    """The summary per controller and the draws, not one row per episode (a run written before
    the kind was recorded is recognised by its draws)."""
    summ = {
        "engineer's choice": {"n_pairs": 2, "geo_vs_engineer": 1.0, "p95_vs_engineer": 1.0,
                              "geo_vs_oracle": 1.5, "terminated": 0, "n_episodes": 2,
                              "terminates_where_engineer_survives": 0, "nominal_vs_best_eps": 1.0},
        "ppo:x": {"n_pairs": 2, "geo_vs_engineer": 0.61, "p95_vs_engineer": 0.9,
                  "geo_vs_oracle": 0.92, "terminated": 1, "n_episodes": 2,
                  "terminates_where_engineer_survives": 1, "nominal_vs_best_eps": 1.04},
    }  # fmt: skip
    cells = [{"label": "cell0", "stiffness_scale": 0.93, "cmd_latency_cycles": 2}]
    rows = [{"profile": "exp1", "controller": "ppo:x", "cell": "cell0", "var_n2": 0.1}] * 50
    folder = tmp_path / "cells"
    folder.mkdir()
    meta = {"created": "2026-12-21T10:00:00+00:00", "command": "surftrack-evaluate --cells 1",
            "summary": summ, "cells": cells, "seeds": [1000], "profiles": [{"name": "exp1"}]}  # fmt: skip
    (folder / "results.json").write_text(json.dumps({"meta": meta, "rows": rows}))
    page = results.render(results.load_runs([folder]), [str(folder)])
    assert "Tuners across cells" in page and "surftrack-evaluate --cells 1" in page
    assert "| ppo:x | 0.610 | 0.900 | 0.920 | 1/2 | 1 | 1.04 |" in page
    assert "| cell0 | 0.930 | 2 |" in page
    assert page.count("| ppo:x |") == 1  # no row per episode
