"""The simulations of the identification, kept: a store that a further log reuses (amortised).

One **store** per (prior, pass configuration, settings, part, plant, simulator version, summary
version): ``ROOT/<key>/`` with ``store.json`` (what the key hashes, readable) and chunks
``chunk_<first>_<n>_<stamp>.npz`` (θ, the summaries, the simulation's index and seed, whether it
completed). A chunk is written atomically (:func:`~surftrack_env.common.files.atomic_path`) as
soon as its simulations are done, so Ctrl-C loses at most the unfinished ones; a reader loads
every whole chunk and skips an index it already has (two writers never corrupt it).

Simulation i of the store is the plausible cell i of the draw ``seed`` (:func:`~agents.identify.
prior.draw_theta`) run with the pass seed ``[seed, i]`` hashed (:func:`pass_seed`): a larger
budget extends the same stream, and the held-out cells of the coverage check are indices from
:data:`HOLDOUT_BASE` on, never trained on.

**The simulator version** (:func:`simulator_version`): a hash of every ``surftrack_env`` source
file (the pass, the plant, the controller, the sensor, the cells' table) — an edit of the
simulator makes a new store, never a mix of two simulators' results.

The simulations run through the project's executor (:mod:`agents.pools`: ``--jobs``, ``--ray``);
:func:`simulate_task` is the worker's function (module level, picklable task and result).
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from surftrack_env.common.files import atomic_path, atomic_write_text

from .prior import NAMES, cell_of_theta, draw_theta, prior_spec
from .summaries import SUMMARY_NAMES, SUMMARY_VERSION, SummaryError, pass_summaries

__all__ = [
    "DEFAULT_ROOT",
    "HOLDOUT_BASE",
    "PassSpec",
    "SimStore",
    "StoreError",
    "pass_seed",
    "simulate_task",
    "simulator_version",
]

log = logging.getLogger(__name__)

#: Where the stores live by default.
DEFAULT_ROOT = Path("runs/identify/sims")
#: The first index of the held-out simulations (the coverage check's cells): far above any
#: training budget, so a larger budget never trains on them.
HOLDOUT_BASE = 10_000_000
_STORE_SCHEMA = "surftrack-identify-store/1"


class StoreError(RuntimeError):
    """A store that cannot be used (unreadable, another key); the message says what to do."""


@functools.cache
def simulator_version() -> str:
    """A hash of every ``surftrack_env`` Python source file (path and bytes)."""
    import surftrack_env

    root = Path(surftrack_env.__file__).parent
    h = hashlib.sha256()
    for p in sorted(root.rglob("*.py")):
        h.update(str(p.relative_to(root)).encode())
        h.update(p.read_bytes())
    return "surftrack_env-" + h.hexdigest()[:16]


def pass_seed(seed: int, index: int) -> int:
    """The pass's run seed (the sensor's noise, the part) of simulation ``index``."""
    return int(np.random.default_rng([int(seed), int(index), 1]).integers(2**31 - 1))


@dataclass(frozen=True)
class PassSpec:
    """What a simulated pass runs with, apart from the cell: read from the log's header.

    Attributes:
        settings: ``exp1``/``exp2`` (F_d, the base gains, the nominal stiffness).
        profile: the part's name (a built-in or committed profile).
        identification: the pass's configuration (``IdentPassConfig.to_dict()``).
        track_gains: the tracking stretch's gains (ε, K_p, K_i, K_d) or None (the default).
        plant: the simulator's plant (``servo``).
        profile_sha256: the part's checksum where the log records it.
    """

    settings: str
    profile: str
    identification: Mapping[str, Any]
    track_gains: Mapping[str, float] | None = None
    plant: str = "servo"
    profile_sha256: str | None = None

    def record(self) -> dict[str, Any]:
        """JSON-able (the store's key, posterior.json)."""
        return {
            "settings": self.settings,
            "profile": self.profile,
            "profile_sha256": self.profile_sha256,
            "identification": dict(self.identification),
            "track_gains": None if self.track_gains is None else dict(self.track_gains),
            "plant": self.plant,
        }

    def pass_config(self) -> Any:
        """The :class:`~surftrack_env.ident_pass.IdentPassConfig` of the spec."""
        from surftrack_env.ident_pass import IdentPassConfig

        names = {f for f in IdentPassConfig.__dataclass_fields__}
        return IdentPassConfig(**{k: v for k, v in self.identification.items() if k in names})

    def gains(self) -> Any:
        """The tracking stretch's :class:`~surftrack_env.controller.ControllerGains` (None: the
        pass's default)."""
        if self.track_gains is None:
            return None
        from surftrack_env.controller import ControllerGains

        g = self.track_gains
        return ControllerGains(
            eps=float(g["eps"]), kp=float(g["kp"]), ki=float(g["ki"]), kd=float(g["kd"])
        )


#: ``simulate(cell_options, spec, seed) -> PassLog``: the simulator (default: the servo
#: plant's identification pass, :func:`run_pass`); one that returns a summary vector (an
#: array in :data:`SUMMARY_NAMES` order) instead is taken as is (a test's toy).
Simulator = Callable[[Mapping[str, Any], PassSpec, int], Any]


def run_pass(cell_options: Mapping[str, Any], spec: PassSpec, seed: int) -> Any:
    """One simulated identification pass (``surftrack_env.sim.ident``) of the cell."""
    from surftrack_env.sim.ident import simulate_identification_pass

    return simulate_identification_pass(
        dict(cell_options),
        settings=spec.settings,
        profile=spec.profile,
        seed=int(seed),
        plant=spec.plant,
        config=spec.pass_config(),
        gains=spec.gains(),
        file_precision=True,
    )


def simulate_task(
    task: tuple[np.ndarray, PassSpec, int, Simulator | None],
) -> tuple[np.ndarray, bool]:
    """The worker's job: ``(summaries, ok)`` of one pass of the cell θ (``task = (θ, spec,
    seed, simulator)``); a pass whose summaries cannot be computed (it stopped early: the relay
    or the force limit) is ``(NaN…, False)`` — a cell the pass cannot identify, left out of
    the training and counted (so is a cell the simulator refuses: a ValueError of the pass or
    the episode)."""
    theta, spec, seed, simulator = task
    sim = simulator or run_pass
    cell = cell_of_theta(theta)
    try:
        out = sim(cell.options(spec.settings), spec, seed)
        if isinstance(out, np.ndarray):  # a simulator of the summaries themselves (tests)
            return out.astype(float), bool(np.all(np.isfinite(out)))
        return pass_summaries(out), True
    except (SummaryError, ValueError, ArithmeticError) as exc:
        # the pass of this cell stopped or refused it (an episode's or the pass's own error):
        # the pass cannot identify it
        log.debug("simulation of %s failed: %s", cell, exc)
        return np.full(len(SUMMARY_NAMES), np.nan), False


class SimStore:
    """The simulations of one key (module docstring).

    Args:
        root: the stores' folder (default :data:`DEFAULT_ROOT`).
        spec: the pass the simulations run.
        seed: the draw's seed (cells and pass seeds).
        simulator_id: names the simulator (default :func:`simulator_version`); a test's toy
            simulator passes its own.
    """

    def __init__(
        self,
        root: str | Path,
        spec: PassSpec,
        seed: int,
        simulator_id: str | None = None,
    ) -> None:
        self.spec = spec
        self.seed = int(seed)
        self.simulator_id = simulator_id or simulator_version()
        self.key_record = {
            "schema": _STORE_SCHEMA,
            "prior": prior_spec(),
            "theta_names": list(NAMES),
            "summary_names": list(SUMMARY_NAMES),
            "summary_version": SUMMARY_VERSION,
            "simulator": self.simulator_id,
            "seed": self.seed,
            "pass": spec.record(),
        }
        text = json.dumps(self.key_record, sort_keys=True, default=str)
        self.key = hashlib.sha256(text.encode()).hexdigest()[:20]
        self.path = Path(root) / self.key
        self.path.mkdir(parents=True, exist_ok=True)
        meta = self.path / "store.json"
        if not meta.exists():
            atomic_write_text(meta, json.dumps(self.key_record, indent=2, default=str) + "\n")

    # -- reading ------------------------------------------------------------------------------
    def load(self) -> dict[str, np.ndarray]:
        """Every whole chunk's simulations, by index: ``index``, ``theta``, ``x``, ``ok``
        (sorted by index, each index once)."""
        idx_parts, th_parts, x_parts, ok_parts = [], [], [], []
        for p in sorted(self.path.glob("chunk_*.npz")):
            try:
                with np.load(p) as z:
                    idx_parts.append(z["index"])
                    th_parts.append(z["theta"])
                    x_parts.append(z["x"])
                    ok_parts.append(z["ok"])
            except (OSError, ValueError, KeyError) as exc:
                log.warning("skipping the unreadable chunk %s (%s)", p, exc)
        if not idx_parts:
            d = len(NAMES)
            return {
                "index": np.zeros(0, dtype=np.int64),
                "theta": np.zeros((0, d)),
                "x": np.zeros((0, len(SUMMARY_NAMES))),
                "ok": np.zeros(0, dtype=bool),
            }
        index = np.concatenate(idx_parts)
        _, first = np.unique(index, return_index=True)
        return {
            "index": index[first],
            "theta": np.concatenate(th_parts)[first],
            "x": np.concatenate(x_parts)[first],
            "ok": np.concatenate(ok_parts)[first],
        }

    def select(
        self, data: Mapping[str, np.ndarray], indices: Iterable[int]
    ) -> dict[str, np.ndarray]:
        """The rows of ``data`` (a :meth:`load`) whose index is in ``indices``."""
        want = np.fromiter((int(i) for i in indices), dtype=np.int64)
        m = np.isin(data["index"], want)
        return {k: np.asarray(v)[m] for k, v in data.items()}

    # -- writing ------------------------------------------------------------------------------
    def _write_chunk(self, rows: list[tuple[int, np.ndarray, np.ndarray, bool]]) -> None:
        if not rows:
            return
        rows = sorted(rows, key=lambda r: r[0])
        stamp = f"{time.time_ns():x}"
        p = self.path / f"chunk_{rows[0][0]:08d}_{len(rows)}_{stamp}.npz"
        with atomic_path(p) as tmp:
            np.savez(
                tmp,
                index=np.array([r[0] for r in rows], dtype=np.int64),
                theta=np.stack([r[1] for r in rows]),
                x=np.stack([r[2] for r in rows]),
                ok=np.array([r[3] for r in rows], dtype=bool),
            )

    def ensure(
        self,
        indices: Sequence[int],
        executor: Any,
        *,
        chunk: int = 100,
        simulator: Simulator | None = None,
        progress: Callable[[int, int], None] | None = None,
    ) -> int:
        """Simulate the ``indices`` the store lacks, through ``executor`` (an
        :class:`agents.pools.Executor`), writing a chunk every ``chunk`` finished simulations.
        Returns how many were simulated. Ctrl-C (KeyboardInterrupt) writes the finished ones
        as a chunk, then re-raises.
        """
        have = set(self.load()["index"].tolist())
        todo = [int(i) for i in indices if int(i) not in have]
        if not todo:
            return 0
        thetas = draw_theta(todo, self.seed)
        tasks = [
            (thetas[j], self.spec, pass_seed(self.seed, i), simulator) for j, i in enumerate(todo)
        ]
        buf: list[tuple[int, np.ndarray, np.ndarray, bool]] = []
        done = 0
        try:
            for j, (x, ok) in executor.imap_unordered(simulate_task, tasks):
                buf.append((todo[j], thetas[j], np.asarray(x, dtype=float), bool(ok)))
                done += 1
                if len(buf) >= chunk:
                    self._write_chunk(buf)
                    buf = []
                if progress is not None:
                    progress(done, len(todo))
        except KeyboardInterrupt:
            self._write_chunk(buf)
            log.warning("interrupted: %d of %d simulations kept in %s", done, len(todo), self.path)
            raise
        self._write_chunk(buf)
        return done
