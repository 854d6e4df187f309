"""Identify the cell: fit its unknowns to the paper's fifteen numbers (agents/identification.py).

    python benchmarks/identify.py --jobs 2 [--trials 240] [--seeds 2] [--out runs/identify]
    python benchmarks/identify.py --jobs 2 --out runs/identify            # resumes the study
    python benchmarks/identify.py --jobs 2 --out runs/identify --trials 0  # re-confirm, re-report

Optuna's TPE sampler (multivariate, categorical choices included) on SQLite storage
(``OUT/identify.db``, resumable: a second run continues the study), as many candidates at a
time with their episodes on the project's executor (``--jobs N`` spawned processes, or ``--ray
[ADDRESS]`` a Ray cluster; agents/pools.py), on the servo plant (``--plant``). Every
candidate runs the paper's five runs (exp1 ε 0, 0.12; exp2 ε 0, 0.15, 0.5) with ``--seeds``
seeds. Then the ``--top`` best are re-run with ``--confirm-seeds`` seeds; the plausible cells are
the confirmed ones within ``PLAUSIBLE_MARGIN`` × the best confirmed cost. Ctrl-C keeps every
finished candidate (the unfinished ones are marked failed) and writes the report of what is there.

Writes ``OUT/identification.json`` (every candidate, the confirmed ones, the best fit's 15
residuals, the plausible set) and ``OUT/identification.md`` (the tables of docs/physics.md).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import shlex
import sys
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from agents.identification import (  # noqa: E402
    PAPER,
    PLAUSIBLE_MARGIN,
    SEARCH_SPACE,
    cost,
    plausible,
    run_job,
)
from agents.pools import (  # noqa: E402
    ExecutorError,
    add_executor_arguments,
    open_executor,
    spec_from_args,
)
from surftrack_env.common.cli import sigterm_as_interrupt  # noqa: E402
from surftrack_env.common.files import atomic_write_text  # noqa: E402

log = logging.getLogger("identify")

SETTINGS = list(PAPER)  # the five runs; exp2's are the long ones


def _parse_fix(text: str) -> dict[str, Any]:
    """``--fix name=value,...`` → the pinned unknowns (values cast to their kind)."""
    out: dict[str, Any] = {}
    for item in filter(None, (t.strip() for t in text.split(","))):
        name, sep, value = item.partition("=")
        p = SEARCH_SPACE.get(name.strip())
        if not sep or p is None:
            raise ValueError(
                f"--fix {item!r}: give NAME=VALUE with NAME one of {', '.join(SEARCH_SPACE)}"
            )
        if p.kind == "cat":
            match = [c for c in p.choices if str(c) == value.strip() or repr(c) == value.strip()]
            if not match:
                raise ValueError(f"--fix {name}: one of {p.choices}, got {value!r}")
            out[name] = match[0]
        else:
            v = float(value)
            if not p.low <= v <= p.high:
                raise ValueError(f"--fix {name}: in [{p.low:g}, {p.high:g}], got {v:g}")
            out[name] = int(v) if p.kind == "int" else v
    return out


def _suggest(trial: Any, fixed: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = dict(fixed)
    for name, p in SEARCH_SPACE.items():
        if name in fixed:
            continue
        if p.kind == "float":
            out[name] = trial.suggest_float(name, p.low, p.high, log=p.log)
        elif p.kind == "int":
            out[name] = trial.suggest_int(name, int(p.low), int(p.high))
        else:
            out[name] = trial.suggest_categorical(name, list(p.choices))
    return out


def _evaluate(ex: Any, candidates: list[dict[str, Any]], seeds: list[int], plant: str) -> list:
    """Every candidate's five runs × `seeds` on the executor (one task an episode): one
    :func:`cost` each."""
    jobs = [(c, exp, eps, s, plant) for c in candidates for (exp, eps) in SETTINGS for s in seeds]
    results = ex.map(run_job, jobs)
    out = []
    n = len(SETTINGS) * len(seeds)
    for i, _c in enumerate(candidates):
        chunk = results[i * n : (i + 1) * n]
        stats = {
            key: chunk[k * len(seeds) : (k + 1) * len(seeds)] for k, key in enumerate(SETTINGS)
        }
        res = cost(stats)
        res["terminated"] = sum(bool(r.get("terminated")) for r in chunk)
        out.append(res)
    return out


#: θ_c's measured weight in (FK and φ, eq. 16's x_c, eq. 28's base): every combination
THETA_CHOICES = [(a, b, c) for a in (0.0, 1.0) for b in (0.0, 1.0) for c in (0.0, 1.0)]


def _theta_table(ex: Any, best: dict[str, Any], seeds: list[int], args: Any) -> list[dict]:
    """The paper's table on the best cell under every θ_c choice (the rest of the cell kept)."""
    log.info("the paper's table on the best cell for each of %d θ_c choices", len(THETA_CHOICES))
    cands = [dict(best, theta_fk=a, theta_x16=b, theta_base=c) for a, b, c in THETA_CHOICES]
    rows = []
    for w, res in zip(THETA_CHOICES, _evaluate(ex, cands, seeds, args.plant), strict=True):
        rows.append({"theta_c": list(w), "cost": res["cost"], "sim": res["sim"],
                     "terminated": res["terminated"]})  # fmt: skip
    return rows


