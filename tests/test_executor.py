"""The one executor (agents/pools.py): the local pool and a Ray cluster give the same rows, a killed
worker's episodes are re-run, Ctrl-C keeps what finished (issue 25).

The Ray tests share one two-node local cluster (``ray.cluster_utils.Cluster``, one CPU per node),
one connection to it (so its workers stay warm from test to test) and one ``--jobs 2`` reference
evaluation: two fixed ε on a 12 mm profile at 4× the paper's feed, two seeds (4 episodes of
≈ 0.5 s). They wait on files and process titles, never on fixed sleeps."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import pytest
from conftest import wait_for

from agents.pools import Executor, ExecutorError, ExecutorSpec, open_executor
from surftrack_env.profiles import SegmentBuilder
from train import evaluate

REPO = Path(__file__).resolve().parents[1]

#: per-episode fields that depend on the machine, not on the episode
MACHINE_FIELDS = ("wall_s",)


def _tiny_csv(folder: Path) -> Path:
    b = SegmentBuilder()
    b.flat(3.0).convex_arc(math.radians(-15), dx_mm=3.0).ramp(2.0)
    b.concave_arc(math.radians(0), dx_mm=3.0).flat(3.0)
    prof = b.build(
        "tiny",
        contact_start_mm=1.0,
        contact_end_mm=12.0,
        trim_windows_mm=((1.0, 1.3), (11.7, 12.0)),
    )
    path = folder / "tiny.csv"
    prof.to_csv(path)
    return path


def _evaluate(csv: Path, out: Path, *how: str, seeds: int = 2) -> tuple[int, dict[str, Any]]:
    rc = evaluate.main(
        [
            *(
                "--profiles",
                str(csv),
                "--eps",
                "0,0.5",
                "--seeds",
                str(seeds),
                "--env-kwargs",
                "dx_mm:0.048",
            ),
            *("--out", str(out), "--no-progress", *how),
        ]
    )
    path = out / "results.json"
    return rc, json.loads(path.read_text()) if path.exists() else {}


def _rows(doc: dict[str, Any]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k not in MACHINE_FIELDS} for r in doc["rows"]]


# ---------------------------------------------------------------------------------------------
# without Ray
# ---------------------------------------------------------------------------------------------


def _square(x: int) -> int:
    return x * x


def test_inline_and_pool_map_in_order() -> None:
    with open_executor(1) as ex:
        assert ex.kind == "inline" and ex.map(_square, [3, 1, 2]) == [9, 1, 4]
        assert ex.provenance == {"kind": "inline", "workers": 1, "nodes": 1}
    with Executor(ExecutorSpec(jobs=2)) as ex:
        assert ex.kind == "processes" and ex.workers == 2
        assert ex.map(_square, list(range(6))) == [0, 1, 4, 9, 16, 25]
        assert sorted(ex.imap_unordered(_square, [2, 3])) == [(0, 4), (1, 9)]


def test_bad_settings_and_missing_ray(monkeypatch) -> None:
    with pytest.raises(ExecutorError, match="--jobs"):
        ExecutorSpec(jobs=0)
    with pytest.raises(ExecutorError, match="max_retries"):
        ExecutorSpec(max_retries=-1)
    monkeypatch.setitem(__import__("sys").modules, "ray", None)  # not installed
    with pytest.raises(ExecutorError, match=r"surftrack\[cluster\]"):
        open_executor(ExecutorSpec(ray="auto"))


def test_evaluate_reports_a_missing_ray_as_bad_input(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.setitem(__import__("sys").modules, "ray", None)
    rc, _ = _evaluate(_tiny_csv(tmp_path), tmp_path / "out", "--ray", "auto")
    assert rc == 2 and "pip install" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# on a two-node Ray cluster
# ---------------------------------------------------------------------------------------------

ray = pytest.importorskip("ray", reason="the cluster extra (pip install 'surftrack[cluster]')")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    return _tiny_csv(tmp_path_factory.mktemp("prof"))


@pytest.fixture(scope="module")
def reference(tiny, tmp_path_factory) -> list[dict[str, Any]]:
    """The rows of ``--jobs 2`` (the local spawn pool)."""
    rc, doc = _evaluate(tiny, tmp_path_factory.mktemp("pool") / "out", "--jobs", "2")
    assert rc == 0 and doc["meta"]["executor"] == {"kind": "processes", "workers": 2, "nodes": 1}
    return _rows(doc)


@pytest.fixture(scope="module")
def cluster():
    """Two Ray nodes on this machine, one CPU each."""
    from ray.cluster_utils import Cluster

    small = {"num_cpus": 1, "object_store_memory": 80 * 2**20, "include_dashboard": False}
    c = Cluster(initialize_head=True, head_node_args=small)
    c.add_node(**{k: v for k, v in small.items() if k != "include_dashboard"})
    c.wait_for_nodes()
    ray.init(address=c.address, logging_level="WARNING")  # evaluate.py then uses this session
    yield c
    if ray.is_initialized():
        ray.shutdown()
    c.shutdown()


def _busy_workers() -> list[int]:
    """PIDs of the Ray worker processes running an episode now (Ray titles a worker by its
    task: ``ray::run_job`` while it runs one, ``ray::IDLE`` between tasks)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            title = (d / "cmdline").read_bytes()
        except OSError:
            continue
        if title.startswith(b"ray::run_job"):
            out.append(int(d.name))
    return out


