"""Evaluation plots (matplotlib, Agg backend, PNG, written atomically).

- :func:`plot_force_vs_x`: measured normal force vs x per controller, like the paper's Figs. 15/18,
  with the convex/concave regions shaded and the trim windows greyed;
- :func:`plot_gains_vs_x`: ε and K_p, K_i, K_d vs x for controllers whose gains change;
- :func:`plot_variance_by_controller`: per controller, its variance over a reference's (ε = 0,
  the best fixed ε) on every part: the parts as dots, their box and the geometric mean;
- :func:`plot_variance_by_part`: the same ratios as a part × controller heat map;
- :func:`plot_eps_grid`: variance vs ε of a grid search (one line per gain multiplier set), the
  paper's ε and the grid's lowest point marked;
- :func:`plot_variance_vs_stiffness`: an evaluation across cells, every controller against the
  drawn stiffness.

:func:`plot_rows` draws every plot that needs only the result rows; ``python -m
agents.evaluation.plots RESULTS.json`` draws them again from a finished evaluation's results.json
(the force and gain traces are not kept there). Legends use :func:`short_labels` (no paths) and
sit below the axes, off the data; error bars appear only with two seeds or more.

x on the plots is the tool's desired x (``x_d_mm``, the ball centre) — the x that the trim windows
use. Regions are CAD arcs of the contact point; they are drawn at the ball-centre x where the contact
point is on the arc (x_centre = m − r·sin φ(m)).
"""

from __future__ import annotations

import logging
import math
import re
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np

from surftrack_env.common.files import atomic_path
from surftrack_env.experiments import EXPERIMENTS, settings_for
from surftrack_env.profiles import BALL_RADIUS_MM, Profile

from .metrics import aggregate, geo_mean

log = logging.getLogger(__name__)

__all__ = [
    "BEST_FIXED",
    "EPS0",
    "PLOT_FILES",
    "gains_label",
    "main",
    "paper_eps",
    "plot_eps_grid",
    "plot_file_lines",
    "plot_force_vs_x",
    "plot_gains_vs_x",
    "plot_rows",
    "plot_variance_by_controller",
    "plot_variance_by_part",
    "plot_variance_vs_stiffness",
    "short_label",
    "short_labels",
]

_REGION_COLOURS = {"convex": "tab:blue", "concave": "tab:orange"}
MAX_PANELS = 12
#: the label of the ε = 0 baseline, the reference of "× ε = 0"
EPS0 = "eps=0"
#: the reference of "× best fixed ε" on a part: the oracle's pick, else the validation's
BEST_FIXED = ("best-eps[oracle]", "best-eps[validation]")
#: files a controller label may name (``kind:path``)
_FILE_SUFFIXES = (".zip", ".json", ".onnx", ".csv", ".yml", ".yaml")


# ----------------------------------------------------------------------------------------------
# labels
# ----------------------------------------------------------------------------------------------


def short_label(label: str, depth: int = 1) -> str:
    """A controller's report label without its path: ``ppo:/abs/runs/ppo_1/best_model.zip`` →
    ``ppo_1 (best)``, ``ppo:runs/ppo_1`` → ``ppo_1``, ``rule:/abs/rule.json`` → ``rule``,
    ``schedule:/abs/schedule_exp1.json`` → ``schedule_exp1``, ``onnx:/abs/p.onnx`` → ``onnx p``.

    Labels that name no file (``eps=0.12``, ``best-eps[oracle]``, …) are returned unchanged.
    ``depth`` > 1 keeps that many trailing folder names (to tell two ``ppo_1`` apart).
    """
    kind, sep, path = label.partition(":")
    if not sep or not re.fullmatch(r"[a-z0-9_]+", kind):
        return label
    p = PurePosixPath(path.replace("\\", "/"))
    if "/" not in path and p.suffix not in _FILE_SUFFIXES:
        return label
    tag = ""
    if p.suffix == ".zip":  # an SB3 model inside its run folder (or its checkpoints/)
        tag = {"model": "", "best_model": " (best)"}.get(p.stem, f" ({p.stem})")
        p = p.parent.parent if p.parent.name == "checkpoints" else p.parent
        name = p.name
    else:
        name = p.stem if p.suffix in _FILE_SUFFIXES else p.name
    name = "/".join([*p.parent.parts[-(depth - 1) :], name]) if depth > 1 else name
    return (name if name.split("/")[-1].startswith(kind) else f"{kind} {name}") + tag