def _coverage_markdown(trials: list[dict[str, Any]], fixed: dict[str, Any]) -> str:
    """What the search sampled of each unknown: the range or the count of each choice."""
    lines = ["", f"What the search sampled ({len(trials)} candidates):", ""]
    lines += ["| unknown | range | sampled |", "|---|---|---|"]
    for name, p in SEARCH_SPACE.items():
        vals = [t["params"][name] for t in trials if name in t["params"]]
        if name in fixed:
            lines.append(f"| {name} | — | fixed at {fixed[name]} |")
        elif p.kind == "cat":
            counts = ", ".join(f"{c}: {sum(v == c for v in vals)}" for c in p.choices)
            lines.append(f"| {name} | {' / '.join(map(str, p.choices))} | {counts} |")
        else:
            lines.append(f"| {name} | {p.low:g}–{p.high:g} | {min(vals):.3g}–{max(vals):.3g} |")
    return "\n".join(lines) + "\n"


def _theta_markdown(rows: list[dict]) -> str:
    if not rows:
        return ""
    names = [f"{e}_eps{x:g}" for e, x in PAPER]
    lines = [
        "",
        "The paper's table on the best cell for each θ_c choice (measured weight in FK and φ, "
        "eq. 16's x_c, eq. 28's base; variance N², seed mean):",
        "",
        "| θ_c (fk, x16, base) | cost | " + " | ".join(names) + " | terminated |",
        "|---|---|" + "---|" * len(names) + "---|",
        "| paper | 0 | " + " | ".join(f"{v[0]:.4f}" for v in PAPER.values()) + " | 0 |",
    ]
    for r in rows:
        w = ", ".join(f"{x:g}" for x in r["theta_c"])
        vals = " | ".join(f"{r['sim'][n + '_var']:.4f}" for n in names)
        lines.append(f"| ({w}) | {r['cost']:.3f} | {vals} | {r['terminated']} |")
    return "\n".join(lines) + "\n"


