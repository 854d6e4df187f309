"""Train an SB3 tuner (ε and the PID gains) on SurfTrack-v0, or search its hyperparameters.

Examples::

    python train/train.py --algo ppo                      # the default PPO tuner → runs/ppo_<id>/
    python train/train.py --algo sac --timesteps 50000 --hyperparams learning_rate:0.0001
    python train/train.py --algo recurrentppo             # an LSTM tuner (sb3-contrib RecurrentPPO)
    python train/train.py --resume runs/ppo_1             # continue after Ctrl-C
    python train/train.py --optimize --n-trials 20        # Optuna, journal runs/optuna.journal
    python train/train.py --finetune runs/ppo_1 --profile my_part.csv  # → runs/ppo_1_ft_my_part/
    # to an identified cell (surftrack-identify's posterior): the run's parts, the cell's draws
    python train/train.py --finetune runs/ppo_1 \
        --env-kwargs randomization:posterior:runs/identify/posterior.json  # → runs/ppo_1_ft_cell_<sha8>/

See ``docs/training.md`` (run folder, defaults, rl-zoo, several machines, fine-tuning) and
``docs/interfaces.md`` (the files a run writes).
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TypeVar

from agents.training.finetune import FINETUNE_TIMESTEPS
from agents.training.sb3_factory import ALGOS, DEFAULT_EVAL_CELLS, TrainConfigError
from surftrack_env.common.cli import add_deprecated_alias, command_parser, sigterm_as_interrupt
from surftrack_env.common.config_text import (
    ConfigValueError,
    add_key_value_option,
    parse_key_values,
)
from surftrack_env.common.logs import configure_logging

log = logging.getLogger("train")

EXIT_CONFIG_ERROR = 2
EXIT_INTERRUPTED = 130

_Request = TypeVar("_Request")


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface (zoo-like names where the zoo has them)."""
    # --verbose is SB3's verbosity here, so no -v/--verbose for the log level
    p = command_parser(
        "train.py",
        "Train an SB3 tuner on SurfTrack-v0 (or search hyperparameters with Optuna).",
        verbose_flag=False,
    )
    p.add_argument(
        "--algo",
        choices=list(ALGOS),
        default=None,
        help="algorithm (default ppo; a resumed run keeps its own)",
    )
    p.add_argument(
        "-conf",
        "--conf-file",
        default=None,
        help="zoo-style hyperparameter YAML (default train/hyperparams/<algo>.yml)",
    )
    add_key_value_option(
        p,
        "--hyperparams",
        "override hyperparameters, values as YAML (e.g. learning_rate:0.0001 "
        'policy_kwargs:"dict(net_arch=[128, 128])")',
        "-params",
    )
    add_key_value_option(
        p,
        "--env-kwargs",
        "override env kwargs of gym.make('SurfTrack-v0', ...), values as YAML (e.g. "
        "profile:exp1 randomize:False action_mode:eps 'cell:{stiffness_n_mm: 18}')",
    )
    p.add_argument(
        "--plant",
        choices=("pybullet", "servo"),
        default=None,
        help="what integrates the arm (the env kwarg plant): servo (the shipped hyperparameter "
        "files' and a fine-tuning's default: the servo model without the engine, faster: "
        "docs/results.md) "
        "or pybullet (the reference plant evaluations report on); a resumed run keeps its own",
    )
    p.add_argument("-n", "--timesteps", type=int, default=None, help="total env steps")
    p.add_argument("--n-envs", type=int, default=None, help="parallel envs (subprocesses if > 1)")
    p.add_argument("--seed", type=int, default=None, help="random seed (default 0)")
    p.add_argument(
        "-f",
        "--log-folder",
        default=None,
        help="parent folder of the runs (default runs/; on --resume, the resumed run's parent)",
    )
    p.add_argument(
        "-i",
        "--resume",
        default=None,
        metavar="PATH",
        help="continue a run: its folder (latest checkpoint) or a checkpoint .zip",
    )
    p.add_argument(
        "--eval-freq",
        type=int,
        default=None,
        help="evaluate on the validation profiles every N env steps (<= 0: never; default "
        "20000, --finetune 5000)",
    )
    p.add_argument(
        "--n-eval-episodes",
        type=int,
        default=None,
        help="episodes per evaluation (default: one per evaluation profile)",
    )
    p.add_argument(
        "--eval-profiles",
        nargs="+",
        default=None,
        metavar="SPEC",
        help="evaluation profiles: validation:<i> or CSV paths (default validation:0 2 8 11; "
        "held-out profiles are refused)",
    )
    p.add_argument(
        "--eval-cells",
        type=int,
        default=None,
        metavar="N",
        help="cells drawn from the plausible set (a fixed seed) that every evaluation profile "
        "also runs on, besides the nominal cell; 0: the nominal cell only (default: the "
        f"hyperparameter file's selection: eval_cells, else {DEFAULT_EVAL_CELLS}); a run on a "
        "posterior's cells (randomization:posterior:PATH) draws them from the posterior, "
        "without the nominal cell",
    )
    p.add_argument(
        "--save-freq",
        type=int,
        default=None,
        help="checkpoint every N env steps (<= 0: never; default 20000, --finetune 5000)",
    )
    p.add_argument("--device", default="cpu", help="torch device (cpu, cuda, auto)")
    p.add_argument(
        "--num-threads",
        type=int,
        default=1,
        help="torch threads of the learner (1 leaves the cores to the simulations)",
    )
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    add_deprecated_alias(p, "--no-progress-bar", "--no-progress")  # the zoo-like spelling
    p.add_argument("--verbose", type=int, default=0, help="SB3 verbosity (1: rollout tables)")
    ft = p.add_argument_group(
        "fine-tuning to a new part or an identified cell (docs/training.md, 'Fine-tuning to a "
        "new part', 'Tuning for an identified cell')"
    )
    ft.add_argument(
        "--finetune",
        default=None,
        metavar="RUN",
        help="specialise a trained run (its folder: best_model.zip, else the newest model; or "
        "one of its .zip files) to --profile, into <log-folder>/<run>_ft_<part>/, or to an "
        "identified cell with --env-kwargs randomization:posterior:PATH (its parts kept, each "
        "episode's cell one posterior sample; <run>_ft_cell_<sha8>/); the run's "
        "algorithm and hyperparameters with learning_rate = the run's / 3 (--hyperparams "
        f"learning_rate:X), {FINETUNE_TIMESTEPS} steps unless --timesteps",
    )
    ft.add_argument(
        "--profile",
        default=None,
        metavar="PART",
        help="the part of --finetune: a profile CSV, or exp1, exp2, heldout:<i>, validation:<i> "
        "(optional with a posterior: without it the run's own parts)",
    )
    ft.add_argument(
        "--eval-part-seeds",
        nargs="+",
        type=int,
        default=None,
        metavar="SEED",
        help="printed parts (part seeds) the best model is selected on, the part without "
        "randomisation (default 2147483648 2147483649 2147483650: never drawn in training)",
    )
    ft.add_argument(
        "--update-normalization",
        action="store_true",
        help="keep updating the run's VecNormalize statistics (default: frozen)",
    )
    o = p.add_argument_group("hyperparameter search (Optuna)")
    o.add_argument("-optimize", "--optimize", action="store_true", help="run a search")
    o.add_argument("--n-trials", type=int, default=10, help="trials run by this process")
    o.add_argument(
        "--max-total-trials",
        type=int,
        default=None,
        help="stop once the study holds this many complete/pruned trials (all workers)",
    )
    o.add_argument("--trial-timesteps", type=int, default=20_000, help="env steps per trial")
    o.add_argument(
        "--n-evaluations", type=int, default=2, help="evaluations per trial (pruning points)"
    )
    o.add_argument(
        "--storage",
        default=None,
        help="Optuna storage: a journal file path (default <log-folder>/optuna.journal; "
        "processes on one machine), sqlite:///FILE, or a postgresql:// / mysql:// URL whose "
        "study exists (several machines)",
    )
    o.add_argument("--study-name", default=None, help="study name (default surftrack-<algo>)")
    o.add_argument("--sampler", choices=["tpe", "random"], default="tpe")
    o.add_argument("--pruner", choices=["median", "none"], default="median")
    o.add_argument("--n-startup-trials", type=int, default=5, help="random trials before TPE")
    return p


