"""Final evaluation outputs: report.md, results.json, results.csv and plots (all atomic).

``report.md`` is written last: its presence means the run completed. Tables:

- per paper profile (exp1 → the paper's Table 2, exp2 → Table 5): one row per fixed ε (then the best
  fixed settings and the learned controllers) with mean/min/max/variance and the change against
  ε = 0, the paper's numbers beside ours;
- Table 3: the fluctuation rate (±(max − min)/2 / F_d) of ours next to the paper's and its
  literature rows;
- the comparison of all controllers per profile (or a profile × controller matrix for many
  profiles) and, for several profiles, a summary across them;
- the grid search (variance vs ε × gains) and the validation selection when run.

Numbers in the tables are means over seeds (per-seed values are in results.json/csv); "± s" is the
sample standard deviation over seeds and "[±h]" the half-width of the Student-t 95 % CI.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import platform
from collections.abc import Mapping, Sequence
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from surftrack_env.common.files import atomic_write_text
from surftrack_env.common.jsonio import to_jsonable
from surftrack_env.common.provenance import git_state
from surftrack_env.paper import PAPER_EXPERIMENTS, TABLE_3

from .metrics import aggregate, geo_mean, pct_change
from .pipeline import EvalConfig, EvalResult
from .plots import BEST_FIXED, EPS0, gains_label, plot_file_lines
from .rows import ROW_KEYS, ResultRow

log = logging.getLogger(__name__)

__all__ = ["FINAL_FILES", "build_meta", "summarise", "write_outputs"]

FINAL_FILES = ("report.md", "results.json", "results.csv")

# ----------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------


def _version(mod: str) -> str | None:
    try:
        from importlib.metadata import version

        return version(mod)
    except Exception:
        return None


def _env_defaults() -> dict[str, Any]:
    """SurfTrackEnv keyword defaults and the default cell configuration (what was not set)."""
    import dataclasses
    import inspect

    from surftrack_env.env import SurfTrackEnv
    from surftrack_env.sim.cell import CellConfig

    sig = inspect.signature(SurfTrackEnv.__init__)
    kw = {
        k: p.default
        for k, p in sig.parameters.items()
        if k != "self" and p.default is not inspect.Parameter.empty
    }
    return to_jsonable({"kwargs": kw, "cell": dataclasses.asdict(CellConfig())})


def _where(executor: Mapping[str, Any], jobs: int) -> str:
    """Where the episodes ran, in words ("2 processes", "Ray at HOST:PORT, 4 workers on 2
    nodes")."""
    if executor.get("kind") == "ray":
        return (
            f"Ray at {executor.get('address')}, {executor.get('workers')} workers on "
            f"{executor.get('nodes')} node{'s' if executor.get('nodes', 1) != 1 else ''}"
        )
    n = int(executor.get("workers", jobs))
    return f"{n} process{'es' if n > 1 else ''}"


def build_meta(cfg: EvalConfig, argv: Sequence[str], res: EvalResult | None = None) -> dict:
    """Provenance: command, versions, git commit, env kwargs, profiles, controllers, timings."""
    meta: dict[str, Any] = {
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "command": " ".join(argv),
        "git": git_state(),
        "versions": {
            "python": platform.python_version(),
            "surftrack": _version("surftrack"),
            "numpy": _version("numpy"),
            "gymnasium": _version("gymnasium"),
            "pybullet": _version("pybullet"),
            "stable_baselines3": _version("stable-baselines3"),
            "torch": _version("torch"),
        },
        "platform": platform.platform(),
        "env_id": "SurfTrack-v0",
        "env_kwargs": cfg.env_kwargs,
        "env_defaults": _env_defaults(),
        "seeds": list(cfg.seeds),
        "jobs": cfg.jobs,
        "select": sorted(cfg.select),
        "grid": [to_jsonable(p) for p in cfg.grid],
        "val_profiles": [p.name for p in cfg.val_profiles],
        "val_seeds": list(cfg.val_seeds),
        "profiles": [
            {
                "name": p.name,
                "sha256": p.sha256,
                "contact_mm": [p.contact_start_mm, p.contact_end_mm],
                "trim_windows_mm": [list(w) for w in p.trim_windows_mm],
                "regions": [[r.kind, r.x0_mm, r.x1_mm] for r in p.regions],
                "layer_height_mm": p.layer_height_mm,
            }
            for p in cfg.profiles
        ],
        "statistics": (
            "measured normal force, track phase, samples with x_d outside the trim windows; "
            "var = population variance per episode; region variances by contact point m_x"
        ),
    }
    if res is not None:
        meta["controllers"] = [
            {
                "label": c.label,
                "kind": c.kind,
                "role": c.role,
                "point": to_jsonable(c.point) if c.point is not None else None,
                "path": c.path,
                "action_mode": c.action_mode,
                "required_env_kwargs": c.env_kwargs,
            }
            for c in res.controllers
        ]
        meta["selections"] = to_jsonable(res.selections)
        meta["wall_s"] = res.wall_s
        meta["n_episodes"] = res.n_episodes
        # where the episodes ran: kind (inline, processes, ray), workers, nodes, Ray's address
        meta["executor"] = to_jsonable(res.executor)
        meta["n_errors"] = sum(1 for r in res.rows if r.error)
    return meta


def summarise(rows: Sequence[ResultRow]) -> dict[tuple[str, str], dict[str, Any]]:
    """(profile, controller) → :func:`~agents.evaluation.metrics.aggregate` of its rows (errors left out),
    plus ``role``, ``kind``, ``eps`` and ``force_d_n``."""
    groups: dict[tuple[str, str], list[ResultRow]] = {}
    for r in rows:
        groups.setdefault((r.profile, r.controller), []).append(r)
    out = {}
    for k, rs in groups.items():
        ok = [r for r in rs if not r.error]
        agg = aggregate(ok)
        agg["errors"] = len(rs) - len(ok)
        first = rs[0]
        agg.update(
            role=first.role,
            kind=first.kind,
            eps=first.eps,
            force_d_n=next((r.force_d_n for r in ok if r.force_d_n), None),
            selected_from=first.selected_from,
        )
        out[k] = agg
    return out


def _m(agg: Mapping[str, Any] | None, key: str) -> float | None:
    if not agg or not agg.get(key):
        return None
    return agg[key]["mean"]


def _f(v: float | None, nd: int = 2) -> str:
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{nd}f}"


