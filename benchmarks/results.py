"""docs/results.md from run folders: every measured headline with its command and date, none typed
by hand.

    python benchmarks/results.py RUN... > docs/results.md

Each RUN is a folder or a JSON file that one of the project's commands wrote:

- an evaluation folder (``train/evaluate.py --out RUN``, ``train/main_job.py``'s ``eval/``):
  ``results.json`` (:mod:`agents.evaluation.report`: ``meta`` with the command, date, git, platform; one row
  per profile × controller × seed) → the tuners against the baselines, per profile;
- the speed benchmark (``python -m surftrack_env.bench --json FILE``) → cycles per second per
  plant, real-time factor, the engine alone, peak memory;
- the base-install check (``RESULTS_JSON=FILE .ci/base_install_check``, kind ``base_install``);
- any other JSON document with a ``"kind"`` (a cell identification, a cluster benchmark, a soak …):
  rendered by the renderer registered for that kind (:func:`renderer`), else as a table of its
  numbers. A new kind needs no change here to appear; a nicer table is one decorated function.

A folder holding no ``results.json`` contributes every ``*.json`` in it that has a ``"kind"``. The
date is the document's (``meta.created`` / ``created``), else the file's modification time (said
so); the command is the document's (``meta.command`` / ``command``), else the one that writes that
kind of file (said so). Sections come in a fixed order of kinds, then by date.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import logging
import math
import shlex
import sys
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

log = logging.getLogger("results")

#: Order of the sections by kind (others follow, by date).
KIND_ORDER = (
    "evaluation",
    "cells_evaluation",
    "bench",
    "base_install",
    "identification",
    "cluster_bench",
    "soak",
)
TITLES = {
    "evaluation": "Tuners against the baselines",
    "cells_evaluation": "Tuners across cells, against the engineer's choice",
    "bench": "Speed of the simulated cell",
    "base_install": "The base install (robot PC): driver dry run against the virtual cell",
    "identification": "Cell identification",
    "cluster_bench": "Cluster benchmark",
    "soak": "Soak of the virtual cell",
}
#: The command that writes each kind, shown when a document does not record its own.
WRITERS = {
    "bench": "python -m surftrack_env.bench --json {path}",
    "base_install": "RESULTS_JSON={path} .ci/base_install_check",
}


class ResultsError(ValueError):
    """A RUN that is neither a run folder nor a JSON document of a known shape."""


@dataclass(frozen=True)
class Run:
    """One measurement: its kind, its document, where it came from, its command and date."""

    kind: str
    doc: Mapping[str, Any]
    path: Path
    command: str
    command_recorded: bool
    created: str
    created_recorded: bool


_RENDERERS: dict[str, Callable[[Run], list[str]]] = {}


def renderer(kind: str) -> Callable[[Callable[[Run], list[str]]], Callable[[Run], list[str]]]:
    """Register the Markdown lines of a section for documents of ``kind``."""

    def register(fn: Callable[[Run], list[str]]) -> Callable[[Run], list[str]]:
        _RENDERERS[kind] = fn
        return fn

    return register


# ---------------------------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------------------------


def _mtime(path: Path) -> str:
    t = dt.datetime.fromtimestamp(path.stat().st_mtime, tz=dt.timezone.utc)
    return t.isoformat(timespec="seconds")


def _read(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ResultsError(f"{path}: cannot read it as JSON ({exc})") from None


def _kind_of(doc: Any, path: Path) -> str | None:
    if not isinstance(doc, Mapping):
        return None
    if isinstance(doc.get("kind"), str):
        return doc["kind"]
    if isinstance(doc.get("meta"), Mapping) and isinstance(doc.get("rows"), list):
        # an evaluation across cells written before it recorded its kind has its draws in meta
        return "cells_evaluation" if "cells" in doc["meta"] else "evaluation"
    if isinstance(doc.get("plants"), Mapping) or "env_cycles_per_s" in doc:
        return "bench"  # a bench --json written before it recorded its kind
    return None


def _run(kind: str, doc: Mapping[str, Any], path: Path) -> Run:
    meta = doc.get("meta") if isinstance(doc.get("meta"), Mapping) else doc
    command = meta.get("command")
    created = meta.get("created")
    return Run(
        kind=kind,
        doc=doc,
        path=path,
        command=str(command) if command else WRITERS.get(kind, "(not recorded)").format(path=path),
        command_recorded=bool(command),
        created=str(created) if created else _mtime(path),
        created_recorded=bool(created),
    )


def load_runs(paths: Iterable[str | Path]) -> list[Run]:
    """The measurements in the given run folders and JSON files (module docstring).

    Raises:
        ResultsError: a path that does not exist, or a file or folder with no measurement.
    """
    runs: list[Run] = []
    for p in map(Path, paths):
        if p.is_dir():
            files = (
                [p / "results.json"] if (p / "results.json").exists() else sorted(p.glob("*.json"))
            )
            found = []
            for f in files:
                doc = _read(f)
                kind = _kind_of(doc, f)
                if kind is not None:
                    found.append(_run(kind, doc, f))
            if not found:
                raise ResultsError(f"{p}: no results.json and no *.json with a 'kind' in it")
            runs += found
        elif p.is_file():
            doc = _read(p)
            kind = _kind_of(doc, p)
            if kind is None:
                raise ResultsError(
                    f"{p}: not a measurement this page knows (no 'kind', not results.json or "
                    'bench JSON); add "kind": "<name>" to the document'
                )
            runs.append(_run(kind, doc, p))
        else:
            raise ResultsError(f"{p}: no such file or folder")
    return runs


# ---------------------------------------------------------------------------------------------
# formatting
# ---------------------------------------------------------------------------------------------


def _num(v: Any, digits: int = 3) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            return str(v)
        if v == 0:
            return "0"
        mag = math.floor(math.log10(abs(v)))
        return f"{v:.{max(0, digits - 1 - mag)}f}" if -4 < mag < 6 else f"{v:.{digits}g}"
    return str(v)


def _table(header: list[str], rows: Iterable[Iterable[Any]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += [
        "| " + " | ".join(_num(c) if not isinstance(c, str) else c for c in r) + " |" for r in rows
    ]
    return out


def _flatten(doc: Any, prefix: str = "") -> Iterable[tuple[str, Any]]:
    if isinstance(doc, Mapping):
        for k, v in doc.items():
            if k in ("kind", "command", "created", "meta"):
                continue
            yield from _flatten(v, f"{prefix}{k}.")
    elif isinstance(doc, int | float | str | bool) and prefix:
        yield prefix.rstrip("."), doc


def _provenance(run: Run) -> list[str]:
    cmd = run.command if run.command_recorded else f"{run.command}  # the command that writes it"
    when = run.created if run.created_recorded else f"{run.created} (the file's time)"
    lines = ["```bash", cmd, "```", f"- measured: {when}; source: `{run.path}`"]
    meta = run.doc.get("meta") if isinstance(run.doc.get("meta"), Mapping) else run.doc
    extra = []
    git = meta.get("git")
    if isinstance(git, Mapping) and git.get("commit"):
        extra.append(f"git {str(git['commit'])[:10]}" + (" (dirty)" if git.get("dirty") else ""))
    elif isinstance(git, str):
        extra.append(f"git {git[:10]}")
    plat = meta.get("platform")
    if isinstance(plat, Mapping):
        plat = ", ".join(f"{v}" for v in plat.values() if isinstance(v, str | int | float))
    if plat:
        extra.append(str(plat))
    if extra:
        lines.append("- " + "; ".join(extra))
    return lines


@renderer("evaluation")
def _evaluation(run: Run) -> list[str]:
    rows = [r for r in run.doc.get("rows", []) if isinstance(r, Mapping)]
    groups: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for r in rows:
        groups.setdefault((str(r.get("profile")), str(r.get("controller"))), []).append(r)

    def mean(rs: list[Mapping[str, Any]], key: str) -> float | None:
        v = [float(r[key]) for r in rs if isinstance(r.get(key), int | float)]
        return sum(v) / len(v) if v else None

    profiles = list(dict.fromkeys(p for p, _ in groups))
    out = [
        f"{len(rows)} episodes: {len(profiles)} profiles × {len({c for _, c in groups})} "
        "controllers × seeds. Variance = population variance of the measured normal force over "
        "the track phase outside the trim windows, seed mean; Δ = change against ε = 0 with the "
        "paper's gains (the paper's sign: −60 % = 60 % lower).",
        "",
    ]
    body = []
    for (prof, ctrl), rs in groups.items():
        body.append(
            [
                prof,
                ctrl,
                str(rs[0].get("role", "")),
                len(rs),
                mean(rs, "mean_n"),
                mean(rs, "var_n2"),
                _pct(mean(rs, "var_change_vs_eps0_pct")),
                _pct(mean(rs, "var_change_vs_best_pct")),
                sum(bool(r.get("terminated")) for r in rs),
            ]
        )
    out += _table(
        [
            "profile",
            "controller",
            "role",
            "seeds",
            "mean F_n [N]",
            "var [N²]",
            "Δvar vs ε=0",
            "Δvar vs best fixed",
            "stopped",
        ],
        body,
    )
    return out


def _pct(v: float | None) -> str:
    return "—" if v is None else f"{v:+.1f} %"


@renderer("bench")
def _bench(run: Run) -> list[str]:
    d = run.doc
    plants = d.get("plants") if isinstance(d.get("plants"), Mapping) else {"": d}
    out = [
        f"SurfTrack-v0 ({d.get('realism', '?')} cell) on {d.get('profile', '?')}, fastest of "
        f"{d.get('reps', '?')} repetitions; control {_num(d.get('control_hz'))} Hz, physics "
        f"{_num(d.get('physics_hz'))} Hz.",
        "",
    ]
    body = [
        [
            name or "env",
            m.get("env_cycles_per_s"),
            m.get("env_us_per_cycle"),
            m.get("real_time_factor"),
            m.get("reset_wall_s"),
        ]
        for name, m in plants.items()
        if isinstance(m, Mapping)
    ]
    out += _table(["plant", "cycles/s", "µs/cycle", "real-time factor", "reset [s]"], body)
    rest = [
        (k, v)
        for k, v in _flatten({k: v for k, v in d.items() if k != "plants"})
        if not isinstance(v, str)
    ]
    if rest:
        out += ["", *_table(["figure", "value"], rest)]
    return out


@renderer("base_install")
def _base_install(run: Run) -> list[str]:
    d = run.doc
    runs = ", ".join(str(x) for x in d.get("dry_runs", [])) or "—"
    return [
        "`pip install .` (no extras) into a fresh venv, then `surftrack-virtual-cell --free-ports` "
        "and `surftrack-drive --dry-run --max-duration 1` against it with each gain source; the "
        "check fails if torch, Stable-Baselines3, optuna, tensorboard, cma, matplotlib or tqdm is "
        "installed, or if the driver imports agents/.",
        "",
        *_table(
            ["install [s]", "whole check [s]", "dry runs", "platform"],
            [[d.get("install_s"), d.get("total_s"), runs, str(d.get("platform", "—"))]],
        ),
    ]


@renderer("identification")
def _identification(run: Run) -> list[str]:
    d = run.doc
    best = d.get("best") or {}
    sim, res = best.get("sim", {}), best.get("residuals", {})
    fixed = d.get("fixed") or {}
    out = [
        f"The cell's unknowns fitted to the paper's 15 numbers (benchmarks/identify.py; "
        f"{d.get('n_trials', '?')} candidates on the {d.get('plant', '?')} plant, "
        f"{d.get('seeds', '?')} seeds each, the best re-run with {d.get('confirm_seeds', '?')}"
        + (f"; fixed: {', '.join(f'{k}={v}' for k, v in fixed.items())}" if fixed else "")
        + f"). Best cost {_num(best.get('cost'))}; plausible cells (≤ "
        f"{_num(d.get('plausible_margin'))} × the best): {len(d.get('plausible', []))}.",
        "",
    ]
    rows = []
    for name in sorted({k.rsplit("_", 1)[0] for k in sim}):
        rows.append(
            [
                name,
                sim.get(f"{name}_var"),
                res.get(f"{name}_lnvar"),
                sim.get(f"{name}_min"),
                sim.get(f"{name}_max"),
            ]
        )
    out += _table(["run", "var [N²]", "ln(var/paper)", "min [N]", "max [N]"], rows)
    params = best.get("params", {})
    if params:
        out += ["", *_table(["unknown", "best fit"], sorted(params.items()))]
    return out


@renderer("cells_evaluation")
def _cells_evaluation(run: Run) -> list[str]:
    meta = run.doc.get("meta") or {}
    summ = meta.get("summary") or {}
    cells = meta.get("cells") or []
    seeds = meta.get("seeds") or []
    n_parts = len(meta.get("profiles") or [])
    out = [
        f"{n_parts} parts × seeds {', '.join(map(str, seeds))} × the nominal cell and "
        f"{len(cells)} drawn cells ({meta.get('cell_set', '')}; "
        f"`train/evaluate.py --cells`, agents/evaluation/cells.py). Ratios: the controller's "
        "seed-mean variance over the reference's on the same part and cell, geo-mean (p95) over "
        "the drawn (part, cell) pairs; the last column on the nominal cell alone.",
        "",
    ]
    body = [
        [
            lab,
            m.get("geo_vs_engineer"),
            m.get("p95_vs_engineer"),
            m.get("geo_vs_oracle"),
            f"{m.get('terminated')}/{m.get('n_episodes')}",
            m.get("terminates_where_engineer_survives"),
            m.get("nominal_vs_best_eps"),
        ]
        for lab, m in summ.items()
        if m.get("n_pairs")
    ]
    out += _table(
        [
            "controller",
            "× engineer's choice",
            "p95 × engineer's",
            "× oracle[part,cell]",
            "stopped",
            "stops where the engineer's does not",
            "nominal × best-eps",
        ],
        body,
    )
    shares = meta.get("schedule_shares") or []
    if shares:
        out += ["", "Exported schedules against the policy they came from (share = ln(schedule "
                "ratio) / ln(policy ratio), both × the engineer's choice on the schedule's part):",
                ""]  # fmt: skip
        out += _table(
            ["schedule", "policy", "cells", "schedule ×", "policy ×", "share"],
            [
                [e.get("schedule"), e.get("policy"), where, *(
                    (e.get(where) or {}).get(k)
                    for k in ("schedule_vs_engineer", "policy_vs_engineer", "share"))]
                for e in shares
                for where in ("drawn", "nominal")
            ],
        )  # fmt: skip
    if cells:
        keys = ["label", "stiffness_scale", "cmd_latency_cycles", "friction", "damping_n_s_mm"]
        out += ["", *_table(["cell", "k × nominal", "latency", "μ", "damping"],
                            [[c.get(k) for k in keys] for c in cells])]  # fmt: skip
    return out


@renderer("plant_agreement")
def _plant_agreement(run: Run) -> list[str]:
    table = run.doc.get("table", [])
    ok = sum(bool(r.get("ok")) for r in table)
    out = [
        "The servo plant against the PyBullet plant, the same seeds (variance seed means; ok ="
        " within 1 % or the seed-to-seed spread, means within 1e-3 N): "
        f"{ok}/{len(table)} settings ok.",
        "",
    ]
    body = [
        [
            r.get("group"),
            r.get("profile"),
            r.get("controller"),
            r.get("var_pybullet_n2"),
            r.get("var_servo_n2"),
            _pct(100.0 * r["var_rel_diff"]) if r.get("var_rel_diff") is not None else "—",
            _pct(100.0 * r["seed_spread"]) if r.get("seed_spread") is not None else "—",
            "yes" if r.get("ok") else "no",
        ]
        for r in table
    ]
    return out + _table(
        ["set", "profile", "controller", "var PyBullet", "var servo", "Δ", "seed spread", "ok"],
        body,
    )


def _generic(run: Run) -> list[str]:
    items = list(_flatten(run.doc))
    if not items:
        return ["(no numbers in the document)"]
    return _table(["figure", "value"], items)


def _subject(run: Run) -> str:
    """What a section measured, for its title (the profiles of an evaluation, the bench's part)."""
    if run.kind in ("evaluation", "cells_evaluation"):
        profs = list(dict.fromkeys(str(r.get("profile")) for r in run.doc.get("rows", [])))
        return ", ".join(profs[:4]) + (f" and {len(profs) - 4} more" if len(profs) > 4 else "")
    if run.kind == "bench":
        return str(run.doc.get("profile", ""))
    return ""


def render(runs: list[Run], argv: list[str]) -> str:
    """The page: a header naming the command that made it, then one section per measurement."""
    order = {k: i for i, k in enumerate(KIND_ORDER)}
    runs = sorted(runs, key=lambda r: (order.get(r.kind, len(order)), r.kind, r.created))
    cmd = shlex.join(["python", "benchmarks/results.py", *argv])
    lines = [
        "# Results",
        "",
        "<!-- generated: do not edit by hand; regenerate with the command below -->",
        "",
        "Every number on this page is read from a run folder or a measurement file by",
        f"`{cmd} > docs/results.md`; each section gives the command that measured it and when.",
        "To add a measurement, run its command and add its folder or file to that line.",
        "Measurements whose runs are gone (older ablations) are in",
        "[docs/history.md](history.md), each with its command and date. Unless a section says",
        "otherwise, everything ran on the project's shared 2-core machine: timings depend on what",
        "else ran there at the time.",
        "",
    ]
    seen: dict[str, int] = {}
    for run in runs:
        seen[run.kind] = seen.get(run.kind, 0) + 1
        title = TITLES.get(run.kind, run.kind.replace("_", " ").capitalize())
        what = _subject(run)
        lines += [f"## {title}{': ' + what if what else ''} ({run.created[:10]})", ""]
        lines += _provenance(run)
        lines += ["", *_RENDERERS.get(run.kind, _generic)(run), ""]
    return "\n".join(lines).rstrip() + "\n"


def main(argv: list[str] | None = None) -> int:
    """Entry point: print the page for the RUNs on stdout."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", help="run folders and measurement JSON files")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s", stream=sys.stderr)
    try:
        runs = load_runs(args.runs)
    except ResultsError as exc:
        print(f"results.py: {exc}", file=sys.stderr)
        return 2
    sys.stdout.write(render(runs, list(args.runs)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
