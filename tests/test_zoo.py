"""The documented rl-baselines3-zoo command (docs/training.md) trains SurfTrack-v0, as a zoo user
runs it: ``python -m rl_zoo3.train --algo ppo --env SurfTrack-v0 --gym-packages surftrack_env
-conf train/hyperparams/ppo.yml ...``, here with a tiny budget on a short flat profile."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import REPO, short_flat_profile

pytest.importorskip("rl_zoo3", reason="rl_zoo3 is in the 'zoo' extra (pip install -e '.[zoo]')")


def test_documented_zoo_command_trains_with_our_hyperparameter_file(tmp_path: Path) -> None:
    prof = short_flat_profile()
    csv = tmp_path / "short22.csv"
    prof.to_csv(csv)
    logs = tmp_path / "logs"
    cmd = [
        sys.executable,
        "-m",
        "rl_zoo3.train",
        *("--algo", "ppo", "--env", "SurfTrack-v0", "--gym-packages", "surftrack_env"),
        *("-conf", "train/hyperparams/ppo.yml", "--vec-env", "dummy", "--device", "cpu"),
        # the documented options with a tiny budget and a short profile instead of 'generator'
        *("--env-kwargs", f"profile:'{csv}'", "randomize:False"),
        *("--eval-env-kwargs", f"profile:'{csv}'", "randomize:False"),
        *("--eval-freq", "64", "--eval-episodes", "1", "--save-freq", "-1"),
        *("-n", "128", "--hyperparams", "n_envs:1", "n_steps:64", "batch_size:32", "n_epochs:1"),
        *("--seed", "0", "-f", str(logs)),
    ]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.run(
        cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300, check=False
    )
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-4000:]
    (run,) = (logs / "ppo").glob("SurfTrack-v0_*")
    assert (run / "SurfTrack-v0.zip").is_file(), out[-4000:]
    assert (run / "SurfTrack-v0" / "vecnormalize.pkl").is_file()  # normalize: true was read
    config = (run / "SurfTrack-v0" / "config.yml").read_text()
    assert "log_std_init=-0.5" in config  # our hyperparameter file was used
