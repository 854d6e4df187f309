"""The main job (``make run``): train the default PPO tuner, evaluate it, export it.

Steps, each through the project's own command line so the job is exactly what a user would run:

1. ``train/train.py --algo ppo`` with the embedded defaults (train/hyperparams/ppo.yml: generator
   profiles, domain randomisation, 2 envs) into ``<out>/train/ppo_<n>``;
2. ``train/evaluate.py`` of the best model (chosen on the validation profiles) against the fixed-ε
   baselines with the paper's gains, the best fixed ε of a grid per profile (oracle), and the
   committed references of ``assets/references`` (the curvature rule and per-part CMA-ES
   schedules, optimised once by the commands in its README), on exp1, exp2 and the held-out set,
   into ``<out>/eval`` (the fixed ε chosen on the validation set, 84 more episodes, is in the
   consolidated report of docs/training.md: it would take the job past 30 min);
3. ``train/export.py``: gain schedules for exp1 and exp2 and the ONNX policy, into
   ``<out>/export``; then an evaluation of the exported schedules beside the policy they came from;
4. ``train/evaluate.py --cells N`` (``--cells``, default 2; 0 skips it): the tuner, the curvature
   rule and the back-off rule on the nominal cell and N cells drawn from the plausible set
   (surftrack_env/cells.py, the set training draws from), against the engineer's choice (the best ε × K_p per part on the nominal cell), the
   robust fixed choice and the per-(part, cell) oracle, on the servo plant, into
   ``<out>/eval_cells`` (``benchmarks/tuner_report.sh`` runs the full version: 8 cells, 3 seeds).

Run ``python train/main_job.py --help`` for the budget knobs. Each step's output folder is complete
or absent; re-running with ``--skip-train RUN`` reuses a finished training run.
"""

from __future__ import annotations

import argparse
import logging
import shlex
import subprocess
import sys
import time
from pathlib import Path

from surftrack_env.common.cli import (
    Terminated,
    command_parser,
    configure_logging_from,
    sigterm_as_interrupt,
)

log = logging.getLogger("surftrack.main_job")
HERE = Path(__file__).resolve().parent
REFERENCES = HERE.parent / "assets" / "references"


def _reference_args(folder: str, profiles: str) -> list[str]:
    """evaluate.py options for the references in ``folder``: the rule, and each
    ``schedule_<part>.json`` whose part is among the comma-separated ``profiles`` (a schedule runs
    only on its own part)."""
    if not folder:
        return []
    ref = Path(folder)
    if not ref.is_dir():
        raise SystemExit(f"--references {folder}: no such folder")
    out = ["--rule", str(ref / "rule.json")] if (ref / "rule.json").is_file() else []
    wanted = {p.strip() for p in profiles.split(",")}
    for sched in sorted(ref.glob("schedule_*.json")):
        if sched.stem.removeprefix("schedule_") in wanted:
            out += ["--schedule", str(sched)]
    return out


def _run(cmd: list[str]) -> None:
    """Run one step. On Ctrl-C (which reaches the step too: one process group) or SIGTERM (passed
    on to it) the step ends on its own interrupt path (a checkpoint, the finished episodes)
    before this job stops; a failed step raises CalledProcessError."""
    log.info("$ %s", shlex.join(cmd))
    with subprocess.Popen(cmd) as proc:
        try:
            status = proc.wait()
        except KeyboardInterrupt as exc:
            if isinstance(exc, Terminated):
                proc.terminate()
            proc.wait()
            raise
    if status != 0:
        raise subprocess.CalledProcessError(status, cmd)