def _g(v: float | None, sig: int = 3) -> str:
    if v is None or not math.isfinite(v):
        return "—"
    if v == 0:
        return "0"
    if abs(v) >= 1e-3:
        nd = max(0, sig - 1 - math.floor(math.log10(abs(v))))
        return f"{v:.{nd}f}"
    return f"{v:.{sig - 1}e}"


def _pct(v: float | None) -> str:
    return "—" if v is None else f"{v:+.1f} %"


def _var_cell(agg: Mapping[str, Any] | None) -> str:
    v = agg.get("var_n2") if agg else None
    if not v:
        return "—"
    s = _g(v["mean"])
    if v.get("std") is not None:
        s += f" ± {_g(v['std'], 2)} [±{_g(v['ci95'], 2)}]"
    return s


def _eps_cell(agg: Mapping[str, Any], label: str) -> str:
    if agg.get("kind") == "fixed" and agg.get("eps") is not None:
        e = f"{agg['eps']:g}"
        if agg.get("role") in ("best_eps", "best_gains"):
            return f"{label} → {agg.get('selected_from') or 'eps=' + e}"
        return e
    em = _m(agg, "eps_mean")
    return f"{label} (ε̄ {em:.3f})" if em is not None else label


def _table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    out = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


# ----------------------------------------------------------------------------------------------
# report sections
# ----------------------------------------------------------------------------------------------


def _ordered_controllers(res: EvalResult) -> list[str]:
    return [c.label for c in res.controllers]