def test_two_node_cluster_gives_the_rows_of_jobs_2(cluster, tiny, reference, tmp_path) -> None:
    rc, doc = _evaluate(tiny, tmp_path / "out", "--ray", cluster.address)
    assert rc == 0
    assert _rows(doc) == reference
    ex = doc["meta"]["executor"]
    assert ex["kind"] == "ray" and ex["address"] == cluster.address
    assert ex["workers"] == 2 and ex["nodes"] == 2 and ex["started_here"] is False
    assert ray.is_initialized()  # a session the caller opened stays open
    assert "Ray at" in (tmp_path / "out" / "report.md").read_text()


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="finds the worker through /proc (Linux)")
def test_a_killed_worker_is_rerun_with_the_same_rows(cluster, tiny, reference, tmp_path) -> None:
    killed: list[int] = []

    def kill_one() -> None:
        pid = wait_for(lambda: _busy_workers(), timeout_s=120, what="a busy Ray worker")[0]
        os.kill(pid, signal.SIGKILL)  # the worker dies mid-episode: Ray re-runs its task
        killed.append(pid)

    killer = threading.Thread(target=kill_one, daemon=True)
    killer.start()
    rc, doc = _evaluate(tiny, tmp_path / "out", "--ray", cluster.address)
    killer.join(timeout=5)
    assert killed, "no worker was killed"
    assert rc == 0
    assert _rows(doc) == reference


#: Ray's driver can abort on a race between a cancelled task and its reply in flight: a RAY_CHECK
#: in its task manager ("Tried to complete task that was not pending", a known family of Ray
#: bugs: ray-project/ray#54846, #54798); it kills the driver's process with exit status 1
RAY_CANCEL_RACE = "Tried to complete task that was not pending"


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="finds the workers through /proc (Linux)")
def test_ctrl_c_stops_the_cluster_tasks_and_keeps_the_finished(cluster, tiny, tmp_path) -> None:
    """A real Ctrl-C (SIGINT) to an evaluation on the cluster, in a process of its own (Ray's
    cancellation race, :data:`RAY_CANCEL_RACE`, would otherwise abort the test run itself). A run
    that Ray aborted so is run again, at most twice; every other outcome is judged as it is."""
    cmd = [sys.executable, str(REPO / "train" / "evaluate.py"), "--profiles", str(tiny)]
    # 24 episodes: the interrupt lands long before the last (4 would race it on a loaded machine)
    cmd += ["--eps", "0,0.5", "--seeds", "12", "--env-kwargs", "dx_mm:0.048", "--no-progress"]
    cmd += ["--ray", cluster.address]
    for attempt in range(3):
        out = tmp_path / f"out_{attempt}"
        partial = out / "results.partial.jsonl"
        log = tmp_path / f"stderr_{attempt}.txt"
        with log.open("w") as err_file:
            proc = subprocess.Popen(
                [*cmd, "--out", str(out)], cwd=REPO, stdout=subprocess.DEVNULL, stderr=err_file
            )
        try:
            wait_for(  # generous: a loaded machine starts the cluster's workers slowly
                lambda p=partial: p.exists() and p.read_text().strip(),
                timeout_s=300,
                what="a finished row",
            )
            proc.send_signal(signal.SIGINT)
            rc = proc.wait(timeout=120)
        finally:
            if proc.poll() is None:
                proc.kill()
        if rc == 130 or RAY_CANCEL_RACE not in log.read_text():
            break
    assert rc == 130, log.read_text()[-2000:]
    assert not (out / "results.json").exists()
    rows = [json.loads(line) for line in partial.read_text().splitlines()]
    assert 1 <= len(rows) < 24 and all(not r["error"] for r in rows)
    # the episodes still running were cancelled with their workers
    wait_for(lambda: not _busy_workers(), timeout_s=60, what="the cluster's tasks to stop")
