"""The evaluation's plots (agents/evaluation/plots.py), drawn from synthetic rows and traces: the
files, short labels, no error bars with one seed, the ε grid's marks, legends off the axes, and
the redraw from results.json. No simulation."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from matplotlib.container import ErrorbarContainer

from agents.evaluation import plots
from agents.evaluation.rows import ResultRow
from surftrack_env.profiles import SegmentBuilder

ABS = "/abs/path/runs/main/train/ppo_1/best_model.zip"
LEARNED = (f"ppo:{ABS}", "rule:/abs/assets/references/rule.json")


@pytest.mark.parametrize(
    ("label", "short"),
    [
        (f"ppo:{ABS}", "ppo_1 (best)"),
        ("ppo:/abs/runs/ppo_1/model.zip", "ppo_1"),
        ("ppo:runs/main/train/ppo_1", "ppo_1"),
        ("sac:/abs/run3/checkpoints/rl_model_5000_steps.zip", "sac run3 (rl_model_5000_steps)"),
        ("rule:/abs/assets/references/rule.json", "rule"),
        ("schedule:/abs/x/schedule_exp1.json", "schedule_exp1"),
        ("onnx:/abs/x/ppo_1.onnx", "onnx ppo_1"),
        ("eps=0.12", "eps=0.12"),
        ("grid:eps=0.2", "grid:eps=0.2"),
        ("best-eps[oracle]", "best-eps[oracle]"),
        ("backoff[engineer's choice] ripple>0.05", "backoff[engineer's choice] ripple>0.05"),
    ],
)
def test_short_label(label: str, short: str) -> None:
    assert plots.short_label(label) == short


def test_short_labels_stay_unique() -> None:
    labels = ["ppo:/a/seed0/ppo_1", "ppo:/a/seed1/ppo_1", "ppo:/b/ppo_2"]
    assert plots.short_labels(labels) == {
        labels[0]: "seed0/ppo_1",
        labels[1]: "seed1/ppo_1",
        labels[2]: "ppo_2",
    }


# ----------------------------------------------------------------------------------------------
# figures of synthetic rows
# ----------------------------------------------------------------------------------------------


@pytest.fixture
def figures(monkeypatch) -> dict[str, object]:
    """file name → the figure saved there (the real save runs too)."""
    seen: dict[str, object] = {}
    real = plots._save

    def save(fig, path):
        seen[Path(path).name] = fig
        return real(fig, path)

    monkeypatch.setattr(plots, "_save", save)
    return seen


def _rows(seeds: tuple[int, ...] = (0,)) -> tuple[list[ResultRow], list[str], list[str]]:
    """Rows of an evaluation of 3 parts: ε = 0, 0.5 (baselines), a grid, the oracle's best and
    two learned controllers; variance falls with ε to a minimum at 0.4 (0.3 on exp2)."""
    parts = ["exp1", "exp2", "heldout_00"]
    rows = []
    for k, p in enumerate(parts):
        best = 0.3 if p == "exp2" else 0.4
        for s in seeds:
            jit = 1.0 + 0.05 * s

            def var(e: float, best: float = best, k: int = k, jit: float = jit) -> float:
                return (0.02 + (e - best) ** 2) * (1 + k) * jit

            fixed = [("eps=0", "baseline", 0.0), ("eps=0.5", "baseline", 0.5)]
            fixed += [(f"grid:eps={e:g}", "grid", e) for e in (0.2, 0.3, 0.4, 0.6)]
            fixed += [("best-eps[oracle]", "best_eps", best)]
            for lab, role, e in fixed:
                rows.append(
                    ResultRow(
                        profile=p, controller=lab, role=role, kind="fixed", eps=e,
                        kp_scale=1.0, ki_scale=1.0, kd_scale=1.0, seed=s, var_n2=var(e),
                    )
                )  # fmt: skip
            for j, lab in enumerate(LEARNED):
                rows.append(
                    ResultRow(
                        profile=p, controller=lab, role="learned", kind=lab.split(":")[0],
                        seed=s, var_n2=var(best) * (0.9 + 0.2 * j), terminated=(j == 1 and k == 2),
                    )
                )  # fmt: skip
    labels = ["eps=0", "eps=0.5", "best-eps[oracle]", *LEARNED]
    return rows, labels, parts


def _texts(fig) -> list[str]:
    """Every piece of text in `fig`: titles, labels, tick labels, legends, annotations."""
    out = [t.get_text() for t in fig.findobj(lambda a: hasattr(a, "get_text"))]
    return [t for t in out if t]


def test_rows_plots_one_seed(tmp_path, figures) -> None:
    rows, labels, parts = _rows()
    paths = plots.plot_rows(rows, labels, parts, tmp_path)
    names = {p.name for p in paths}
    assert names == {
        "variance_by_controller.png",
        "variance_by_part.png",
        *(f"eps_grid_{p}.png" for p in parts),
    }
    assert all(p.stat().st_size > 1000 for p in paths)
    for name, fig in figures.items():
        texts = _texts(fig)
        assert not any("/abs" in t or "ppo:" in t for t in texts), name
        assert not any("±" in t or "std" in t for t in texts), name
        assert not any(isinstance(c, ErrorbarContainer) for ax in fig.axes for c in ax.containers)
        assert any("one seed" in t for t in texts), name
        # legends off the data: figure legends only, none inside an axes
        assert all(ax.get_legend() is None for ax in fig.axes), name
    summary = _texts(figures["variance_by_controller.png"])
    assert "ppo_1 (best)" in summary and "rule" in summary
    # × the best fixed ε: the geometric mean over the parts and the parts below 1
    assert "0.90×, lower on 3/3" in summary and "1.10×, lower on 0/3" in summary
    heat = figures["variance_by_part.png"]
    assert "†" in "".join(_texts(heat))  # the rule's safety stop on heldout_00
    assert heat.axes[0].images[0].get_cmap().name.startswith("RdBu")


def test_eps_grid_marks_the_paper_and_the_best(tmp_path, figures) -> None:
    rows, labels, parts = _rows()
    plots.plot_rows(rows, labels, parts, tmp_path)
    for p, best, paper in (("exp1", 0.4, 0.12), ("exp2", 0.3, 0.15), ("heldout_00", 0.4, 0.12)):
        fig = figures[f"eps_grid_{p}.png"]
        lines = {ln.get_label(): ln for ln in fig.axes[0].get_lines()}
        mark = lines[f"paper's ε = {paper:g}"]
        assert set(np.asarray(mark.get_xdata(), float)) == {paper}
        star = next(ln for lab, ln in lines.items() if lab.startswith("lowest: ε ="))
        assert star.get_marker() == "*" and list(star.get_xdata()) == [best]
        assert f"lowest: ε = {best:g}" in star.get_label()
        legend = fig.legends[0]
        assert {t.get_text() for t in legend.get_texts()} >= {star.get_label(), mark.get_label()}


def test_error_bars_with_two_seeds(tmp_path, figures) -> None:
    rows, labels, parts = _rows(seeds=(0, 1))
    plots.plot_rows(rows, labels, parts, tmp_path)
    grid = figures["eps_grid_exp1.png"]
    assert any(isinstance(c, ErrorbarContainer) for c in grid.axes[0].containers)
    assert any("± std" in t for t in _texts(grid))
    for name in ("variance_by_controller.png", "variance_by_part.png", "eps_grid_exp1.png"):
        assert any("over 2 seeds" in t for t in _texts(figures[name])), name


def test_traces_plots(tmp_path, figures) -> None:
    b = SegmentBuilder()
    b.flat(3.0).convex_arc(math.radians(-15), dx_mm=3.0).ramp(2.0)
    b.concave_arc(math.radians(0), dx_mm=3.0).flat(3.0)
    prof = b.build("tiny", contact_start_mm=1.0, contact_end_mm=12.0,
                   trim_windows_mm=((1.0, 1.3), (11.7, 12.0)))  # fmt: skip
    x = np.linspace(1.0, 12.0, 200)
    tr = {
        "x_d_mm": x,
        "force_meas_n": 15 + np.sin(x),
        "eps": 0.1 + 0.01 * x,
        "kp": np.full_like(x, 1.88),
        "ki": np.full_like(x, 0.06),
        "kd": np.full_like(x, 0.0022),
    }
    traces = {"eps=0": tr, LEARNED[0]: tr}
    stats = {lab: {"var_n2": 0.5} for lab in traces}
    assert plots.plot_force_vs_x(traces, prof, 15.0, tmp_path / "f.png", stats, n_seeds=1)
    assert plots.plot_gains_vs_x({LEARNED[0]: tr}, prof, tmp_path / "g.png")
    for name in ("f.png", "g.png"):
        fig = figures[name]
        texts = _texts(fig)
        assert not any("/abs" in t for t in texts) and "ppo_1 (best)" in "".join(texts)
        assert fig.legends and all(ax.get_legend() is None for ax in fig.axes)
    assert not any("seed-mean" in t or "mean of" in t for t in _texts(figures["f.png"]))
    plots.plot_force_vs_x(traces, prof, 15.0, tmp_path / "f3.png", stats, n_seeds=3)
    assert any("mean of 3 seeds" in t for t in _texts(figures["f3.png"]))


def test_variance_vs_stiffness(tmp_path, figures) -> None:
    pts = {
        "engineer's choice": [(0.8, 1, 0.05), (1.0, 2, 0.08)],
        LEARNED[0]: [(0.8, 1, 0.04), (1.0, 2, 0.07)],
    }
    assert plots.plot_variance_vs_stiffness(pts, tmp_path / "v.png")
    fig = figures["v.png"]
    texts = {t.get_text() for t in fig.legends[0].get_texts()}
    assert {"engineer's choice", "ppo_1 (best)", "2-cycle command latency"} <= texts
    lo, hi = fig.axes[0].get_ylim()
    assert lo < 0.04 and hi > 0.08


def test_redraw_from_results_json(tmp_path) -> None:
    rows, labels, parts = _rows()
    doc = {
        "meta": {
            "controllers": [{"label": lab} for lab in labels],
            "profiles": [{"name": p} for p in parts],
            "env_kwargs": {"plant": "servo"},
        },
        "rows": [r.as_dict() for r in rows],
    }
    path = tmp_path / "results.json"
    path.write_text(json.dumps(doc))
    assert plots.main([str(path), "--out", str(tmp_path / "again")]) == 0
    assert {p.name for p in (tmp_path / "again").glob("*.png")} == {
        "variance_by_controller.png",
        "variance_by_part.png",
        *(f"eps_grid_{p}.png" for p in parts),
    }
    path.write_text("{}")
    assert plots.main([str(path)]) == 2


def test_report_lists_the_plot_files(tmp_path) -> None:
    out = tmp_path
    paths = [
        out / "plots" / n for n in ("eps_grid_a.png", "eps_grid_b.png", "variance_by_part.png")
    ]
    lines = plots.plot_file_lines(paths, out)
    assert lines[0].startswith("- `plots/variance_by_part.png`: ")
    assert lines[1].startswith("- `plots/eps_grid_*.png` (2 files): ")
    assert "python -m agents.evaluation.plots" in lines[-1]


def test_redraw_across_cells_from_results_json(tmp_path) -> None:
    cells = [
        {"index": 0, "stiffness_scale": 0.8, "cmd_latency_cycles": 1, "label": "cell0"},
        {"index": 1, "stiffness_scale": 1.1, "cmd_latency_cycles": 2, "label": "cell1"},
    ]
    labels = ["engineer's choice", LEARNED[0]]
    rows = [
        ResultRow(profile=p, controller=lab, cell=c["label"], var_n2=0.05 * (1 + j) * (1 + i))
        for p in ("exp1", "exp2")
        for i, c in enumerate(cells)
        for j, lab in enumerate(labels)
    ]
    doc = {
        "kind": "cells_evaluation",
        "meta": {"cells": cells, "controllers": labels},
        "rows": [r.as_dict() for r in rows],
    }
    path = tmp_path / "results.json"
    path.write_text(json.dumps(doc))
    assert plots.main([str(path)]) == 0
    assert (tmp_path / "plots" / "variance_vs_stiffness.png").stat().st_size > 1000