def _paper_table(prof: str, summ: Mapping[tuple[str, str], dict], labels: Sequence[str]) -> str:
    info = PAPER_EXPERIMENTS[prof]
    paper_rows = {r.eps: r for r in info.published}
    ref = summ.get((prof, "eps=0"))
    ref_var = _m(ref, "var_n2")
    head = [
        "ε",
        "mean N",
        "min N",
        "max N",
        "variance N² (Δ vs ε=0)",
        "± std [95 % CI]",
        "paper mean",
        "paper min",
        "paper max",
        "paper variance (Δ)",
    ]
    body = []
    shown_paper: set[float] = set()
    for lab in labels:
        agg = summ.get((prof, lab))
        if agg is None or agg.get("role") == "grid":
            continue
        v = _m(agg, "var_n2")
        var = agg.get("var_n2")
        spread = (
            f"± {_g(var['std'], 2)} [±{_g(var['ci95'], 2)}]"
            if var and var.get("std") is not None
            else "—"
        )
        d = pct_change(v, ref_var)
        cell = f"{_g(v)}" + (f" ({d:+.2f} %)" if d is not None and lab != "eps=0" else "")
        if agg.get("terminated"):
            cell += f" ⚠ {agg['terminated']}/{agg['n']} terminated"
        pr = None
        if agg.get("kind") == "fixed" and agg.get("role") in ("baseline", "reference"):
            pr = paper_rows.get(agg.get("eps"))
        if pr is not None:
            shown_paper.add(pr.eps)
            pd = (
                pr.change_pct
                if pr.change_pct is not None
                else pct_change(pr.var_n2, paper_rows[0.0].var_n2)
            )
            pv = f"{pr.var_n2:.4f}" + (f" ({pd:+.2f} %)" if pr.eps != 0.0 else "")
            if pr.change_pct is None and pr.eps != 0.0:
                pv = pv[:-1] + ", computed)"
            paper_cells = [f"{pr.mean_n:.1f}", f"{pr.min_n:.1f}", f"{pr.max_n:.1f}", pv]
        else:
            paper_cells = ["—"] * 4
        body.append(
            [
                _eps_cell(agg, lab),
                _f(_m(agg, "mean_n")),
                _f(_m(agg, "min_n")),
                _f(_m(agg, "max_n")),
                cell,
                spread,
                *paper_cells,
            ]
        )
    for e, pr in paper_rows.items():  # paper rows we did not run
        if e not in shown_paper:
            body.append(
                [
                    f"{e:g} (paper only)",
                    "—",
                    "—",
                    "—",
                    "—",
                    "—",
                    f"{pr.mean_n:.1f}",
                    f"{pr.min_n:.1f}",
                    f"{pr.max_n:.1f}",
                    f"{pr.var_n2:.4f}",
                ]
            )
    return (
        f"### {prof} — paper's {info.table} ({info.title}, F_d = {info.force_d_n:g} N)\n\n"
        + _table(head, body)
    )


def _table3(
    summ: Mapping[tuple[str, str], dict], profiles: Sequence[str], labels: Sequence[str]
) -> str:
    head = ["method", "F_d N", "band N", "rate"]
    body = [
        [f"{m.method} — paper", f"{m.force_d_n:g}", f"±{m.band_n:g}", f"±{m.rate_pct:g} %"]
        for m in TABLE_3
    ]
    for p in profiles:
        for lab in labels:
            agg = summ.get((p, lab))
            if agg is None or agg.get("role") == "grid":
                continue
            band, rate = _m(agg, "band_n"), _m(agg, "fluct_pct")
            fd = agg.get("force_d_n")
            body.append(
                [
                    f"ours: {p}, {_eps_cell(agg, lab) if agg.get('kind') != 'fixed' or agg.get('role') in ('best_eps', 'best_gains') else 'ε = ' + _eps_cell(agg, lab)}",
                    _f(fd, 1) if fd else "—",
                    f"±{_f(band)}" if band is not None else "—",
                    f"±{_f(rate, 1)} %" if rate is not None else "—",
                ]
            )
    return (
        "### Fluctuation rate — paper's Table 3 (force band / F_d)\n\n"
        "Band = ±(max − min)/2 of the counted samples, seed mean; rate = band / F_d.\n\n"
        + _table(head, body)
    )


