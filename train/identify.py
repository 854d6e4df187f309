"""``surftrack-identify LOG…``: the cell's unknowns from identification pass logs (sbi, MNPE).

Examples::

    # a simulated pass of a hidden cell, then its identification (2 cores, from scratch)
    python -c "from surftrack_env.sim.ident import simulate_identification_pass as s; \\
        s({'stiffness_n_mm': 27.0, 'cmd_latency_cycles': 2}, seed=3, path='runs/pass.csv')"
    surftrack-identify runs/pass.csv --jobs 2 --out runs/identify/cell
    # a further log of the same pass: the simulations and the trained posterior are reused
    surftrack-identify runs/drive/identify_exp1_*.csv --out runs/identify/robot
    # a benchmark: the truth's values beside the posterior's in the report
    surftrack-identify runs/pass.csv --truth runs/cell.json --out runs/identify/bench

Reads pass logs of ``surftrack-drive --identify`` or the simulated pass (``surftrack-pass-log/1``
with the ``segment`` column); several logs of one pass are combined. Simulations are kept in
``--sims`` (one store per pass, settings, part and simulator version; Ctrl-C keeps the finished
ones). Writes into ``--out``: ``posterior.json`` (``surftrack-posterior/1``: samples, the MAP cell,
the prior, the summaries, the sbi version, go/no-go), ``report.md`` and its plots
(docs/identification.md).

Exit status: 0 go; 1 no-go, the posterior too wide to choose a setting (the safe setting is
recommended); 3 no-go, no cell of the prior fits the log; 2 bad input (nothing written);
130 interrupted (the finished simulations stay in the store, nothing written in ``--out``).
"""

from __future__ import annotations

import argparse
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path

from agents.pools import ExecutorError, add_executor_arguments, open_executor, spec_from_args
from surftrack_env.common.cli import (
    checked_number,
    command_parser,
    configure_logging_from,
    sigterm_as_interrupt,
)
from surftrack_env.common.limits import Interval

PROG = "surftrack-identify"

#: exit statuses (module docstring)
GO, TOO_WIDE, BAD_INPUT, NO_FIT, INTERRUPTED = 0, 1, 2, 3, 130


def build_parser() -> argparse.ArgumentParser:
    """The command line (module docstring)."""
    from agents.identify.pipeline import IdentifyConfig
    from agents.identify.store import DEFAULT_ROOT

    d = IdentifyConfig()
    p = command_parser(PROG, __doc__.split("\n\n")[0])
    p.add_argument(
        "logs",
        nargs="+",
        metavar="LOG",
        help="identification pass logs (CSV or .jsonl) of one pass",
    )
    p.add_argument(
        "--out", type=Path, required=True, help="output folder (posterior.json, report.md, plots)"
    )
    g = p.add_argument_group("simulations")
    g.add_argument(
        "--simulations",
        type=int,
        default=d.simulations,
        action=checked_number(Interval(50, 10**6, integer=True).check),
        help="training simulations (the budget)",
    )
    g.add_argument(
        "--holdout",
        type=int,
        default=d.holdout,
        action=checked_number(Interval(0, 10**5, integer=True).check),
        help="held-out simulations of the coverage check and the misfit test",
    )
    g.add_argument("--seed", type=int, default=d.seed, help="the simulations' draw seed")
    g.add_argument("--sims", type=Path, default=DEFAULT_ROOT, help="the simulation stores' folder")
    g.add_argument(
        "--store",
        type=Path,
        default=None,
        help="a store folder (under --sims) the logs must be of; a log of another pass or settings is refused",
    )
    g.add_argument(
        "--chunk",
        type=int,
        default=d.chunk,
        action=checked_number(Interval(1, 10**5, integer=True).check),
        help="simulations per stored chunk",
    )
    add_executor_arguments(g)
    o = p.add_argument_group("outputs")
    o.add_argument(
        "--samples",
        type=int,
        default=d.n_samples,
        action=checked_number(Interval(10, 10**6, integer=True).check),
        help="posterior samples written",
    )
    o.add_argument(
        "--ppc",
        type=int,
        default=d.ppc,
        action=checked_number(Interval(0, 100, integer=True).check),
        help="posterior-predictive passes simulated",
    )
    o.add_argument(
        "--truth",
        type=Path,
        default=None,
        metavar="CELLFILE",
        help="a cell file (surftrack-cell/1) of the true cell, for benchmarks: drawn beside the posterior",
    )
    t = p.add_argument_group("training")
    t.add_argument(
        "--max-epochs",
        type=int,
        default=d.train.max_epochs,
        action=checked_number(Interval(1, 10**5, integer=True).check),
        help="MNPE's epochs at most",
    )
    t.add_argument(
        "--hidden",
        type=int,
        default=d.train.hidden,
        action=checked_number(Interval(4, 4096, integer=True).check),
        help="hidden units of the flow and the categorical net",
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``surftrack-identify``; returns the exit status (module docstring)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    configure_logging_from(args, timestamps=False)
    from dataclasses import replace

    from agents.identify.pipeline import IdentifyConfig, IdentifyInputError, identify, read_logs
    from agents.identify.report import truth_values, write_outputs

    d = IdentifyConfig()
    cfg = IdentifyConfig(
        simulations=args.simulations,
        holdout=args.holdout,
        seed=args.seed,
        n_samples=args.samples,
        ppc=args.ppc,
        chunk=args.chunk,
        root=args.sims,
        store=args.store,
        train=replace(d.train, max_epochs=args.max_epochs, hidden=args.hidden),
    )
    command = " ".join([PROG, *map(shlex.quote, argv)])
    try:
        _, spec = read_logs(args.logs)
        truth = truth_values(args.truth, spec.settings) if args.truth else None
        spec_exec = spec_from_args(args)
    except (IdentifyInputError, ExecutorError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return BAD_INPUT

    def progress(done: int, total: int) -> None:
        if done == total or done % max(1, total // 20) == 0:
            print(f"simulations: {done}/{total}", file=sys.stderr, flush=True)

    try:
        with sigterm_as_interrupt():
            ident = identify(args.logs, cfg, lambda: open_executor(spec_exec), progress=progress)
            paths = write_outputs(ident, args.out, command=command, truth=truth, ppc=cfg.ppc)
    except (IdentifyInputError, ExecutorError, ValueError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return BAD_INPUT
    except KeyboardInterrupt:
        print(
            f"\ninterrupted: the finished simulations stay in {cfg.root} (a rerun continues "
            "from them); nothing was written in --out",
            file=sys.stderr,
        )
        return INTERRUPTED
    res = ident.combined
    print(res.decision.verdict)
    print(f"report: {paths['report']}\nposterior: {paths['posterior']}")
    if res.decision.go:
        return GO
    return NO_FIT if not res.misfit.fits else TOO_WIDE


if __name__ == "__main__":
    raise SystemExit(main())
