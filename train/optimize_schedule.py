"""``optimize_schedule.py``: a per-profile gain schedule by CMA-ES (the headroom of a schedule).

Examples::

    # ε and the K_p, K_i, K_d multipliers at 12 knots on exp1, 2 seeds per candidate
    python train/optimize_schedule.py --profile exp1 --knots 12 --budget 300 --seeds 2 \\
        --jobs 2 --out runs/cma_exp1
    python train/optimize_schedule.py --profile exp1 --out runs/cma_exp1 --resume   # after Ctrl-C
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
    add_cma_arguments(p, default_budget=300)
    return p


def config_from_args(args: argparse.Namespace) -> ScheduleOptConfig:
    """The :class:`ScheduleOptConfig` of the parsed options (raises on bad input)."""
    if args.seeds < 1 or args.test_seeds < 0:
        raise ScheduleOptError("--seeds must be ≥ 1 and --test-seeds ≥ 0")
    free = tuple(g.strip() for g in args.free.split(",") if g.strip())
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
