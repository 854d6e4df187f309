"""The identification's objective, its search space and one candidate's episode."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from agents.identification import (
    PAPER,
    SEARCH_SPACE,
    cell_overrides,
    cost,
    plausible,
    run_job,
)
from surftrack_env.env import SurfTrackEnv

NOMINAL = {
    "k1_n_mm": 19.0,
    "k2_over_k1": 39.0 / 19.0,
    "friction": 0.3,
    "theta_fk": 0.0,
    "theta_x16": 0.0,
    "theta_base": 0.0,
    "state_refresh_cycles": 1,
    "state_refresh_jitter_cycles": 1,
    "stale_read": "hold",
    "state_latency_cycles": 1,
    "cmd_latency_cycles": 1,
    "cmd_interpolation": "hold",
    "roughness_scale": 1.0,
    "sensor_noise_scale": 1.0,
    "noise_at_output": False,
}


def _stats(scale_var: float = 1.0, shift_n: float = 0.0) -> dict:
    return {
        key: [{"var": v * scale_var, "min": lo + shift_n, "max": hi + shift_n}]
        for key, (v, lo, hi) in PAPER.items()
    }


def test_the_paper_itself_costs_nothing_and_errors_cost_as_stated():
    assert cost(_stats())["cost"] == pytest.approx(0.0, abs=1e-12)
    doubled = cost(_stats(scale_var=2.0))
    assert doubled["cost"] == pytest.approx(math.log(2.0) ** 2)
    assert doubled["residuals"]["exp2_eps0.15_lnvar"] == pytest.approx(math.log(2.0))
    shifted = cost(_stats(shift_n=0.5))
    bands = [hi - lo for _, lo, hi in PAPER.values()]
    assert shifted["cost"] == pytest.approx(sum((0.5 / b) ** 2 for b in bands) * 2 / 10)
    diverged = _stats()
    diverged[("exp1", 0.0)][0]["var"] = math.inf
    assert cost(diverged)["residuals"]["exp1_eps0_lnvar"] == pytest.approx(math.log(1e3))


def test_the_plausible_set_is_the_stated_margin_of_the_best():
    trials = [{"cost": c} for c in (0.2, 0.29, 0.31, 5.0, math.inf)]  # margin 1.5: ≤ 0.3
    kept = plausible(trials)
    assert [t["cost"] for t in kept] == [0.2, 0.29]
    assert plausible([]) == []


def test_every_candidate_is_a_valid_cell():
    """The search space's corners build a valid env (the jitter is clamped below the poll)."""
    for pick in (0, -1):
        params = {}
        for name, p in SEARCH_SPACE.items():
            if p.kind == "cat":
                params[name] = p.choices[pick]
            else:
                params[name] = p.low if pick == 0 else p.high
                if p.kind == "int":
                    params[name] = int(params[name])
        for exp in ("exp1", "exp2"):
            cell = cell_overrides(params, exp)
            assert cell["state_refresh_jitter_cycles"] < cell["state_refresh_cycles"]
            SurfTrackEnv(profile=exp, plant="servo", cell=cell).close()
    assert cell_overrides(NOMINAL, "exp2")["stiffness_n_mm"] == pytest.approx(39.0)


def test_a_candidate_that_breaks_the_cell_scores_as_diverged():
    bad = dict(NOMINAL, cmd_interpolation="spline")
    res = run_job((bad, "exp1", 0.0, 0, "servo"))
    assert res["var"] == math.inf and res["terminated"] and "error" in res


def test_the_command_searches_resumes_and_reports(tmp_path):
    """Two runs of one candidate each: the study resumes (2 candidates), the report and the JSON
    name the best fit's fifteen residuals; a bad --fix is refused with exit status 2."""
    import json
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import identify

    out = tmp_path / "id"
    argv = ["--out", str(out), "--trials", "1", "--seeds", "1", "--top", "1"]
    argv += ["--confirm-seeds", "1", "--jobs", "1", "--no-progress", "--no-theta-table"]
    argv += ["--fix", "theta_fk=0.0,theta_x16=0.0,theta_base=0.0,cmd_interpolation=hold"]
    assert identify.main(argv) == 0
    assert identify.main(argv) == 0
    doc = json.loads((out / "identification.json").read_text())
    assert doc["kind"] == "identification" and doc["n_trials"] == 2
    assert len(doc["best"]["residuals"]) == 15
    assert doc["best"]["params"]["theta_fk"] == 0.0
    text = (out / "identification.md").read_text()
    assert "| exp2 ε 0.15 variance N² | 0.5184 |" in text and "fixed at 0.0" in text
    assert identify.main(["--out", str(out), "--fix", "k1_n_mm=900"]) == 2
