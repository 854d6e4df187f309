"""Ship a trained tuner with the package (agents/ship.py): ``assets/tuners/NAME`` gets the run's
validation-selected model, its ONNX policy, a README and ``PROVENANCE.json``.

    python train/ship_tuner.py runs/main/train/ppo_1 --name ppo_plausible
"""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

from agents.ship import ShipError, ship_tuner
from agents.training.sb3_tuner import ModelLoadError
from surftrack_env.common.cli import command_parser, configure_logging_from
from surftrack_env.tuners.onnx_policy import OnnxPolicyError

TUNERS = Path(__file__).resolve().parent.parent / "assets" / "tuners"


def main(argv: list[str] | None = None) -> int:
    p = command_parser("ship_tuner", "Ship a trained run's chosen model under assets/tuners/.")
    p.add_argument("run", type=Path, help="a finished train/train.py run folder")
    p.add_argument("--name", required=True, help="the shipped folder's name under assets/tuners/")
    p.add_argument(
        "--out", type=Path, default=None, help="another parent folder than assets/tuners"
    )
    args = p.parse_args(argv)
    configure_logging_from(args)
    used = sys.argv[1:] if argv is None else argv
    try:
        out = ship_tuner(
            args.run,
            (args.out or TUNERS) / args.name,
            command=shlex.join(["python", "train/ship_tuner.py", *used]),
        )
    except (ShipError, ModelLoadError, OnnxPolicyError) as exc:
        print(f"ship_tuner: error: {exc}", file=sys.stderr)
        return 2
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
