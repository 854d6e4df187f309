"""Helpers shared by the test modules (fixtures are found by pytest; plain helpers are imported
as ``from conftest import ...``)."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import pytest

from surftrack_env.profiles import Profile, SegmentBuilder

REPO = Path(__file__).resolve().parents[1]

T = TypeVar("T")


@pytest.fixture(scope="session", autouse=True)
def _ctrl_c_reaches_the_tests() -> None:
    """Ctrl-C as in a terminal, wherever the suite runs: a shell's background job (`cmd &`) starts
    with SIGINT ignored, and an ignored signal stays ignored in every process it starts, so the
    Ctrl-C tests (which interrupt themselves or a command they start) would see nothing."""
    import signal

    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture(scope="session", autouse=True)
def _compiled_kernels() -> None:
    """Compile (or load) the per-cycle kernels before the first test, so that no process a test
    starts with a deadline (a virtual cell, a training worker) spends seconds compiling."""
    from surftrack_env.warmup import warm_up

    warm_up()


def wait_for(
    probe: Callable[[], T], timeout_s: float = 60.0, what: str = "condition", poll_s: float = 0.05
) -> T:
    """Poll `probe` until it returns something truthy and return that; a wait on a counter or a
    file, never a fixed sleep. Fails the test after `timeout_s` [s] (a generous bound: it only
    limits how long a broken run hangs)."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = probe()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(poll_s)


def short_flat_profile(name: str = "short22", length_mm: float = 22.0) -> Profile:
    """A flat profile, contact from 2.5 mm to 2 mm before its end: ≈ 58 decisions per episode
    at 1.2 mm/s (the tiny budgets of the training tests)."""
    return (
        SegmentBuilder()
        .flat(length_mm)
        .build(
            name,
            contact_start_mm=2.5,
            contact_end_mm=length_mm - 2.0,
            trim_windows_mm=((2.5, 2.8),),
        )
    )


#: Env kwargs of the CMA-ES tests: 4× the paper's feed, so a tiny search takes seconds.
FAST_ENV: dict[str, Any] = {"dx_mm": 0.048}


def episode_var(tuner: Any, profile: Profile, seed: int, env_kwargs: dict | None = None) -> float:
    """Track-phase variance of F_n [N²] of one episode of `tuner` (agents/evaluation/metrics.py), run as
    evaluate.py runs it."""
    import gymnasium as gym

    import surftrack_env  # noqa: F401  (registers SurfTrack-v0)
    from agents.evaluation.metrics import episode_metrics
    from agents.evaluation.rollout import make_env_kwargs, run_episode

    kw = FAST_ENV if env_kwargs is None else env_kwargs
    env = gym.make("SurfTrack-v0", **make_env_kwargs(kw, tuner, profile))
    try:
        res = run_episode(env, tuner, seed)
    finally:
        env.close()
    return episode_metrics(res.log, profile, res.force_d_n).var_n2


def result_rows(out_dir: Path) -> list[dict[str, Any]]:
    """The rows of an evaluation's ``results.json``."""
    return json.loads((Path(out_dir) / "results.json").read_text())["rows"]


def tensorboard_scalar_count(tb_dir: Path, tag: str) -> int:
    """How many values of `tag` the TensorBoard event files under `tb_dir` hold so far."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    n = 0
    for f in Path(tb_dir).rglob("events.out.tfevents.*"):
        acc = EventAccumulator(str(f), size_guidance={"scalars": 0})
        acc.Reload()
        if tag in acc.Tags().get("scalars", []):
            n += len(acc.Scalars(tag))
    return n


_BARRIER: Any = None


def set_barrier(barrier: Any) -> None:
    """Pool initializer of :func:`open_study_together` (a barrier travels only at start-up)."""
    global _BARRIER
    _BARRIER = barrier


def open_study_together(url: str, name: str = "race") -> int:
    """Worker of the storage race test: wait at the barrier, then open the storage and create
    (or load) the study at the same instant as the other workers; returns the studies seen."""
    import optuna

    from agents.training.hpo import make_storage

    _BARRIER.wait(timeout=120)
    storage = make_storage(url)
    optuna.create_study(storage=storage, study_name=name, load_if_exists=True)
    return len(optuna.get_all_study_summaries(storage))
