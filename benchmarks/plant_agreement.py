"""Is the servo plant the same cell as the PyBullet plant? The agreement table of docs/physics.md.

    python benchmarks/plant_agreement.py --jobs 2 [--model runs/main/train/ppo_1] \\
        [--out runs/plant_agreement]

runs, on both plants (``--plant pybullet`` and ``--plant servo`` of ``train/evaluate.py``, the
same seeds):

1. the paper's table: exp1 and exp2 at ε ∈ {0, 0.12, 0.15, 0.5}, 5 seeds;
2. the first 10 held-out profiles at ε ∈ {0, 0.15, 0.5}, 2 seeds;
3. one trained policy (``--model``, evaluated with its best checkpoint) on exp1, exp2 and the
   first 10 held-out profiles, 2 seeds (skipped without ``--model``);
4. the joint trajectories of one episode (exp1, ε 0.12, seed 0): the largest joint-angle
   difference in the approach and in tracking, and what it does to the ball and the force.

For each (profile, controller) it reports the seed-mean variance on both plants, their relative
difference, the seed-to-seed spread (the standard deviation of the variance over the seeds,
relative to its mean, on the PyBullet plant), the largest paired (same seed) difference, and the
difference of the mean force. The issue's criterion: variances within 1 % or within the
seed-to-seed spread where that is larger, means within 1e-3 N. Writes ``agreement.md`` and
``agreement.json`` in ``--out`` (each evaluation's own run folder beside them) and prints the
table. ≈ 6 min on 2 cores without a model.
"""

from __future__ import annotations

import argparse
import json
import logging
import shlex
import sys
from collections import defaultdict
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from surftrack_env.common.files import atomic_write_text  # noqa: E402
from surftrack_env.controller import ControllerGains  # noqa: E402
from surftrack_env.experiments import experiment  # noqa: E402
from surftrack_env.profiles import get_profile  # noqa: E402
from surftrack_env.sim.cell import CellConfig, PolishingCell  # noqa: E402

log = logging.getLogger("plant_agreement")

PLANTS = ("pybullet", "servo")
HELDOUT = ",".join(f"heldout:{i}" for i in range(10))


def _evaluate(out: Path, plant: str, args: list[str], reuse: bool) -> list[dict[str, Any]]:
    """Run ``train/evaluate.py`` with `args` on `plant` into ``out/plant``; its results rows
    (with `reuse`, those of a finished earlier run there)."""
    from train.evaluate import main as evaluate_main

    run = out / plant
    if reuse and (run / "results.json").exists():
        return json.loads((run / "results.json").read_text())["rows"]
    rc = evaluate_main([*args, "--plant", plant, "--out", str(run), "--no-progress"])
    if rc != 0:
        raise RuntimeError(f"evaluate.py {' '.join(args)} --plant {plant} exited {rc}")
    return json.loads((run / "results.json").read_text())["rows"]


def _compare(rows: dict[str, list[dict[str, Any]]], group: str) -> list[dict[str, Any]]:
    """Per (profile, controller): both plants' seed-mean variances and the differences."""
    by: dict[tuple[str, str], dict[str, dict[int, dict]]] = defaultdict(lambda: defaultdict(dict))
    for plant, rs in rows.items():
        for r in rs:
            # the oracle's rows repeat a fixed ε's episodes: each setting once
            if r.get("role") in ("grid", "best_eps", "best_gains") or r.get("var_n2") is None:
                continue
            by[(r["profile"], r["controller"])][plant][int(r["seed"])] = r
    out = []
    for (profile, ctrl), per in sorted(by.items()):
        if set(per) != set(PLANTS):
            continue
        seeds = sorted(set(per["pybullet"]) & set(per["servo"]))
        vp = np.array([per["pybullet"][s]["var_n2"] for s in seeds])
        vs = np.array([per["servo"][s]["var_n2"] for s in seeds])
        mp = np.array([per["pybullet"][s]["mean_n"] for s in seeds])
        ms = np.array([per["servo"][s]["mean_n"] for s in seeds])
        spread = float(vp.std(ddof=1) / vp.mean()) if len(seeds) > 1 else 0.0
        rel = float(vs.mean() / vp.mean() - 1.0)
        out.append(
            {
                "group": group,
                "profile": profile,
                "controller": ctrl,
                "seeds": len(seeds),
                "var_pybullet_n2": float(vp.mean()),
                "var_servo_n2": float(vs.mean()),
                "var_rel_diff": rel,
                "seed_spread": spread,
                "paired_max_rel_diff": float(np.max(np.abs(vs / vp - 1.0))),
                "mean_diff_n": float(abs(ms.mean() - mp.mean())),
                "terminated": sum(bool(per[p][s].get("terminated")) for p in PLANTS for s in seeds),
                "ok": bool(abs(rel) <= max(0.01, spread) and abs(ms.mean() - mp.mean()) <= 1e-3),
            }
        )
    return out


