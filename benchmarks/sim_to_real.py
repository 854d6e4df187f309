"""The whole loop on hidden cells (issue 33 item 7): pass → identify → tune → evaluate on the truth.

Draws ``--cells N`` hidden cells from the plausible set (``PLAUSIBLE.draw(n, --seed)``; the default
seed :data:`DEFAULT_SEED` was fixed before any result was looked at) and, for each cell ``I``:

1. **truth**: its cell files (``OUT/truth/cellI_<settings>.json``, ``surftrack-cell/1``), which
   no stage of the pipeline reads — only the virtual cell (it *is* the cell) and the final
   evaluation (scored on it);
2. **pass**: the identification pass on the cell. By default the simulated pass in this process
   (``simulate_identification_pass``, servo plant); for the first ``--wire K`` cells over the
   wire: ``surftrack-virtual-cell --cell truth/cellI_exp1.json --free-ports`` as a subprocess and
   ``surftrack-drive --identify`` against it (loopback, real time, ≤ 60 s);
3. **identify**: ``surftrack-identify pass.csv`` with one simulation store shared by every cell
   (``--sims``, default ``OUT/sims``: keyed by the prior, the pass and the settings, not by the
   log, so the first cell pays the simulations and the others reuse them);
4. **tune**: ``surftrack-tune-cell --posterior posterior.json`` for ``--profiles`` (its budget by
   the ``--tune-*`` flags; its candidate settings by default the oracle's grid, so that the
   tuned setting and the oracle choose among the same settings); a no-go posterior is not tuned
   (recorded as such);
5. **evaluate**: ``train/evaluate.py --cell truth/cellI_exp1.json`` on the true cell: the tuned
   fixed setting per part (its ``fixed_<part>.json``), the prior-trained shipped tuner
   (``--model assets/tuners/ppo_plausible``) and the per-(part, cell) oracle over the grid
   ``--grid`` × ``--kp-grid``, on the servo plant;
6. **drive** (wire cells, unless ``--no-drive``): each part's tuned fixed schedule driven with
   ``surftrack-drive --schedule`` through the virtual cell serving the true cell.

The table (markdown on stdout, JSON ``"kind": "sim_to_real"`` in ``OUT/sim_to_real.json``): per
cell the truth against the posterior (the stiffness median and its error, the latency MAP, each
other unknown's 90 % interval and whether it covers the truth), the coverage per unknown over the
cells, the outcome ratios on the true cells (tuned fixed / oracle, shipped tuner / oracle:
geometric means over the (part, cell) pairs where both finish every seed; stops counted apart,
on the pairs where the oracle survives, the pass's own stop included), whether the true
(evaluated) and the driven variance lie in the predicted 80 % interval, and the time per stage.

**Resumable**: each stage of each cell writes its record ``OUT/cellI/stages/<stage>.json`` last,
once its outputs are complete, with its inputs (its knobs and those of the stages before it,
:func:`stage_inputs`); a re-run skips a stage whose record is there with the same inputs, and
redoes one whose inputs changed, and every later one (delete a record to redo its stage). Ctrl-C (or SIGTERM) stops the running stage (its subprocess gets
the signal too), writes the table of what is done and exits 130.

    python benchmarks/sim_to_real.py --cells 2 --wire 1 --jobs 2 --out runs/sim_to_real
    # the issue's bar: ≥ 30 cells for the recovery, ≥ 8 × the 26 parts for the outcome
    python benchmarks/sim_to_real.py --cells 30 --wire 2 --profiles exp1,exp2,heldout,validation \\
        --jobs 2 --out runs/sim_to_real_full
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import select
import shlex
import signal
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agents.evaluation.metrics import geo_mean  # noqa: E402
from surftrack_env.cells import DRAW_KEYS, PLAUSIBLE, CellDraw  # noqa: E402
from surftrack_env.common.cli import (  # noqa: E402
    checked_number,
    command_parser,
    configure_logging_from,
    sigterm_as_interrupt,
)
from surftrack_env.common.files import atomic_write_text  # noqa: E402
from surftrack_env.common.limits import Interval  # noqa: E402
from surftrack_env.common.provenance import git_state  # noqa: E402

log = logging.getLogger("sim_to_real")

PROG = "sim_to_real.py"
KIND = "sim_to_real"
#: the hidden cells' draw seed, fixed before any result was looked at (issue 33: "a seed fixed
#: before you look at any result"); apart from surftrack-identify's simulation seed (0), so that
#: no hidden cell is one of the identification's own training simulations
DEFAULT_SEED = 33_0733
#: the settings the pass runs with (exp1: F_d 15 N, the pass's part exp1); one pass serves
#: every part of the cell (docs/driver.md, "One pass per cell")
PASS_SETTINGS = "exp1"
#: the oracle's grid (the issue's): ε 0:0.6:0.15 × K_p multipliers
DEFAULT_GRID = "0:0.6:0.15"
DEFAULT_KP_GRID = "0.4,0.667,0.933,1.2"
SHIPPED_TUNER = "assets/tuners/ppo_plausible"
#: the recovery criteria of the issue
STIFFNESS_BAND = 0.15
INTERVAL_LEVEL = 0.90
STAGES = ("pass", "identify", "tune", "evaluate", "drive")
#: the unknowns judged by the posterior median (continuous) or MAP (discrete)
STIFFNESS = "stiffness_scale"
LATENCY = "cmd_latency_cycles"
CATEGORICAL = ("cmd_latency_cycles", "cmd_interpolation", "noise_at_output")
#: how long the virtual cell may take to print its ports [s]
START_TIMEOUT_S = 120.0
#: exit statuses
DONE, FAILED, BAD_INPUT, INTERRUPTED = 0, 1, 2, 130


class StageError(RuntimeError):
    """A stage of one cell could not finish (its command's status and the tail of its output)."""


# ================================================================ the arithmetic (pure functions)


def _interval(values: Sequence[float], level: float = INTERVAL_LEVEL) -> tuple[float, float]:
    """The central ``level`` interval of ``values`` (percentiles)."""
    a = np.asarray(values, dtype=float)
    q = 100 * (1 - level) / 2
    return float(np.percentile(a, q)), float(np.percentile(a, 100 - q))


def _credible_set(values: Sequence[Any], level: float = INTERVAL_LEVEL) -> list[Any]:
    """The smallest set of categories holding ≥ ``level`` of ``values`` (most frequent first)."""
    counts: dict[Any, int] = {}
    for v in values:
        counts[v] = counts.get(v, 0) + 1
    out, mass = [], 0
    for v, c in sorted(counts.items(), key=lambda kv: (-kv[1], str(kv[0]))):
        out.append(v)
        mass += c
        if mass >= level * len(values):
            break
    return out


def recovery(
    truth: Mapping[str, Any],
    samples: Sequence[Mapping[str, Any]],
    map_cell: Mapping[str, Any],
    seen: Mapping[str, bool] | None = None,
) -> dict[str, Any]:
    """The truth against a posterior: the stiffness scale's median and its relative error
    (within ±:data:`STIFFNESS_BAND`?), the latency's MAP (right?), and each other unknown's 90 %
    interval (a category: the smallest set of ≥ 90 % mass) and whether it covers the truth; an
    unknown the posterior does not infer, or whose truth is the settings' own (None), is left out.

    Args:
        truth: the hidden cell's values (:class:`CellDraw` field names; the stiffness as the
            scale of the settings' nominal).
        samples: the posterior's samples (same names).
        map_cell: its MAP cell.
        seen: whether the pass sees each unknown (the identification's calibration); recorded.
    """
    seen = dict(seen or {})
    out: dict[str, Any] = {"unknowns": {}}
    names = [n for n in DRAW_KEYS if samples and n in samples[0] and truth.get(n) is not None]
    for n in names:
        vals = [s[n] for s in samples]
        t = truth[n]
        rec: dict[str, Any] = {"truth": t, "seen": seen.get(n)}
        if n in CATEGORICAL:
            cs = _credible_set(vals)
            rec |= {"set90": cs, "covers": t in cs, "map": map_cell.get(n)}
        else:
            lo, hi = _interval(vals)
            rec |= {
                "median": float(np.median(vals)),
                "lo90": lo,
                "hi90": hi,
                "covers": bool(lo <= float(t) <= hi),
            }
        out["unknowns"][n] = rec
    if STIFFNESS in out["unknowns"]:
        r = out["unknowns"][STIFFNESS]
        err = r["median"] / float(r["truth"]) - 1.0
        out["stiffness"] = {
            "truth": r["truth"],
            "median": r["median"],
            "error": err,
            "within": bool(abs(err) <= STIFFNESS_BAND),
        }
    if LATENCY in out["unknowns"]:
        r = out["unknowns"][LATENCY]
        out["latency"] = {"truth": r["truth"], "map": r["map"], "right": r["map"] == r["truth"]}
    return out


def outcome(rows: Sequence[Mapping[str, Any]], cell: str) -> dict[str, dict[str, Any]]:
    """Per part on ``cell``, from an evaluation's ``results.json`` rows: the oracle (the grid
    point, ``role == "grid"``, with the lowest seed-mean variance among those that finish every
    seed), the tuned fixed setting (``kind == "schedule"``) and the shipped tuner
    (``kind == "sb3"``): each one's seed-mean variance [N²] (None where a seed stopped or failed),
    its stopped episodes and its per-episode variances."""
    by: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for r in rows:
        if r.get("cell") != cell:
            continue
        kind, role = r.get("kind"), r.get("role")
        if role == "grid" and kind == "fixed":
            key = f"grid:{r.get('controller')}"
        elif kind == "schedule":
            key = "tuned"
        elif kind == "sb3":
            key = "shipped"
        else:
            continue
        by.setdefault((r["profile"], key), []).append(r)

    def score(rs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
        stops = sum(bool(r.get("terminated")) or r.get("var_n2") is None for r in rs)
        v = [float(r["var_n2"]) for r in rs if r.get("var_n2") is not None]
        mean = float(np.mean(v)) if v and not stops else None
        return {"var_n2": mean, "stops": stops, "episodes": len(rs), "per_episode": v}

    out: dict[str, dict[str, Any]] = {}
    for part in sorted({p for p, _ in by}):
        grid = {k: score(rs) for (p, k), rs in by.items() if p == part and k.startswith("grid:")}
        fin = {k: s for k, s in grid.items() if s["var_n2"] is not None}
        best = min(fin, key=lambda k: fin[k]["var_n2"]) if fin else None
        entry: dict[str, Any] = {
            "oracle": ({"point": best[5:], **fin[best]} if best else {"var_n2": None, "stops": 1}),
            "grid_points": len(grid),
        }
        for k in ("tuned", "shipped"):
            if (part, k) in by:
                entry[k] = score(by[(part, k)])
        out[part] = entry
    return out


def in_interval(value: float | None, interval: Mapping[str, float] | None) -> bool | None:
    """Whether ``value`` lies in the predicted interval ``{"lo", "hi"}`` (None: either missing)."""
    if value is None or not interval:
        return None
    return bool(interval["lo"] <= value <= interval["hi"])


def summarise(records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The table's figures over the cells' records (:func:`cell_record`'s): the recovery rates,
    the coverage per unknown, the outcome ratios over the (part, cell) pairs where both finish,
    the stops on pairs where the oracle survives (the pass's stop counted on each of its cell's
    pairs), the predicted intervals' hits and the stage times."""
    rec = [r["recovery"] for r in records if r.get("recovery")]
    stiff = [x["stiffness"] for x in rec if "stiffness" in x]
    lat = [x["latency"] for x in rec if "latency" in x]
    cov: dict[str, dict[str, Any]] = {}
    for x in rec:
        for n, u in x["unknowns"].items():
            c = cov.setdefault(n, {"cells": 0, "covered": 0, "seen": u.get("seen")})
            c["cells"] += 1
            c["covered"] += bool(u["covers"])
    for c in cov.values():
        c["fraction"] = c["covered"] / c["cells"] if c["cells"] else None
    ratios: dict[str, list[float]] = {"tuned": [], "shipped": []}
    stops = {"tuned": 0, "shipped": 0, "pass": 0}
    pairs = {"tuned": 0, "shipped": 0}
    oracle_survives = 0
    hits = {"true": [0, 0], "driven": [0, 0]}
    for r in records:
        pass_stop = bool((r.get("pass") or {}).get("stopped"))
        for part, e in (r.get("outcome") or {}).items():
            o = e["oracle"].get("var_n2")
            if o is None:
                continue
            oracle_survives += 1
            stops["pass"] += pass_stop
            for k in ("tuned", "shipped"):
                if k not in e:
                    continue
                pairs[k] += 1
                v = e[k].get("var_n2")
                if v is None or pass_stop:
                    stops[k] += 1
                else:
                    ratios[k].append(v / o)
            iv = ((r.get("prediction") or {}).get(part) or {}).get("interval_var_n2")
            hit = in_interval((e.get("tuned") or {}).get("var_n2"), iv)
            if hit is not None:
                hits["true"][0] += hit
                hits["true"][1] += 1
        for part, d in (r.get("drive") or {}).items():
            iv = ((r.get("prediction") or {}).get(part) or {}).get("interval_var_n2")
            hit = in_interval(d.get("var_n2"), iv)
            if hit is not None:
                hits["driven"][0] += hit
                hits["driven"][1] += 1
    times: dict[str, list[float]] = {}
    for r in records:
        for st, t in (r.get("wall_s") or {}).items():
            times.setdefault(st, []).append(float(t))
    return {
        "cells": len(records),
        "identified": len(rec),
        "go": sum(bool((r.get("identify") or {}).get("go")) for r in records),
        "stiffness_within": [sum(s["within"] for s in stiff), len(stiff)],
        "stiffness_abs_error_median": (
            float(np.median([abs(s["error"]) for s in stiff])) if stiff else None
        ),
        "stiffness_abs_error_max": max((abs(s["error"]) for s in stiff), default=None),
        "latency_right": [sum(x["right"] for x in lat), len(lat)],
        "coverage90": cov,
        "ratios": {
            f"{k} / oracle": {"geo_mean": geo_mean(v), "pairs": len(v)} for k, v in ratios.items()
        },
        "pairs_oracle_survives": oracle_survives,
        "stops_where_oracle_survives": stops,
        "pairs_evaluated": pairs,
        "in_predicted_80": {k: {"in": v[0], "of": v[1]} for k, v in hits.items()},
        "wall_s": {st: {"total": sum(v), "mean": sum(v) / len(v)} for st, v in times.items()},
    }


def _f(x: Any, fmt: str = ".3f") -> str:
    if x is None:
        return "—"
    if isinstance(x, float):
        return format(x, fmt)
    return str(x)


def render_markdown(summary: Mapping[str, Any], records: Sequence[Mapping[str, Any]]) -> str:
    """The benchmark's markdown table: per cell, then the figures over the cells."""
    lines = ["# The whole loop on hidden cells (benchmarks/sim_to_real.py)", ""]
    lines += [
        "| cell | pass | go | stiffness truth | median | error | latency truth | MAP | "
        "other 90 % intervals (✓ covers) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in records:
        rc = r.get("recovery") or {}
        s, la = rc.get("stiffness") or {}, rc.get("latency") or {}
        others = []
        for n, u in (rc.get("unknowns") or {}).items():
            if n in (STIFFNESS, LATENCY):
                continue
            if "set90" in u:
                iv = "{" + ",".join(map(str, u["set90"])) + "}"
            elif "lo90" in u:
                iv = f"[{u['lo90']:.3g}, {u['hi90']:.3g}]"
            else:
                iv = "—"
            t = u["truth"] if not isinstance(u["truth"], float) else f"{u['truth']:.3g}"
            mark = "✓" if u["covers"] else "✗"
            others.append(f"{n} {t} in {iv} {mark}" + ("" if u.get("seen", True) else " (prior)"))
        p = r.get("pass") or {}
        err = s.get("error")
        lines.append(
            f"| {r['cell']} | {p.get('via', '—')}, {p.get('reason', '—')} "
            f"| {_f((r.get('identify') or {}).get('go'))} | {_f(s.get('truth'))} "
            f"| {_f(s.get('median'))} | {'—' if err is None else f'{100 * err:+.1f} %'} "
            f"| {_f(la.get('truth'))} | {_f(la.get('map'))} | {'; '.join(others) or '—'} |"
        )
    lines += ["", "## Outcome on the true cells (seed-mean track variance of F_n [N²])", ""]
    lines += [
        "| cell | part | oracle (point) | tuned fixed | × oracle | predicted 80 % | driven | "
        "shipped tuner | × oracle |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in records:
        for part, e in (r.get("outcome") or {}).items():
            o = e["oracle"]
            t, sh = e.get("tuned") or {}, e.get("shipped") or {}
            iv = ((r.get("prediction") or {}).get(part) or {}).get("interval_var_n2") or {}
            d = (r.get("drive") or {}).get(part) or {}

            def ratio(x: Mapping[str, Any], o: Mapping[str, Any] = o) -> str:
                if x.get("var_n2") is None or o.get("var_n2") is None:
                    return "stop" if x.get("stops") else "—"
                return f"{x['var_n2'] / o['var_n2']:.3f}"

            lines.append(
                f"| {r['cell']} | {part} | {_f(o.get('var_n2'), '.4f')} ({o.get('point', '—')}) "
                f"| {_f(t.get('var_n2'), '.4f')} | {ratio(t)} "
                f"| {_f(iv.get('lo'), '.4f')}–{_f(iv.get('hi'), '.4f')} "
                f"| {_f(d.get('var_n2'), '.4f')} | {_f(sh.get('var_n2'), '.4f')} | {ratio(sh)} |"
            )
    s = summary
    sw, lr = s["stiffness_within"], s["latency_right"]
    lines += ["", "## Over the cells", ""]
    lines += [
        f"- cells: {s['cells']}, identified {s['identified']}, go {s['go']}",
        f"- stiffness median within ±{100 * STIFFNESS_BAND:g} %: {sw[0]}/{sw[1]} (median |error| "
        f"{_pct(s['stiffness_abs_error_median'])}, largest {_pct(s['stiffness_abs_error_max'])})",
        f"- latency MAP right: {lr[0]}/{lr[1]}",
    ]
    lines += [
        "",
        "| unknown | 90 % interval covers | fraction | seen by the pass |",
        "|---|---|---|---|",
    ]
    for n, c in s["coverage90"].items():
        lines.append(
            f"| {n} | {c['covered']}/{c['cells']} | {_f(c['fraction'], '.2f')} | "
            f"{'—' if c['seen'] is None else ('yes' if c['seen'] else 'no (prior draws)')} |"
        )
    lines += ["", "| outcome | geo-mean | pairs both finish | stops where the oracle survives |"]
    lines += ["|---|---|---|---|"]
    st = s["stops_where_oracle_survives"]
    for k in ("tuned", "shipped"):
        g = s["ratios"][f"{k} / oracle"]
        lines.append(
            f"| {'tuned fixed' if k == 'tuned' else 'shipped tuner'} / oracle | "
            f"{_f(g['geo_mean'])} | {g['pairs']} | {st[k]} of {s['pairs_evaluated'][k]} "
            f"(the pass's {st['pass']}) |"
        )
    h = s["in_predicted_80"]
    lines += [
        "",
        f"- true (evaluated) variance of the tuned fixed setting in its predicted 80 % interval: "
        f"{h['true']['in']}/{h['true']['of']}",
        f"- driven variance (over the wire) in its predicted 80 % interval: "
        f"{h['driven']['in']}/{h['driven']['of']}",
        "",
        "| stage | total [s] | mean per cell [s] |",
        "|---|---|---|",
    ]
    for stg, t in s["wall_s"].items():
        lines.append(f"| {stg} | {t['total']:.0f} | {t['mean']:.0f} |")
    return "\n".join(lines) + "\n"


def _pct(x: float | None) -> str:
    return "—" if x is None else f"{100 * x:.1f} %"


# ================================================================ the stages


def _record_path(cell_dir: Path, stage: str) -> Path:
    return cell_dir / "stages" / f"{stage}.json"


def _done(
    cell_dir: Path, stage: str, inputs: Mapping[str, Any] | None = None
) -> dict[str, Any] | None:
    """The stage's record, or None where it is absent or (``inputs`` given) was made from other
    inputs (its knobs and those of the stages before it)."""
    p = _record_path(cell_dir, stage)
    if not p.is_file():
        return None
    rec = json.loads(p.read_text())
    if inputs is not None and rec.get("inputs") != json.loads(json.dumps(inputs, default=str)):
        return None
    return rec


def stage_inputs(args: argparse.Namespace, i: int) -> dict[str, dict[str, Any]]:
    """Per stage of cell ``i``, what its outputs depend on: its knobs and those of the stages
    before it (a changed knob redoes its stage and every later one)."""
    wire = i < args.wire
    ins: dict[str, dict[str, Any]] = {
        "pass": {"seed": args.seed, "wire": wire, "plant": args.wire_plant if wire else "servo"}
    }
    ins["identify"] = {
        **ins["pass"],
        "simulations": args.simulations,
        "holdout": args.holdout,
        "max_epochs": args.max_epochs,
    }
    ins["tune"] = {
        **ins["identify"],
        "profiles": args.profiles,
        "tune_grid": args.tune_grid or args.grid,
        "tune_kp_grid": args.tune_kp_grid or args.kp_grid,
        "select_cells": args.tune_select_cells,
        "predict_cells": args.tune_predict_cells,
        "seeds": args.tune_seeds,
    }
    ins["evaluate"] = {
        **ins["tune"],
        "grid": args.grid,
        "kp_grid": args.kp_grid,
        "eval_seeds": args.eval_seeds,
        "shipped": args.shipped,
    }
    ins["drive"] = {**ins["tune"], "drive_profiles": args.drive_profiles}
    return ins


def _finish(cell_dir: Path, stage: str, record: dict[str, Any]) -> dict[str, Any]:
    p = _record_path(cell_dir, stage)
    p.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(p, json.dumps(record, indent=1, default=str) + "\n")
    return record


def _run(cmd: Sequence[str], log_path: Path, ok: Sequence[int] = (0,)) -> int:
    """Run ``cmd`` (its output to ``log_path``); a status outside ``ok`` is a :class:`StageError`,
    130 a KeyboardInterrupt."""
    log.info("$ %s", shlex.join(cmd))
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "w") as fh:
        proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, cwd=ROOT)
        try:
            rc = proc.wait()
        except KeyboardInterrupt:  # Ctrl-C reached the child too; SIGTERM (here) did not
            try:
                proc.wait(timeout=2)
            except subprocess.TimeoutExpired:
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(timeout=60)
                except subprocess.TimeoutExpired:
                    proc.kill()
            raise
    if rc == INTERRUPTED:
        raise KeyboardInterrupt
    if rc not in ok:
        tail = log_path.read_text()[-1500:]
        raise StageError(f"{shlex.join(cmd[:3])} … exited {rc}; its output ({log_path}):\n{tail}")
    return rc


class VirtualCellProcess:
    """``surftrack-virtual-cell --cell FILE --free-ports`` as a subprocess: its ports once it is
    serving; SIGINT and a wait on exit."""

    def __init__(self, profile: str, cell_file: Path, seed: int, plant: str, log_path: Path):
        self.cmd = [
            sys.executable,
            "-m",
            "surftrack_env.devices.virtual_cell",
            *("--profile", profile, "--cell", str(cell_file), "--plant", plant),
            *("--seed", str(seed), "--free-ports", "--duration", "900", "--log-level", "WARNING"),
        ]
        self.log_path = log_path
        self.proc: subprocess.Popen[str] | None = None
        self.ports: dict[str, Any] = {}

    def __enter__(self) -> VirtualCellProcess:
        log.info("$ %s", shlex.join(self.cmd))
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._err = open(self.log_path, "w")  # closed in __exit__
        self.proc = subprocess.Popen(
            self.cmd, stdout=subprocess.PIPE, stderr=self._err, text=True, cwd=ROOT
        )
        ready, _, _ = select.select([self.proc.stdout], [], [], START_TIMEOUT_S)
        line = self.proc.stdout.readline() if ready and self.proc.stdout else ""
        if not line.strip():
            self.__exit__(None, None, None)
            raise StageError(f"the virtual cell did not start; its output: {self.log_path}")
        self.ports = json.loads(line)
        return self

    def __exit__(self, *exc: Any) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.communicate()
        self._err.close()

    def drive_args(self) -> list[str]:
        p = self.ports
        return [
            *("--host", str(p["host"]), "--sensor-port", str(p["sensor"])),
            *("--motion-port", str(p["motion"]), "--state-port", str(p["state"])),
        ]


def _drive_json(log_path: Path) -> dict[str, Any]:
    """The driver's ``--json`` result line (the last JSON line of its output)."""
    for line in reversed(log_path.read_text().splitlines()):
        if line.startswith("{"):
            return json.loads(line)
    raise StageError(f"no result line in the driver's output {log_path}")


def stage_pass(args: argparse.Namespace, i: int, draw: CellDraw, cell_dir: Path, truth: Path):
    """The identification pass of cell ``i``: simulated in this process, or over the wire."""
    from surftrack_env.pass_log import read_pass_log

    path = cell_dir / "pass.csv"
    wire = i < args.wire
    seed = args.seed + 1000 + i  # the pass's sensor seed
    if wire:
        with VirtualCellProcess(
            PASS_SETTINGS, truth, seed, args.wire_plant, cell_dir / "logs" / "virtual_cell_pass.log"
        ) as vc:
            _run(
                [
                    *_cmd("surftrack_env.driver.cli"),
                    *("--profile", PASS_SETTINGS, *vc.drive_args(), "--identify", "--yes"),
                    *("--log", str(path), "--json", "--log-level", "WARNING"),
                ],
                cell_dir / "logs" / "drive_identify.log",
                ok=(0, 1),
            )
            res = _drive_json(cell_dir / "logs" / "drive_identify.log")
        reason = res.get("reason")
    else:
        from surftrack_env.sim.ident import simulate_identification_pass

        lg = simulate_identification_pass(
            draw.options(PASS_SETTINGS),
            settings=PASS_SETTINGS,
            profile=PASS_SETTINGS,
            seed=seed,
            path=path,
        )
        reason = lg.summary.get("reason")
    lg = read_pass_log(path)
    t = np.asarray(lg.columns["t_s"], dtype=float)
    summ = lg.summary or {}
    ident = summ.get("identification") if isinstance(summ.get("identification"), dict) else summ
    pass_reason = ident.get("reason", reason) if isinstance(ident, dict) else reason
    return {
        "via": "wire" if wire else "sim",
        "reason": str(pass_reason),
        "stopped": str(pass_reason) not in ("completed", "done", "None"),
        "robot_s": float(t[-1] - t[0]) if t.size else 0.0,
        "cycles": int(t.size),
        "seed": seed,
        "log": str(path),
    }


def _cmd(module_or_script: str) -> list[str]:
    if module_or_script.endswith(".py"):
        return [sys.executable, str(ROOT / module_or_script)]
    return [sys.executable, "-m", module_or_script]


def stage_identify(args: argparse.Namespace, cell_dir: Path, truth: Path) -> dict[str, Any]:
    """``surftrack-identify pass.csv`` with the shared store (``--truth`` only for its report)."""
    out = cell_dir / "identify"
    cmd = [
        *_cmd("train/identify.py"),
        str(cell_dir / "pass.csv"),
        *("--out", str(out), "--sims", str(args.sims), "--jobs", str(args.jobs)),
        *("--simulations", str(args.simulations), "--truth", str(truth)),
    ]
    if args.holdout is not None:
        cmd += ["--holdout", str(args.holdout)]
    if args.max_epochs is not None:
        cmd += ["--max-epochs", str(args.max_epochs)]
    rc = _run(cmd, cell_dir / "logs" / "identify.log", ok=(0, 1, 3))
    from surftrack_env.posterior_file import read_posterior_file

    post = read_posterior_file(out / "posterior.json")
    return {"rc": rc, "go": bool(post.go), "verdict": post.verdict, "posterior": str(post.path)}


def stage_tune(args: argparse.Namespace, cell_dir: Path) -> dict[str, Any]:
    """``surftrack-tune-cell --posterior`` at the ``--tune-*`` budget."""
    out = cell_dir / "tune"
    cmd = [
        *_cmd("train/tune_cell.py"),
        *("--posterior", str(cell_dir / "identify" / "posterior.json"), "--out", str(out)),
        *("--profiles", args.profiles, "--jobs", str(args.jobs), "--no-progress"),
        *("--select-cells", str(args.tune_select_cells)),
        *("--predict-cells", str(args.tune_predict_cells), "--seeds", str(args.tune_seeds)),
    ]
    cmd += ["--grid", args.tune_grid or args.grid, "--kp-grid", args.tune_kp_grid or args.kp_grid]
    rc = _run(cmd, cell_dir / "logs" / "tune.log", ok=(0, 1))
    pred_path = out / "prediction.json"
    pred = json.loads(pred_path.read_text()) if pred_path.is_file() else {}
    parts: dict[str, Any] = {}
    for part, d in (pred.get("parts") or {}).items():
        fixed = [e for e in d.get("files") or [] if e.get("kind") == "fixed"]
        if fixed:
            parts[part] = {
                "spec": d.get("spec", part),
                "file": str(out / fixed[0]["file"]),
                "setting": fixed[0].get("setting"),
                "interval_var_n2": fixed[0].get("interval_var_n2"),
                "predicted_stops": fixed[0].get("stops"),
            }
        else:
            parts[part] = {"refused": d.get("refused")}
    return {"rc": rc, "parts": parts}


def stage_evaluate(
    args: argparse.Namespace, cell_dir: Path, truth: Path, tune: Mapping[str, Any] | None
) -> dict[str, Any]:
    """``train/evaluate.py --cell truth`` with the tuned fixed setting, the shipped tuner and the
    oracle's grid; the outcome per part (:func:`outcome`)."""
    out = cell_dir / "evaluate"
    cmd = [
        *_cmd("train/evaluate.py"),
        *("--cell", str(truth), "--robust-cells", "0", "--profiles", args.profiles),
        *("--grid", args.grid, "--kp-grid", args.kp_grid, "--eps", ""),
        *("--seeds", str(args.eval_seeds), "--plant", "servo", "--jobs", str(args.jobs)),
        *("--out", str(out), "--no-progress"),
    ]
    if args.shipped:
        cmd += ["--model", str(ROOT / args.shipped)]
    for d in ((tune or {}).get("parts") or {}).values():
        if d.get("file"):
            cmd += ["--schedule", d["file"]]
    _run(cmd, cell_dir / "logs" / "evaluate.log")
    doc = json.loads((out / "results.json").read_text())
    label = (doc["meta"].get("cell_file") or {}).get("label") or f"file:{truth.stem}"
    return {"cell_label": label, "outcome": outcome(doc["rows"], label)}


def stage_drive(
    args: argparse.Namespace, i: int, cell_dir: Path, truths: Mapping[str, Path], tune: Mapping
) -> dict[str, Any]:
    """Each part's tuned fixed schedule driven through the virtual cell serving the true cell."""
    from surftrack_env.experiments import settings_for
    from surftrack_env.profiles import get_profile

    out: dict[str, Any] = {}
    wanted = {t.strip() for t in args.drive_profiles.split(",") if t.strip()}
    for part, d in (tune.get("parts") or {}).items():
        spec = d.get("spec", part)
        if not d.get("file") or not ({part, spec} & wanted):
            continue
        prof = get_profile(spec)
        settings = settings_for("auto", prof.name)
        name = Path(part).stem
        with VirtualCellProcess(
            spec,
            truths[settings],
            args.seed + 2000 + i,
            args.wire_plant,
            cell_dir / "logs" / f"virtual_cell_drive_{name}.log",
        ) as vc:
            lp = cell_dir / "logs" / f"drive_{name}.log"
            _run(
                [
                    *_cmd("surftrack_env.driver.cli"),
                    *("--profile", spec, *vc.drive_args(), "--schedule", d["file"], "--yes"),
                    *("--log", str(cell_dir / "drive" / f"{name}.csv"), "--json"),
                    *("--log-level", "WARNING"),
                ],
                lp,
                ok=(0, 1),
            )
            res = _drive_json(lp)
        track = res.get("track") or {}
        out[part] = {
            "reason": res.get("reason"),
            "var_n2": track.get("var_n2"),
            "n": track.get("n"),
        }
    return {"parts": out}


def cell_record(i: int, draw: CellDraw, cell_dir: Path) -> dict[str, Any]:
    """One cell's row of the table from its stage records (missing stages left out)."""
    rec: dict[str, Any] = {"cell": i, "truth": draw.to_dict(), "wall_s": {}}
    for st in STAGES:
        d = _done(cell_dir, st)
        if d is None:
            continue
        rec["wall_s"][st] = d.get("wall_s", 0.0)
        if st == "pass":
            rec["pass"] = d
        elif st == "identify":
            rec["identify"] = {k: d.get(k) for k in ("rc", "go", "verdict", "posterior")}
            rec["recovery"] = d.get("recovery")
        elif st == "tune":
            rec["tune"] = d
            rec["prediction"] = d.get("parts") or {}
        elif st == "evaluate":
            rec["outcome"] = d.get("outcome")
        elif st == "drive":
            rec["drive"] = d.get("parts")
    return rec


def run_cell(args: argparse.Namespace, i: int, draw: CellDraw) -> dict[str, Any]:
    """Every stage of cell ``i`` not yet done; its record."""
    from surftrack_env.cell_file import write_cell_file_for_draw

    cell_dir = args.out / f"cell{i}"
    truths = {}
    for settings in ("exp1", "exp2"):
        p = args.out / "truth" / f"cell{i}_{settings}.json"
        if not p.is_file():
            p.parent.mkdir(parents=True, exist_ok=True)
            write_cell_file_for_draw(p, draw, settings, f"hidden cell {i} of {PROG}")
        truths[settings] = p
    truth = truths[PASS_SETTINGS]

    inputs = stage_inputs(args, i)

    def stage(name: str, fn: Any) -> dict[str, Any] | None:
        d = _done(cell_dir, name, inputs[name])
        if d is not None:
            log.info("cell %d: %s done before (skipped)", i, name)
            return d
        _record_path(cell_dir, name).unlink(missing_ok=True)
        log.info("cell %d: %s …", i, name)
        t0 = time.perf_counter()
        r = fn()
        r["inputs"] = inputs[name]
        r["wall_s"] = time.perf_counter() - t0
        log.info("cell %d: %s done in %.0f s", i, name, r["wall_s"])
        return _finish(cell_dir, name, r)

    stage("pass", lambda: stage_pass(args, i, draw, cell_dir, truth))

    def identify() -> dict[str, Any]:
        r = stage_identify(args, cell_dir, truth)
        from surftrack_env.posterior_file import read_posterior_file

        post = read_posterior_file(r["posterior"])
        r["recovery"] = recovery(
            _truth_values(draw), post.samples, post.map, (post.meta or {}).get("seen")
        )
        return r

    ident = stage("identify", identify)
    tune = None
    if ident and ident.get("go"):
        tune = stage("tune", lambda: stage_tune(args, cell_dir))
    elif ident:
        log.warning("cell %d: a no-go posterior (%s): not tuned", i, ident.get("verdict"))
    stage("evaluate", lambda: stage_evaluate(args, cell_dir, truth, tune))
    if i < args.wire and args.drive and tune:
        stage("drive", lambda: stage_drive(args, i, cell_dir, truths, tune))
    return cell_record(i, draw, cell_dir)


def _truth_values(draw: CellDraw) -> dict[str, Any]:
    return {k: getattr(draw, k) for k in DRAW_KEYS}


# ================================================================ the command


def build_parser() -> argparse.ArgumentParser:
    """The command line (module docstring)."""
    p = command_parser(PROG, __doc__.splitlines()[0])
    count = Interval(0, 10**4, integer=True).check
    positive = Interval(1, 10**6, integer=True).check
    g = p.add_argument_group("the hidden cells")
    g.add_argument(
        "--cells", type=int, default=2, action=checked_number(positive), help="hidden cells"
    )
    g.add_argument(
        "--seed",
        type=int,
        default=DEFAULT_SEED,
        help="their draw seed (PLAUSIBLE.draw(N, seed); the default fixed before any result)",
    )
    g.add_argument(
        "--wire",
        type=int,
        default=0,
        action=checked_number(count),
        help="the first K cells' pass (and tuned drive) over the wire through the virtual cell",
    )
    g.add_argument(
        "--wire-plant",
        choices=("servo", "pybullet"),
        default="servo",
        help="what integrates the virtual cell's arm",
    )
    g.add_argument(
        "--drive-profiles",
        default="exp1,exp2",
        help="the parts whose tuned schedule is driven over the wire (of --profiles)",
    )
    g.add_argument(
        "--no-drive",
        dest="drive",
        action="store_false",
        help="do not drive the tuned schedules through the virtual cell on the wire cells",
    )
    g = p.add_argument_group("identification (surftrack-identify)")
    g.add_argument(
        "--simulations",
        type=int,
        default=3000,
        action=checked_number(Interval(50, 10**6, integer=True).check),
        help="its training simulations",
    )
    g.add_argument(
        "--holdout",
        type=int,
        default=None,
        action=checked_number(Interval(0, 10**5, integer=True).check),
        help="its held-out simulations (default: surftrack-identify's)",
    )
    g.add_argument(
        "--max-epochs",
        type=int,
        default=None,
        action=checked_number(positive),
        help="its training epochs at most (default: surftrack-identify's)",
    )
    g.add_argument(
        "--sims", type=Path, default=None, help="the shared simulation store (default OUT/sims)"
    )
    g = p.add_argument_group("tuning (surftrack-tune-cell) and evaluation")
    g.add_argument("--profiles", default="exp1,exp2", help="the parts, comma-separated")
    g.add_argument(
        "--tune-select-cells",
        type=int,
        default=8,
        action=checked_number(positive),
        help="tune-cell's --select-cells: posterior draws the fixed setting is chosen on",
    )
    g.add_argument(
        "--tune-predict-cells",
        type=int,
        default=16,
        action=checked_number(positive),
        help="tune-cell's --predict-cells: other draws of the predicted 80 %% interval",
    )
    g.add_argument(
        "--tune-seeds",
        type=int,
        default=1,
        action=checked_number(positive),
        help="tune-cell's --seeds: episode seeds per posterior draw",
    )
    g.add_argument(
        "--tune-grid",
        default=None,
        help="tune-cell's --grid (default: --grid, the oracle's, so that both choose among the "
        "same settings)",
    )
    g.add_argument(
        "--tune-kp-grid", default=None, help="tune-cell's --kp-grid (default: --kp-grid)"
    )
    g.add_argument("--grid", default=DEFAULT_GRID, help="the oracle's ε grid")
    g.add_argument("--kp-grid", default=DEFAULT_KP_GRID, help="the oracle's K_p multipliers")
    g.add_argument(
        "--eval-seeds",
        type=int,
        default=3,
        action=checked_number(positive),
        help="episode seeds per part on the true cell (the oracle is chosen on them)",
    )
    g.add_argument(
        "--shipped",
        default=SHIPPED_TUNER,
        help="the prior-trained tuner's run folder ('' for none)",
    )
    g = p.add_argument_group("run")
    g.add_argument(
        "--jobs",
        type=int,
        default=1,
        action=checked_number(positive),
        help="worker processes of every stage",
    )
    g.add_argument("--out", type=Path, required=True, help="output folder")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark (module docstring); its exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    configure_logging_from(args)
    if args.wire > args.cells:
        print(
            f"{PROG}: error: --wire {args.wire} is more than --cells {args.cells}", file=sys.stderr
        )
        return BAD_INPUT
    args.out = args.out.resolve()
    args.sims = (args.sims or args.out / "sims").resolve()
    args.out.mkdir(parents=True, exist_ok=True)
    draws = PLAUSIBLE.draw(args.cells, args.seed)
    t0 = time.perf_counter()
    records: list[dict[str, Any]] = []
    status = DONE
    with sigterm_as_interrupt():
        try:
            for i, draw in enumerate(draws):
                try:
                    records.append(run_cell(args, i, draw))
                except StageError as exc:
                    log.error("cell %d: %s", i, exc)
                    records.append(cell_record(i, draw, args.out / f"cell{i}"))
                    status = FAILED
        except KeyboardInterrupt:
            log.warning("interrupted: the finished stages are kept; run the same command again")
            done = {r["cell"] for r in records}
            records += [
                cell_record(i, d, args.out / f"cell{i}")
                for i, d in enumerate(draws)
                if i not in done and (args.out / f"cell{i}").is_dir()
            ]
            status = INTERRUPTED
    summary = summarise(records)
    doc = {
        "kind": KIND,
        "meta": {
            "command": shlex.join([sys.executable, str(Path(__file__).resolve()), *argv]),
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
            "git": git_state(),
            "seed": args.seed,
            "pass_settings": PASS_SETTINGS,
            "profiles": args.profiles,
            "simulations": args.simulations,
            "sims": str(args.sims),
            "grid": {"eps": args.grid, "kp": args.kp_grid},
            "wall_s": time.perf_counter() - t0,
            "complete": status == DONE,
            "host": {"cpus": os.cpu_count()},
        },
        "summary": summary,
        "cells": records,
    }
    atomic_write_text(
        args.out / "sim_to_real.json", json.dumps(doc, indent=1, default=_jsonable) + "\n"
    )
    print(render_markdown(summary, records))
    return status


def _jsonable(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return str(x)


if __name__ == "__main__":
    sys.exit(main())
