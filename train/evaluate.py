"""Evaluate controllers on the paper's terms: fixed-ε baselines, the best fixed ε, learned tuners.

Examples::

    # the paper's tables (Tables 2, 3, 5) from the simulator
    python train/evaluate.py --profiles exp1,exp2 --eps 0,0.12,0.15,0.5 --seeds 5 --jobs 2 \\
        --out runs/eval_paper

    # the same on a Ray cluster (`ray start --head` here, `ray start --address …` elsewhere)
    python train/evaluate.py --profiles exp1,exp2 --eps 0,0.12,0.15,0.5 --seeds 5 --ray auto \\
        --out runs/eval_paper

    # a trained model and an exported schedule against the best fixed ε on the held-out set
    python train/evaluate.py --profiles heldout --grid 0:0.6:0.05 --model runs/ppo_1 \\
        --schedule runs/ppo_1/schedule.json --seeds 3 --jobs 2 --out runs/eval_heldout

    # every controller on the nominal cell and 8 drawn cells, against the engineer's choice
    python train/evaluate.py --profiles exp1,exp2,heldout --eps 0 --grid 0:0.6:0.15 \
        --kp-grid 0.7,1 --cells 8 --plant servo --model runs/ppo_1 --rule assets/references/rule.json \
        --seeds 3 --seed-offset 1000 --jobs 2 --out runs/eval_cells

    # an identified cell: 8 cells drawn from its posterior (the fair robust choice on 8 more),
    # and on one given cell file (e.g. the true cell of a benchmark) beside the nominal one
    python train/evaluate.py --profiles validation --grid 0:0.6:0.15 --kp-grid 0.7,1 \
        --cells 8 --cell-set posterior:runs/identify/posterior.json --plant servo --out runs/eval_post
    python train/evaluate.py --profiles validation --grid 0:0.6:0.15 --kp-grid 0.7,1 \
        --cell true_cell.json --cell-set posterior:runs/identify/posterior.json --robust-cells 8 \
        --plant servo --out runs/eval_true_cell

    # fairness: best ε × K_p multiplier, chosen on the validation set, softer contact
    python train/evaluate.py --profiles exp1 --grid 0:0.3:0.05 --kp-grid 0.6,0.8,1.0 \\
        --select both --env-kwargs 'cell:{stiffness_n_mm: 16}'

Outputs in ``--out``: ``report.md`` (written last), ``results.json``, ``results.csv``,
``plots/*.png``; ``results.partial.jsonl`` holds finished episodes while the run is in progress
(it is kept, and no report is written, when the run is interrupted). See ``agents/evaluation/pipeline.py``
and ``agents/evaluation/report.py`` for what is computed.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path

log = logging.getLogger("surftrack.evaluate")

DEFAULT_EPS = "0,0.12,0.15,0.5"


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    from surftrack_env.common.cli import command_parser
    from surftrack_env.common.config_text import add_key_value_option

    p = command_parser(
        "surftrack-evaluate",
        "Evaluate fixed-ε baselines, the best fixed ε and learned tuners on SurfTrack-v0 "
        "profiles over several seeds; write report.md (the paper's Tables 2, 3, 5 and a "
        "comparison of all controllers), results.json/csv and plots.",
    )
    g = p.add_argument_group("what to run")
    g.add_argument(
        "--profiles",
        action="append",
        metavar="LIST",
        help="comma-separated: exp1, exp2, heldout, heldout:<i>, validation, validation:<i>, "
        "or a profile CSV path (repeatable; default exp1,exp2)",
    )
    g.add_argument(
        "--eps",
        default=DEFAULT_EPS,
        help="fixed-ε baselines (paper gains): list or START:STOP:STEP",
    )
    g.add_argument("--grid", metavar="START:STOP:STEP", help="ε grid for the best fixed ε")
    g.add_argument("--kp-grid", default="1", help="K_p multipliers crossed with the ε grid")
    g.add_argument("--ki-grid", default="1", help="K_i multipliers crossed with the ε grid")
    g.add_argument("--kd-grid", default="1", help="K_d multipliers crossed with the ε grid")
    g.add_argument(
        "--select",
        choices=("oracle", "validation", "both"),
        default="oracle",
        help="how the best fixed setting is chosen: per evaluated profile (oracle) or once on "
        "the validation profiles",
    )
    g.add_argument("--val-profiles", default="validation", help="profiles for --select validation")
    g.add_argument("--val-seeds", type=int, default=1, help="seeds per validation profile")
    g.add_argument(
        "--model",
        action="append",
        metavar="PATH",
        help="SB3 run folder or .zip (with its vecnormalize.pkl/config.yml); repeatable",
    )
    g.add_argument(
        "--load-best", action="store_true", help="run folders: use best_model.zip, not model.zip"
    )
    g.add_argument("--schedule", action="append", metavar="PATH", help="exported gain schedule")
    g.add_argument("--onnx", action="append", metavar="PATH", help="exported ONNX policy")
    g.add_argument(
        "--rule", action="append", metavar="PATH", help="curvature rule (train/optimize_rule.py)"
    )
    g.add_argument(
        "--controller",
        action="append",
        metavar="SPEC",
        help="any controller: eps=0.1[,kp=0.8,ki=1,kd=1] | model:PATH | schedule:PATH | "
        "onnx:PATH | rule:PATH",
    )
    g.add_argument("--seeds", type=int, default=3, help="seeds per profile (0..N-1 + offset)")
    g.add_argument("--seed-offset", type=int, default=0, help="first seed")
    add_key_value_option(
        g,
        "--env-kwargs",
        "SurfTrack-v0 kwarg, value as YAML, e.g. 'cell:{stiffness_n_mm: 18}' (repeatable)",
    )
    from agents.plant_option import add_plant_argument

    add_plant_argument(g, default="pybullet")
    g.add_argument(
        "--no-guard",
        action="store_true",
        help="run every controller without the force guard under it (the env's guard=False; "
        "surftrack_env/guard.py)",
    )
    c = p.add_argument_group(
        "across cells (the cell's unknowns drawn from a set of the one table of them, "
        "surftrack_env/cells.py)"
    )
    c.add_argument(
        "--cells",
        type=int,
        default=0,
        metavar="N",
        help="run every controller on the nominal cell and N drawn cells, and report it against "
        "the engineer's choice (the grid's best ε × K_p per part on the nominal cell), the robust "
        "fixed choice, the per-(part, cell) oracle and the back-off rule; needs --grid",
    )
    c.add_argument(
        "--cell",
        default=None,
        metavar="FILE",
        help="a cell file (surftrack-cell/1, surftrack_env/cell_file.py: e.g. an identified "
        "cell's, or a hidden true cell) evaluated as one more cell beside the nominal one and "
        "any --cells drawn ones (label file:<name>); needs --grid",
    )
    c.add_argument("--cell-seed", type=int, default=None, help="seed of the cell draws")
    c.add_argument(
        "--cell-set",
        type=_cell_set_arg,
        default="plausible",
        metavar="SET",
        help="the set the cells are drawn from: every range of the table (plausible), "
        "training's ranges before it (training_v1), the plausible cells on which the paper's "
        "five runs finish without a stop (paper_consistent: drawn until N are found, checked "
        "on the servo plant), or posterior:PATH (a surftrack-posterior/1 file of an identified "
        "cell: each cell one whole sample, surftrack_env/posterior_file.py)",
    )
    c.add_argument(
        "--robust-cells",
        type=int,
        default=None,
        metavar="N",
        help="cells drawn with another seed (--cell-seed + 1) from the same set, on which the "
        "fair robust fixed choice is made (default: as many as --cells, 4 with --cell alone; "
        "0: none)",
    )
    c.add_argument(
        "--backoff-threshold",
        default=None,
        metavar="LIST",
        help="the back-off rule's ripple threshold(s), force ripple / F_d (several: one rule "
        "each, to choose on validation parts; default the rule's, "
        "surftrack_env/tuners/backoff.py)",
    )
    add_key_value_option(
        c,
        "--cell-ranges",
        "a range of the draw, e.g. 'stiffness_scale:[0.9, 1.3]' or "
        "'cmd_latency_cycles:[1, 3]' over --cell-set's (repeatable)",
    )
    r = p.add_argument_group("how")
    from agents.pools import add_executor_arguments

    add_executor_arguments(r, default_jobs=max(1, min(8, (os.cpu_count() or 2) - 1)))
    r.add_argument("--out", default=None, help="output folder (default runs/eval_<time>)")
    r.add_argument("--save-logs", action="store_true", help="write every episode's log (npz)")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.add_argument("--list", action="store_true", help="list valid profiles and controllers")
    return p


#: the cell sets of ``--cell-set`` besides ``posterior:PATH``
CELL_SET_NAMES = ("plausible", "training_v1", "paper_consistent")
#: fair robust cells of ``--cell FILE`` without ``--cells``
ROBUST_CELLS_FOR_FILE = 4


def _cell_set_arg(text: str) -> str:
    """``--cell-set``: a set's name or ``posterior:PATH`` (the file is read later)."""
    from surftrack_env.cells import POSTERIOR_PREFIX

    if text in CELL_SET_NAMES or (
        text.startswith(POSTERIOR_PREFIX) and text[len(POSTERIOR_PREFIX) :].strip()
    ):
        return text
    raise argparse.ArgumentTypeError(
        f"{text!r}: give one of {', '.join(CELL_SET_NAMES)} or posterior:PATH (a posterior file)"
    )