def joint_trajectories(profile: str = "exp1", eps: float = 0.12, seed: int = 0) -> dict:
    """One episode on both plants, the same gains and seed: the joint angles per cycle compared.

    Returns the largest |Δq| [rad] in the approach and in tracking, the largest ball-centre
    difference in tracking [m] and the tracking forces' largest and median difference [N].
    """
    exp = experiment("exp2" if profile == "exp2" else "exp1")
    gains = ControllerGains(eps=eps, kp=exp.gains.kp, ki=exp.gains.ki, kd=exp.gains.kd)
    runs = {}
    for plant in PLANTS:
        cfg = CellConfig.for_experiment(exp.name, plant=plant)
        cell = PolishingCell(
            get_profile(profile), cfg, gains, controller={"force_d_n": exp.force_d_n}
        )
        cell.reset(seed=seed)
        q, ball, phase, f = [], [], [], []
        while not cell.done:
            rec = cell.step_cycle()
            qt = cell.q_true_rad
            q.append(qt)
            ball.append(cell.kin.tool_pose(qt)[0])
            phase.append(int(rec.phase))
            f.append(rec.force_true_n)
        runs[plant] = (np.array(q), np.array(ball), np.array(phase), np.array(f))
        cell.close()
    (qa, ba, pa, fa), (qb, bb, pb, fb) = runs["pybullet"], runs["servo"]
    n = min(len(qa), len(qb))
    dq = np.abs(qa[:n] - qb[:n])
    track = (pa[:n] == 1) & (pb[:n] == 1)
    approach = pa[:n] == 0
    df = np.abs(fa[:n] - fb[:n])[track]
    return {
        "profile": profile,
        "eps": eps,
        "seed": seed,
        "cycles": [len(qa), len(qb)],
        "max_dq_approach_rad": float(dq[approach].max()) if approach.any() else 0.0,
        "max_dq_track_rad": float(dq[track].max()),
        "median_dq_track_rad": float(np.median(dq[track].max(axis=1))),
        "max_dball_track_m": float(np.linalg.norm(ba[:n] - bb[:n], axis=1)[track].max()),
        "max_dforce_track_n": float(df.max()),
        "median_dforce_track_n": float(np.median(df)),
    }


def _markdown(table: list[dict[str, Any]], traj: dict[str, Any]) -> str:
    lines = [
        "| group | profile | controller | seeds | var PyBullet N² | var servo N² | servo/PyBullet − 1 "
        "| seed spread | paired max | Δ mean N | ok |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in table:
        lines.append(
            f"| {r['group']} | {r['profile']} | {r['controller']} | {r['seeds']} | "
            f"{r['var_pybullet_n2']:.4f} | {r['var_servo_n2']:.4f} | {100 * r['var_rel_diff']:+.2f} % | "
            f"{100 * r['seed_spread']:.1f} % | {100 * r['paired_max_rel_diff']:.2f} % | "
            f"{r['mean_diff_n']:.1e} | {'yes' if r['ok'] else '**no**'} |"
        )
    n_ok = sum(r["ok"] for r in table)
    rel = np.array([abs(r["var_rel_diff"]) for r in table])
    lines += [
        "",
        f"{n_ok}/{len(table)} within the criterion; |servo/PyBullet − 1| of the seed-mean variance: "
        f"median {100 * np.median(rel):.2f} %, largest {100 * rel.max():.2f} %; largest Δ mean "
        f"{max(r['mean_diff_n'] for r in table):.1e} N.",
        "",
        f"Joint trajectories ({traj['profile']}, ε {traj['eps']}, seed {traj['seed']}; cycles "
        f"{traj['cycles'][0]} / {traj['cycles'][1]}): largest |Δq| in the approach "
        f"{traj['max_dq_approach_rad'] * 1e6:.1f} µrad, in tracking "
        f"{traj['max_dq_track_rad'] * 1e6:.2f} µrad (median over cycles of the largest joint "
        f"{traj['median_dq_track_rad'] * 1e6:.2f} µrad); ball centre ≤ "
        f"{traj['max_dball_track_m'] * 1e6:.2f} µm; true normal force in tracking: largest "
        f"difference {traj['max_dforce_track_n']:.3f} N, median {traj['median_dforce_track_n']:.4f} N.",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="runs/plant_agreement", help="output folder")
    ap.add_argument("--jobs", type=int, default=2, help="episode worker processes")
    ap.add_argument("--model", help="a trained run folder or model .zip (item 3)")
    ap.add_argument("--quick", action="store_true", help="1 seed, exp1 and 2 held-out (a check)")
    ap.add_argument(
        "--reuse",
        action="store_true",
        help="read the sets already evaluated in --out, run the rest",
    )
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = ["--jobs", str(args.jobs)]
    paper_seeds = "1" if args.quick else "5"
    small_seeds = "1" if args.quick else "2"
    heldout = "heldout:0,heldout:1" if args.quick else HELDOUT
    paper_profiles = "exp1" if args.quick else "exp1,exp2"
    groups: list[tuple[str, list[str]]] = [
        (
            "paper",
            ["--profiles", paper_profiles, "--eps", "0,0.12,0.15,0.5", "--seeds", paper_seeds],
        ),
        ("heldout", ["--profiles", heldout, "--eps", "0,0.15,0.5", "--seeds", small_seeds]),
    ]
    if args.model:
        groups.append(
            (
                "policy",
                [
                    "--profiles",
                    f"exp1,exp2,{heldout}",
                    "--eps",
                    "",
                    "--model",
                    args.model,
                    "--load-best",
                    "--seeds",
                    small_seeds,
                ],
            )
        )
    table: list[dict[str, Any]] = []
    for name, ev_args in groups:
        rows = {pl: _evaluate(out / name, pl, [*ev_args, *jobs], args.reuse) for pl in PLANTS}
        table += _compare(rows, name)
    traj = joint_trajectories()
    text = _markdown(table, traj)
    atomic_write_text(out / "agreement.md", text)
    doc = {
        "kind": "plant_agreement",
        "command": shlex.join(["python", "benchmarks/plant_agreement.py", *(argv or sys.argv[1:])]),
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "table": table,
        "trajectories": traj,
    }
    atomic_write_text(out / "agreement.json", json.dumps(doc, indent=2))
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
