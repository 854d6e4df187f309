"""``surftrack-export``: a trained run → gain schedule (JSON + CSV) and ONNX policy (+ sidecar).

Examples::

    surftrack-export runs/ppo_1 --profile exp1
    surftrack-export runs/ppo_1 --profile heldout:3 --smoothing savgol --window-mm 2 --out cell/
    surftrack-export runs/ppo_1/checkpoints/ppo_20000_steps.zip --profile part.csv \\
        --force-d-n 10 --dx-mm 0.01 --no-onnx
    surftrack-export runs/ppo_1 --profile exp1 --env-kwargs decision_interval:25

Writes into ``--out`` (default ``<run folder>/export``): ``schedule_<profile>.json`` and
``schedule_<profile>.csv`` (surftrack_env/tuners/schedule.py), ``policy.onnx`` and ``policy.json``
(surftrack_env/tuners/onnx_policy.py). See agents/export.py for what is done.
"""

from __future__ import annotations

import argparse
import logging
import shlex
import sys
from pathlib import Path

from agents.export import ExportError, export_onnx, export_schedule, load_model, slug
from agents.schedule_build import SMOOTHING_METHODS
from agents.training.sb3_tuner import ModelLoadError
from surftrack_env.common.cli import command_parser, configure_logging_from
from surftrack_env.common.config_text import (
    ConfigValueError,
    add_key_value_option,
    parse_key_values,
)
from surftrack_env.env import KEYWORD_LIMITS, EnvError
from surftrack_env.profiles import ProfileError, get_profile
from surftrack_env.setpoint import add_set_point_options
from surftrack_env.tuners.onnx_policy import MIN_OPSET, OnnxPolicyError
from surftrack_env.tuners.schedule import ScheduleError


def build_parser() -> argparse.ArgumentParser:
    p = command_parser(
        "surftrack-export",
        "Export a trained tuner as a gain schedule for one profile and as an ONNX policy.",
    )
    p.add_argument("model", help="run folder of train/train.py, or a model .zip")
    p.add_argument(
        "--profile",
        required=True,
        help="target profile: exp1, exp2, heldout:<i>, validation:<i> or a CSV path",
    )
    p.add_argument("--out", type=Path, help="output folder (default: <run folder>/export)")
    p.add_argument("--best", action="store_true", help="export best_model.zip of a run folder")
    p.add_argument("--vecnormalize", type=Path, help="VecNormalize .pkl (default: beside the zip)")
    add_key_value_option(
        p,
        "--env-kwargs",
        "SurfTrack-v0 kwarg merged over config.yml's, value as YAML, e.g. decision_interval:25 "
        "or a mapping '{\"decision_interval\": 25}' (repeatable; give it after the model: it "
        "takes the words up to the next flag)",
    )
    add_set_point_options(
        p,
        dx_limit=KEYWORD_LIMITS["dx_mm"],
        force_default="the training's",
        dx_help="feed per cycle of the target cell Δx [mm] (default: the training's)",
    )
    p.add_argument("--settings", choices=("auto", "exp1", "exp2"), help="base gains / F_d set")
    g = p.add_argument_group("schedule")
    g.add_argument("--grid-mm", type=float, default=0.5, help="table spacing [mm] (default 0.5)")
    g.add_argument("--smoothing", choices=SMOOTHING_METHODS, default="none")
    g.add_argument("--window-mm", type=float, default=2.0, help="smoothing window [mm] (default 2)")
    g.add_argument("--polyorder", type=int, default=2, help="Savitzky–Golay degree (default 2)")
    g.add_argument("--seed", type=int, default=0, help="roll-out seed (sensor noise)")
    g.add_argument("--no-schedule", action="store_true", help="skip the gain schedule")
    o = p.add_argument_group("ONNX")
    o.add_argument("--opset", type=int, default=MIN_OPSET, help=f"ONNX opset (≥ {MIN_OPSET})")
    o.add_argument("--no-onnx", action="store_true", help="skip the ONNX policy")
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status (0 ok, 2 bad input, 1 export failure)."""
    args = build_parser().parse_args(argv)
    configure_logging_from(args, timestamps=False)
    argv_used = sys.argv[1:] if argv is None else argv
    command = shlex.join(["surftrack-export", *argv_used])
    overrides = {
        k: v
        for k, v in (
            ("force_d_n", args.force_d_n),
            ("dx_mm", args.dx_mm),
            ("settings", args.settings),
        )
        if v is not None
    }
    try:
        env_kwargs = parse_key_values(args.env_kwargs, "--env-kwargs", merge_mappings=True)
        prof = get_profile(args.profile)
        m = load_model(args.model, args.best, args.vecnormalize, env_kwargs)
        out = args.out
        if out is None:
            src = Path(args.model)
            run = src if src.is_dir() else src.parent
            out = (run.parent if run.name == "checkpoints" else run) / "export"
        written: list[Path] = []
        if not args.no_schedule:
            path = out / f"schedule_{slug(prof.name)}.json"
            sched = export_schedule(
                m,
                args.profile,
                path,
                grid_mm=args.grid_mm,
                smoothing=args.smoothing,
                window_mm=args.window_mm if args.smoothing != "none" else 0.0,
                polyorder=args.polyorder,
                seed=args.seed,
                overrides=overrides,
                command=command,
            )
            written += [path, path.with_suffix(".csv")]
            logging.getLogger("surftrack-export").info(
                "schedule: %d points over x = %.2f…%.2f mm",
                len(sched),
                sched.x_mm[0],
                sched.x_mm[-1],
            )
        if not args.no_onnx:
            path = out / "policy.onnx"
            export_onnx(
                m, path, args.profile, opset=args.opset, overrides=overrides, command=command
            )
            written += [path, path.with_suffix(".json")]
    except (
        ConfigValueError,
        ModelLoadError,
        ProfileError,
        EnvError,
        ScheduleError,
        OnnxPolicyError,
    ) as exc:
        print(f"surftrack-export: error: {exc}", file=sys.stderr)
        return 2
    except ExportError as exc:
        print(f"surftrack-export: export failed: {exc}", file=sys.stderr)
        return 1
    for w in written:
        print(w)
    return 0


if __name__ == "__main__":
    sys.exit(main())
