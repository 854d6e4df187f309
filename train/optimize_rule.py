"""``optimize_rule.py``: the curvature rule — ε and the gains as a small function of the CAD
features the policy sees — optimised once over the generator's training profiles by CMA-ES.

Examples::

    # ε and K_p from |κ·r| now and ahead (6 parameters), 8 training parts, 1 seed each
    python train/optimize_rule.py --profiles 8 --budget 200 --jobs 2 --out runs/rule
    python train/optimize_rule.py --out runs/rule --resume                    # after Ctrl-C
    # more form: signed curvature ahead and the slope, all four outputs
    python train/optimize_rule.py --features abs_kappa,abs_kappa_ahead,kappa_ahead,abs_sin_phi \\
        --free eps,kp_scale,ki_scale,kd_scale --out runs/rule_full
    # evaluate it on the held-out parts beside the fixed ε's; drive the cell with it
    python train/evaluate.py --profiles exp1,exp2,heldout --grid 0:0.6:0.05 \\
        --rule runs/rule/rule.json --seeds 3
    surftrack-drive --profile exp1 --rule runs/rule/rule.json ...

Writes into ``--out``: ``rule.json`` (``surftrack-gain-rule/1``, surftrack_env/tuners/rule.py),
``result.json`` (training profiles, start, search, the check on ``--test-profiles`` fresh training
draws), ``progress.jsonl``, ``checkpoint.pkl``. The held-out and validation sets are never used.
Exit status: 0 done, 2 bad input, 130 interrupted (the best rule so far and the checkpoint stay).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from agents.evaluation.baselines import GridError, parse_values
from agents.plant_option import with_plant
from agents.searches.cma_search import CmaError, add_cma_arguments, search_main, settings_from_args
from agents.searches.rule_opt import DEFAULT_FEATURES, DEFAULT_FREE, RuleOptConfig, optimize_rule
from surftrack_env.common.cli import command_parser
from surftrack_env.common.config_text import (
    ConfigValueError,
    add_key_value_option,
    parse_key_values,
)
from surftrack_env.env import EnvError
from surftrack_env.profiles import TRAINING_FAMILIES, GeneratorConfig, ProfileError
from surftrack_env.tuners.rule import FEATURES, OUTPUTS, RuleError


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    p = command_parser(
        "optimize_rule.py",
        "Optimise a clipped linear rule (ε and gain multipliers from the CAD "
        "features of the observation) over the generator's training profiles by CMA-ES "
        "(objective: mean ln(variance of F_n / F_d²)).",
    )
    p.add_argument("--profiles", type=int, default=8, help="training profiles (generator draws)")
    p.add_argument(
        "--test-profiles", type=int, default=4, help="the next draws, for the out-of-sample check"
    )
    p.add_argument(
        "--families", default=",".join(TRAINING_FAMILIES), help="generator families to draw from"
    )
    p.add_argument("--profile-seed", type=int, default=0, help="seed of the draw stream")
    add_key_value_option(
        p, "--generator", "GeneratorConfig bound, e.g. 'length_mm:[80, 120]' (repeatable)"
    )
    p.add_argument("--seeds", type=int, default=1, help="episode seeds per profile (0..N-1)")
    p.add_argument("--test-seeds", type=int, default=1, help="episode seeds per test profile")
    p.add_argument("--test-seed-offset", type=int, default=1000, help="first test seed")
    p.add_argument(
        "--features",
        default=",".join(DEFAULT_FEATURES),
        help=f"the rule's features, among {','.join(FEATURES)}",
    )
    p.add_argument(
        "--free",
        default=",".join(DEFAULT_FREE),
        help=f"outputs to optimise, among {','.join(OUTPUTS)}",
    )
    p.add_argument("--start-grid", default="0:0.6:0.1", help="fixed ε values to start from")
    p.add_argument("--start-eps", type=float, default=None, help="start here (skips the grid)")
    p.add_argument("--out", type=Path, default=Path("runs/rule"), help="output folder")
    add_cma_arguments(p, default_budget=200)
    return p


def _names(text: str) -> tuple[str, ...]:
    return tuple(t.strip() for t in text.split(",") if t.strip())


def config_from_args(args: argparse.Namespace) -> RuleOptConfig:
    """The :class:`RuleOptConfig` of the parsed options (raises on bad input)."""
    if args.seeds < 1 or args.test_seeds < 1:
        raise RuleError("--seeds", "--seeds and --test-seeds must be ≥ 1")
    gen = parse_key_values(args.generator, "--generator")
    try:
        gcfg = GeneratorConfig.from_dict({**GeneratorConfig().to_dict(), **gen})
    except TypeError as exc:
        raise ProfileError(f"--generator: {exc}") from None
    return RuleOptConfig(
        n_profiles=args.profiles,
        n_test_profiles=args.test_profiles,
        families=_names(args.families),
        profile_seed=args.profile_seed,
        seeds=tuple(range(args.seeds)),
        test_seeds=tuple(args.test_seed_offset + i for i in range(args.test_seeds)),
        features=_names(args.features),
        free=_names(args.free),
        start_grid=tuple(parse_values(args.start_grid, "--start-grid")),
        start_eps=args.start_eps,
        settings=settings_from_args(args),
        env_kwargs=with_plant(
            parse_key_values(args.env_kwargs, "--env-kwargs", merge_mappings=True), args.plant
        ),
        generator=gcfg,
    )


def _test_summary(res: dict[str, Any]) -> str:
    """The line on the out-of-sample check of a result document."""
    t = res["test"]
    return (
        f"start ε {res['start']['eps']:g}; {len(res['test_profiles'])} test profiles: rule × "
        f"{t['rule']['geo_mean_ratio_to_best_fixed_eps']:.3f} of the best single fixed ε "
        "(geo-mean variance)"
    )


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    return search_main(
        "optimize_rule.py",
        build_parser(),
        argv,
        config_from_args,
        optimize_rule,
        lambda args: args.out,
        (RuleError, ProfileError, CmaError, GridError, ConfigValueError, EnvError),
        "rule.json",
        _test_summary,
    )


if __name__ == "__main__":
    sys.exit(main())
