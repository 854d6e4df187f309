"""``surftrack-tune-cell``: from an identification pass's logs (or a posterior file) to the files
a cell drives, with the predicted variance on the identified cell as an 80 % interval.

Examples::

    # the pass's log (surftrack-drive --identify) → DIR: identify, refuse a no-go, the robust
    # fixed setting per part on posterior draws, the prediction, README.md with the commands
    surftrack-tune-cell runs/drive/exp1_ident.csv --out runs/cell_A
    # from a posterior file (surftrack-identify's), with the CMA schedule and the shipped tuner
    # fine-tuned on the posterior
    surftrack-tune-cell --posterior runs/identify/posterior.json --out runs/cell_A \\
        --profiles exp1,exp2 --schedule --finetune --jobs 2
    # re-run after Ctrl-C or with another knob: finished steps are skipped

Writes into ``--out``: ``posterior.json``, ``fixed_<part>.json`` (+ ``.csv``; a constant
``surftrack-gain-schedule/1``), with ``--schedule`` ``schedule_<part>.json``, with
``--finetune`` ``policy_<part>.onnx`` (+ ``.json``), ``prediction.json``, ``README.md``;
``steps/`` (what each step was computed from) and ``work/``. See agents/tune_cell.py. Exit
status: 0 done, 2 bad input, 3 no-go (nothing deployable written), 1 a step failed,
130 interrupted (the finished steps are kept: run the same command again).
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import shlex
import sys
from pathlib import Path

from agents.tune_cell import (
    DEFAULT_FINETUNE_RUN,
    NoGoError,
    StepFailedError,
    TuneCellConfig,
    TuneCellError,
    tune_cell,
)
from surftrack_env.common.cli import (
    checked_number,
    command_parser,
    configure_logging_from,
    sigterm_as_interrupt,
)
from surftrack_env.common.config_text import (
    ConfigValueError,
    add_key_value_option,
    parse_key_values,
)

log = logging.getLogger("surftrack.tune_cell")

EXIT_BAD_INPUT = 2
EXIT_NO_GO = 3
EXIT_FAILED = 1
EXIT_INTERRUPTED = 130

_D = TuneCellConfig()


def _floats(text: str) -> tuple[float, ...]:
    from agents.evaluation.baselines import GridError, parse_values

    try:
        return tuple(parse_values(text))
    except GridError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _checked(name: str) -> type[argparse.Action]:
    """The parse-time check of a count flag: the range of the config field it sets."""
    limit = TuneCellConfig.LIMITS[name]
    if getattr(limit, "optional", False):
        limit = dataclasses.replace(limit, optional=False)
    return checked_number(limit.check)


def _grid_text(values: tuple[float, ...]) -> str:
    return ",".join(f"{v:g}" for v in values)


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    p = command_parser(
        "surftrack-tune-cell",
        "Identify a cell from its identification pass's logs (or take its posterior file), "
        "refuse a no-go, tune for it (the robust fixed setting on posterior draws; optionally "
        "the CMA schedule and the learned tuner fine-tuned on the posterior), export the "
        "driver's files and predict the force variance on the cell as an 80 % interval.",
    )
    p.add_argument(
        "logs",
        nargs="*",
        metavar="LOG",
        help="identification pass logs (surftrack-drive --identify; surftrack-pass-log/1)",
    )
    p.add_argument(
        "--posterior",
        type=Path,
        default=None,
        metavar="FILE",
        help="a posterior file (surftrack-posterior/1) instead of LOG …",
    )
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    p.add_argument(
        "--profiles",
        default=",".join(_D.profiles),
        help="the parts to tune for, comma-separated: exp1, exp2, CSV paths, validation:<i> …",
    )
    b = p.add_argument_group("budget (docs/identification.md, 'From the logs to deployable files')")
    b.add_argument(
        "--grid",
        type=_floats,
        default=_D.eps_grid,
        metavar="EPS",
        help=f"ε values of the robust fixed choice, a list or START:STOP:STEP (default "
        f"{_grid_text(_D.eps_grid)})",
    )
    b.add_argument(
        "--kp-grid",
        type=_floats,
        default=_D.kp_grid,
        metavar="SCALES",
        help=f"K_p multipliers of the robust fixed choice (default {_grid_text(_D.kp_grid)})",
    )
    b.add_argument(
        "--select-cells",
        type=int,
        action=_checked("select_cells"),
        default=_D.select_cells,
        metavar="N",
        help="posterior draws the robust fixed setting is chosen on",
    )
    b.add_argument(
        "--predict-cells",
        type=int,
        action=_checked("predict_cells"),
        default=_D.predict_cells,
        metavar="M",
        help="other posterior draws the prediction's 80 %% interval is taken over",
    )
    b.add_argument(
        "--seeds",
        type=int,
        action=_checked("seeds"),
        default=_D.seeds,
        help="episode seeds per cell",
    )
    b.add_argument(
        "--cell-seed",
        type=int,
        action=_checked("cell_seed"),
        default=_D.cell_seed,
        help="seed of the selection's posterior draws (the prediction's: this + 1)",
    )
    s = p.add_argument_group("CMA schedule (off by default: it costs the most)")
    s.add_argument("--schedule", action="store_true", help="also search the CMA schedule per part")
    s.add_argument(
        "--schedule-budget",
        type=int,
        action=_checked("schedule_budget"),
        default=_D.schedule_budget,
        metavar="N",
        help="candidate evaluations per part",
    )
    s.add_argument(
        "--schedule-cells",
        type=int,
        action=_checked("schedule_cells"),
        default=_D.schedule_cells,
        metavar="N",
        help="posterior draws each candidate is scored on",
    )
    s.add_argument(
        "--knots", type=int, action=_checked("knots"), default=_D.knots, help="the schedule's knots"
    )
    s.add_argument("--popsize", type=int, default=None, help="candidates per generation")
    f = p.add_argument_group("learned tuner")
    f.add_argument(
        "--finetune",
        nargs="?",
        const=str(DEFAULT_FINETUNE_RUN),
        default=None,
        metavar="RUN",
        help="fine-tune a trained run on the posterior's cells and export its ONNX policy per "
        f"part; without RUN the shipped tuner ({DEFAULT_FINETUNE_RUN.name})",
    )
    f.add_argument(
        "--finetune-timesteps",
        type=int,
        action=_checked("finetune_timesteps"),
        default=_D.finetune_timesteps,
        metavar="N",
        help="decisions of the fine-tuning",
    )
    f.add_argument(
        "--finetune-eval-cells",
        type=int,
        action=_checked("finetune_eval_cells"),
        default=_D.finetune_eval_cells,
        metavar="N",
        help="posterior draws the fine-tuning's best model is selected on",
    )
    i = p.add_argument_group("identification (LOG …; surftrack-identify, docs/identification.md)")
    i.add_argument(
        "--simulations",
        type=int,
        action=_checked("identify_simulations"),
        default=None,
        metavar="N",
        help="its training simulations (default: surftrack-identify's)",
    )
    i.add_argument(
        "--sims",
        default=None,
        metavar="DIR",
        help="its simulation stores' folder, shared by every identification of a pass "
        "(default: surftrack-identify's, runs/identify/sims)",
    )
    r = p.add_argument_group("run")
    r.add_argument(
        "--plant",
        choices=("servo", "pybullet"),
        default=_D.plant,
        help="what integrates the arm: servo (fast) or pybullet (the reference)",
    )
    r.add_argument(
        "--jobs",
        type=int,
        action=_checked("jobs"),
        default=_D.jobs,
        help="worker processes of the episodes",
    )
    add_key_value_option(
        r,
        "--env-kwargs",
        "SurfTrack-v0 kwargs of every episode, values as YAML (e.g. dx_mm:0.024 "
        "'cell:{part_seed: 7}'); not profile, action_mode, randomize, randomization",
    )
    r.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    return p


def config_from_args(args: argparse.Namespace) -> TuneCellConfig:
    """The :class:`TuneCellConfig` of the parsed options.

    Raises:
        TuneCellError, ConfigValueError: a value out of range, a reserved env kwarg.
    """
    return TuneCellConfig(
        profiles=tuple(t.strip() for t in str(args.profiles).split(",") if t.strip()),
        eps_grid=tuple(args.grid),
        kp_grid=tuple(args.kp_grid),
        select_cells=args.select_cells,
        predict_cells=args.predict_cells,
        seeds=args.seeds,
        cell_seed=args.cell_seed,
        schedule=bool(args.schedule),
        schedule_budget=args.schedule_budget,
        schedule_cells=args.schedule_cells,
        knots=args.knots,
        popsize=args.popsize,
        finetune=args.finetune,
        finetune_timesteps=args.finetune_timesteps,
        finetune_eval_cells=args.finetune_eval_cells,
        identify_simulations=args.simulations,
        sims=args.sims,
        plant=args.plant,
        jobs=args.jobs,
        env_kwargs=parse_key_values(args.env_kwargs, "--env-kwargs", merge_mappings=True),
    )


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status (module docstring)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    configure_logging_from(args, datefmt="%H:%M:%S")
    argv_used = sys.argv[1:] if argv is None else argv
    command = shlex.join(["surftrack-tune-cell", *argv_used])
    prog = parser.prog
    try:
        cfg = config_from_args(args)
        with sigterm_as_interrupt():
            res = tune_cell(
                cfg,
                args.out,
                logs=args.logs,
                posterior=args.posterior,
                progress=not args.no_progress,
                command=command,
            )
    except NoGoError as exc:
        print(f"{prog}: no-go: {exc}", file=sys.stderr)
        return EXIT_NO_GO
    except StepFailedError as exc:
        print(f"{prog}: failed: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except (TuneCellError, ConfigValueError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        log.warning(
            "interrupted: the finished steps are kept in %s; run the same command again to resume",
            args.out,
        )
        return EXIT_INTERRUPTED
    for name, part in res.prediction["parts"].items():
        for e in part.get("files", []):
            iv = e["interval_var_n2"]
            span = f"[{iv['lo']:.4g}, {iv['hi']:.4g}] N²" if iv else "—"
            log.info(
                "%s: %s (%s): variance 80 %% interval %s, %d of %d episodes stopped",
                name,
                e["file"],
                e["label"],
                span,
                e["stops"],
                e["episodes"],
            )
    for f in (*res.files, args.out / "prediction.json", args.out / "README.md"):
        print(f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