def short_labels(labels: Sequence[str]) -> dict[str, str]:
    """label → :func:`short_label`, unique: labels that would share a short form keep one more
    folder each, then their full label."""
    out = {lab: short_label(lab) for lab in labels}
    for depth in (2, 0):
        seen: dict[str, int] = {}
        for s in out.values():
            seen[s] = seen.get(s, 0) + 1
        for lab, s in out.items():
            if seen[s] > 1:
                out[lab] = short_label(lab, depth) if depth else lab
    return out


def gains_label(kp_scale: float | None, ki_scale: float | None, kd_scale: float | None) -> str:
    """A fixed setting's gain multipliers, ``Kp×0.7 Ki×1 Kd×1`` (None: ×1)."""
    k = [1.0 if v is None else v for v in (kp_scale, ki_scale, kd_scale)]
    return f"Kp×{k[0]:g} Ki×{k[1]:g} Kd×{k[2]:g}"


def paper_eps(profile_name: str, settings: str = "auto") -> float:
    """The ε the paper proposes for the settings `profile_name` runs with (exp2's for exp2,
    exp1's for every other part under ``settings="auto"``)."""
    return EXPERIMENTS[settings_for(settings, profile_name)].eps_paper


#: what each plot shows, in the reports' lists of files (file name, or prefix of the per-part
#: files, → words), summaries first
PLOT_FILES = {
    "variance_by_controller.png": "per controller, its variance over ε = 0's and over the best "
    "fixed ε's on each part (dots, box) and their geometric mean",
    "variance_by_part.png": "the ratio to the best fixed ε per part and controller (a heat map)",
    "variance_vs_stiffness.png": "every controller's variance against each drawn cell's stiffness",
    "eps_grid_": "per part, variance vs ε of the fixed-gain grid, the paper's ε and the lowest "
    "point marked",
    "force_vs_x_": "per part, the measured normal force vs x, a panel per controller (first seed)",
    "gains_vs_x_": "per part, the tuned ε and gains vs x (first seed)",
}


def plot_file_lines(paths: Sequence[Path], out: Path) -> list[str]:
    """The reports' list items of the plot files `paths` (relative to `out`): one per summary
    plot, one per kind of per-part plot (``plots/force_vs_x_*.png``), in :data:`PLOT_FILES`'
    order; a file of no known kind gets its own line."""
    rel = [Path(p).relative_to(out) for p in paths]
    lines = []
    for key, what in PLOT_FILES.items():
        mine = [r for r in rel if r.name == key or (key.endswith("_") and r.name.startswith(key))]
        if len(mine) == 1 and not key.endswith("_"):
            lines.append(f"- `{mine[0]}`: {what}")
        elif mine:
            n = f"{len(mine)} file{'s' if len(mine) != 1 else ''}"
            lines.append(f"- `{mine[0].parent / (key + '*.png')}` ({n}): {what}")
        rel = [r for r in rel if r not in mine]
    lines += [f"- `{r}`" for r in rel]
    if lines:
        lines.append(
            "- the plots that need no traces are redrawn from results.json by "
            "`python -m agents.evaluation.plots results.json`"
        )
    return lines


def _seeds_note(n_seeds: int) -> str:
    return "one seed" if n_seeds < 2 else f"seed mean over {n_seeds} seeds"


# ----------------------------------------------------------------------------------------------
# figure helpers
# ----------------------------------------------------------------------------------------------


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> Path:
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110, bbox_inches="tight")
    finally:
        _plt().close(fig)
    return path