def _comparison(prof: str, summ: Mapping[tuple[str, str], dict], labels: Sequence[str]) -> str:
    head = [
        "controller",
        "ε",
        "mean N",
        "min N",
        "max N",
        "variance N² ± std [95 % CI]",
        "Δvar vs ε=0",
        "Δvar vs best ε",
        "fluct.",
        "RMS err N",
        "var convex N²",
        "var concave N²",
        "no contact s",
        "peak N",
        "terminated",
    ]
    ref = _m(summ.get((prof, "eps=0")), "var_n2")
    best = _m(summ.get((prof, "best-eps[oracle]")), "var_n2")
    if best is None:
        best = _m(summ.get((prof, "best-eps[validation]")), "var_n2")
    body = []
    for lab in labels:
        agg = summ.get((prof, lab))
        if agg is None:
            continue
        v = _m(agg, "var_n2")
        fl = _m(agg, "fluct_pct")
        if agg.get("kind") == "fixed":
            eps_txt = f"{agg['eps']:g}" if agg.get("eps") is not None else "—"
            sel = agg.get("selected_from") or ""
            if "," in sel:  # gain multipliers too
                eps_txt += f" ({sel.partition(',')[2]})"
        else:
            em, mv = _m(agg, "eps_mean"), _m(agg, "eps_change_per_s")
            eps_txt = f"ε̄ {em:.3f}" if em is not None else "—"
            if em is not None and mv is not None:
                eps_txt += f", Σ|Δε| {mv:.2f}/s"
        body.append(
            [
                lab,
                eps_txt,
                _f(_m(agg, "mean_n")),
                _f(_m(agg, "min_n")),
                _f(_m(agg, "max_n")),
                _var_cell(agg),
                "ref." if lab == "eps=0" else _pct(pct_change(v, ref)),
                _pct(pct_change(v, best)),
                f"±{fl:.1f} %" if fl is not None else "—",
                _g(_m(agg, "rms_err_n")),
                _g(_m(agg, "var_convex_n2")),
                _g(_m(agg, "var_concave_n2")),
                _f(_m(agg, "contact_loss_s")),
                _f(_m(agg, "peak_force_n")),
                f"{agg['terminated']}/{agg['n']}"
                + (f" ({agg['errors']} errors)" if agg["errors"] else ""),
            ]
        )
    return f"### {prof}\n\n" + _table(head, body)


def _matrix(
    profiles: Sequence[str], summ: Mapping[tuple[str, str], dict], labels: Sequence[str]
) -> str:
    head = ["profile", *labels]
    body = []
    for p in profiles:
        cells = [p]
        for lab in labels:
            agg = summ.get((p, lab))
            cell = _g(_m(agg, "var_n2"))
            if agg and agg.get("terminated"):
                cell += f" ⚠{agg['terminated']}"
            cells.append(cell)
        body.append(cells)
    return "### Variance N² per profile (seed mean; ⚠k = k safety terminations)\n\n" + _table(
        head, body
    )


def _across(
    profiles: Sequence[str], summ: Mapping[tuple[str, str], dict], labels: Sequence[str]
) -> str:
    head = [
        "controller",
        "profiles",
        "mean var/F_d² ×1e4",
        "geo-mean var ratio vs ε=0",
        "geo-mean var ratio vs best ε",
        "better than ε=0",
        "better than best ε",
        "terminated",
        "no contact s (total)",
    ]
    body = []
    for lab in labels:
        norm, ratios, ratios_b, wins0, winsb, term, n, loss = [], [], [], 0, 0, 0, 0, 0.0
        for p in profiles:
            agg = summ.get((p, lab))
            if agg is None:
                continue
            n += 1
            v = _m(agg, "var_n2")
            term += agg.get("terminated", 0)
            loss += _m(agg, "contact_loss_s") or 0.0
            fd = agg.get("force_d_n")
            if v is not None and fd:
                norm.append(v / fd**2)
            r0 = _m(summ.get((p, EPS0)), "var_n2")
            rb = next((x for x in (_m(summ.get((p, b)), "var_n2") for b in BEST_FIXED) if x), None)
            if v is not None and r0:
                ratios.append(v / r0)
                wins0 += v < r0
            if v is not None and rb:
                ratios_b.append(v / rb)
                winsb += v < rb
        if not n:
            continue
        body.append(
            [
                lab,
                str(n),
                _g(float(np.mean(norm)) * 1e4) if norm else "—",
                _g(geo_mean(ratios)),
                _g(geo_mean(ratios_b)),
                f"{wins0}/{n}",
                f"{winsb}/{n}",
                str(term),
                _f(loss),
            ]
        )
    return f"### Across the {len(profiles)} profiles\n\n" + _table(head, body)


def _grid_section(
    res: EvalResult, summ: Mapping[tuple[str, str], dict], profiles: Sequence[str]
) -> str:
    grid_rows = [
        r for r in res.rows if r.kind == "fixed" and r.role in ("grid", "baseline", "reference")
    ]
    if not any(r.role == "grid" for r in res.rows):
        return ""
    out = ["## Fixed-gain grid search (variance N², seed mean)"]
    for p in profiles:
        pts: dict[tuple[float, str], float] = {}
        for r in grid_rows:
            if r.profile != p:
                continue
            g = _gains_label(r)
            agg = summ.get((p, r.controller))
            pts[(r.eps, g)] = _m(agg, "var_n2")
        gains = sorted({k[1] for k in pts})
        epss = sorted({k[0] for k in pts})
        body = [[f"{e:g}", *(_g(pts.get((e, g))) for g in gains)] for e in epss]
        out.append(f"### {p}\n\n" + _table(["ε", *gains], body))
    return "\n\n".join(out)


