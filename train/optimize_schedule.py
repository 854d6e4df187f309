"""``optimize_schedule.py``: a per-profile gain schedule by CMA-ES (the headroom of a schedule).

Examples::

    # ε and the K_p, K_i, K_d multipliers at 12 knots on exp1, 2 seeds per candidate
    python train/optimize_schedule.py --profile exp1 --knots 12 --budget 300 --seeds 2 \\
        --jobs 2 --out runs/cma_exp1
    python train/optimize_schedule.py --profile exp1 --out runs/cma_exp1 --resume   # after Ctrl-C
    # for an identified cell: each candidate scored on 4 cells drawn from its posterior
    python train/optimize_schedule.py --profile exp1 --cells 4 \
        --cell-set posterior:runs/identify/posterior.json --seeds 1 --jobs 2 --out runs/cma_exp1_cell
    # evaluate it as a controller beside the fixed ε's
    python train/evaluate.py --profiles exp1 --grid 0:0.6:0.05 \\
        --schedule runs/cma_exp1/schedule.json --seeds 3 --seed-offset 1000

Writes into ``--out``: ``schedule.json`` + ``schedule.csv`` (a ``surftrack-gain-schedule/1``
file, as ``surftrack-export`` writes: ``evaluate.py --schedule`` and ``surftrack-drive --schedule``
load it), ``result.json`` (start, search, the out-of-sample check on ``--test-seeds``),
``progress.jsonl``, ``checkpoint.pkl``. See agents/searches/schedule_opt.py. Exit status: 0 done, 2 bad
input, 130 interrupted (the best schedule so far and the checkpoint stay).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Any

from agents.evaluation.baselines import GridError, parse_values
from agents.plant_option import with_plant
from agents.searches.cma_search import CmaError, add_cma_arguments, search_main, settings_from_args
from agents.searches.schedule_opt import (
    GAINS,
    ScheduleOptConfig,
    ScheduleOptError,
    optimize_schedule,
)
from surftrack_env.cells import CellDraw
from surftrack_env.common.cli import command_parser
from surftrack_env.common.config_text import ConfigValueError, parse_key_values
from surftrack_env.env import EnvError

log = logging.getLogger("surftrack.optimize_schedule")


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    p = command_parser(
        "optimize_schedule.py",
        "Optimise ε and the gain multipliers at knots along x for one profile by "
        "CMA-ES (objective: mean track-phase variance of F_n over --seeds episodes).",
    )
    p.add_argument("--profile", required=True, help="exp1, exp2, heldout:<i>, … or a CSV path")
    p.add_argument("--knots", type=int, default=12, help="knots over the contact range (10–20)")
    p.add_argument(
        "--free", default=",".join(GAINS), help=f"gains to optimise, among {','.join(GAINS)}"
    )
    p.add_argument("--seeds", type=int, default=2, help="episode seeds per candidate (0..N-1)")
    p.add_argument("--test-seeds", type=int, default=3, help="out-of-sample seeds for the report")
    p.add_argument("--test-seed-offset", type=int, default=1000, help="first test seed")
    p.add_argument(
        "--start-grid", default="0:0.6:0.1", help="fixed ε values to start from (best one)"
    )
    p.add_argument("--start-eps", type=float, default=None, help="start here (skips the grid)")
    p.add_argument("--out", type=Path, default=None, help="output folder (runs/cma_<profile>)")
    c = p.add_argument_group(
        "across cells (surftrack_env/cells.py; a posterior: surftrack_env/posterior_file.py)"
    )
    c.add_argument(
        "--cells",
        type=int,
        default=0,
        metavar="N",
        help="score each candidate on N cells drawn from --cell-set (the mean over cells × "
        "seeds; the out-of-sample check on N more, drawn with the next seed); 0: the one cell "
        "of --env-kwargs",
    )
    c.add_argument(
        "--cell-set",
        default="plausible",
        metavar="SET",
        help="where the cells are drawn from: plausible, training_v1, or posterior:PATH (an "
        "identified cell's posterior file: each cell one whole sample; a no-go file is refused)",
    )
    c.add_argument("--cell-seed", type=int, default=None, help="seed of the cell draws")
    add_cma_arguments(p, default_budget=300)
    return p


def draw_search_cells(
    n: int, cell_set_name: str, seed: int | None
) -> tuple[tuple[CellDraw, ...], tuple[CellDraw, ...]]:
    """The search's ``n`` cells and the out-of-sample check's ``n`` (the next seed, tagged
    ``test``) of ``--cell-set``: a set of the table, or ``posterior:PATH`` (its samples drawn
    whole; a no-go posterior is refused: no schedule is made for a cell it cannot back).

    Raises:
        ScheduleOptError: a negative ``n``, an unknown set, a bad or no-go posterior file.
    """
    from surftrack_env.cells import CELL_DRAW_SEED, CellRangeError, cell_set, draw_cells
    from surftrack_env.posterior_file import (
        PosteriorFileError,
        posterior_path,
        read_posterior_file,
    )

    if n < 0:
        raise ScheduleOptError(f"--cells must be ≥ 0, got {n}")
    if not n:
        return (), ()
    s = CELL_DRAW_SEED if seed is None else int(seed)
    try:
        path = posterior_path(cell_set_name)
        if path is not None:
            post = read_posterior_file(path)
            post.require_go("optimize_schedule.py --cell-set")
            cells, test = post.draws(n, s), post.draws(n, s + 1)
        else:
            ranges = cell_set(cell_set_name).ranges
            cells, test = draw_cells(n, s, ranges), draw_cells(n, s + 1, ranges)
    except (CellRangeError, PosteriorFileError) as exc:
        raise ScheduleOptError(f"--cell-set: {exc}") from None
    return tuple(cells), tuple(c.tagged("test") for c in test)


def config_from_args(args: argparse.Namespace) -> ScheduleOptConfig:
    """The :class:`ScheduleOptConfig` of the parsed options (raises on bad input)."""
    if args.seeds < 1 or args.test_seeds < 0:
        raise ScheduleOptError("--seeds must be ≥ 1 and --test-seeds ≥ 0")
    free = tuple(g.strip() for g in args.free.split(",") if g.strip())
    cells, test_cells = draw_search_cells(args.cells, args.cell_set, args.cell_seed)
    return ScheduleOptConfig(
        profile=args.profile,
        n_knots=args.knots,
        free=free,
        seeds=tuple(range(args.seeds)),
        test_seeds=tuple(args.test_seed_offset + i for i in range(args.test_seeds)),
        start_grid=tuple(parse_values(args.start_grid, "--start-grid")),
        start_eps=args.start_eps,
        settings=settings_from_args(args),
        env_kwargs=with_plant(
            parse_key_values(args.env_kwargs, "--env-kwargs", merge_mappings=True), args.plant
        ),
        cells=cells,
        test_cells=test_cells,
        cell_set=args.cell_set if cells else None,
    )


def _out(args: argparse.Namespace) -> Path:
    from agents.export import slug

    return args.out or Path("runs") / f"cma_{slug(args.profile)}"


def _test_summary(res: dict[str, Any]) -> str:
    """The line on the out-of-sample check of a result document."""
    t = res["test"]
    return (
        f"start ε {res['start']['eps']:g}; test seeds {t['seeds']}: best fixed ε "
        f"{t['best_fixed_eps']['mean_cost_n2']:.5g} N², schedule "
        f"{t['schedule']['mean_cost_n2']:.5g} N² (× {t['schedule']['ratio_to_best_fixed_eps']:.3f})"
    )


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    return search_main(
        "optimize_schedule.py",
        build_parser(),
        argv,
        config_from_args,
        optimize_schedule,
        _out,
        (ScheduleOptError, CmaError, GridError, ConfigValueError, EnvError),
        "schedule.json",
        _test_summary,
    )


if __name__ == "__main__":
    sys.exit(main())