def _legend_below(fig: Any, handles: Sequence[Any] | None = None, ncol: int = 4) -> None:
    """One figure legend under the axes (off the data) of every labelled artist (or `handles`),
    each label once. Needs the figure's constrained layout."""
    if handles is None:
        handles = [h for ax in fig.axes for h in ax.get_legend_handles_labels()[0]]
    uniq: dict[str, Any] = {}
    for h in handles:
        uniq.setdefault(h.get_label(), h)
    if uniq:
        fig.legend(
            list(uniq.values()),
            list(uniq),
            loc="outside lower center",
            ncol=min(ncol, len(uniq)),
            fontsize=8,
            frameon=False,
        )


def _ratio_axis(axis: Any) -> None:
    """A log axis of ratios with ticks at 1, 2, 5 × 10^k, written ``0.5×``."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    axis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
    axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}×"))
    axis.set_minor_formatter(NullFormatter())


def _plain_log_axis(axis: Any) -> None:
    """A log axis whose tick labels are plain numbers (0.05, not 5×10⁻²); the minor ticks are
    labelled on a short axis (all within 3×, 2 and 5 within 30×)."""
    from matplotlib.ticker import FuncFormatter

    def minor(v: float, _: Any) -> str:
        lo, hi = sorted(axis.get_view_interval())
        digit = round(v / 10 ** math.floor(math.log10(v))) if v > 0 else 0
        span = hi / lo if lo > 0 else math.inf
        return _plain(v) if span < 3 or (span < 30 and digit in (2, 5)) else ""

    axis.set_major_formatter(FuncFormatter(lambda v, _: _plain(v)))
    axis.set_minor_formatter(FuncFormatter(minor))


def _plain(v: float) -> str:
    """A tick value in two significant digits, without an exponent from 10⁻⁴ to 10⁵."""
    return f"{v:.0f}" if 100 <= abs(v) < 1e5 else f"{v:.2g}"


def _centre_x(profile: Profile, m_mm: float, r_mm: float = BALL_RADIUS_MM) -> float:
    return float(m_mm - r_mm * math.sin(float(profile.phi_at(m_mm))))


def _shade(ax: Any, profile: Profile, label: bool) -> None:
    used: set[str] = set()
    for reg in profile.regions:
        a, b = _centre_x(profile, reg.x0_mm), _centre_x(profile, reg.x1_mm)
        lab = f"{reg.kind} region" if label and reg.kind not in used else None
        used.add(reg.kind)
        ax.axvspan(min(a, b), max(a, b), color=_REGION_COLOURS[reg.kind], alpha=0.12, label=lab)
    for i, (a, b) in enumerate(profile.trim_windows_mm):
        ax.axvspan(a, b, color="grey", alpha=0.3, label="trimmed" if label and i == 0 else None)


# ----------------------------------------------------------------------------------------------
# traces
# ----------------------------------------------------------------------------------------------


def plot_force_vs_x(
    traces: Mapping[str, Mapping[str, np.ndarray]],
    profile: Profile,
    force_d_n: float | None,
    path: Path,
    stats: Mapping[str, Mapping[str, Any]] | None = None,
    n_seeds: int = 1,
) -> Path | None:
    """One panel per controller (shared axes): measured F_n [N] vs x_d [mm].

    Args:
        traces: controller label → trace columns (``x_d_mm``, ``force_meas_n``, …; track phase).
        profile: the profile (regions, trim windows).
        force_d_n: set-point drawn as a dashed line (None: not drawn).
        path: PNG to write.
        stats: controller → {"var_n2": …} shown in the panel titles.
        n_seeds: seeds behind ``var_n2`` (its mean over them when 2 or more).
    """
    if not traces:
        return None
    plt = _plt()
    labels = list(traces)[:MAX_PANELS]
    if len(traces) > MAX_PANELS:
        log.info("force plot of %s: showing the first %d controllers", profile.name, MAX_PANELS)
    short = short_labels(labels)
    fig, axes = plt.subplots(
        len(labels),
        1,
        figsize=(10, 1.7 * len(labels) + 1.2),
        sharex=True,
        sharey=True,
        squeeze=False,
        layout="constrained",
    )
    what = "variance" if n_seeds < 2 else f"variance (mean of {n_seeds} seeds)"
    for i, (ax, lab) in enumerate(zip(axes[:, 0], labels, strict=True)):
        tr = traces[lab]
        _shade(ax, profile, label=i == 0)
        ax.plot(tr["x_d_mm"], tr["force_meas_n"], lw=0.6, color="k")
        if force_d_n is not None:
            ax.axhline(force_d_n, color="tab:red", ls="--", lw=0.8, label="F_d" if i == 0 else None)
        title = short[lab]
        st = (stats or {}).get(lab)
        if st and st.get("var_n2") is not None:
            title += f"   {what} {st['var_n2']:.4g} N²"
        ax.set_title(title, fontsize=9, loc="left")
        ax.set_ylabel("F_n [N]")
        ax.grid(alpha=0.3)
    _legend_below(fig)
    axes[-1, 0].set_xlabel("x (tool centre, x_d) [mm]")
    fig.suptitle(f"Normal force vs x — {profile.name} (track phase, first seed)", fontsize=10)
    return _save(fig, path)


def plot_gains_vs_x(
    traces: Mapping[str, Mapping[str, np.ndarray]], profile: Profile, path: Path
) -> Path | None:
    """ε, K_p, K_i, K_d vs x_d [mm] for each controller in `traces` (four stacked panels)."""
    if not traces:
        return None
    plt = _plt()
    fig, axes = plt.subplots(4, 1, figsize=(10, 8), sharex=True, layout="constrained")
    names = (
        ("eps", "ε [-]"),
        ("kp", "K_p [(mm/s)/N]"),
        ("ki", "K_i [(mm/s)/N]"),
        ("kd", "K_d [(mm/s)·s/N]"),
    )
    shown = list(traces)[:MAX_PANELS]
    short = short_labels(shown)
    for ax, (key, ylab) in zip(axes, names, strict=True):
        _shade(ax, profile, label=key == "eps")
        for i, lab in enumerate(shown):
            tr = traces[lab]
            ax.plot(tr["x_d_mm"], tr[key], lw=0.9, color=f"C{i % 10}", label=short[lab])
        ax.set_ylabel(ylab)
        ax.grid(alpha=0.3)
    _legend_below(fig)
    axes[-1].set_xlabel("x (tool centre, x_d) [mm]")
    fig.suptitle(f"Tuned ε and gains vs x — {profile.name} (first seed)", fontsize=10)
    return _save(fig, path)


# ----------------------------------------------------------------------------------------------
# variance over the parts
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class VarStat:
    """One controller on one part: seed-mean variance [N²], its sample std over seeds (None
    with one seed), the seeds and the safety terminations among them."""

    mean: float
    std: float | None
    n: int
    terminated: int


def variance_stats(rows: Sequence[Any]) -> dict[tuple[str, str], VarStat]:
    """(profile, controller) → :class:`VarStat` of its rows (:class:`~.rows.ResultRow`; failed
    episodes left out)."""
    groups: dict[tuple[str, str], list[Any]] = {}
    for r in rows:
        if not r.error and r.var_n2 is not None:
            groups.setdefault((r.profile, r.controller), []).append(r)
    out = {}
    for k, rs in groups.items():
        agg = aggregate(rs, keys=("var_n2",))
        v = agg["var_n2"]
        out[k] = VarStat(v["mean"], v["std"], v["n"], agg["terminated"])
    return out


def _ratios(
    stats: Mapping[tuple[str, str], VarStat],
    profiles: Sequence[str],
    labels: Sequence[str],
    refs: Sequence[str],
) -> dict[str, dict[str, float]]:
    """controller → part → its variance over the first of `refs` that ran on the part."""
    out: dict[str, dict[str, float]] = {lab: {} for lab in labels}
    for p in profiles:
        ref = next((stats[(p, r)].mean for r in refs if (p, r) in stats), None)
        if not ref:
            continue
        for lab in labels:
            if (p, lab) in stats:
                out[lab][p] = stats[(p, lab)].mean / ref
    return out


def plot_variance_by_controller(
    panels: Sequence[tuple[str, Mapping[str, Mapping[str, float]]]],
    path: Path,
    n_seeds: int = 1,
) -> Path | None:
    """One row per controller, one panel per reference: its variance ratio on every part (dots),
    their box (quartiles, whiskers to 1.5 IQR) and the geometric mean (◆, its value and how many
    parts lie below 1 beside it), log x.

    Args:
        panels: (the reference in words, controller → part → variance / the reference's).
        n_seeds: seeds behind each part's variance (named in the title).
    """
    panels = [(t, r) for t, r in panels if any(r.values())]
    if not panels:
        return None
    plt = _plt()
    labels = list(dict.fromkeys(lab for _, r in panels for lab, v in r.items() if v))
    short = short_labels(labels)
    n_parts = max(len(v) for _, r in panels for v in r.values())
    fig, axes = plt.subplots(
        1,
        len(panels),
        figsize=(5.2 * len(panels) + 1.5, 0.5 * len(labels) + 1.6),
        sharey=True,
        squeeze=False,
        layout="constrained",
    )
    jitter = np.random.default_rng(0).uniform(-0.18, 0.18, size=n_parts)
    y = np.arange(len(labels))
    for ax, (title, ratios) in zip(axes[0], panels, strict=True):
        vals = [np.asarray(list(ratios.get(lab, {}).values()), dtype=float) for lab in labels]
        ok = [i for i, v in enumerate(vals) if v.size]
        ax.boxplot(
            [vals[i] for i in ok],
            positions=y[ok],
            orientation="horizontal",
            widths=0.55,
            showfliers=False,
            medianprops={"color": "tab:blue"},
            boxprops={"color": "0.45"},
            whiskerprops={"color": "0.45"},
            capprops={"color": "0.45"},
        )
        lo = min(1.0, *(float(vals[i].min()) for i in ok))
        hi = max(1.0, *(float(vals[i].max()) for i in ok))
        for i in ok:
            v = vals[i]
            ax.scatter(v, y[i] + jitter[: v.size], s=12, color=f"C{i % 10}", alpha=0.7, lw=0)
            g = geo_mean(list(v))
            if g is not None:
                ax.scatter([g], [y[i]], marker="D", s=36, color="k", zorder=4)
                ax.text(
                    0.985,
                    y[i],
                    f"{g:.2f}×, lower on {int((v < 1).sum())}/{v.size}",
                    transform=ax.get_yaxis_transform(),
                    ha="right",
                    va="center",
                    fontsize=8,
                )
        ax.axvline(1.0, color="tab:red", lw=1, ls="--")
        ax.set_xscale("log")
        # the dots in the left ~65 % of the panel, the geo-mean text in the rest
        ax.set_xlim(lo / 1.15, hi * (1.15 * hi / lo) ** 0.55)
        _ratio_axis(ax.xaxis)
        ax.set_xlabel(f"variance × {title}'s (log)")
        ax.grid(alpha=0.3, axis="x", which="both")
    axes[0, 0].set_yticks(y, [short[lab] for lab in labels])
    axes[0, 0].set_ylim(len(labels) - 0.5, -0.5)  # the report's order, top to bottom
    fig.suptitle(
        f"Variance per controller over {n_parts} part{'s' if n_parts != 1 else ''} "
        f"(a dot per part, {_seeds_note(n_seeds)}; ◆ geometric mean; dashed: the reference)",
        fontsize=10,
    )
    return _save(fig, path)


def plot_variance_by_part(
    ratios: Mapping[str, Mapping[str, float]],
    ref_var: Mapping[str, float],
    ref_name: str,
    path: Path,
    n_seeds: int = 1,
    terminated: Sequence[tuple[str, str]] = (),
) -> Path | None:
    """Heat map, part × controller: the variance over the reference's on that part, log colour
    scale centred on 1 (blue: lower variance, red: higher), the ratio written in each cell.

    Args:
        ratios: controller → part → variance / the reference's (the column and row order).
        ref_var: part → the reference's variance [N²] (beside the part's name).
        ref_name: the reference in words.
        terminated: (part, controller) pairs with a safety stop (marked †).
    """
    labels = [lab for lab, r in ratios.items() if r]
    parts = list(dict.fromkeys(p for lab in labels for p in ratios[lab]))
    if not labels or not parts:
        return None
    plt = _plt()
    short = short_labels(labels)
    m = np.array(
        [[math.log2(ratios[lab].get(p, math.nan)) for lab in labels] for p in parts], dtype=float
    )
    # colours from 0.5× to 2× (beyond: saturated, the written ratio tells): the differences
    # that matter between the tuners and the best fixed ε are tens of per cent
    top = float(np.nanmax(np.abs(m)))
    lim = float(np.clip(top, 0.5, 1.0))
    cmap = plt.get_cmap("RdBu_r").with_extremes(bad="0.88")
    fig, ax = plt.subplots(
        figsize=(0.85 * len(labels) + 3.6, 0.3 * len(parts) + 2.2), layout="constrained"
    )
    im = ax.imshow(m, cmap=cmap, vmin=-lim, vmax=lim, aspect="auto", interpolation="nearest")
    stops = set(map(tuple, terminated))
    for i, p in enumerate(parts):
        for j, lab in enumerate(labels):
            r = ratios[lab].get(p)
            if r is None:
                continue
            txt = f"{r:.2f}" + ("†" if (p, lab) in stops else "")
            dark = abs(m[i, j]) > 0.6 * lim
            ax.text(j, i, txt, ha="center", va="center", fontsize=7, color="w" if dark else "k")
    ax.set_xticks(range(len(labels)), [short[lab] for lab in labels], rotation=35, ha="right")
    ax.set_yticks(
        range(len(parts)), [f"{p}  ({ref_var[p]:.3g} N²)" if p in ref_var else p for p in parts]
    )
    ax.tick_params(labelsize=8)
    ticks = [r for r in (0.5, 0.67, 0.8, 1.0, 1.25, 1.5, 2.0) if abs(math.log2(r)) <= lim + 1e-9]
    cb = fig.colorbar(
        im, ax=ax, ticks=np.log2(ticks), shrink=0.8, extend="both" if top > lim else "neither"
    )
    cb.ax.set_yticklabels([f"{r:g}×" for r in ticks])
    cb.set_label(f"variance × {ref_name}'s (log scale)")
    fig.suptitle(
        f"Variance per part × {ref_name}'s ({_seeds_note(n_seeds)}; in parentheses: the reference's "
        "variance; grey: not run; † safety stop)",
        fontsize=9,
    )
    return _save(fig, path)


# ----------------------------------------------------------------------------------------------
# the ε grid
# ----------------------------------------------------------------------------------------------


def plot_eps_grid(
    points: Sequence[tuple[float, str, float, float | None]],
    profile_name: str,
    path: Path,
    eps_paper: float | None = None,
    n_seeds: int = 1,
) -> Path | None:
    """Variance vs ε from a grid search, the paper's ε (dashed line) and the lowest point (★).

    Args:
        points: (ε, gains label, mean variance [N²], std over seeds or None) per grid point.
        eps_paper: the paper's proposed ε for this part (:func:`paper_eps`; None: not drawn).
        n_seeds: seeds behind each mean: error bars (± std) only with 2 or more.
    """
    if not points:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.4), layout="constrained")
    groups = sorted({p[1] for p in points})
    unit = gains_label(1.0, 1.0, 1.0)
    handles = []
    for g in groups:
        sel = sorted((p for p in points if p[1] == g), key=lambda p: p[0])
        e, m = [p[0] for p in sel], [p[2] for p in sel]
        name = "paper gains" if g == unit else g
        if n_seeds >= 2:
            s = [p[3] or 0.0 for p in sel]
            handles.append(
                ax.errorbar(e, m, yerr=s, marker="o", ms=3, capsize=2, label=f"{name} (± std)")
            )
        else:
            handles += ax.plot(e, m, marker="o", ms=3, label=name)
    if eps_paper is not None:
        lab = f"paper's ε = {eps_paper:g}"
        handles.append(ax.axvline(eps_paper, color="tab:red", ls="--", lw=1, label=lab))
    best = min(points, key=lambda p: p[2])
    edge = " — the largest ε tried" if best[0] == max(p[0] for p in points) else ""
    gains = f", {'paper gains' if best[1] == unit else best[1]}" if len(groups) > 1 else ""
    handles += ax.plot(
        [best[0]],
        [best[2]],
        ls="none",
        marker="*",
        ms=15,
        color="gold",
        mec="k",
        zorder=5,
        label=f"lowest: ε = {best[0]:g}{gains} ({best[2]:.3g} N²){edge}",
    )
    ax.set_xlabel("ε")
    ax.set_ylabel("variance of F_n [N²]")
    ax.set_yscale("log")
    _plain_log_axis(ax.yaxis)
    ax.grid(alpha=0.3, which="both")
    _legend_below(fig, handles, ncol=2)
    ax.set_title(f"Fixed-gain grid — {profile_name} ({_seeds_note(n_seeds)})", fontsize=10)
    return _save(fig, path)


# ----------------------------------------------------------------------------------------------
# across cells
# ----------------------------------------------------------------------------------------------


def plot_variance_vs_stiffness(
    points: Mapping[str, Sequence[tuple[float, int | None, float]]], path: Path
) -> Path | None:
    """Every controller's geo-mean variance over the parts against each drawn cell's series
    stiffness, the marker the command latency; the controllers side by side at one cell.

    Args:
        points: controller → [(stiffness / nominal, latency [cycles] or None, variance [N²])].
    """
    points = {lab: p for lab, p in points.items() if p}
    if not points:
        return None
    plt = _plt()
    from matplotlib.lines import Line2D
    from matplotlib.transforms import ScaledTranslation

    short = short_labels(list(points))
    markers = {1: "o", 2: "s", 3: "^"}
    fig, ax = plt.subplots(figsize=(8.5, 5), layout="constrained")
    handles = []
    for i, (lab, pts) in enumerate(points.items()):
        color = f"C{i % 10}"
        dodge = ScaledTranslation((i - (len(points) - 1) / 2) * 3 / 72, 0, fig.dpi_scale_trans)
        for lat in sorted({q[1] for q in pts}, key=lambda v: v or 0):
            q = [x for x in pts if x[1] == lat]
            ax.scatter(
                [x[0] for x in q],
                [x[2] for x in q],
                color=color,
                marker=markers.get(lat or 1, "x"),
                alpha=0.85,
                transform=ax.transData + dodge,
            )
        handles.append(Line2D([], [], color=color, marker="o", ls="none", label=short[lab]))
    lats = sorted({q[1] or 1 for p in points.values() for q in p})
    handles += [
        Line2D(
            [],
            [],
            color="0.4",
            marker=markers.get(lat, "x"),
            ls="none",
            mfc="none",
            label=f"{lat}-cycle command latency",
        )
        for lat in lats
    ]
    # the dodged points are drawn in display offsets: their data limits are set here
    ax.update_datalim([(q[0], q[2]) for p in points.values() for q in p])
    ax.autoscale_view()
    ax.set_yscale("log")
    _plain_log_axis(ax.yaxis)
    ax.set_xlabel("drawn series stiffness / nominal (controllers dodged sideways at one cell)")
    ax.set_ylabel("variance of F_n [N²], geo-mean over parts")
    ax.set_title("Every controller on the drawn cells", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    _legend_below(fig, handles, ncol=3)
    return _save(fig, path)


# ----------------------------------------------------------------------------------------------
# every plot of the rows
# ----------------------------------------------------------------------------------------------


def plot_rows(
    rows: Sequence[Any],
    labels: Sequence[str],
    profiles: Sequence[str],
    out_dir: Path,
    settings: str = "auto",
) -> list[Path]:
    """The plots that need only the result rows (:class:`~.rows.ResultRow`): variance by
    controller and by part (``variance_by_controller.png``, ``variance_by_part.png``) and,
    with a grid search, ``eps_grid_<part>.png``; return the paths written.

    Args:
        labels: the controllers in the report's order (the grid's points are not among them).
        profiles: the parts, in order.
        settings: the env's ``settings`` (which paper ε a part is marked with).
    """
    from .pipeline import _safe

    stats = variance_stats(rows)
    n_seeds = len({r.seed for r in rows if not r.error})
    paths: list[Path | None] = []
    best = _ratios(stats, profiles, labels, BEST_FIXED)
    panels = [("ε = 0", _ratios(stats, profiles, labels, (EPS0,))), ("best fixed ε", best)]
    paths.append(
        plot_variance_by_controller(panels, out_dir / "variance_by_controller.png", n_seeds)
    )
    ref, refs = ("best fixed ε", BEST_FIXED) if any(best.values()) else ("ε = 0", (EPS0,))
    by_part = {
        lab: r for lab, r in _ratios(stats, profiles, labels, refs).items() if lab not in refs
    }
    ref_var = {
        p: next(stats[(p, r)].mean for r in refs if (p, r) in stats)
        for p in profiles
        if any((p, r) in stats for r in refs)
    }
    stops = [k for k, s in stats.items() if s.terminated]
    paths.append(
        plot_variance_by_part(
            by_part, ref_var, ref, out_dir / "variance_by_part.png", n_seeds, stops
        )
    )
    if any(r.role == "grid" for r in rows):
        for p in profiles:
            seen: dict[str, tuple[float, str, float, float | None]] = {}
            for r in rows:
                s = stats.get((p, r.controller))
                grid = r.role in ("grid", "baseline", "reference") and r.eps is not None
                if r.profile == p and r.kind == "fixed" and grid and s:
                    gl = gains_label(r.kp_scale, r.ki_scale, r.kd_scale)
                    seen[r.controller] = (r.eps, gl, s.mean, s.std)
            paths.append(
                plot_eps_grid(
                    list(seen.values()),
                    p,
                    out_dir / f"eps_grid_{_safe(p)}.png",
                    paper_eps(p, settings),
                    n_seeds,
                )
            )
    return [p for p in paths if p is not None]


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m agents.evaluation.plots RESULTS.json [--out DIR]``: draw an evaluation's row
    plots again (:func:`plot_rows`; across cells: :func:`plot_variance_vs_stiffness`)."""
    import dataclasses

    from surftrack_env.common.cli import command_parser, configure_logging_from
    from surftrack_env.common.jsonio import read_json

    from .rows import ROW_KEYS, ResultRow

    parser = command_parser(
        "python -m agents.evaluation.plots",
        "Draw an evaluation's plots again from its results.json, without simulating: variance "
        "by controller and by part and the ε grids (across cells: variance against the drawn "
        "stiffness). The force and gain traces are not in results.json: those plots are not "
        "redrawn.",
    )
    parser.add_argument("results", type=Path, help="results.json of train/evaluate.py")
    parser.add_argument(
        "--out", type=Path, default=None, help="folder of the PNGs (default: RESULTS' plots/)"
    )
    args = parser.parse_args(argv)
    configure_logging_from(args, timestamps=False)
    try:
        doc = read_json(args.results, ValueError)
        meta = doc["meta"]
        rows = [ResultRow(**{k: d[k] for k in ROW_KEYS if k in d}) for d in doc["rows"]]
    except (ValueError, KeyError, TypeError) as exc:
        log.error("%s: not an evaluation's results.json (%s)", args.results, exc)
        return 2
    out = args.out or args.results.parent / "plots"
    if doc.get("kind") == "cells_evaluation":
        from surftrack_env.cells import CellDraw

        from .cells import CellEvalResult, stiffness_points

        names = {f.name for f in dataclasses.fields(CellDraw)}
        cells = [CellDraw(**{k: v for k, v in c.items() if k in names}) for c in meta["cells"]]
        res = CellEvalResult(
            rows=rows,
            cells=cells,
            controllers=list(meta["controllers"]),
            selections={},
            summary={},
            wall_s=0.0,
            n_episodes=0,
        )
        path = plot_variance_vs_stiffness(stiffness_points(res), out / "variance_vs_stiffness.png")
        paths = [path] if path else []
    else:
        paths = plot_rows(
            rows,
            [c["label"] for c in meta["controllers"]],
            [p["name"] for p in meta["profiles"]],
            out,
            str((meta.get("env_kwargs") or {}).get("settings", "auto")),
        )
    for p in paths:
        log.info("wrote %s", p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