def _at_edge(res: EvalResult, cfg: EvalConfig) -> list[str]:
    """'<profile> (ε = x)' where best-eps[oracle] is the largest or smallest searched ε > 0."""
    eps_set = sorted(
        {p.eps for p in cfg.grid if p.unit_gains}
        | {c.point.eps for c in res.controllers if c.point is not None and c.point.unit_gains}
    )
    if len(eps_set) < 3:
        return []
    out = []
    for prof, sel in (res.selections.get("best-eps[oracle]") or {}).items():
        e = sel["point"].eps
        if e == eps_set[-1]:
            out.append(f"{prof} (ε = {e:g}, the largest tried)")
    return out


def _gains_label(r: ResultRow) -> str:
    return gains_label(r.kp_scale, r.ki_scale, r.kd_scale)


def _render(
    res: EvalResult, cfg: EvalConfig, meta: Mapping[str, Any], plots: Sequence[Path], out: Path
) -> str:
    summ = summarise(res.rows)
    labels = _ordered_controllers(res)
    profiles = [p.name for p in cfg.profiles]
    lines: list[str] = ["# SurfTrack evaluation report", ""]
    git = meta.get("git", {})
    lines += [
        f"- command: `{meta.get('command', '')}`",
        f"- created {meta.get('created')} · git {str(git.get('commit') or 'n/a')[:10]}"
        + (" (uncommitted changes)" if git.get("dirty") else "")
        + f" · surftrack {meta['versions'].get('surftrack')} · wall {res.wall_s:.0f} s for "
        f"{res.n_episodes} episodes ({_where(res.executor, cfg.jobs)})",
        f"- seeds: {', '.join(map(str, cfg.seeds))}; env kwargs: "
        f"`{json.dumps(to_jsonable(cfg.env_kwargs)) if cfg.env_kwargs else 'defaults'}` (paper settings: "
        "exp2's F_d and gains for exp2, exp1's for every other profile)",
        "- statistics: measured normal force, track phase only, samples whose x_d lies outside the "
        "profile's trim windows (the paper's excluded approach and separation data); variance = "
        "population variance of one episode; table values are seed means (± sample std over seeds "
        "[± 95 % CI half-width]); Δvar = change of the seed-mean variance, the paper's sign "
        "(−60 % = 60 % lower). Convex/concave variances: samples whose contact point is on the region; "
        "peak = largest measured force of the whole episode (touchdown and lift-off included); "
        "no contact = counted samples without engine contact.",
    ]
    best_src = (
        "the ε grid and the --eps baselines" if cfg.grid else "the --eps baselines only (no --grid)"
    )
    if "oracle" in cfg.select:
        lines.append(
            f"- **best-eps[oracle]**: per profile, the fixed ε (paper gains) with the lowest seed-mean "
            f"variance among {best_src}, chosen on the same episodes it is scored on — an oracle "
            "upper bound for any fixed ε, not a fair held-out baseline."
            + (
                " **best-eps+gains[oracle]** also searches the gain multipliers."
                if any(c.label == "best-eps+gains[oracle]" for c in res.controllers)
                else ""
            )
        )
    edge = _at_edge(res, cfg)
    if edge:
        lines.append(
            "- ⚠ the best fixed setting lies on the edge of the searched set for "
            + ", ".join(edge)
            + ": widen --eps/--grid to find the true optimum."
        )
    if "validation" in cfg.select:
        picks = ", ".join(
            f"{k} = {v['point'].label} (var/F_d² {v['score_var_over_fd2']:.3g})"
            for k, v in res.selections.items()
            if k.endswith("[validation]")
        )
        lines.append(
            f"- **validation selection**: one fixed setting for all profiles, chosen on "
            f"{len(cfg.val_profiles)} validation profiles × seeds {cfg.val_seeds} by the lowest mean "
            f"variance/F_d²: {picks or 'none (no candidates ran)'}."
        )
    errors = [r for r in res.rows if r.error]
    lines.append("")
    paper_profs = [p for p in profiles if p in ("exp1", "exp2")]
    if paper_profs:
        lines += ["## The paper's tables, ours beside the paper's", ""]
        for p in paper_profs:
            lines += [_paper_table(p, summ, labels), ""]
    t3_profs = profiles if len(profiles) <= 4 else paper_profs
    if t3_profs:
        lines += [_table3(summ, t3_profs, labels), ""]
    lines += ["## All controllers", ""]
    if len(profiles) <= 4:
        for p in profiles:
            lines += [_comparison(p, summ, labels), ""]
    else:
        for p in paper_profs:
            lines += [_comparison(p, summ, labels), ""]
        lines += [_matrix(profiles, summ, labels), ""]
    if len(profiles) > 1:
        lines += [_across(profiles, summ, labels), ""]
    g = _grid_section(res, summ, profiles)
    if g:
        lines += [g, ""]
    if errors:
        lines += ["## Failed episodes", ""]
        lines += [f"- {r.profile} · {r.controller} · seed {r.seed}: {r.error}" for r in errors[:50]]
        lines.append("")
    lines += ["## Files", ""]
    lines += ["- `results.json`, `results.csv`: one row per controller × profile × seed"]
    lines += plot_file_lines(plots, out)
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------------------------
# files
# ----------------------------------------------------------------------------------------------