def _newest_run(folder: Path) -> Path:
    runs = sorted(folder.glob("ppo_*"), key=lambda p: p.stat().st_mtime)
    if not runs:
        raise SystemExit(f"no training run found under {folder}")
    return runs[-1]


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    ap = command_parser("main_job.py", __doc__.split("\n\n")[0])
    ap.add_argument("--out", default="runs/main", help="output folder (default runs/main)")
    ap.add_argument("--timesteps", type=int, default=None, help="training budget (default: yml)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--profiles", default="exp1,exp2,heldout", help="evaluation profiles")
    ap.add_argument("--seeds", type=int, default=1, help="evaluation seeds per profile")
    ap.add_argument("--grid", default="0:0.6:0.1", help="ε grid for the best fixed ε")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument(
        "--cells", type=int, default=2, help="drawn cells of the evaluation across cells (0: skip)"
    )
    ap.add_argument(
        "--references",
        default=str(REFERENCES),
        help="folder of the reference rule (rule.json) and schedules (schedule_*.json) to "
        "evaluate beside the tuner; '' for none (default: assets/references)",
    )
    ap.add_argument("--skip-train", metavar="RUN", help="use this finished run folder")
    return ap


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status (0 done, 1 a step failed, 130 interrupted)."""
    a = build_parser().parse_args(argv)
    configure_logging_from(a, datefmt="%H:%M:%S")
    with sigterm_as_interrupt():
        try:
            return _job(a)
        except subprocess.CalledProcessError as exc:
            log.error("a step failed (exit status %d): %s", exc.returncode, shlex.join(exc.cmd))
            return 1
        except KeyboardInterrupt:
            log.warning(
                "interrupted; each step kept what it had done: a training its checkpoint under "
                "%s (continue with train/train.py --resume RUN, then --skip-train RUN here), "
                "an evaluation its finished episodes (results.partial.jsonl in its folder)",
                Path(a.out) / "train",
            )
            return 130


def _job(a: argparse.Namespace) -> int:
    """The job's steps (module docstring) for the parsed options; the exit status."""
    out = Path(a.out)
    py = sys.executable
    t0 = time.time()

    if a.skip_train:
        run = Path(a.skip_train)
    else:
        cmd = [
            py,
            str(HERE / "train.py"),
            "--algo",
            "ppo",
            "--seed",
            str(a.seed),
            "--log-folder",
            str(out / "train"),
        ]
        if a.timesteps:
            cmd += ["--timesteps", str(a.timesteps)]
        _run(cmd)
        run = _newest_run(out / "train")
    t_train = time.time() - t0
    # the validation-selected model when the budget reached an evaluation, else the final one
    best = ["--load-best"] if (run / "best_model.zip").exists() else []
    best_export = ["--best"] if best else []

    def evaluate(name: str, *what: str) -> None:
        """train/evaluate.py of `what` and the trained tuner, the job's seeds and jobs, into
        ``<out>/<name>``."""
        tail = ["--model", str(run), *best, "--seeds", str(a.seeds), "--jobs", str(a.jobs)]
        _run([py, str(HERE / "evaluate.py"), *what, *tail, "--out", str(out / name)])

    evaluate(
        "eval",
        *("--profiles", a.profiles, "--eps", "0,0.12,0.15,0.5", "--grid", a.grid),
        *_reference_args(a.references, a.profiles),
    )
    t_eval = time.time() - t0 - t_train

    export = out / "export"
    for part, onnx in (("exp1", []), ("exp2", ["--no-onnx"])):  # the ONNX policy once
        _run([py, str(HERE / "export.py"), str(run), *best_export, "--profile", part, "--out",
              str(export), *onnx])  # fmt: skip
    evaluate(
        "eval_export",
        *("--profiles", "exp1,exp2", "--eps", "0", "--onnx", str(export / "policy.onnx")),
        *("--schedule", str(export / "schedule_exp1.json")),
        *("--schedule", str(export / "schedule_exp2.json")),
    )
    if a.cells > 0:
        rule = Path(a.references) / "rule.json" if a.references else None
        evaluate(
            "eval_cells",
            *("--profiles", a.profiles, "--eps", "0", "--grid", "0:0.6:0.15", "--kp-grid", "0.7,1"),
            *("--cells", str(a.cells), "--plant", "servo", "--no-progress"),
            *(["--rule", str(rule)] if rule is not None and rule.is_file() else []),
        )
    total = time.time() - t0
    print(
        f"main job done in {total / 60:.1f} min (train {t_train / 60:.1f}, "
        f"evaluate {t_eval / 60:.1f}); run {run}"
    )
    print(f"  report: {out / 'eval' / 'report.md'}")
    print(f"  exported: {export}  (schedules vs policy: {out / 'eval_export' / 'report.md'})")
    if a.cells > 0:
        print(f"  across cells: {out / 'eval_cells' / 'report.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
