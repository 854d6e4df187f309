"""benchmarks/results.py: docs/results.md is generated from run folders, any subset of kinds,
and a kind it has never seen still appears (with its command and date); the page opens with the
headline, carries no path of the machine that made it, counts only the episodes run, has unique
headings, and re-renders from its committed data file (the README's block too)."""

from __future__ import annotations

import importlib.util
import json
import re
import shutil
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
    # seed means; Δ of the seed-mean variances (0.0373 / 0.0622), as the headline computes it
    assert "| exp1 | eps=0.12 | baseline | 2 | 15.0 | 0.0373 | -40.0 % | — | 0 |" in page
    assert "5432" in page and "python -m surftrack_env.bench --json" in page  # command inferred
    assert "### Virtual soak" in page and "| stiffness_n_mm | 19.5 |" in page  # no renderer
    # any subset of kinds
    assert "Speed" not in results.render(results.load_runs([ev]), [str(ev)])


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
    assert doc["command"] in page and f"record of {doc['created']}" in page
    assert "9876" in page and "| command |" not in page  # provenance is not a figure
    assert doc["git"]["commit"] is None or f"commit {doc['git']['commit'][:7]}" in page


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
    assert "### Cell identification" in page and "python benchmarks/identify.py --jobs 2" in page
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
    assert page.count("| ppo:x |") == 2  # at a glance and in its section: no row per episode


# ---------------------------------------------------------------------------------------------
# the headline, reproducibility, counts and headings (issue 34, item 1)
# ---------------------------------------------------------------------------------------------

#: variances per (profile, controller): ε = 0, a baseline, two grid points, PPO, a schedule
_VARS = {
    "exp1": {"eps=0": 0.06, "eps=0.12": 0.036, "grid:eps=0.3": 0.03, "grid:eps=0.6": 0.024,
             "ppo:/home/x/other_checkout/runs/main/train/ppo_1": 0.0264,
             "schedule:/home/x/other_checkout/assets/references/schedule_exp1.json": 0.02},
    "exp2": {"eps=0": 0.4, "eps=0.12": 0.056, "grid:eps=0.3": 0.06, "grid:eps=0.6": 0.13,
             "ppo:/home/x/other_checkout/runs/main/train/ppo_1": 0.0504},
    "heldout_00": {"eps=0": 0.2, "eps=0.12": 0.13, "grid:eps=0.3": 0.116, "grid:eps=0.6": 0.19,
                   "ppo:/home/x/other_checkout/runs/main/train/ppo_1": 0.116 * 0.9},
}  # fmt: skip
_ROLE = {"eps": "baseline", "gri": "grid", "ppo": "learned", "sch": "learned"}
_EPS = {"eps=0": 0.0, "eps=0.12": 0.12, "grid:eps=0.3": 0.3, "grid:eps=0.6": 0.6}
_PPO = "ppo:runs/main/train/ppo_1"


def _main_eval(folder: Path, created: str = "2026-12-24T02:40:00+00:00") -> Path:
    """An evaluation as train/evaluate.py writes it: one seed, the best fixed ε's rows copied
    from the grid (not run again), absolute paths of another checkout in its labels and
    command, plots."""
    rows = []
    for prof, vs in _VARS.items():
        for ctrl, v in vs.items():
            kind = "fixed" if ctrl in _EPS else ctrl.split(":")[0]
            rows.append({"profile": prof, "controller": ctrl, "role": _ROLE[ctrl[:3]],
                         "kind": kind, "eps": _EPS.get(ctrl), "seed": 0, "mean_n": 15.0,
                         "var_n2": v, "terminated": False, "wall_s": 1.0})  # fmt: skip
        best = min((c for c in vs if c in _EPS), key=vs.get)
        rows.append({"profile": prof, "controller": "best-eps[oracle]", "role": "best_eps",
                     "kind": "fixed", "eps": _EPS[best], "seed": 0, "mean_n": 15.0,
                     "var_n2": vs[best], "terminated": False})  # fmt: skip
    meta = {
        "created": created,
        "command": "surftrack-evaluate --profiles exp1,exp2,heldout:0 --schedule "
        "/home/x/other_checkout/assets/references/schedule_exp1.json --model "
        "runs/main/train/ppo_1 --seeds 1 --out /home/x/other_checkout/runs/main/eval",
        "git": {"commit": "714521bf98de4d5eae0df030e72d93c963fcfac2", "dirty": False},
        "seeds": [0],
        "n_episodes": sum(len(v) for v in _VARS.values()),
        "wall_s": 240.0,
        "env_kwargs": {},
        "profiles": [{"name": p, "sha256": "ab" * 32} for p in _VARS],
        "env_defaults": {"kwargs": {"big": list(range(50))}},  # not kept in the data file
    }
    folder.mkdir(parents=True)
    (folder / "results.json").write_text(json.dumps({"meta": meta, "rows": rows}))
    (folder / "plots").mkdir()
    for name in ("variance", "force_vs_x_exp1", "force_vs_x_heldout_00", "eps_grid_exp1"):
        _png(folder / "plots" / f"{name}.png")
    return folder