def _csv_text(rows: Sequence[Mapping[str, Any]]) -> str:
    cols = list(ROW_KEYS)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in cols})
    return buf.getvalue()


def _plots(res: EvalResult, cfg: EvalConfig, out: Path) -> list[Path]:
    from .pipeline import _safe
    from .plots import plot_force_vs_x, plot_gains_vs_x, plot_rows

    summ = summarise(res.rows)
    labels = _ordered_controllers(res)
    pdir = out / "plots"
    paths: list[Path] = []
    for prof in cfg.profiles:
        p = prof.name
        traces = {lab: res.traces[(p, lab)] for lab in labels if (p, lab) in res.traces}
        stats = {lab: {"var_n2": _m(summ.get((p, lab)), "var_n2")} for lab in traces}
        fd = next((summ[(p, lab)]["force_d_n"] for lab in labels if (p, lab) in summ), None)
        path = pdir / f"force_vs_x_{_safe(p)}.png"
        r = plot_force_vs_x(traces, prof, fd, path, stats, n_seeds=len(cfg.seeds))
        if r:
            paths.append(r)
        tuned = {
            lab: tr for lab, tr in traces.items() if summ.get((p, lab), {}).get("kind") != "fixed"
        }
        r = plot_gains_vs_x(tuned, prof, pdir / f"gains_vs_x_{_safe(p)}.png")
        if r:
            paths.append(r)
    settings = str(cfg.env_kwargs.get("settings", "auto"))
    paths += plot_rows(res.rows, labels, [p.name for p in cfg.profiles], pdir, settings)
    return paths


def clear_outputs(out: Path) -> None:
    """Remove the final files of a previous run in `out` (so an interrupted run cannot leave a
    stale report that looks complete)."""
    for name in FINAL_FILES:
        p = out / name
        if p.exists():
            log.warning("removing the previous %s", p)
            p.unlink()


def write_outputs(
    res: EvalResult, cfg: EvalConfig, meta: dict[str, Any], out: Path
) -> dict[str, Path]:
    """Write plots, results.csv, results.json and (last) report.md into `out`; return the paths."""
    out.mkdir(parents=True, exist_ok=True)
    try:
        plots = _plots(res, cfg, out)
    except Exception:  # a plotting problem must not lose the numbers
        log.exception("plotting failed; writing the results without plots")
        plots = []
    rows = [to_jsonable(r) for r in res.rows]
    paths = {"csv": out / "results.csv", "json": out / "results.json", "report": out / "report.md"}
    atomic_write_text(paths["csv"], _csv_text(rows))
    doc = {"meta": to_jsonable(meta), "rows": rows, "validation_rows": to_jsonable(res.val_rows)}
    atomic_write_text(paths["json"], json.dumps(doc, indent=1, allow_nan=False) + "\n")
    atomic_write_text(paths["report"], _render(res, cfg, meta, plots, out))
    for i, p in enumerate(plots):
        paths[f"plot{i}"] = p
    return paths