def build_config(args: argparse.Namespace):
    """Resolve profiles, controllers (loading and checking every learned one), grids and env
    kwargs into an :class:`agents.evaluation.pipeline.EvalConfig` — everything that can fail before
    simulating fails here."""
    from dataclasses import replace
    from datetime import datetime

    from agents.evaluation.baselines import GainPoint, grid_points, parse_values
    from agents.evaluation.controllers import ControllerSpec, parse_controller, preflight
    from agents.evaluation.pipeline import (
        EvalConfig,
        numbered,
        resolve_profiles,
        validate_env_kwargs,
    )
    from surftrack_env.common.config_text import parse_key_values

    if args.seeds < 1 or args.val_seeds < 1:
        raise ValueError("--seeds and --val-seeds must be ≥ 1")
    if args.jobs < 1:
        raise ValueError("--jobs must be ≥ 1")
    profiles = resolve_profiles(args.profiles or ["exp1,exp2"])
    eps_list = parse_values(args.eps, "--eps") if args.eps.strip() else []
    specs: list[ControllerSpec] = [ControllerSpec.fixed(GainPoint(e)) for e in eps_list]
    learned_text = (
        [f"model:{m}" for m in args.model or []]
        + [f"schedule:{s}" for s in args.schedule or []]
        + [f"onnx:{o}" for o in args.onnx or []]
        + [f"rule:{r}" for r in args.rule or []]
    )
    for text in (args.controller or []) + learned_text:
        spec = parse_controller(text)
        if spec.kind == "sb3" and args.load_best:
            spec = replace(spec, prefer_best=True)
        if spec.kind == "fixed" and any(s.point == spec.point for s in specs):
            continue
        specs.append(spec)
    specs = preflight(specs)  # loads every learned controller once; raises before simulating
    labels = numbered([s.label for s in specs], " #")
    unique = [
        s if s.label == lab else replace(s, label=lab) for s, lab in zip(specs, labels, strict=True)
    ]
    kp, ki, kd = (
        parse_values(args.kp_grid, "--kp-grid"),
        parse_values(args.ki_grid, "--ki-grid"),
        parse_values(args.kd_grid, "--kd-grid"),
    )
    gains_grid = (kp, ki, kd) != ([1.0], [1.0], [1.0])
    grid: list = []
    if args.grid or gains_grid:
        eps_grid = parse_values(args.grid, "--grid") if args.grid else eps_list
        if not eps_grid:
            raise ValueError("--kp/ki/kd-grid need ε values (--grid or --eps)")
        grid = grid_points(eps_grid, kp, ki, kd)
    select = {"oracle", "validation"} if args.select == "both" else {args.select}
    for s in unique:
        if s.profile_sha256 is not None and not any(p.sha256 == s.profile_sha256 for p in profiles):
            raise ValueError(
                f"{s.label} was made for profile {s.profile_name!r} (sha256 "
                f"{s.profile_sha256[:12]}…), which is not among --profiles; add that profile "
                "(a gain schedule runs only on the profile it was exported for)"
            )
    val_profiles = resolve_profiles([args.val_profiles]) if "validation" in select else []
    from agents.plant_option import with_plant

    env_kwargs = parse_key_values(args.env_kwargs, "--env-kwargs", merge_mappings=True)
    env_kwargs = with_plant(env_kwargs, args.plant)
    if args.no_guard:
        env_kwargs["guard"] = False
    validate_env_kwargs(env_kwargs, unique, profiles[0])
    out = Path(args.out or f"runs/eval_{datetime.now().strftime('%Y%m%d_%H%M%S')}")
    seeds = [args.seed_offset + i for i in range(args.seeds)]
    return EvalConfig(
        profiles=profiles,
        controllers=unique,
        grid=grid,
        select=frozenset(select),
        val_profiles=val_profiles,
        seeds=seeds,
        val_seeds=[args.seed_offset + i for i in range(args.val_seeds)],
        env_kwargs=env_kwargs,
        jobs=args.jobs,
        ray=args.ray,
        out_dir=out,
        save_logs=args.save_logs,
    )


