"""Training throughput: PPO decisions per second with 1, 2 and 4 training envs.

    python benchmarks/train_throughput.py [--n-envs 1,2,4] [--rollouts 2] [--plants servo,pybullet]
        [--json out.json]

Builds the main job's PPO exactly as ``train/train.py --algo ppo`` does (train/hyperparams/ppo.yml:
the generator's profiles, domain randomisation, VecNormalize; ``SubprocVecEnv`` for more than one
env), warms it up with one rollout, then times ``learn`` over ``--rollouts`` more rollouts and
updates (n_envs × n_steps decisions each) — env stepping, the policy's forward passes and PPO's
updates together, as a training run spends them — and prints decisions/s per setting, on each
plant of ``--plants`` (the shipped hyperparameters train on ``servo``). Run it on
an otherwise idle machine: every env is a process, so other load takes cores from them.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.training.sb3_envs import make_train_env
from agents.training.sb3_factory import build_model, load_hyperparams, resolve_spec


def measure(n_envs: int, rollouts: int, plant: str, seed: int = 0) -> dict[str, Any]:
    """Decisions/s of PPO training with `n_envs` envs on `plant` over `rollouts` rollouts +
    updates."""
    block = load_hyperparams("ppo")
    block["env_kwargs"] = {**block.get("env_kwargs", {}), "plant": plant}
    spec = resolve_spec("ppo", block, n_envs=n_envs)
    norm = spec.normalize_kwargs if spec.normalize else None
    venv = make_train_env(spec.env_kwargs, spec.n_envs, seed, normalize_kwargs=norm)
    try:
        model = build_model(spec, venv, seed, "cpu")
        per_rollout = model.n_steps * n_envs  # type: ignore[attr-defined]
        model.learn(per_rollout)  # warm-up: processes started, kernels loaded
        t0 = time.perf_counter()
        model.learn(per_rollout * rollouts, reset_num_timesteps=False)
        wall = time.perf_counter() - t0
    finally:
        venv.close()
    return {"n_envs": n_envs, "plant": plant, "decisions": per_rollout * rollouts, "wall_s": wall,
            "decisions_per_s": per_rollout * rollouts / wall}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n-envs", default="1,2,4", help="comma-separated env counts")
    ap.add_argument("--rollouts", type=int, default=2, help="timed rollouts per setting")
    ap.add_argument("--plants", default="servo,pybullet", help="comma-separated plants")
    ap.add_argument("--json", help="also write the figures to this JSON file")
    args = ap.parse_args(argv)
    plants = [v.strip() for v in args.plants.split(",") if v.strip()]
    if not plants or any(pl not in ("servo", "pybullet") for pl in plants):
        ap.error("--plants takes servo and/or pybullet")
    counts = [int(v) for v in args.n_envs.split(",") if v.strip()]
    if not counts or min(counts) < 1 or args.rollouts < 1:
        ap.error("--n-envs needs positive integers and --rollouts >= 1")
    rows = []
    for n, plant in ((n, pl) for n in counts for pl in plants):
        r = measure(n, args.rollouts, plant)
        rows.append(r)
        print(
            f"PPO, {n} env(s), {plant} plant: {r['decisions_per_s']:6.1f} decisions/s "
            f"({r['decisions']} decisions in {r['wall_s']:.1f} s, {os.cpu_count()} cores)",
            flush=True,
        )
    if args.json:
        from surftrack_env.common.files import atomic_write_text

        atomic_write_text(args.json, json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