def _setup_logging(level: str, verbose: int) -> None:
    configure_logging(level, datefmt="%H:%M:%S")
    if verbose < 2:  # per-episode messages of the env (terminations) stay out of the console
        logging.getLogger("surftrack_env").setLevel(logging.WARNING)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point (``surftrack-train``). Returns the exit status: 0 done, 2 bad input,
    130 interrupted (a checkpoint was saved). Logs go to stderr; the run folder is printed as the
    last line of stdout."""
    parser = build_parser()
    args = parser.parse_args(argv)
    _setup_logging(args.log_level, args.verbose)
    command = (
        shlex.join(sys.orig_argv)
        if argv is None
        else shlex.join(["python", "train/train.py", *argv])
    )
    import torch

    torch.set_num_threads(max(1, args.num_threads))
    with sigterm_as_interrupt():  # a kill ends the run as Ctrl-C does: with a checkpoint
        return _run(parser, args, command)


def _run(parser: argparse.ArgumentParser, args: argparse.Namespace, command: str) -> int:
    """The training or the search of the parsed ``args``; the exit status."""
    try:
        hyperparams = parse_key_values(args.hyperparams, "--hyperparams")
        env_kwargs = parse_key_values(args.env_kwargs, "--env-kwargs", merge_mappings=True)
        from agents.plant_option import with_plant

        # fine-tuning runs on the servo plant unless told otherwise (a base run recorded before
        # the plant existed would otherwise fine-tune on PyBullet); a training takes its
        # hyperparameter file's (servo in the shipped ones); a resume keeps the run's own
        plant = args.plant
        if plant is not None and args.resume is not None:
            raise TrainConfigError("--plant cannot change on --resume (the run keeps its own)")
        if plant is None and args.finetune is not None and args.resume is None:
            plant = None if "plant" in env_kwargs else "servo"
        env_kwargs = with_plant(env_kwargs, plant)
        # what a training and a search read alike from the command line, besides the options
        # of the same name as a request's field
        shared = {
            "hyperparams_file": args.conf_file,
            "hyperparams": hyperparams,
            "env_kwargs": env_kwargs,
        }
        if args.optimize:
            if args.finetune is not None:
                raise TrainConfigError("--finetune and --optimize cannot be combined")
            return _optimize(args, shared)
        from agents.training.run import TrainRequest, train

        result = train(
            _request(
                TrainRequest,
                args,
                **shared,
                n_timesteps=args.timesteps,
                finetune_profile=args.profile,
                progress_bar=not args.no_progress,
                command=command,
                args={k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
            )
        )
    except (TrainConfigError, ConfigValueError) as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    except KeyboardInterrupt:
        log.warning("interrupted")
        return EXIT_INTERRUPTED
    print(result.run_dir)  # last line of stdout: RUN=$(python train/train.py ... | tail -n 1)
    return EXIT_INTERRUPTED if result.interrupted else 0


def _request(cls: type[_Request], options: argparse.Namespace, /, **given: Any) -> _Request:
    """The request dataclass `cls` of the parsed options: each field that an option of the same
    name (``--n-envs`` → ``n_envs``) sets, unless `given` names it, then `given`."""
    same = {
        f.name: getattr(options, f.name)
        for f in dataclasses.fields(cls)  # type: ignore[arg-type]
        if f.init and f.name not in given and hasattr(options, f.name)
    }
    return cls(**same, **given)


def _optimize(args: argparse.Namespace, shared: dict[str, Any]) -> int:
    from agents.training.hpo import HPORequest, optimize

    if args.resume is not None:
        raise TrainConfigError("--resume and --optimize cannot be combined")
    if args.eval_cells is not None:
        raise TrainConfigError(
            "--eval-cells belongs to a training run (its best model); a search's trials are "
            "scored on the evaluation profiles on the nominal cell"
        )
    try:
        optimize(
            _request(
                HPORequest,
                args,
                **shared,
                algo=args.algo or "ppo",
                log_folder=args.log_folder or "runs",
            )
        )
    except KeyboardInterrupt:
        log.warning("search interrupted; finished trials are in the study")
        return EXIT_INTERRUPTED
    return 0


if __name__ == "__main__":
    sys.exit(main())