def _print_list() -> None:
    from agents.evaluation.controllers import SPEC_FORMS
    from agents.evaluation.pipeline import profile_choices

    print("profiles:", profile_choices())
    print("controllers:")
    for f in SPEC_FORMS:
        print("  ", f)
    print("   (shorthands: --eps LIST, --model PATH, --schedule PATH, --onnx PATH, --rule PATH)")


def _summary(res, cfg) -> str:
    from agents.evaluation.report import summarise

    summ = summarise(res.rows)
    lines = [f"{'profile':<14} {'controller':<28} {'var N²':>10} {'Δ vs ε=0':>9} {'term':>5}"]
    for prof in cfg.profiles:
        ref = summ.get((prof.name, "eps=0"), {}).get("var_n2")
        for c in res.controllers:
            agg = summ.get((prof.name, c.label))
            if not agg or not agg.get("var_n2"):
                continue
            v = agg["var_n2"]["mean"]
            d = f"{100 * (v - ref['mean']) / ref['mean']:+.1f}%" if ref and ref["mean"] else "—"
            lines.append(
                f"{prof.name:<14} {c.label:<28} {v:>10.4g} {d:>9} "
                f"{agg['terminated']:>2}/{agg['n']:<2}"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``surftrack-evaluate``; returns the exit status (0 ok, 1 some episodes
    failed, 2 bad input, 130 interrupted)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    from surftrack_env.common.cli import configure_logging_from

    configure_logging_from(args, timestamps=False)
    if args.list:
        _print_list()
        return 0
    try:
        cfg = build_config(args)
    except (ValueError, OSError) as exc:
        print(f"surftrack-evaluate: error: {exc}", file=sys.stderr)
        return 2
    from agents.evaluation.pipeline import run_evaluation
    from agents.evaluation.report import build_meta, clear_outputs, write_outputs

    out = cfg.out_dir
    out.mkdir(parents=True, exist_ok=True)
    clear_outputs(out)
    partial = out / "results.partial.jsonl"
    if args.cells or args.cell:
        return _main_cells(args, argv, cfg, partial)
    res, status = _run(lambda: run_evaluation(cfg, not args.no_progress, partial), partial)
    if res is None:
        return status
    meta = build_meta(cfg, ["surftrack-evaluate", *argv], res)
    paths = write_outputs(res, cfg, meta, out)
    partial.unlink(missing_ok=True)
    print(_summary(res, cfg))
    return _done(paths, res.rows)


def _done(paths: dict[str, Path], rows) -> int:
    """Print where the files are; 1 when some episodes failed (their errors are in the rows of
    results.json and the report), else 0."""
    print(f"\nreport: {paths['report']}\nresults: {paths['json']}, {paths['csv']}")
    n_err = sum(1 for r in rows if r.error)
    if n_err:
        print(f"{n_err} episode(s) failed; see the report and results.json", file=sys.stderr)
        return 1
    return 0


def _run(evaluation, partial: Path):
    """``(evaluation(), 0)``, or ``(None, status)``: 2 after an executor or input error, 130 on
    Ctrl-C or SIGTERM (the finished episodes stay in ``partial``)."""
    from agents.pools import ExecutorError
    from surftrack_env.common.cli import sigterm_as_interrupt

    try:
        with sigterm_as_interrupt():
            return evaluation(), 0
    except (ExecutorError, ValueError) as exc:
        print(f"surftrack-evaluate: error: {exc}", file=sys.stderr)
        return None, 2
    except KeyboardInterrupt:
        print(
            f"\ninterrupted: finished episodes are in {partial}; no report was written",
            file=sys.stderr,
        )
        return None, 130


def _main_cells(args: argparse.Namespace, argv: list[str], cfg, partial: Path) -> int:
    """``--cells N``: the evaluation across cells (agents/evaluation/cells.py)."""
    from agents.evaluation.baselines import parse_values
    from agents.evaluation.cells import run_cell_evaluation
    from agents.evaluation.cells_report import write_cell_outputs
    from agents.evaluation.report import build_meta
    from surftrack_env.cell_file import CellFileError
    from surftrack_env.cells import (
        CELL_DRAW_SEED,
        PAPER_CONSISTENT,
        PLAUSIBLE,
        CellRangeError,
        cell_ranges,
        cell_set,
        draw_cells,
    )
    from surftrack_env.common.config_text import parse_key_values
    from surftrack_env.posterior_file import PosteriorFileError
    from surftrack_env.tuners import BackoffRule

    given: dict = {}
    post = None
    try:
        if args.cells < 0:
            raise ValueError(f"--cells must be ≥ 0, got {args.cells}")
        given = parse_key_values(args.cell_ranges, "--cell-ranges")
        simulated = args.cell_set == PAPER_CONSISTENT
        post = _posterior(args.cell_set)
        if post is not None and given:
            raise ValueError(
                "--cell-ranges does not apply to --cell-set posterior:PATH (its cells are the "
                "posterior's samples, drawn whole)"
            )
        base = PLAUSIBLE if simulated or post is not None else cell_set(args.cell_set)
        ranges = cell_ranges(given, base)
        seed = CELL_DRAW_SEED if args.cell_seed is None else args.cell_seed
        default_sel = args.cells or (ROBUST_CELLS_FOR_FILE if args.cell else 0)
        n_sel = default_sel if args.robust_cells is None else args.robust_cells
        if n_sel < 0:
            raise ValueError(f"--robust-cells must be ≥ 0, got {n_sel}")
        thresholds = (
            parse_values(args.backoff_threshold, "--backoff-threshold")
            if args.backoff_threshold
            else [BackoffRule.ripple_threshold]
        )
        file_cells = [_file_cell(args.cell)] if args.cell else []
        if post is not None:
            cells = post.draws(args.cells, seed)
            sel = post.draws(n_sel, seed + 1)
        elif simulated:
            from agents.evaluation.cells import draw_paper_consistent

            cells = draw_paper_consistent(args.cells, seed, ranges=ranges)[0] if args.cells else []
            sel = draw_paper_consistent(n_sel, seed + 1, ranges=ranges)[0] if n_sel else []
        else:
            cells = draw_cells(args.cells, seed, ranges)
            sel = draw_cells(n_sel, seed + 1, ranges)
        cells = [*file_cells, *cells]
        sel = [c.tagged("select") for c in sel]
    except (CellRangeError, CellFileError, PosteriorFileError, ValueError) as exc:
        flag = ""  # a ValueError names its flag; a range error is --cell-ranges' or the set's
        if isinstance(exc, CellRangeError):
            flag = "--cell-ranges: " if given else "--cell-set: "
        elif isinstance(exc, CellFileError):
            flag = "--cell: "
        elif isinstance(exc, PosteriorFileError):
            flag = "--cell-set: "
        print(f"surftrack-evaluate: error: {flag}{exc}", file=sys.stderr)
        return 2
    res, status = _run(
        lambda: run_cell_evaluation(
            cfg, cells, not args.no_progress, partial, thresholds, robust_cells=sel
        ),
        partial,
    )
    if res is None:
        return status
    meta = build_meta(cfg, ["surftrack-evaluate", *argv])
    meta["cell_set"] = (
        args.cell_set
        + (f", with {sorted(given)} from --cell-ranges" if given else "")
        + (
            " (the plausible draw's cells on which the paper's five runs finish, servo plant)"
            if simulated
            else ""
        )
        + (
            f" (an identified cell's posterior: {len(post.samples)} samples of "
            f"{', '.join(post.names)}, settings {post.settings}, sha256 {post.sha256[:12]}…)"
            if post is not None
            else ""
        )
    )
    meta["cell_seed"] = seed
    meta["robust_cell_seed"] = seed + 1 if sel else None
    meta["robust_cells_from"] = args.cell_set if sel else None
    if post is None:
        meta["cell_ranges"] = {k: list(v) for k, v in ranges.items()}
    else:
        meta["posterior"] = {
            **post.record(),
            "cell_samples": post.draw_indices(args.cells, seed),
            "robust_cell_samples": post.draw_indices(n_sel, seed + 1),
        }
    meta["cell_sources"] = _cell_sources(args, cells, sel, post, seed)
    if args.cell:
        meta["cell_file"] = {"path": str(args.cell), "label": cells[0].label}
    paths = write_cell_outputs(res, cfg, meta, cfg.out_dir)
    partial.unlink(missing_ok=True)
    print(f"{'controller':<34} {'× engineer':>10} {'p95':>7} {'× oracle':>9} {'term':>7}")
    for lab in res.controllers:
        m = res.summary.get(lab) or {}
        if not m.get("n_pairs"):
            continue
        f = [m.get(k) for k in ("geo_vs_engineer", "p95_vs_engineer", "geo_vs_oracle")]
        txt = ["—" if v is None else f"{v:.3f}" for v in f]
        print(
            f"{lab:<34} {txt[0]:>10} {txt[1]:>7} {txt[2]:>9} {m['terminated']:>3}/{m['n_episodes']}"
        )
    return _done(paths, res.rows)


def _posterior(cell_set_name: str):
    """The posterior of ``--cell-set posterior:PATH`` (read and checked; a no-go one is
    evaluated with a warning: the evaluation emits no setting), else None."""
    from surftrack_env.posterior_file import posterior_path, read_posterior_file

    path = posterior_path(cell_set_name)
    if path is None:
        return None
    post = read_posterior_file(path)
    if post.go is False:
        log.warning(
            "%s is a no-go posterior (%s): evaluating on its cells anyway; no tuner should be "
            "made for them",
            path,
            post.verdict or "no verdict",
        )
    return post


def _file_cell(path: str):
    """The cell of ``--cell FILE`` (a surftrack-cell/1 file) as a given cell, label
    ``file:<name>``."""
    from surftrack_env.cell_file import read_cell_file
    from surftrack_env.cells import given_cell
    from surftrack_env.common.files import slug

    cf = read_cell_file(path)
    return given_cell(cf.options, cf.settings, f"file:{slug(Path(path).stem)}")


def _span(labels: list[str]) -> str:
    """A group of cell labels for the report: its one label, else its first…last."""
    return f"`{labels[0]}`" + (f"…`{labels[-1]}`" if len(labels) > 1 else "")


def _cell_sources(args: argparse.Namespace, cells, sel, post, seed: int) -> list[str]:
    """One line per group of cells for the report: where each came from."""
    out = []
    if args.cell:
        out.append(f"`{cells[0].label}`: the cell file {args.cell} (surftrack-cell/1)")
    drawn = [c.label for c in cells if not c.label.startswith("file:")]
    if drawn:
        what = (
            f"drawn from the posterior {post.path} ({len(post.samples)} samples; settings "
            f"{post.settings}; go {post.go}), one whole sample each"
            if post is not None
            else f"drawn from the set {args.cell_set}"
        )
        out.append(f"{_span(drawn)}: {what}, seed {seed}")
    if sel:
        src = f"the posterior {post.path}" if post is not None else f"the set {args.cell_set}"
        out.append(
            f"{_span([c.label for c in sel])}: the fair robust choice's cells, drawn from "
            f"{src} with the next seed (scored on the cells above, never chosen on them)"
        )
    return out


if __name__ == "__main__":
    sys.exit(main())
