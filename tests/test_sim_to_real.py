"""benchmarks/sim_to_real.py: the whole loop on hidden cells (issue 33 item 7).

The table's arithmetic on made-up records (fast), and the benchmark's main end to end on one
hidden cell at a tiny budget (slow: identification, tuning and evaluation as subprocesses).
"""

from __future__ import annotations

import importlib.util
import json
import math
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _module():
    spec = importlib.util.spec_from_file_location("sim_to_real", ROOT / "benchmarks/sim_to_real.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["sim_to_real"] = mod
    spec.loader.exec_module(mod)
    return mod


s2r = _module()


def _samples(n: int = 100) -> list[dict]:
    """Made-up posterior samples: stiffness 1.00 … 1.99 (uniform steps), latency 2 on 95 %, the
    interpolation 'hold' on 60 %, 'cs8_4ms' on 40 %."""
    out = []
    for j in range(n):
        out.append(
            {
                "stiffness_scale": 1.0 + j / n,
                "friction": 0.2 + 0.004 * j,
                "cmd_latency_cycles": 2 if j < 95 else 3,
                "cmd_interpolation": "hold" if j < 60 else "cs8_4ms",
            }
        )
    return out


def test_recovery_median_error_latency_and_coverage():
    truth = {
        "stiffness_scale": 1.5,
        "friction": 0.9,  # outside the samples' 0.2 … 0.596
        "cmd_latency_cycles": 2,
        "cmd_interpolation": "cs8_4ms",
        "damping_n_s_mm": None,  # the settings' own: not judged
    }
    map_cell = {"stiffness_scale": 1.5, "cmd_latency_cycles": 3, "cmd_interpolation": "hold"}
    r = s2r.recovery(truth, _samples(), map_cell, {"friction": False})
    st = r["stiffness"]
    assert st["median"] == pytest.approx(1.495)
    assert st["error"] == pytest.approx(1.495 / 1.5 - 1)
    assert st["within"]
    # the MAP (3) is wrong although 95 % of the samples say 2
    assert r["latency"] == {"truth": 2, "map": 3, "right": False}
    u = r["unknowns"]
    assert not u["friction"]["covers"] and u["friction"]["seen"] is False
    assert u["friction"]["hi90"] < 0.9
    # the 90 % credible set of the interpolation needs both categories (60 % + 40 %)
    assert set(u["cmd_interpolation"]["set90"]) == {"hold", "cs8_4ms"}
    assert u["cmd_interpolation"]["covers"]
    # the latency's 90 % set is {2} alone (95 %): covers the truth 2
    assert u["cmd_latency_cycles"]["set90"] == [2]
    assert "damping_n_s_mm" not in u


def test_recovery_flags_a_stiffness_off_by_more_than_the_band():
    r = s2r.recovery({"stiffness_scale": 1.2}, _samples(), {})
    assert r["stiffness"]["error"] == pytest.approx(1.495 / 1.2 - 1)
    assert not r["stiffness"]["within"]  # +24.6 %
    assert r["unknowns"]["stiffness_scale"]["covers"]  # 1.2 is inside 1.05…1.94


def _rows(cell: str = "file:cell0") -> list[dict]:
    """An evaluation's rows on one part and two seeds: grid a finishes (var 2, 4), grid b is
    better (1, 1) but stops on seed 1 on another cell only, grid c stops; the tuned schedule
    (3, 3); the shipped tuner stops on seed 1."""

    def row(ctrl, kind, role, seed, var, term=False, c=cell):
        return {
            "profile": "exp1",
            "controller": ctrl,
            "kind": kind,
            "role": role,
            "seed": seed,
            "var_n2": var,
            "terminated": term,
            "cell": c,
        }

    return [
        row("eps=0", "fixed", "grid", 0, 2.0),
        row("eps=0", "fixed", "grid", 1, 4.0),
        row("eps=0.3", "fixed", "grid", 0, 1.0),
        row("eps=0.3", "fixed", "grid", 1, 1.0),
        row("eps=0.3", "fixed", "grid", 1, 9.0, True, "nominal"),
        row("eps=0.6", "fixed", "grid", 0, 0.1, True),
        row("eps=0.6", "fixed", "grid", 1, 0.1),
        row("schedule:fixed_exp1", "schedule", "learned", 0, 3.0),
        row("schedule:fixed_exp1", "schedule", "learned", 1, 3.0),
        row("oracle[part,cell]", "fixed", "oracle", 0, 1.0),  # a selection: not a grid point
        row("ppo", "sb3", "learned", 0, 0.5),
        row("ppo", "sb3", "learned", 1, None, True),
    ]


def test_outcome_oracle_is_the_best_grid_point_finishing_every_seed():
    o = s2r.outcome(_rows(), "file:cell0")["exp1"]
    assert o["grid_points"] == 3
    assert o["oracle"]["point"] == "eps=0.3" and o["oracle"]["var_n2"] == 1.0
    assert o["tuned"]["var_n2"] == 3.0 and o["tuned"]["stops"] == 0
    assert o["shipped"]["var_n2"] is None and o["shipped"]["stops"] == 1
    assert s2r.outcome(_rows(), "elsewhere") == {}


def _record(i, *, pass_stopped=False, err=0.05, lat_right=True, covers=True, tuned=3.0, iv=None):
    return {
        "cell": i,
        "pass": {"via": "sim", "reason": "completed", "stopped": pass_stopped},
        "identify": {"go": True},
        "recovery": {
            "stiffness": {
                "truth": 1.0,
                "median": 1 + err,
                "error": err,
                "within": abs(err) <= 0.15,
            },
            "latency": {"truth": 2, "map": 2 if lat_right else 1, "right": lat_right},
            "unknowns": {
                "stiffness_scale": {"truth": 1.0, "covers": True, "seen": True},
                "friction": {"truth": 0.5, "covers": covers, "seen": True},
            },
        },
        "prediction": {"exp1": {"interval_var_n2": iv}},
        "outcome": {
            "exp1": {
                "oracle": {"var_n2": 2.0, "stops": 0},
                "tuned": {"var_n2": tuned, "stops": 0 if tuned else 1},
                "shipped": {"var_n2": 1.0, "stops": 0},
            },
            "exp2": {  # no grid point survives: not a pair of the ratios or the stop count
                "oracle": {"var_n2": None, "stops": 1},
                "tuned": {"var_n2": None, "stops": 2},
            },
        },
        "drive": {"exp1": {"var_n2": 2.9}},
        "wall_s": {"pass": 1.0, "identify": 10.0 * (i + 1)},
    }


def test_summarise_rates_coverage_ratios_stops_and_intervals():
    recs = [
        _record(0, err=0.05, iv={"lo": 2.5, "median": 3.0, "hi": 3.5}),
        _record(1, err=-0.2, lat_right=False, covers=False, tuned=8.0, iv={"lo": 2.5, "hi": 3.5}),
        _record(2, tuned=None),  # the tuned setting stops
        _record(3, pass_stopped=True),  # the pass stopped: every pair of the cell is a stop
    ]
    s = s2r.summarise(recs)
    assert s["stiffness_within"] == [3, 4]
    assert s["stiffness_abs_error_max"] == pytest.approx(0.2)
    assert s["latency_right"] == [3, 4]
    assert s["coverage90"]["friction"]["covered"] == 3 and s["coverage90"]["friction"]["cells"] == 4
    assert s["coverage90"]["friction"]["fraction"] == 0.75
    # tuned / oracle over the pairs both finish (cells 0 and 1): sqrt(1.5 × 4)
    t = s["ratios"]["tuned / oracle"]
    assert t["pairs"] == 2 and t["geo_mean"] == pytest.approx(math.sqrt(1.5 * 4.0))
    assert s["ratios"]["shipped / oracle"]["geo_mean"] == pytest.approx(0.5)
    assert s["ratios"]["shipped / oracle"]["pairs"] == 3
    assert s["pairs_oracle_survives"] == 4
    assert s["stops_where_oracle_survives"] == {"tuned": 2, "shipped": 1, "pass": 1}
    # cell 0's 3.0 lies in [2.5, 3.5], cell 1's 8.0 does not; driven 2.9 in both
    assert s["in_predicted_80"]["true"] == {"in": 1, "of": 2}
    assert s["in_predicted_80"]["driven"] == {"in": 2, "of": 2}
    assert s["wall_s"]["identify"]["total"] == pytest.approx(100.0)
    md = s2r.render_markdown(s, recs)
    assert "| friction | 3/4 | 0.75 |" in md
    assert "stop" in md and "3/4" in md


def test_in_interval_needs_both():
    assert s2r.in_interval(1.0, {"lo": 0.5, "hi": 1.5}) is True
    assert s2r.in_interval(2.0, {"lo": 0.5, "hi": 1.5}) is False
    assert s2r.in_interval(None, {"lo": 0.5, "hi": 1.5}) is None
    assert s2r.in_interval(1.0, None) is None


def test_wire_more_than_cells_is_refused(tmp_path, capsys):
    assert s2r.main(["--cells", "1", "--wire", "2", "--out", str(tmp_path)]) == s2r.BAD_INPUT
    assert "--wire" in capsys.readouterr().err


@pytest.mark.slow
def test_main_one_cell_tiny_budget_and_resume(tmp_path, capsys):
    """The whole loop on one hidden cell (simulated pass) at a tiny budget: the table is
    written, the truth folder holds the cell and the pipeline's folders never mention it; a
    re-run skips every stage."""
    out = tmp_path / "s2r"
    argv = [
        *("--cells", "1", "--simulations", "60", "--holdout", "20", "--max-epochs", "20"),
        *("--profiles", "exp1", "--tune-select-cells", "2", "--tune-predict-cells", "2"),
        *("--tune-grid", "0,0.3", "--tune-kp-grid", "1", "--grid", "0,0.3"),
        *("--kp-grid", "0.667,1", "--eval-seeds", "1", "--jobs", "2", "--out", str(out)),
    ]
    assert s2r.main(argv) == 0
    doc = json.loads((out / "sim_to_real.json").read_text())
    assert doc["kind"] == "sim_to_real"
    assert set(doc["meta"]) >= {"command", "created", "git"}
    (rec,) = doc["cells"]
    assert rec["truth"]["stiffness_scale"] == pytest.approx(
        s2r.PLAUSIBLE.draw(1, s2r.DEFAULT_SEED)[0].stiffness_scale
    )
    assert rec["pass"]["via"] == "sim" and rec["pass"]["robot_s"] <= 60
    assert "stiffness" in rec["recovery"] and "latency" in rec["recovery"]
    assert rec["outcome"]["exp1"]["grid_points"] == 4
    assert (out / "truth" / "cell0_exp1.json").is_file()
    md = capsys.readouterr().out
    assert "The whole loop on hidden cells" in md
    stages = sorted(p.name for p in (out / "cell0" / "stages").iterdir())
    assert "evaluate.json" in stages and "identify.json" in stages
    mtimes = {p: p.stat().st_mtime_ns for p in (out / "cell0" / "stages").iterdir()}
    assert s2r.main(argv) == 0
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes
    # another evaluation knob redoes the evaluation only
    assert s2r.main([*argv, "--grid", "0,0.6"]) == 0
    after = {p.name: p.stat().st_mtime_ns for p in mtimes}
    before = {p.name: t for p, t in mtimes.items()}
    assert after["identify.json"] == before["identify.json"]
    assert after["evaluate.json"] != before["evaluate.json"]
