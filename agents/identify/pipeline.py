"""``surftrack-identify LOG…``: from identification pass logs to a posterior over the cell.

1. **Read** each log (:func:`~surftrack_env.pass_log.read_pass_log`: schema, rows, cycle count,
   truncation) and its pass: the settings, the part, the pass's configuration and the tracking
   gains from the header (:func:`spec_of_log`); every log must be of one pass and one settings
   (else :class:`IdentifyInputError`), and a ``--store`` given must be of that pass.
2. **Summaries** of each log (:mod:`agents.identify.summaries`; a log without contact or with a
   segment missing is refused).
3. **Simulations**: the store of that pass (:class:`~agents.identify.store.SimStore`) is
   extended to the budget through the executor; a further log of the same pass finds them done.
4. **Inference**: MNPE trained on the store's simulations (cached beside them, so a further log
   samples at once), checked on held-out simulations (coverage, what is seen).
5. **Per log**: the misfit test; posterior draws (several logs: the first log's draws weighted by
   the others' posterior densities, under the uniform prior p(θ | x₁…xₙ) ∝ Π q(θ | xⱼ)); the
   not-seen unknowns redrawn from their prior; the MAP; the go/no-go.
6. **Outputs** (:mod:`agents.identify.report`): posterior.json, report.md and its plots.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from surftrack_env.experiments import EXPERIMENTS, settings_for
from surftrack_env.pass_log import PassLogError, read_pass_log

from .inference import (
    Calibration,
    Decision,
    Fitted,
    Misfit,
    TrainSettings,
    coverage,
    decide,
    fit_posterior,
    map_index,
    misfit,
    not_seen_from_prior,
)
from .prior import values_of_theta
from .store import DEFAULT_ROOT, HOLDOUT_BASE, PassSpec, SimStore, Simulator
from .summaries import SummaryError, pass_summaries

__all__ = [
    "Identification",
    "IdentifyConfig",
    "IdentifyInputError",
    "identify",
    "read_logs",
    "spec_of_log",
]

log = logging.getLogger(__name__)


class IdentifyInputError(ValueError):
    """A log (or a set of logs, a truth file, a store) the identification cannot use; the
    message names the file and what to do."""


@dataclass(frozen=True)
class IdentifyConfig:
    """One identification.

    Attributes:
        simulations: the training budget (simulations of the store, indices 0…N−1).
        holdout: the held-out simulations of the coverage check.
        seed: the store's draw seed.
        n_samples: posterior draws written to posterior.json.
        ppc: simulated passes of posterior draws beside the logged trace.
        chunk: simulations per stored chunk.
        root: the stores' folder.
        store: a store folder the logs must match (None: the logs' own, under ``root``).
        train: the MNPE's training.
        plant: the simulator's plant.
    """

    simulations: int = 3000
    holdout: int = 200
    seed: int = 0
    n_samples: int = 2000
    ppc: int = 6
    chunk: int = 100
    root: Path = DEFAULT_ROOT
    store: Path | None = None
    train: TrainSettings = field(default_factory=TrainSettings)
    plant: str = "servo"


def spec_of_log(lg: Any, plant: str = "servo") -> PassSpec:
    """The pass a log ran (its header), to simulate it.

    Raises:
        IdentifyInputError: no identification pass, or a set-point other than the settings'.
    """
    h = lg.header
    where = str(lg.path)
    ident = h.get("identification")
    if not isinstance(ident, Mapping):
        raise IdentifyInputError(
            f"{where}: not an identification pass (its header has no 'identification'); drive "
            "one with `surftrack-drive --identify`"
        )
    prof = h.get("profile") or {}
    name = str(prof.get("name", "")) if isinstance(prof, Mapping) else str(prof)
    if not name:
        raise IdentifyInputError(f"{where}: the header names no profile")
    settings = str(h.get("settings") or settings_for("auto", name))
    if settings not in EXPERIMENTS:
        raise IdentifyInputError(
            f"{where}: unknown settings {settings!r}; valid: {sorted(EXPERIMENTS)}"
        )
    fd_set = float(EXPERIMENTS[settings].force_d_n)
    cfg = h.get("config") or {}
    fd_log = cfg.get("force_d_n") if isinstance(cfg, Mapping) else None
    if fd_log is not None and abs(float(fd_log) - fd_set) > 1e-6 * fd_set:
        raise IdentifyInputError(
            f"{where}: the pass ran F_d = {float(fd_log):g} N, the {settings} settings' is "
            f"{fd_set:g} N; the simulator runs the settings' own set-point — drive the pass "
            "without --force-d-n"
        )
    gains = h.get("gains") or {}
    # the simulator's header has {"track": {...}}, the driver's fixed gains {"gains": {...}}
    track = (gains.get("track") or gains.get("gains")) if isinstance(gains, Mapping) else None
    tg = None
    if isinstance(track, Mapping) and all(k in track for k in ("eps", "kp", "ki", "kd")):
        tg = {k: float(track[k]) for k in ("eps", "kp", "ki", "kd")}
        from surftrack_env.ident_pass import default_track_gains

        d = default_track_gains(settings)
        if all(abs(tg[k] - float(getattr(d, k))) <= 1e-9 * max(1.0, abs(tg[k])) for k in tg):
            tg = None  # the pass's default: one store for every default pass
    sha = prof.get("sha256") if isinstance(prof, Mapping) else None
    return PassSpec(
        settings=settings,
        profile=name,
        identification={k: v for k, v in ident.items()},
        track_gains=tg,
        plant=plant,
        profile_sha256=sha,
    )


def read_logs(paths: Sequence[str | Path], plant: str = "servo") -> tuple[list[Any], PassSpec]:
    """Read and check the logs; they must be of one pass.

    Raises:
        IdentifyInputError: a log that cannot be read (PassLogError's message), no
            identification pass, or logs of different passes or settings.
    """
    if not paths:
        raise IdentifyInputError("no log given")
    logs, specs = [], []
    for p in paths:
        try:
            lg = read_pass_log(p)
        except PassLogError as exc:
            raise IdentifyInputError(f"cannot use the log: {exc}") from None
        logs.append(lg)
        specs.append(spec_of_log(lg, plant))
    first = specs[0].record()
    for p, s in zip(paths[1:], specs[1:], strict=True):
        rec = s.record()
        diff = sorted(k for k in first if first[k] != rec[k])
        if diff:
            raise IdentifyInputError(
                f"{p} is a pass of other {', '.join(diff)} than {paths[0]}: identify logs of "
                "one pass (one settings, part and pass configuration) together"
            )
    return logs, specs[0]


def _check_store(store: Path, spec: PassSpec) -> None:
    meta = store / "store.json"
    try:
        rec = json.loads(meta.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise IdentifyInputError(f"--store {store}: not a simulation store ({exc})") from None
    have = rec.get("pass") or {}
    want = spec.record()
    diff = sorted(k for k in want if have.get(k) != want[k])
    if diff:
        raise IdentifyInputError(
            f"the log is a pass of other {', '.join(diff)} than the store {store} "
            f"(store: {', '.join(f'{k}={have.get(k)!r}' for k in diff if k != 'identification')}"
            f"{'; identification differs' if 'identification' in diff else ''}): a log of "
            "another cell set-up or settings — leave out --store to simulate its own"
        )


@dataclass
class LogResult:
    """One log's (or the logs' combined) identification."""

    path: str
    x: np.ndarray
    misfit: Misfit
    samples: np.ndarray
    map_theta: np.ndarray
    decision: Decision
    ess: float | None = None


@dataclass
class Identification:
    """What :func:`identify` found.

    Attributes:
        spec: the pass.
        store: the simulation store.
        fitted: the trained posterior.
        calibration: the held-out check.
        logs: the logs read.
        results: one per log (several logs: also the combined one, last).
        combined: the result the outputs are of (the only log's, or the combined).
        timings: wall times [s] of each stage.
        simulated: simulations run now (0: the store had them all).
        failed_fraction: the fraction of the store's simulations whose pass did not complete.
    """

    spec: PassSpec
    store: SimStore
    fitted: Fitted
    calibration: Calibration
    logs: list[Any]
    results: list[LogResult]
    combined: LogResult
    timings: dict[str, float]
    simulated: int
    failed_fraction: float

    def values(self, theta: np.ndarray) -> dict[str, Any]:
        """The table's values of θ."""
        return values_of_theta(theta)


def _fitted_path(store: SimStore, n: int, train: TrainSettings, holdout: int) -> Path:
    from . import inference

    # the training's code is part of the key: an edit of it never loads a stale posterior
    code = Path(inference.__file__).read_bytes()
    h = hashlib.sha256(json.dumps([n, holdout, train.record()], sort_keys=True).encode() + code)
    h = h.hexdigest()[:12]
    return store.path / f"posterior_{n}_{h}.pt"


def _load_or_fit(
    store: SimStore, data: Mapping[str, np.ndarray], cfg: IdentifyConfig
) -> tuple[Fitted, Calibration]:
    import pickle

    from surftrack_env.common.files import atomic_path

    tr = store.select(data, range(cfg.simulations))
    ho = store.select(data, range(HOLDOUT_BASE, HOLDOUT_BASE + cfg.holdout))
    path = _fitted_path(store, cfg.simulations, cfg.train, cfg.holdout)
    if path.exists():
        try:
            with open(path, "rb") as fh:
                fitted, cal = pickle.load(fh)
            log.info("using the trained posterior %s", path)
            return fitted, cal
        except Exception as exc:  # a stale or broken cache: train again
            log.warning("cannot load %s (%s): training again", path, exc)
    fitted = fit_posterior(tr["theta"], tr["x"], cfg.train)
    log.info(
        "trained MNPE on %d simulations (epochs per member: %s)", fitted.n_train, fitted.epochs
    )
    cal = coverage(fitted, ho["theta"], ho["x"])
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        pickle.dump((fitted, cal), fh)
    return fitted, cal


def _resample(samples: np.ndarray, logw: np.ndarray, n: int, seed: int) -> tuple[np.ndarray, float]:
    w = np.exp(logw - np.max(logw))
    w /= w.sum()
    ess = float(1.0 / np.sum(w**2))
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(samples), size=n, replace=True, p=w)
    return samples[idx], ess


def _one(
    fitted: Fitted,
    cal: Calibration,
    path: str,
    x: np.ndarray,
    xs: tuple[np.ndarray, np.ndarray],
    cfg: IdentifyConfig,
    seed: int,
) -> LogResult:
    fit = misfit(x, *xs)
    raw = fitted.sample(x, cfg.n_samples, seed=seed)
    j = map_index(fitted, raw, x)
    samples = not_seen_from_prior(raw, cal.seen, seed=seed + 1)
    return LogResult(path, x, fit, samples, raw[j].copy(), decide(fit, samples))


def identify(
    paths: Sequence[str | Path],
    cfg: IdentifyConfig,
    executor_factory: Callable[[], Any],
    *,
    simulator: Simulator | None = None,
    simulator_id: str | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Identification:
    """The identification of the cell from ``paths`` (module docstring).

    Args:
        paths: pass logs of one pass.
        cfg: the budget and the store.
        executor_factory: opens the executor (:func:`agents.pools.open_executor`) — only when
            simulations are missing.
        simulator: the simulator (None: the servo plant's pass); a test's toy passes its own
            with ``simulator_id``.
        progress: called with (done, total) as simulations finish.

    Raises:
        IdentifyInputError: bad logs (see :func:`read_logs`), summaries that cannot be computed,
            a ``--store`` of another pass.
        KeyboardInterrupt: Ctrl-C; the finished simulations stay in the store.
    """
    t0 = time.perf_counter()
    logs, spec = read_logs(paths, cfg.plant)
    xs_obs = []
    for p, lg in zip(paths, logs, strict=True):
        try:
            xs_obs.append(pass_summaries(lg))
        except SummaryError as exc:
            raise IdentifyInputError(f"{p}: {exc}") from None
    if cfg.store is not None:
        _check_store(Path(cfg.store), spec)
        root = Path(cfg.store).parent
    else:
        root = Path(cfg.root)
    store = SimStore(root, spec, cfg.seed, simulator_id=simulator_id)
    if cfg.store is not None and store.path.resolve() != Path(cfg.store).resolve():
        raise IdentifyInputError(
            f"--store {cfg.store} is of another prior, simulator or summary version than this "
            f"pass's ({store.path}); leave out --store"
        )
    t_read = time.perf_counter()
    want = [*range(cfg.simulations), *range(HOLDOUT_BASE, HOLDOUT_BASE + cfg.holdout)]
    have = set(store.load()["index"].tolist())
    simulated = 0
    if any(i not in have for i in want):
        with executor_factory() as ex:
            simulated = store.ensure(
                want, ex, chunk=cfg.chunk, simulator=simulator, progress=progress
            )
    t_sim = time.perf_counter()
    data = store.load()
    tr = store.select(data, range(cfg.simulations))
    ho = store.select(data, range(HOLDOUT_BASE, HOLDOUT_BASE + cfg.holdout))
    failed = float(1.0 - np.mean(tr["ok"])) if len(tr["ok"]) else 0.0
    fitted, cal = _load_or_fit(store, data, cfg)
    t_fit = time.perf_counter()
    x_train = tr["x"][tr["ok"]]
    x_ho = ho["x"][ho["ok"]]
    results = [
        _one(fitted, cal, str(p), x, (x_train, x_ho), cfg, cfg.seed + 17 * i)
        for i, (p, x) in enumerate(zip(paths, xs_obs, strict=True))
    ]
    combined = results[0]
    if len(results) > 1:
        n_prop = max(4 * cfg.n_samples, 8000)
        prop = fitted.sample(xs_obs[0], n_prop, seed=cfg.seed + 99)
        logw = np.zeros(len(prop))
        for x in xs_obs[1:]:
            logw += fitted.log_prob(prop, x)
        raw, ess = _resample(prop, logw, cfg.n_samples, cfg.seed + 98)
        fits = [r.misfit for r in results]
        worst = min(fits, key=lambda m: (m.fits, m.p_value))
        lp = logw + fitted.log_prob(prop, xs_obs[0])
        j = int(np.argmax(np.where(np.isfinite(lp), lp, -np.inf)))
        final = not_seen_from_prior(raw, cal.seen, seed=cfg.seed + 97)
        dec = decide(worst, final)
        if ess < 50:
            dec.reasons.append(
                f"the logs' posteriors barely overlap (effective sample size {ess:.0f}): the "
                "logs may be of different cells"
            )
        combined = LogResult(
            "combined: " + ", ".join(str(p) for p in paths),
            np.mean(xs_obs, axis=0),
            worst,
            final,
            prop[j].copy(),
            dec,
            ess,
        )
        results.append(combined)
    t_post = time.perf_counter()
    return Identification(
        spec=spec,
        store=store,
        fitted=fitted,
        calibration=cal,
        logs=logs,
        results=results,
        combined=combined,
        timings={
            "read_s": t_read - t0,
            "simulate_s": t_sim - t_read,
            "train_s": t_fit - t_sim,
            "posterior_s": t_post - t_fit,
        },
        simulated=simulated,
        failed_fraction=failed,
    )