def _png(path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(1, 1))
    ax.plot([0, 1])
    fig.savefig(path, dpi=20)
    plt.close(fig)


def _cells_eval(folder: Path) -> Path:
    summ = {
        "engineer's choice": {"n_pairs": 6, "geo_vs_engineer": 1.0, "geo_vs_oracle": 1.17,
                              "terminated": 0, "n_episodes": 6,
                              "terminates_where_engineer_survives": 0},
        _PPO: {"n_pairs": 6, "geo_vs_engineer": 0.998, "geo_vs_oracle": 1.16, "terminated": 1,
               "n_episodes": 6, "terminates_where_engineer_survives": 1},
    }  # fmt: skip
    meta = {"created": "2026-12-24T03:00:00+00:00", "command": "surftrack-evaluate --cells 2 "
            "--plant servo --model runs/main/train/ppo_1 --out runs/main/eval_cells",
            "git": {"commit": "714521b"}, "summary": summ, "seeds": [0],
            "cells": [{"label": "cell0"}, {"label": "cell1"}], "cell_set": "today's ranges",
            "env_kwargs": {"plant": "servo"}, "profiles": [{"name": p} for p in _VARS]}  # fmt: skip
    folder.mkdir(parents=True)
    (folder / "results.json").write_text(json.dumps({"meta": meta, "rows": [{"x": 1}] * 30}))
    (folder / "plots").mkdir()
    _png(folder / "plots" / "variance_vs_stiffness.png")
    return folder


def _bench(path: Path) -> Path:
    path.write_text(json.dumps({
        "kind": "bench", "command": "python -m surftrack_env.bench --json runs/bench.json",
        "created": "2026-12-24T03:30:00+00:00", "profile": "exp1", "realism": "as_printed",
        "plants": {"pybullet": {"env_cycles_per_s": 4000.0, "real_time_factor": 40.0},
                   "servo": {"env_cycles_per_s": 24000.0, "real_time_factor": 240.0}},
        "servo_speedup": 6.0}))  # fmt: skip
    return path


@pytest.fixture
def inputs(tmp_path) -> list[Path]:
    runs = tmp_path / "runs"  # as in a checkout: runs/main/eval, …
    return [_main_eval(runs / "main" / "eval"), _cells_eval(runs / "main" / "eval_cells"),
            _bench(tmp_path / "bench.json")]  # fmt: skip


def test_the_page_opens_with_the_headline(results, inputs) -> None:
    """Tuners against the baselines (ratios to ε = 0 and to the best fixed ε, parts won), across
    cells, the paper's table, speed — before the per-row tables."""
    page = results.render(results.load_runs(inputs), ["x"])
    glance = page.index("## At a glance")
    assert glance < page.index("## The runs, section by section") < page.index("| profile |")
    # PPO: 0.44, 0.126, 0.522 of ε = 0; 1.1, 0.9 (exp2's best 0.056), 0.9 of the best fixed ε
    r0 = (0.0264 / 0.06 * 0.0504 / 0.4 * 0.1044 / 0.2) ** (1 / 3)
    rb = (1.1 * 0.9 * 0.9) ** (1 / 3)
    row = f"| {_PPO} | 3 | {r0:.3f}× | {rb:.3f}× | 2/3 | 0/3 |"
    assert row in page
    assert f"`{_PPO}`: {r0:.3f}× the variance of ε = 0 and {rb:.3f}× the per-part best" in page
    assert "| schedule:assets/references/schedule_exp1.json | 1 |" in page  # its own part only
    assert "| best-eps[oracle] (the best fixed ε) | 3 |" in page
    assert f"| {_PPO} | 1.16× | 0.998× | 1/6 | 1 |" in page  # across cells
    assert "| exp1 (Table 2) | 0.12 | 0.0255 | 0.0360 | -60.0 % | -40.0 % |" in page  # the paper
    assert "| servo | 24000 | 240 |" in page and "6.00× the cycles/s" in page
    # each item is a record, with its date and commit, and links its section
    assert page.count("Record of 2026-12-24, commit 714521b") >= 3


def test_episodes_are_counted_as_run(results, tmp_path) -> None:
    """The best fixed ε's rows are copies of grid episodes: not counted (issue 34: 314 vs 288)."""
    ev = _main_eval(tmp_path / "eval")
    doc = json.loads((ev / "results.json").read_text())
    n_run = sum(1 for r in doc["rows"] if r["role"] != "best_eps")
    assert len(doc["rows"]) == n_run + 3
    page = results.render(results.load_runs([ev]), ["x"])
    assert f"{n_run} episodes run: 3 profiles" in page
    del doc["meta"]["n_episodes"]  # an older run: counted from the rows
    (ev / "results.json").write_text(json.dumps(doc))
    assert f"{n_run} episodes run" in results.render(results.load_runs([ev]), ["x"])


