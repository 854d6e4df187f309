"""Evaluation plots (matplotlib, Agg backend, PNG, written atomically).

- :func:`plot_force_vs_x`: measured normal force vs x per controller, like the paper's Figs. 15/18,
  with the convex/concave regions shaded and the trim windows greyed;
- :func:`plot_gains_vs_x`: ε and K_p, K_i, K_d vs x for controllers whose gains change;
- :func:`plot_variance_bars`: variance per controller (seed mean ± std) per profile;
- :func:`plot_eps_grid`: variance vs ε of a grid search (one line per gain multiplier set).

x on the plots is the tool's desired x (``x_d_mm``, the ball centre) — the x that the trim windows
use. Regions are CAD arcs of the contact point; they are drawn at the ball-centre x where the contact
point is on the arc (x_centre = m − r·sin φ(m)).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from surftrack_env.common.files import atomic_path
from surftrack_env.profiles import BALL_RADIUS_MM, Profile

log = logging.getLogger(__name__)

__all__ = ["plot_eps_grid", "plot_force_vs_x", "plot_gains_vs_x", "plot_variance_bars"]

_REGION_COLOURS = {"convex": "tab:blue", "concave": "tab:orange"}
MAX_PANELS = 12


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


def plot_force_vs_x(
    traces: Mapping[str, Mapping[str, np.ndarray]],
    profile: Profile,
    force_d_n: float | None,
    path: Path,
    stats: Mapping[str, Mapping[str, Any]] | None = None,
) -> Path | None:
    """One panel per controller (shared axes): measured F_n [N] vs x_d [mm].

    Args:
        traces: controller label → trace columns (``x_d_mm``, ``force_meas_n``, …; track phase).
        profile: the profile (regions, trim windows).
        force_d_n: set-point drawn as a dashed line (None: not drawn).
        path: PNG to write.
        stats: controller → {"var_n2": …} shown in the panel titles.
    """
    if not traces:
        return None
    plt = _plt()
    labels = list(traces)[:MAX_PANELS]
    if len(traces) > MAX_PANELS:
        log.info("force plot of %s: showing the first %d controllers", profile.name, MAX_PANELS)
    fig, axes = plt.subplots(
        len(labels),
        1,
        figsize=(10, 1.9 * len(labels) + 0.8),
        sharex=True,
        sharey=True,
        squeeze=False,
    )
    for i, (ax, lab) in enumerate(zip(axes[:, 0], labels, strict=True)):
        tr = traces[lab]
        _shade(ax, profile, label=i == 0)
        ax.plot(tr["x_d_mm"], tr["force_meas_n"], lw=0.6, color="k")
        if force_d_n is not None:
            ax.axhline(force_d_n, color="tab:red", ls="--", lw=0.8, label="F_d" if i == 0 else None)
        title = lab
        st = (stats or {}).get(lab)
        if st and st.get("var_n2") is not None:
            title += f"   (seed-mean variance {st['var_n2']:.4g} N²)"
        ax.set_title(title, fontsize=9, loc="left")
        ax.set_ylabel("F_n [N]")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="upper right", ncol=4)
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
    fig, axes = plt.subplots(4, 1, figsize=(10, 7.5), sharex=True)
    names = (
        ("eps", "ε [-]"),
        ("kp", "K_p [(mm/s)/N]"),
        ("ki", "K_i [(mm/s)/N]"),
        ("kd", "K_d [(mm/s)·s/N]"),
    )
    for ax, (key, ylab) in zip(axes, names, strict=True):
        _shade(ax, profile, label=key == "eps")
        for lab, tr in list(traces.items())[:MAX_PANELS]:
            ax.plot(tr["x_d_mm"], tr[key], lw=0.8, label=lab if key == "eps" else None)
        ax.set_ylabel(ylab)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="upper right", ncol=3)
    axes[-1].set_xlabel("x (tool centre, x_d) [mm]")
    fig.suptitle(f"Tuned ε and gains vs x — {profile.name} (first seed)", fontsize=10)
    return _save(fig, path)


def plot_variance_bars(
    summary: Mapping[str, Mapping[str, tuple[float, float | None]]],
    controllers: Sequence[str],
    path: Path,
) -> Path | None:
    """Grouped bars: per profile, variance (seed mean, ± std) of each controller, log y.

    Args:
        summary: profile → controller → (mean variance [N²], std or None).
        controllers: bar order.
    """
    if not summary:
        return None
    plt = _plt()
    profs = list(summary)
    n_c = max(1, len(controllers))
    width = 0.8 / n_c
    fig, ax = plt.subplots(figsize=(min(20.0, max(6.0, 1.2 + 0.35 * n_c * len(profs))), 4.2))
    x = np.arange(len(profs))
    for i, c in enumerate(controllers):
        vals, errs = [], []
        for p in profs:
            m, s = summary[p].get(c, (np.nan, None))
            vals.append(m if m is not None else np.nan)
            errs.append(s if s is not None else 0.0)
        ax.bar(x + (i - (n_c - 1) / 2) * width, vals, width, yerr=errs, capsize=2, label=c)
    ax.set_xticks(
        x, profs, rotation=45 if len(profs) > 4 else 0, ha="right" if len(profs) > 4 else "center"
    )
    ax.set_ylabel("normal-force variance [N²]")
    ax.set_yscale("log")
    ax.grid(alpha=0.3, axis="y", which="both")
    ax.legend(fontsize=7, ncol=min(4, n_c))
    ax.set_title("Variance per controller (mean ± std over seeds)", fontsize=10)
    return _save(fig, path)


def plot_eps_grid(
    points: Sequence[tuple[float, str, float, float | None]], profile_name: str, path: Path
) -> Path | None:
    """Variance vs ε from a grid search.

    Args:
        points: (ε, gains label, mean variance [N²], std or None) per grid point.
    """
    if not points:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4))
    for g in sorted({p[1] for p in points}):
        sel = sorted((p for p in points if p[1] == g), key=lambda p: p[0])
        e = [p[0] for p in sel]
        m = [p[2] for p in sel]
        s = [p[3] or 0.0 for p in sel]
        ax.errorbar(e, m, yerr=s, marker="o", ms=3, capsize=2, label=g)
    ax.set_xlabel("ε")
    ax.set_ylabel("variance [N²]")
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    ax.set_title(f"Fixed-gain grid — {profile_name}", fontsize=10)
    return _save(fig, path)
