"""The identification's outputs in ``--out DIR``: ``posterior.json`` (``surftrack-posterior/1``,
:mod:`surftrack_env.posterior_file`), ``report.md`` and its plots — the marginals (with the truth
of a benchmark's ``--truth``), the posterior-predictive check (the logged force beside passes
simulated from posterior draws) and the expected coverage on held-out simulated cells.

Every file is written atomically; posterior.json last, so a folder with a posterior.json is a
whole output. A no-go is written as such (``go: false`` and its verdict), never a cell it cannot
back.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from surftrack_env.common.files import atomic_path, atomic_write_text
from surftrack_env.common.provenance import git_state
from surftrack_env.experiments import EXPERIMENTS

from .inference import LATENCY_PROBABILITY, STIFFNESS_WIDTH, TIED, sbi_version
from .pipeline import Identification, IdentifyInputError, LogResult
from .prior import (
    CONTINUOUS,
    NAMES,
    cell_of_theta,
    choices_of,
    prior_ranges,
    prior_spec,
    values_of_theta,
)
from .summaries import SUMMARY_NAMES, SummaryError, pass_summaries, summary_dict

__all__ = ["posterior_predictive", "truth_values", "write_outputs"]

log = logging.getLogger(__name__)


def truth_values(path: str | Path, settings: str) -> dict[str, Any]:
    """The table's values of a cell file (``--truth``, a benchmark's hidden cell).

    Raises:
        IdentifyInputError: the file cannot be read, or is of other settings.
    """
    from surftrack_env.cell_file import CellFileError, read_cell_file

    try:
        cf = read_cell_file(path)
    except CellFileError as exc:
        raise IdentifyInputError(f"--truth: {exc}") from None
    if cf.settings is not None and cf.settings != settings:
        raise IdentifyInputError(
            f"--truth {path}: a cell of the {cf.settings} settings, the log's are {settings}"
        )
    o = dict(cf.options)
    out: dict[str, Any] = {}
    if "stiffness_n_mm" in o:
        out["stiffness_scale"] = (
            float(o["stiffness_n_mm"]) / EXPERIMENTS[settings].series_stiffness_n_mm
        )
    for k in NAMES:
        if k in o and k != "stiffness_scale":
            out[k] = o[k]
    return out


def posterior_predictive(
    ident: Identification, res: LogResult, n: int, seed: int = 5
) -> tuple[list[Any], np.ndarray]:
    """``n`` passes simulated from posterior draws of ``res`` (the servo plant, in this
    process) and their summaries (NaN rows where a pass did not complete)."""
    from .store import run_pass

    if n <= 0:
        return [], np.zeros((0, len(SUMMARY_NAMES)))
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(res.samples), size=n, replace=False)
    logs, xs = [], []
    for j, i in enumerate(idx):
        cell = cell_of_theta(res.samples[i], index=j, tag="ppc")
        lg = run_pass(
            cell.options(ident.spec.settings), ident.spec, seed=int(rng.integers(2**31 - 1))
        )
        logs.append(lg)
        try:
            xs.append(pass_summaries(lg))
        except SummaryError:
            xs.append(np.full(len(SUMMARY_NAMES), np.nan))
    return logs, np.asarray(xs)


# ------------------------------------------------------------------------------ plots


def _plot_marginals(
    path: Path, res: LogResult, truth: Mapping[str, Any] | None, seen: Mapping[str, bool]
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ranges = prior_ranges()
    mp = values_of_theta(res.map_theta)
    fig, axes = plt.subplots(2, 4, figsize=(15, 6.5))
    for ax, (j, k) in zip(axes.flat, enumerate(NAMES), strict=True):
        s = res.samples[:, j]
        tag = "" if seen.get(k) else " (not seen: prior)"
        if k in CONTINUOUS:
            lo, hi = ranges[k]
            ax.hist(
                s, bins=40, range=(float(lo), float(hi)), density=True, color="tab:blue", alpha=0.7
            )
            ax.axhline(1.0 / (float(hi) - float(lo)), color="grey", ls=":", label="prior")
            ax.axvline(float(mp[k]), color="tab:orange", label="MAP")
            if truth and k in truth:
                ax.axvline(float(truth[k]), color="k", ls="--", label="truth")
        else:
            ch = choices_of(k)
            mass = np.bincount(np.rint(s).astype(int), minlength=len(ch))[: len(ch)] / len(s)
            ax.bar(range(len(ch)), mass, color="tab:blue", alpha=0.7)
            ax.axhline(1.0 / len(ch), color="grey", ls=":", label="prior")
            ax.set_xticks(range(len(ch)), [str(c) for c in ch])
            if truth and k in truth and truth[k] in ch:
                ax.axvline(ch.index(truth[k]), color="k", ls="--", label="truth")
        ax.set_title(k + tag, fontsize=9)
    axes.flat[0].legend(fontsize=7)
    fig.suptitle("posterior marginals (histogram), prior (dotted)")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)


def _plot_ppc(path: Path, observed: Any, sims: Sequence[Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 1, figsize=(14, 7))

    def program(lg: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        seg = np.asarray(
            lg.segment if getattr(lg, "segment", None) is not None else lg.columns["segment"]
        ).astype(int)
        m = seg > 0
        t = np.asarray(lg.columns["t_s"])[m]
        return t - t[0], np.asarray(lg.columns["force_n"])[m], seg[m]

    t, f, seg = program(observed)
    for i, lg in enumerate(sims):
        ts, fs, _ = program(lg)
        for a in ax:
            a.plot(
                ts,
                fs,
                color="tab:orange",
                lw=0.6,
                alpha=0.6,
                label="posterior draws" if i == 0 else None,
            )
    for a in ax:
        a.plot(t, f, color="k", lw=0.8, label="logged")
        a.set_ylabel("F_n [N]")
    relay = t[seg == 5]
    if relay.size:
        ax[1].set_xlim(relay[0], relay[-1])
    ax[0].set_title(
        "posterior-predictive check: the logged force and passes simulated from posterior draws"
    )
    ax[1].set_title("the relay")
    ax[1].set_xlabel("time since the program started [s]")
    ax[0].legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)


def _plot_coverage(path: Path, cal_record: Mapping[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    levels = [float(v) for v in cal_record["levels"]]
    fig, ax = plt.subplots(figsize=(7, 5))
    for k, cov in cal_record["coverage"].items():
        ax.plot(levels, [cov[str(lv)] for lv in levels], "o-", label=k)
    ax.plot([0, 1], [0, 1], "k:", lw=1)
    ax.set_xlim(0.4, 1.0)
    ax.set_ylim(0.0, 1.02)
    ax.set_xlabel("credible level")
    ax.set_ylabel("fraction of held-out cells covered")
    ax.set_title(f"expected coverage on {cal_record['n_cells']} held-out simulated cells")
    ax.legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)


# ------------------------------------------------------------------------------ files


def _fmt(v: Any) -> str:
    if isinstance(v, bool | str) or v is None:
        return str(v)
    if isinstance(v, int | np.integer):
        return str(int(v))
    return f"{float(v):.4g}"


def _report(
    ident: Identification,
    res: LogResult,
    truth: Mapping[str, Any] | None,
    ppc_x: np.ndarray,
    command: str,
    cal: Mapping[str, Any],
) -> str:
    seen = ident.calibration.seen
    mp = values_of_theta(res.map_theta)

    def seen_text(k: str) -> str:
        if k in TIED and not seen[k] and seen.get(TIED[k], False):
            return f"with {TIED[k]} (their product)"
        return "yes" if seen[k] else "no"

    lines = [
        "# Cell identification",
        "",
        f"`{command}`",
        "",
        f"**{res.decision.verdict}**",
        "",
        *(f"- {r}" for r in res.decision.reasons),
        "",
        f"Logs: {', '.join(str(lg.path) for lg in ident.logs)}; settings {ident.spec.settings}, part "
        f"{ident.spec.profile}; simulator {ident.store.simulator_id} ({ident.spec.plant} plant); "
        f"sbi {sbi_version()} (MNPE); {ident.fitted.n_train} training simulations "
        f"({ident.failed_fraction:.1%} of the store's passes did not complete and are left out), "
        f"{cal['n_cells']} held out; store `{ident.store.path}` ({ident.simulated} simulated now).",
        "",
        "Times [s]: " + ", ".join(f"{k[:-2]} {v:.1f}" for k, v in ident.timings.items()) + ".",
        "",
        "## The posterior",
        "",
        "| unknown | seen | MAP | median | 10 % | 90 % | prior | truth |",
        "|---|---|---|---|---|---|---|---|",
    ]
    ranges = prior_ranges()
    for j, k in enumerate(NAMES):
        s = res.samples[:, j]
        tv = "" if not truth or k not in truth else _fmt(truth[k])
        if k in CONTINUOUS:
            q10, q50, q90 = np.quantile(s, [0.1, 0.5, 0.9])
            pr = f"{_fmt(ranges[k][0])}–{_fmt(ranges[k][1])}"
            lines.append(
                f"| {k} | {seen_text(k)} | {_fmt(mp[k])} | {_fmt(q50)} | {_fmt(q10)} | {_fmt(q90)} | {pr} | {tv} |"
            )
        else:
            ch = choices_of(k)
            mass = np.bincount(np.rint(s).astype(int), minlength=len(ch))[: len(ch)] / len(s)
            probs = ", ".join(f"{c}: {m:.2f}" for c, m in zip(ch, mass, strict=True))
            lines.append(
                f"| {k} | {seen_text(k)} | {_fmt(mp[k])} | {probs} | | | {', '.join(map(str, ch))} | {tv} |"
            )
    lines += [
        "",
        f"An unknown the pass does not see (held-out contraction below the stated level, or a "
        f"MAP accuracy near chance) keeps its prior in posterior.json: its samples are "
        f"independent prior draws. Go needs the stiffness's 80 % interval ≤ "
        f"{STIFFNESS_WIDTH:.0%} of its median (here {res.decision.stiffness_width:.0%}) and the "
        f"latency's MAP probability ≥ {LATENCY_PROBABILITY:.2f} (here "
        f"{res.decision.latency_probability:.2f}).",
        "",
        "![marginals](marginals.png)",
        "",
        "## Misfit test (does any cell of the prior fit this log?)",
        "",
        f"Mahalanobis distance {res.misfit.mahalanobis:.3g}, p = {res.misfit.p_value:.3g} among "
        f"the held-out simulations; summaries outside the simulations' range: "
        f"{', '.join(res.misfit.outside) or 'none'}.",
        "",
        "## Posterior-predictive check",
        "",
        f"{len(ppc_x)} passes simulated from posterior draws beside the logged one "
        "(summaries: the logged value, the draws' range).",
        "",
        "![posterior-predictive](ppc.png)",
        "",
        "| summary | logged | draws min | draws max |",
        "|---|---|---|---|",
    ]
    ok = ppc_x[np.all(np.isfinite(ppc_x), axis=1)] if len(ppc_x) else ppc_x
    for j, k in enumerate(SUMMARY_NAMES):
        lo = _fmt(ok[:, j].min()) if len(ok) else ""
        hi = _fmt(ok[:, j].max()) if len(ok) else ""
        lines.append(f"| {k} | {_fmt(res.x[j])} | {lo} | {hi} |")
    lines += [
        "",
        "## Expected coverage on held-out simulated cells",
        "",
        f"{cal['n_cells']} simulated cells of the prior never trained on: the fraction whose "
        "central credible interval (a category: the most probable values holding that mass) "
        "covers the truth. Contraction: 1 − E[posterior variance]/prior variance. These are the "
        "estimator's own; an unknown not seen is written to posterior.json as prior draws.",
        "",
        "| unknown | "
        + " | ".join(f"{float(lv):.0%}" for lv in cal["levels"])
        + " | contraction / MAP accuracy | seen |",
        "|---|" + "---|" * len(cal["levels"]) + "---|---|",
    ]
    for k in NAMES:
        cov = cal["coverage"][k]
        c2 = cal["contraction"].get(k, cal["map_accuracy"].get(k))
        lines.append(
            f"| {k} | "
            + " | ".join(f"{cov[str(lv)]:.2f}" for lv in cal["levels"])
            + f" | {_fmt(c2)} | {'yes' if cal['seen'][k] else 'no'} |"
        )
    lines += [
        "",
        f"Stiffness median within ±15 % of the truth on {_fmt(cal['stiffness_median_within_15pct'])} "
        f"of them (median relative error {_fmt(cal['stiffness_median_rel_err_median'])}); latency "
        f"MAP right on {_fmt(cal['latency_map_accuracy'])}.",
        "",
        "![coverage](coverage.png)",
        "",
    ]
    return "\n".join(lines)


def write_outputs(
    ident: Identification,
    out: str | Path,
    *,
    command: str,
    truth: Mapping[str, Any] | None = None,
    ppc: int = 6,
) -> dict[str, Path]:
    """Write posterior.json, report.md and the plots of ``ident`` into ``out``.

    Returns:
        name → path of each file written.
    """
    from surftrack_env.posterior_file import write_posterior_file

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    # a posterior.json of an earlier run never stands beside this run's report
    (out / "posterior.json").unlink(missing_ok=True)
    res = ident.combined
    cal = ident.calibration.record()
    ppc_logs, ppc_x = posterior_predictive(ident, res, ppc)
    paths = {
        "marginals": out / "marginals.png",
        "ppc": out / "ppc.png",
        "coverage": out / "coverage.png",
        "report": out / "report.md",
        "posterior": out / "posterior.json",
    }
    _plot_marginals(paths["marginals"], res, truth, ident.calibration.seen)
    _plot_ppc(paths["ppc"], ident.logs[0], ppc_logs)
    _plot_coverage(paths["coverage"], cal)
    atomic_write_text(paths["report"], _report(ident, res, truth, ppc_x, command, cal))
    samples = [values_of_theta(row) for row in res.samples]
    meta = {
        "command": command,
        "logs": [str(lg.path) for lg in ident.logs],
        "pass": ident.spec.record(),
        "prior": prior_spec(),
        "store": {
            "path": str(ident.store.path),
            "key": ident.store.key,
            "simulator": ident.store.simulator_id,
        },
        "simulations": {
            "train": ident.fitted.n_train,
            "failed_fraction": ident.failed_fraction,
            "simulated_now": ident.simulated,
        },
        "training": {
            **ident.fitted.settings.record(),
            "epochs": ident.fitted.epochs,
            "method": "MNPE (MAF + categorical)",
        },
        "calibration": cal,
        "seen": {k: bool(v) for k, v in ident.calibration.seen.items()},
        "not_seen": [k for k, v in ident.calibration.seen.items() if not v],
        "decision": res.decision.record(),
        "misfit": res.misfit.record(),
        "per_log": [
            {
                "path": r.path,
                "summaries": summary_dict(r.x),
                "decision": r.decision.record(),
                "map": values_of_theta(r.map_theta),
            }
            for r in ident.results
        ],
        "ess": res.ess,
        "truth": dict(truth) if truth else None,
        "timings_s": ident.timings,
        "git": git_state(),
    }
    write_posterior_file(
        paths["posterior"],
        samples,
        values_of_theta(res.map_theta),
        ident.spec.settings,
        summaries=summary_dict(res.x),
        sbi_version=sbi_version(),
        go=bool(res.decision.go),
        verdict=res.decision.verdict,
        meta=meta,
    )
    return paths