def test_headings_are_unique(results, tmp_path) -> None:
    a = _main_eval(tmp_path / "a" / "eval")
    b = _main_eval(tmp_path / "b" / "eval")
    c = _cells_eval(tmp_path / "c")
    page = results.render(results.load_runs([a, b, c, a]), ["x"])
    heads = [ln for ln in page.splitlines() if ln.startswith("#")]
    assert len(heads) == len(set(heads)), heads
    assert any("servo plant, 1 seed" in h for h in heads)  # what distinguishes them


def test_no_path_of_the_machine(results, inputs) -> None:
    page = results.render(results.load_runs(inputs), ["x"])
    assert "/home/x" not in page and str(inputs[0]) not in page
    assert "--schedule assets/references/schedule_exp1.json" in page
    assert "--out runs/main/eval" in page
    rel = results.relativise
    assert rel("/opt/venv/bin/python /elsewhere/train/train.py --out /tmp/x") == (
        "python train/train.py --out /tmp/x"
    )
    assert rel("1/2 stopped, var/F_d², N/mm") == "1/2 stopped, var/F_d², N/mm"
    assert rel({"rule:/srv/a/assets/references/rule.json": 1}) == {
        "rule:assets/references/rule.json": 1
    }


def test_a_clone_re_renders_the_same_page_and_readme(results, inputs, tmp_path) -> None:
    """--data writes what was rendered (each run's command, date, commit; plots copied into the
    image folder); --from renders the same page and README block from it alone."""
    img, data = tmp_path / "img", tmp_path / "data.json"
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\n{results.README_BEGIN}\nold\n{results.README_END}\n\nmore\n")
    page_a = tmp_path / "a.md"
    img.mkdir()
    (img / "gone_run__variance.png").write_bytes(b"")  # of an earlier page: removed
    argv = [*map(str, inputs), "--img-dir", str(img), "--data", str(data)]
    assert results.main([*argv, "--readme", str(readme), "--out", str(page_a)]) == 0
    block = results.readme_block_of(readme.read_text())
    assert readme.read_text().endswith("\n\nmore\n") and "old" not in block
    assert "0/3" not in block and "below it on 2 of 3 parts" in block
    names = sorted(p.name for p in img.iterdir())
    assert names == ["bench__speed.png", "main_eval__force_vs_x_exp1.png",
                     "main_eval__variance.png", "main_eval_cells__variance_vs_stiffness.png"], names  # fmt: skip
    assert "force_vs_x_heldout_00" not in page_a.read_text()  # per part: not a headline plot
    shutil.rmtree(tmp_path / "runs")  # a clone has no run folders
    (tmp_path / "bench.json").unlink()
    page_b, readme_b = tmp_path / "b.md", tmp_path / "R2.md"
    readme_b.write_text(f"{results.README_BEGIN}\n{results.README_END}\n")
    assert results.main(["--from", str(data), "--readme", str(readme_b), "--out", str(page_b)]) == 0
    assert page_b.read_text() == page_a.read_text()
    assert results.readme_block_of(readme_b.read_text()) == block
    doc = json.loads(data.read_text())
    assert all(e["command"] and e["created"] for e in doc["runs"])
    assert "env_defaults" not in json.dumps(doc)  # the page's figures, not the whole run


def test_the_readme_needs_its_markers(results, inputs, tmp_path) -> None:
    readme = tmp_path / "README.md"
    readme.write_text("# no block\n")
    assert results.main([str(inputs[2]), "--readme", str(readme)]) == 2


def test_the_committed_page_and_readme_are_what_the_data_file_renders(results) -> None:
    """docs/results.md and the README's results block are the generator's output from
    docs/results_data.json, byte for byte: nobody typed a number into them."""
    runs, command = results.read_data(ROOT / "docs/results_data.json")
    assert (ROOT / "docs/results.md").read_text() == results.render(runs, command)
    readme = results.readme_block_of((ROOT / "README.md").read_text())
    assert readme == results.readme_block(runs)
    for run in runs:
        for png in run.plots.values():
            assert (ROOT / png).is_file(), f"{png}: linked from the page, not committed"
    text = (ROOT / "docs/results.md").read_text() + readme
    assert not re.search(r"(?<![\w.])/(home|work|tmp|root|Users)/", text)


def test_the_speed_headline_has_its_plot(results, tmp_path) -> None:
    """A bench writes no plot (the base install has no matplotlib): the generator draws the
    real-time factor of each plant beside the copied plots, and the speed headline links it."""
    img = tmp_path / "img"
    runs = results.speed_plots(results.load_runs([_bench(tmp_path / "bench.json")]), img)
    png = img / "bench__speed.png"
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert runs[0].plots == {"speed": str(results._repo_path(png))}
    page = results.render(runs, ["x"])
    speed = page[page.index("### Speed and times") :]
    assert re.search(r"\[speed\]\([^)]*bench__speed\.png\)", speed[: speed.index("## The runs")])
