"""The one executor of every parallel job: in this process, a local spawn pool, or a Ray cluster.

The evaluation (:mod:`agents.evaluation.pipeline`), the CMA-ES searches (:mod:`agents.searches.cma_search`) and the
seeds of ``benchmarks/tuner_report.sh`` (:func:`run_commands`) hand their tasks — one episode, or
one candidate's episodes — to an :class:`Executor` built from an :class:`ExecutorSpec`:

- ``jobs=1`` (no Ray): every task in this process, in order;
- ``jobs=N``: ``N`` spawned worker processes (:func:`spawn_pool`) that leave Ctrl-C to the parent;
- ``ray=ADDRESS``: Ray tasks. ``"auto"`` or an address (``HOST:PORT``, ``ray://HOST:10001``)
  joins a running cluster; ``""`` joins the cluster of ``RAY_ADDRESS`` when it is set and
  otherwise starts a local one of ``jobs`` CPUs. A task killed with its worker process or node is
  re-run by Ray (``max_retries``); an exception raised by the task itself is not retried.

Results never depend on where a task ran: every task carries its own seed (an episode's seed is
part of its key), and the per-worker caches (:mod:`agents.evaluation.pipeline`'s env, :mod:`agents.searches.cma_search`'s
envs) are module-level state of the worker process, which Ray keeps between the tasks it runs there
— no PyBullet client travels between processes, only the task and its result.

Ctrl-C (``KeyboardInterrupt`` while results are awaited): :meth:`Executor.close` with ``failed``
drops the queue and stops the tasks still running (the pool's processes are terminated, Ray's tasks
cancelled with their workers), and a local Ray cluster this executor started is shut down; what
finished before has already been handed to the caller.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import subprocess
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from typing import Any, TypeVar

__all__ = [
    "CLUSTER_EXTRA",
    "Executor",
    "ExecutorError",
    "ExecutorSpec",
    "add_executor_arguments",
    "close_pool",
    "open_executor",
    "run_commands",
    "spawn_pool",
    "spec_from_args",
]

log = logging.getLogger(__name__)

T = TypeVar("T")
R = TypeVar("R")

#: the pip extra that installs Ray
CLUSTER_EXTRA = "cluster"


class ExecutorError(RuntimeError):
    """The executor cannot run: Ray missing or unreachable, bad settings, a task lost for good."""


# ---------------------------------------------------------------------------------------------
# the local spawn pool
# ---------------------------------------------------------------------------------------------


def _worker_init() -> None:
    import signal

    # Ctrl-C is the parent's to handle: it cancels the queue and stops the workers
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")


def spawn_pool(jobs: int) -> ProcessPoolExecutor:
    """A pool of ``jobs`` spawned worker processes that ignore SIGINT."""
    return ProcessPoolExecutor(
        max_workers=jobs, mp_context=mp.get_context("spawn"), initializer=_worker_init
    )


def close_pool(pool: ProcessPoolExecutor, failed: bool) -> None:
    """Shut ``pool`` down: wait for it (``failed`` false), or drop its queue and terminate the
    processes it started (interrupted or failed)."""
    if not failed:
        pool.shutdown(wait=True)
        return
    procs = list(getattr(pool, "_processes", {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        if p.is_alive():
            p.terminate()
    for p in procs:
        p.join(timeout=5)


# ---------------------------------------------------------------------------------------------
# the executor
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ExecutorSpec:
    """Where the tasks run.

    Attributes:
        jobs: worker processes of the local pool (1: in this process); with ``ray=""`` and no
            ``RAY_ADDRESS``, the CPUs of the local Ray cluster started.
        ray: None: no Ray; ``""``: ``RAY_ADDRESS`` or a new local cluster; ``"auto"`` or an
            address: join that cluster.
        max_retries: how often Ray re-runs a task whose worker process or node died (≥ 0).
        inline_single: ``jobs=1`` without Ray runs in this process (False: in one worker
            process, as a benchmark compares like with like).
    """

    jobs: int = 1
    ray: str | None = None
    max_retries: int = 3
    inline_single: bool = True

    def __post_init__(self) -> None:
        if not (isinstance(self.jobs, int) and self.jobs >= 1):
            raise ExecutorError(f"--jobs must be an integer ≥ 1, got {self.jobs!r}")
        if not (isinstance(self.max_retries, int) and self.max_retries >= 0):
            raise ExecutorError(f"max_retries must be an integer ≥ 0, got {self.max_retries!r}")


class Executor:
    """Runs tasks ``fn(task)`` in this process, a spawn pool or on Ray (see the module docstring).

    Use as a context manager (or call :meth:`close`). :meth:`imap_unordered` yields results as
    they finish, :meth:`map` returns them in order; :attr:`provenance` says where they ran.
    """

    def __init__(self, spec: ExecutorSpec) -> None:
        self.spec = spec
        self._pool: ProcessPoolExecutor | None = None
        self._ray: Any = None
        self._ray_started = False  # a local cluster started here (stopped by close)
        self._ray_joined = False  # this executor connected (disconnected by close)
        self._remote: dict[tuple[Callable[..., Any], float], Any] = {}
        self._pending: list[Any] = []
        self.address: str | None = None
        if spec.ray is not None:
            self._open_ray(spec)
        elif spec.jobs > 1 or not spec.inline_single:
            self._pool = spawn_pool(spec.jobs)

    # -- set-up --------------------------------------------------------------------------------
    def _open_ray(self, spec: ExecutorSpec) -> None:
        try:
            import ray
        except ImportError:
            raise ExecutorError(
                f"--ray needs Ray: pip install 'surftrack[{CLUSTER_EXTRA}]' (or "
                "'ray[default]>=2.9') on every machine of the cluster"
            ) from None
        self._ray = ray
        if ray.is_initialized():  # a caller (a test, a notebook) connected already
            log.info("using the Ray session this process already has")
        else:
            address = spec.ray or os.environ.get("RAY_ADDRESS") or None
            try:
                if address is None:
                    ray.init(
                        address="local",  # a new cluster, never the last one started here
                        num_cpus=spec.jobs,
                        include_dashboard=False,
                        logging_level=logging.WARNING,
                    )
                    self._ray_started = True
                else:
                    ray.init(address=address, logging_level=logging.WARNING)
                self._ray_joined = True
            except (ConnectionError, RuntimeError, ValueError) as exc:
                raise ExecutorError(
                    f"cannot join the Ray cluster at {address!r}: {exc}; start it with "
                    "`ray start --head` (docs/training.md, 'Running on several machines')"
                ) from None
        ctx = ray.get_runtime_context()
        self.address = getattr(ctx, "gcs_address", None) or spec.ray or "local"
        log.info("Ray cluster %s: %d workers on %d nodes", self.address, self.workers, self.nodes)

    # -- what it is ----------------------------------------------------------------------------
    @property
    def kind(self) -> str:
        """``"inline"``, ``"processes"`` or ``"ray"``."""
        if self._ray is not None:
            return "ray"
        return "processes" if self._pool is not None else "inline"

    @property
    def workers(self) -> int:
        """Tasks that run at once: the pool's processes, the Ray cluster's CPUs (now), 1 inline."""
        if self._ray is not None:
            return int(self._ray.cluster_resources().get("CPU", 0))
        return self.spec.jobs

    @property
    def nodes(self) -> int:
        """Machines (Ray nodes alive; 1 otherwise)."""
        if self._ray is None:
            return 1
        return sum(1 for n in self._ray.nodes() if n.get("Alive"))

    @property
    def provenance(self) -> dict[str, Any]:
        """Where the tasks ran, for result files: kind, address (Ray), workers, nodes."""
        out: dict[str, Any] = {"kind": self.kind, "workers": self.workers, "nodes": self.nodes}
        if self._ray is not None:
            out["address"] = self.address
            out["started_here"] = self._ray_started
            out["max_retries"] = self.spec.max_retries
        return out

    # -- running -------------------------------------------------------------------------------
    def _remote_of(self, fn: Callable[..., Any], num_cpus: float) -> Any:
        r = self._remote.get((fn, num_cpus))
        if r is None:
            # a task killed with its worker process (or its node) is re-run by Ray
            r = self._ray.remote(num_cpus=num_cpus, max_retries=self.spec.max_retries)(fn)
            self._remote[(fn, num_cpus)] = r
        return r

    def imap_unordered(
        self, fn: Callable[[T], R], tasks: Sequence[T], num_cpus: float = 1.0
    ) -> Iterator[tuple[int, R]]:
        """``(index, fn(tasks[index]))`` as the tasks finish (in order when inline).

        ``fn`` must be importable (a module-level function) and its tasks and results picklable;
        ``num_cpus``: the CPUs Ray reserves per task (the pool runs one task per process).

        Raises:
            ExecutorError: a Ray task lost more than ``max_retries`` times.
            Exception: whatever ``fn`` raised (the first one seen).
        """
        if self._ray is not None:
            yield from self._imap_ray(fn, tasks, num_cpus)
        elif self._pool is not None:
            pending: dict[Future, int] = {self._pool.submit(fn, t): i for i, t in enumerate(tasks)}
            while pending:
                finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in finished:
                    yield pending.pop(fut), fut.result()
        else:
            for i, t in enumerate(tasks):
                yield i, fn(t)

    def _imap_ray(
        self, fn: Callable[[T], R], tasks: Sequence[T], num_cpus: float
    ) -> Iterator[tuple[int, R]]:
        ray = self._ray
        remote = self._remote_of(fn, num_cpus)
        index = {}
        for i, t in enumerate(tasks):
            ref = remote.remote(t)
            index[ref] = i
        self._pending = list(index)
        while self._pending:
            done, self._pending = ray.wait(self._pending, num_returns=1)
            for ref in done:
                try:
                    value = ray.get(ref)
                except (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError) as exc:
                    raise ExecutorError(
                        f"a task was lost {self.spec.max_retries + 1} times with its worker "
                        f"({type(exc).__name__}); is the cluster short of memory?"
                    ) from None
                except ray.exceptions.RayTaskError as exc:
                    raise exc.as_instanceof_cause() from None
                yield index.pop(ref), value

    def map(self, fn: Callable[[T], R], tasks: Sequence[T], num_cpus: float = 1.0) -> list[R]:
        """``[fn(t) for t in tasks]``, run in parallel, in the order of ``tasks``."""
        out: list[Any] = [None] * len(tasks)
        for i, r in self.imap_unordered(fn, tasks, num_cpus):
            out[i] = r
        return out

    # -- tear-down -----------------------------------------------------------------------------
    def close(self, failed: bool = False) -> None:
        """Shut down: wait for the pool (``failed`` false), or drop the queue and stop the
        running tasks (interrupted or failed); disconnect from Ray, stopping a local cluster this
        executor started."""
        if self._pool is not None:
            close_pool(self._pool, failed)
            self._pool = None
        if self._ray is not None:
            ray, self._ray = self._ray, None
            for ref in self._pending:
                ray.cancel(ref, force=True)
            self._pending = []
            if self._ray_joined:  # disconnects; stops the cluster only when started here
                ray.shutdown()

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        self.close(failed=exc_type is not None)


def open_executor(spec: ExecutorSpec | int) -> Executor:
    """The :class:`Executor` of ``spec`` (an int: that many local processes).

    Raises:
        ExecutorError: bad settings, Ray not installed or its cluster unreachable.
    """
    return Executor(spec if isinstance(spec, ExecutorSpec) else ExecutorSpec(jobs=spec))


# ---------------------------------------------------------------------------------------------
# command lines
# ---------------------------------------------------------------------------------------------


def add_executor_arguments(group: Any, default_jobs: int = 1) -> None:
    """``--jobs N`` and ``--ray [ADDRESS]`` on an argparse parser or group."""
    group.add_argument(
        "--jobs",
        type=int,
        default=default_jobs,
        help="worker processes (1 = in this process); with --ray and no cluster to join, the "
        "CPUs of the local Ray cluster",
    )
    group.add_argument(
        "--ray",
        nargs="?",
        const="",
        default=None,
        metavar="ADDRESS",
        help="run the tasks on Ray: 'auto' or HOST:PORT joins a running cluster (`ray start "
        "--head`), no ADDRESS joins $RAY_ADDRESS or starts a local one (pip install "
        f"'surftrack[{CLUSTER_EXTRA}]')",
    )


def spec_from_args(args: Any) -> ExecutorSpec:
    """The :class:`ExecutorSpec` of parsed ``--jobs`` / ``--ray`` options."""
    return ExecutorSpec(jobs=args.jobs, ray=getattr(args, "ray", None))


# ---------------------------------------------------------------------------------------------
# whole commands as tasks (the seeds of benchmarks/tuner_report.sh)
# ---------------------------------------------------------------------------------------------


def _run_command(task: tuple[Sequence[str], str, Mapping[str, str]]) -> int:
    """Run one command line in ``cwd`` with extra environment; its exit status."""
    argv, cwd, env = task
    return subprocess.run(list(argv), cwd=cwd, env={**os.environ, **env}, check=False).returncode


def run_commands(
    commands: Sequence[Sequence[str]],
    spec: ExecutorSpec,
    cwd: str | None = None,
    cpus_per_command: float = 1.0,
) -> list[int]:
    """Run whole command lines as tasks, ``cpus_per_command`` CPUs reserved for each on Ray
    (their outputs go where the command writes them, so a cluster needs ``cwd`` on a shared file
    system). Returns the exit statuses in order."""
    where = os.path.abspath(cwd or os.getcwd())
    tasks = [(list(c), where, {}) for c in commands]
    with open_executor(spec) as ex:
        return ex.map(_run_command, tasks, num_cpus=cpus_per_command)


def _main(argv: Sequence[str] | None = None) -> int:
    """``python -m agents.pools [--jobs N] [--ray [ADDRESS]] -- CMD ... [';;' CMD ...]``: run the
    commands (separated by ``;;``) as parallel tasks; exit status 0 when all succeed."""
    import argparse
    import sys

    p = argparse.ArgumentParser(prog="python -m agents.pools", description=_main.__doc__)
    add_executor_arguments(p)
    p.add_argument("--cpus", type=float, default=1.0, help="CPUs per command (Ray)")
    p.add_argument("command", nargs=argparse.REMAINDER, help="commands, separated by ';;'")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    words = [w for w in args.command if w != "--"]
    commands: list[list[str]] = [[]]
    for w in words:
        if w == ";;":
            commands.append([])
        else:
            commands[-1].append(w)
    commands = [c for c in commands if c]
    if not commands:
        p.error("no command given")
    try:
        codes = run_commands(commands, spec_from_args(args), cpus_per_command=args.cpus)
    except ExecutorError as exc:
        print(f"agents.pools: error: {exc}", file=sys.stderr)
        return 2
    for c, rc in zip(commands, codes, strict=True):
        if rc:
            log.error("exit status %d: %s", rc, " ".join(c))
    return 0 if not any(codes) else 1


if __name__ == "__main__":
    raise SystemExit(_main())