def _markdown(best: dict[str, Any], confirmed: list[dict[str, Any]], plaus: list, n: int) -> str:
    lines = [
        f"Best fit (cost {best['cost']:.3f} on {best['seeds']} seeds; {n} candidates searched):",
        "",
        "| unknown | value | range | source |",
        "|---|---|---|---|",
    ]
    for name, p in SEARCH_SPACE.items():
        v = best["params"][name]
        rng = f"{p.low:g}–{p.high:g}" if p.kind != "cat" else " / ".join(map(str, p.choices))
        val = f"{v:.3g}" if isinstance(v, float) else str(v)
        lines.append(f"| {name} | {val} | {rng} | {p.source} |")
    lines += [
        "",
        "| number | paper | fit | residual |",
        "|---|---|---|---|",
    ]
    for (exp, eps), (v_p, lo_p, hi_p) in PAPER.items():
        name = f"{exp}_eps{eps:g}"
        s, r = best["sim"], best["residuals"]
        lines.append(
            f"| {exp} ε {eps:g} variance N² | {v_p:.4f} | {s[name + '_var']:.4f} | "
            f"ln ratio {r[name + '_lnvar']:+.2f} (×{math.exp(r[name + '_lnvar']):.2f}) |"
        )
        for edge, paper_v in (("min", lo_p), ("max", hi_p)):
            lines.append(
                f"| {exp} ε {eps:g} {edge} N | {paper_v:.1f} | {s[name + '_' + edge]:.2f} | "
                f"{s[name + '_' + edge] - paper_v:+.2f} N ({r[name + '_' + edge]:+.2f} band) |"
            )
    lines += [
        "",
        f"Plausible cells (confirmed cost ≤ {PLAUSIBLE_MARGIN} × the best): {len(plaus)} of "
        f"{len(confirmed)} confirmed.",
        "",
        "| cost | " + " | ".join(SEARCH_SPACE) + " |",
        "|---|" + "---|" * len(SEARCH_SPACE),
    ]
    for c in plaus:
        vals = [
            f"{c['params'][k]:.3g}" if isinstance(c["params"][k], float) else str(c["params"][k])
            for k in SEARCH_SPACE
        ]
        lines.append(f"| {c['cost']:.3f} | " + " | ".join(vals) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="runs/identify", help="output folder (the study lives here)")
    ap.add_argument("--trials", type=int, default=240, help="candidates to add to the study")
    ap.add_argument("--seeds", type=int, default=2, help="episode seeds per candidate")
    ap.add_argument("--top", type=int, default=12, help="candidates re-run with more seeds")
    ap.add_argument("--confirm-seeds", type=int, default=5, help="seeds of the confirmation")
    ap.add_argument("--plant", choices=("servo", "pybullet"), default="servo")
    ap.add_argument(
        "--no-theta-table",
        action="store_true",
        help="skip the paper's table of the best cell under each θ_c choice (8 × 25 episodes)",
    )
    ap.add_argument("--sampler-seed", type=int, default=0, help="TPE's seed")
    ap.add_argument(
        "--fix",
        default="",
        help="pin unknowns, e.g. theta_fk=0.0,theta_x16=0.0,theta_base=0.0 (a study of its own: "
        "a family of the categorical choices searched on its own)",
    )
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_executor_arguments(ap, default_jobs=2)
    args = ap.parse_args(argv)
    if args.trials < 0 or args.seeds < 1 or args.jobs < 1 or args.top < 1:
        ap.error("--trials ≥ 0, --seeds, --jobs and --top ≥ 1")
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    import optuna
    from tqdm import tqdm

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    storage = f"sqlite:///{(out / 'identify.db').resolve()}"
    import warnings

    with warnings.catch_warnings():  # multivariate/group are "experimental" in Optuna's words
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        sampler = optuna.samplers.TPESampler(
            seed=args.sampler_seed, multivariate=True, group=True, n_startup_trials=24
        )
    try:
        fixed = _parse_fix(args.fix)
    except ValueError as exc:
        print(f"identify.py: error: {exc}", file=sys.stderr)
        return 2
    name = "identify" + "".join(f"-{k}={v}" for k, v in sorted(fixed.items()))
    study = optuna.create_study(
        study_name=name, storage=storage, sampler=sampler, load_if_exists=True
    )
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        study.tell(t.number, state=optuna.trial.TrialState.FAIL)  # interrupted last time
    seeds = list(range(args.seeds))
    try:
        ex = open_executor(spec_from_args(args))
    except ExecutorError as exc:
        print(f"identify.py: error: {exc}", file=sys.stderr)
        return 2
    batch_size = max(1, ex.workers)
    failed = False
    t0 = time.perf_counter()
    pending: list[Any] = []
    with sigterm_as_interrupt():  # a kill keeps the finished candidates, as Ctrl-C does
        try:
            bar = tqdm(total=args.trials, desc="identify", disable=args.no_progress)
            done = 0
            while done < args.trials:
                batch = min(batch_size, args.trials - done)
                pending = [study.ask() for _ in range(batch)]
                cands = [_suggest(t, fixed) for t in pending]
                for t, res in zip(pending, _evaluate(ex, cands, seeds, args.plant), strict=True):
                    for k in ("residuals", "sim"):
                        t.set_user_attr(k, res[k])
                    t.set_user_attr("terminated", res["terminated"])
                    study.tell(t, res["cost"])
                pending = []
                done += batch
                bar.update(batch)
                bar.set_postfix(best=f"{study.best_value:.3f}")
            bar.close()
            complete = [
                t
                for t in study.get_trials(deepcopy=False)
                if t.state == optuna.trial.TrialState.COMPLETE
            ]
            top = sorted(complete, key=lambda t: t.value)[: args.top]
            log.info("confirming the %d best with %d seeds", len(top), args.confirm_seeds)
            conf_seeds = list(range(100, 100 + args.confirm_seeds))
            cands = [{**fixed, **t.params} for t in top]
            confirmed = [
                {"trial": t.number, "search_cost": t.value, "params": {**fixed, **t.params}, **res,
                 "seeds": len(conf_seeds)}
                for t, res in zip(top, _evaluate(ex, cands, conf_seeds, args.plant), strict=True)
            ]  # fmt: skip
            best_params = min(confirmed, key=lambda c: c["cost"])["params"]
            theta_table = (
                [] if args.no_theta_table else _theta_table(ex, best_params, conf_seeds, args)
            )
        except KeyboardInterrupt:
            failed = True
            for t in pending:
                study.tell(t, state=optuna.trial.TrialState.FAIL)
            log.warning("interrupted: the finished candidates are in %s", out / "identify.db")
            return 130
        finally:
            provenance = ex.provenance
            ex.close(failed)
    plaus = plausible(confirmed)
    best = plaus[0]
    all_trials = [
        {"trial": t.number, "cost": t.value, "params": {**fixed, **t.params}, **t.user_attrs}
        for t in complete
    ]
    doc = {
        "kind": "identification",
        "command": shlex.join(["python", "benchmarks/identify.py", *(argv or sys.argv[1:])]),
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "objective": "mean ln²(var_sim/var_paper) + mean ((edge_sim − edge_paper)/band_paper)²",
        "study": name,
        "fixed": fixed,
        "plant": args.plant,
        "executor": provenance,
        "seeds": args.seeds,
        "confirm_seeds": args.confirm_seeds,
        "plausible_margin": PLAUSIBLE_MARGIN,
        "n_trials": len(complete),
        "wall_s": time.perf_counter() - t0,
        "best": best,
        "confirmed": confirmed,
        "plausible": plaus,
        "theta_table": theta_table,
        "trials": all_trials,
    }
    atomic_write_text(out / "identification.json", json.dumps(doc, indent=1, default=str))
    text = (
        _markdown(best, confirmed, plaus, len(complete))
        + _coverage_markdown(all_trials, fixed)
        + _theta_markdown(theta_table)
    )
    atomic_write_text(out / "identification.md", text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
