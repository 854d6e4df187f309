"""The inference: sbi's mixed neural posterior estimation (MNPE) over the prior's θ, the checks
of its calibration on held-out simulations, and the go/no-go of one log.

**Why MNPE.** Three of the unknowns are discrete (the command latency in cycles, the CS8's
interpolation, where the noise enters). MNPE (sbi ≥ 0.25) estimates p(θ_discrete | x) with a
categorical net and p(θ_continuous | x, θ_discrete) with a flow, so the latency is a real
category — a posterior probability per value — and not a rounded continuous number. The
continuous part is a masked autoregressive flow (sbi's ``MAFConfig``: 4 transforms of 64 hidden
units; small, as the summaries are few and the budget ~10³ simulations: an NSF trained 40× slower
on the same data here for no gain at this budget). x is z-scored by sbi; the summaries are
physical numbers (:mod:`agents.identify.summaries`). Three members trained from different seeds
make the posterior, an equal mixture (:class:`Fitted`): one member alone was over-confident on
held-out cells (a 80 % interval covering the truth on 66–79 % of them).

**Calibration** (:func:`coverage`): on held-out simulated cells (never trained on), the
fraction whose central x % posterior interval covers the true value, per unknown (SBC-style
expected coverage); for a category, whether the truth lies in the most probable categories that
together hold x % of the posterior mass. Beside it, per unknown, the **contraction** 1 −
E[posterior variance]/prior variance (continuous) or the MAP accuracy (discrete): what the pass
can see. An unknown below :data:`SEEN_CONTRACTION` (or a category whose MAP accuracy is below
:data:`SEEN_ACCURACY_GAIN` of the way from chance to 1) is **not seen**: its posterior samples are
replaced by independent draws from its prior, and the report says so — unless the model ties it to
a seen unknown (:data:`TIED`: the noise's place and its scale, seen only as their product), whose
joint draw it keeps.

**Go/no-go** (:func:`misfit`, :func:`decide`):

1. *Misfit* — "no cell of the prior fits this log": a summary outside the simulations' range
   (beyond the 0.1 %–99.9 % quantiles widened by half their span's inter-quartile range,
   :data:`MISFIT_IQR`), or a Mahalanobis distance (the simulated summaries' mean and covariance)
   that fewer than :data:`MISFIT_P` of the held-out simulations reach.
2. *Too wide to choose a setting*: the series stiffness's 80 % interval wider than
   :data:`STIFFNESS_WIDTH` of its median, or the latency's MAP probability below
   :data:`LATENCY_PROBABILITY`. The recommendation is then the safe setting (the plausible set's
   fair robust fixed choice, or the shipped tuner trained across it), not a cell's.
"""

from __future__ import annotations

import logging
import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .prior import CONTINUOUS, NAMES, choices_of, prior_ranges, sbi_prior
from .summaries import SUMMARY_NAMES

__all__ = [
    "LATENCY_PROBABILITY",
    "MISFIT_IQR",
    "MISFIT_P",
    "SEEN_ACCURACY_GAIN",
    "SEEN_CONTRACTION",
    "STIFFNESS_WIDTH",
    "TIED",
    "Decision",
    "Fitted",
    "Misfit",
    "TrainSettings",
    "coverage",
    "decide",
    "fit_posterior",
    "misfit",
    "sbi_version",
]

log = logging.getLogger(__name__)

#: A continuous unknown is "seen" when the posterior's variance is on average at most
#: (1 − this) × the prior's on held-out cells (a stated choice: half the prior's variance gone).
SEEN_CONTRACTION = 0.5
#: A discrete unknown is "seen" when its MAP accuracy on held-out cells is at least this far
#: from chance (1/K) towards 1 (a stated choice).
SEEN_ACCURACY_GAIN = 0.5
#: Go needs the series stiffness's 80 % interval no wider than this × its median (±15 %: the
#: issue's recovery band for the stiffness median).
STIFFNESS_WIDTH = 0.30
#: Go needs the latency's MAP probability at least this (the issue's ≥ 90 % right on hidden
#: cells, less a margin for one log).
LATENCY_PROBABILITY = 0.8
#: The misfit's quantile widening (× the inter-quartile range) and its Mahalanobis p-value.
MISFIT_IQR = 0.5
MISFIT_P = 0.001


def sbi_version() -> str:
    """The installed sbi's version."""
    import sbi

    return str(getattr(sbi, "__version__", "unknown"))


@dataclass(frozen=True)
class TrainSettings:
    """The MNPE's training (sbi ``train``): small and fast on CPU.

    Attributes:
        hidden: hidden units of each flow transform and of the categorical net.
        transforms: MAF transforms.
        batch: training batch size.
        learning_rate: Adam's step.
        max_epochs: at most this many epochs (early stopping on a 10 % validation split after
            ``patience`` epochs without gain).
        patience: sbi's ``stop_after_epochs``.
        seed: torch's seed (the training's initialisation and split).
        threads: torch's intra-op threads (1: the simulations' cores stay free).
        ensemble: MNPE members trained from seeds ``seed``, ``seed`` + 1000, … whose equal
            mixture is the posterior (:class:`Fitted`).
    """

    hidden: int = 64
    transforms: int = 4
    batch: int = 256
    learning_rate: float = 1e-3
    max_epochs: int = 300
    patience: int = 20
    seed: int = 0
    threads: int = 1
    ensemble: int = 3

    def record(self) -> dict[str, Any]:
        """JSON-able copy."""
        return dict(self.__dict__)


@dataclass
class Fitted:
    """A trained posterior: an equal-weight mixture of :attr:`TrainSettings.ensemble` MNPE
    members trained from different seeds (a mixture of independently trained estimators is
    less over-confident than any one of them at a budget of ~10³ simulations).

    Attributes:
        posteriors: sbi's ``DirectPosterior`` over θ, one per member.
        n_train: the simulations they were trained on.
        epochs: epochs each member trained.
        settings: the training settings.
    """

    posteriors: list[Any]
    n_train: int
    epochs: list[int]
    settings: TrainSettings

    def _split(self, n: int) -> list[int]:
        m = len(self.posteriors)
        return [n // m + (1 if i < n % m else 0) for i in range(m)]

    def sample(self, x: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
        """``n`` posterior draws of θ given one summary vector ``x``, (n, len(NAMES)), in
        random order across the members."""
        import torch

        torch.manual_seed(int(seed))
        xt = torch.as_tensor(np.asarray(x, dtype=np.float32)[None, :])
        parts = [
            p.sample((k,), x=xt, show_progress_bars=False).detach().cpu().numpy()
            for p, k in zip(self.posteriors, self._split(int(n)), strict=True)
            if k
        ]
        out = np.concatenate(parts).astype(float)
        return out[np.random.default_rng(seed).permutation(len(out))]

    def sample_batched(self, xs: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
        """``n`` draws for each row of ``xs``: (n, rows, len(NAMES))."""
        import torch

        torch.manual_seed(int(seed))
        xt = torch.as_tensor(np.asarray(xs, dtype=np.float32))
        with warnings.catch_warnings():
            # sbi caps its batch for memory and says so on every call: expected here
            warnings.filterwarnings("ignore", message="Capping max_sampling_batch_size")
            parts = [
                p.sample_batched((k,), x=xt, show_progress_bars=False).detach().cpu().numpy()
                for p, k in zip(self.posteriors, self._split(int(n)), strict=True)
                if k
            ]
        return np.concatenate(parts).astype(float)

    def log_prob(self, theta: np.ndarray, x: np.ndarray) -> np.ndarray:
        """log q(θ | x) of each row of ``theta`` (the mixture's density, not renormalised for
        the flows' mass outside the prior's box: a constant in θ for one x, which the MAP and
        the combination of logs do not need — sbi's renormalisation draws 10⁴ samples a call)."""
        import torch

        th = torch.as_tensor(np.asarray(theta, dtype=np.float32))
        xt = torch.as_tensor(np.asarray(x, dtype=np.float32)[None, :])
        with torch.no_grad():
            lps = torch.stack([p.log_prob(th, x=xt, norm_posterior=False) for p in self.posteriors])
            lp = torch.logsumexp(lps, dim=0) - math.log(len(self.posteriors))
        return lp.detach().cpu().numpy().astype(float)


class _NoTracker:
    """sbi's training tracker that records nothing (its default writes TensorBoard files into
    ``./sbi-logs`` of whatever folder the command runs in)."""

    log_dir = None

    def log_metric(self, name: str, value: float, step: int | None = None) -> None:
        """Nothing."""

    def log_metrics(self, metrics: dict[str, float], step: int | None = None) -> None:
        """Nothing."""

    def log_params(self, params: dict[str, Any]) -> None:
        """Nothing."""

    def add_figure(self, name: str, figure: Any, step: int | None = None) -> None:
        """Nothing."""

    def flush(self) -> None:
        """Nothing."""


def fit_posterior(theta: np.ndarray, x: np.ndarray, settings: TrainSettings) -> Fitted:
    """Train MNPE on the simulations (θ, x) (rows with a non-finite summary left out).

    Raises:
        ValueError: fewer than 50 usable simulations.
    """
    import torch
    from sbi.inference import MNPE
    from sbi.inference.posteriors.posterior_parameters import DirectPosteriorParameters
    from sbi.neural_nets import MAFConfig, MixedConfig

    ok = np.all(np.isfinite(x), axis=1)
    if int(ok.sum()) < 50:
        raise ValueError(
            f"only {int(ok.sum())} usable simulations: too few to train (give a larger "
            "--simulations budget)"
        )
    torch.set_num_threads(int(settings.threads))
    prior = sbi_prior()
    th = torch.as_tensor(theta[ok], dtype=torch.float32)
    xx = torch.as_tensor(x[ok], dtype=torch.float32)
    posts, epochs = [], []
    for member in range(int(settings.ensemble)):
        torch.manual_seed(int(settings.seed) + 1000 * member)
        cfg = MixedConfig(
            continuous=MAFConfig(
                hidden_features=settings.hidden, num_transforms=settings.transforms
            ),
            discrete_hidden_features=settings.hidden,
        )
        inf = MNPE(
            prior=prior, density_estimator=cfg, show_progress_bars=False, tracker=_NoTracker()
        )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            inf.append_simulations(th, xx).train(
                training_batch_size=settings.batch,
                learning_rate=settings.learning_rate,
                max_num_epochs=settings.max_epochs,
                stop_after_epochs=settings.patience,
            )
            posts.append(
                inf.build_posterior(
                    posterior_parameters=DirectPosteriorParameters(enable_transform=False)
                )
            )
        epochs.append(int(inf._summary.get("epochs_trained", [0])[-1]))
    return Fitted(posteriors=posts, n_train=int(ok.sum()), epochs=epochs, settings=settings)


# ----------------------------------------------------------------------- calibration


def _discrete_mass(draws: np.ndarray, k: int) -> np.ndarray:
    """Category probabilities of integer draws (0..k-1)."""
    c = np.bincount(np.clip(np.rint(draws).astype(int), 0, k - 1), minlength=k).astype(float)
    return c / max(1.0, c.sum())


def _in_set(mass: np.ndarray, truth: int, level: float) -> bool:
    order = np.argsort(-mass)
    cum = np.cumsum(mass[order])
    n_in = int(np.searchsorted(cum, level - 1e-12) + 1)
    return int(truth) in set(order[:n_in].tolist())


@dataclass
class Calibration:
    """The held-out check (module docstring).

    Attributes:
        n: held-out cells used.
        levels: the interval levels (0.5, 0.8, 0.9).
        coverage: unknown → {level: fraction covered}.
        contraction: continuous unknown → 1 − E[posterior var]/prior var.
        accuracy: discrete unknown → MAP accuracy.
        seen: unknown → whether the pass sees it.
        stiffness_median_rel_err: per held-out cell, |median − truth|/truth of stiffness_scale.
        latency_map_right: per held-out cell, whether the latency's MAP is the truth.
    """

    n: int
    levels: tuple[float, ...]
    coverage: dict[str, dict[float, float]]
    contraction: dict[str, float]
    accuracy: dict[str, float]
    seen: dict[str, bool]
    stiffness_median_rel_err: list[float] = field(default_factory=list)
    latency_map_right: list[bool] = field(default_factory=list)

    def record(self) -> dict[str, Any]:
        """JSON-able copy (posterior.json's meta, the report)."""
        err = np.asarray(self.stiffness_median_rel_err, dtype=float)
        return {
            "n_cells": self.n,
            "levels": list(self.levels),
            "coverage": {k: {str(lv): c for lv, c in v.items()} for k, v in self.coverage.items()},
            "contraction": self.contraction,
            "map_accuracy": self.accuracy,
            "seen": self.seen,
            "stiffness_median_within_15pct": float(np.mean(err <= 0.15)) if err.size else None,
            "stiffness_median_rel_err_median": float(np.median(err)) if err.size else None,
            "latency_map_accuracy": float(np.mean(self.latency_map_right))
            if self.latency_map_right
            else None,
        }


def coverage(
    fitted: Fitted,
    theta: np.ndarray,
    x: np.ndarray,
    *,
    n_draws: int = 300,
    levels: Sequence[float] = (0.5, 0.8, 0.9),
    seed: int = 1,
) -> Calibration:
    """Expected coverage, contraction and accuracy on held-out simulations (θ, x)."""
    ok = np.all(np.isfinite(x), axis=1)
    theta, x = theta[ok], x[ok]
    n = len(theta)
    levels = tuple(float(v) for v in levels)
    cov: dict[str, dict[float, float]] = {k: dict.fromkeys(levels, math.nan) for k in NAMES}
    contraction: dict[str, float] = {}
    accuracy: dict[str, float] = {}
    seen: dict[str, bool] = {}
    if n == 0:
        return Calibration(0, levels, cov, contraction, accuracy, dict.fromkeys(NAMES, False))
    draws = fitted.sample_batched(x, n_draws, seed=seed)  # (n_draws, n, d)
    ranges = prior_ranges()
    for j, k in enumerate(NAMES):
        d = draws[:, :, j]
        t = theta[:, j]
        if k in CONTINUOUS:
            lo_hi = ranges[k]
            prior_var = (float(lo_hi[1]) - float(lo_hi[0])) ** 2 / 12.0
            for lv in levels:
                a = np.quantile(d, (1 - lv) / 2, axis=0)
                b = np.quantile(d, 1 - (1 - lv) / 2, axis=0)
                cov[k][lv] = float(np.mean((t >= a) & (t <= b)))
            contraction[k] = float(1.0 - np.mean(np.var(d, axis=0)) / prior_var)
            seen[k] = contraction[k] >= SEEN_CONTRACTION
        else:
            kk = len(choices_of(k))
            masses = [_discrete_mass(d[:, i], kk) for i in range(n)]
            truth = np.rint(t).astype(int)
            for lv in levels:
                cov[k][lv] = float(
                    np.mean([_in_set(m, tr, lv) for m, tr in zip(masses, truth, strict=True)])
                )
            acc = float(
                np.mean([int(np.argmax(m)) == tr for m, tr in zip(masses, truth, strict=True)])
            )
            accuracy[k] = acc
            chance = 1.0 / kk
            seen[k] = acc >= chance + SEEN_ACCURACY_GAIN * (1 - chance)
    js = NAMES.index("stiffness_scale")
    med = np.median(draws[:, :, js], axis=0)
    rel = np.abs(med - theta[:, js]) / theta[:, js]
    jl = NAMES.index("cmd_latency_cycles")
    kl = len(choices_of("cmd_latency_cycles"))
    lat_map = [int(np.argmax(_discrete_mass(draws[:, i, jl], kl))) for i in range(n)]
    right = [m == round(t) for m, t in zip(lat_map, theta[:, jl], strict=True)]
    return Calibration(n, levels, cov, contraction, accuracy, seen, rel.tolist(), right)


# ----------------------------------------------------------------------- go / no-go


@dataclass
class Misfit:
    """Whether a log's summaries lie where the prior's simulations do.

    Attributes:
        outside: summary → (value, allowed low, allowed high) for each one outside.
        mahalanobis: the log's distance (simulations' mean and covariance).
        p_value: the fraction of held-out simulations at least as far.
    """

    outside: dict[str, tuple[float, float, float]]
    mahalanobis: float
    p_value: float

    @property
    def fits(self) -> bool:
        """No summary outside and the distance not extreme."""
        return not self.outside and self.p_value >= MISFIT_P

    def record(self) -> dict[str, Any]:
        """JSON-able copy."""
        return {
            "fits": self.fits,
            "outside": {k: list(v) for k, v in self.outside.items()},
            "mahalanobis": self.mahalanobis,
            "p_value": self.p_value,
            "p_threshold": MISFIT_P,
        }


def misfit(x_obs: np.ndarray, x_train: np.ndarray, x_holdout: np.ndarray) -> Misfit:
    """The misfit test of one log's summaries against the simulations (module docstring)."""
    xt = x_train[np.all(np.isfinite(x_train), axis=1)]
    xh = x_holdout[np.all(np.isfinite(x_holdout), axis=1)]
    outside: dict[str, tuple[float, float, float]] = {}
    q_lo, q25, q75, q_hi = np.quantile(xt, [0.001, 0.25, 0.75, 0.999], axis=0)
    iqr = q75 - q25
    lo = q_lo - MISFIT_IQR * iqr
    hi = q_hi + MISFIT_IQR * iqr
    for j, k in enumerate(SUMMARY_NAMES):
        v = float(x_obs[j])
        if not (lo[j] <= v <= hi[j]):
            outside[k] = (v, float(lo[j]), float(hi[j]))
    mu = xt.mean(axis=0)
    sd = xt.std(axis=0)
    sd[sd == 0] = 1.0
    z = (xt - mu) / sd
    cov = np.cov(z, rowvar=False) + 1e-6 * np.eye(z.shape[1])
    inv = np.linalg.pinv(cov)

    def dist(v: np.ndarray) -> np.ndarray:
        zz = (np.atleast_2d(v) - mu) / sd
        return np.sqrt(np.einsum("ij,jk,ik->i", zz, inv, zz))

    d_obs = float(dist(x_obs)[0])
    ref = dist(xh if len(xh) else xt)
    p = float((np.sum(ref >= d_obs) + 1) / (len(ref) + 1))
    return Misfit(outside, d_obs, p)


@dataclass
class Decision:
    """The go/no-go of one identification.

    Attributes:
        go: whether the posterior backs a cell (and a setting chosen on it).
        verdict: one line that says why.
        reasons: each check's finding.
        stiffness_width: the 80 % interval's width / median of stiffness_scale.
        latency_probability: the latency's MAP probability.
    """

    go: bool
    verdict: str
    reasons: list[str]
    stiffness_width: float
    latency_probability: float

    def record(self) -> dict[str, Any]:
        """JSON-able copy."""
        return {
            "go": self.go,
            "verdict": self.verdict,
            "reasons": self.reasons,
            "stiffness_width_80": self.stiffness_width,
            "stiffness_width_limit": STIFFNESS_WIDTH,
            "latency_map_probability": self.latency_probability,
            "latency_probability_limit": LATENCY_PROBABILITY,
        }


SAFE_SETTING = (
    "the safe setting: the plausible set's fair robust fixed choice (`surftrack-evaluate --cells "
    "N --cell-set plausible`, 'robust fixed[other cells]') or a tuner trained across the "
    "plausible set — not a setting chosen for this cell"
)


def decide(fit: Misfit, samples: np.ndarray) -> Decision:
    """Go/no-go from the misfit test and the posterior draws of θ (module docstring)."""
    js = NAMES.index("stiffness_scale")
    s = samples[:, js]
    q10, q50, q90 = np.quantile(s, [0.1, 0.5, 0.9])
    width = float((q90 - q10) / q50)
    jl = NAMES.index("cmd_latency_cycles")
    mass = _discrete_mass(samples[:, jl], len(choices_of("cmd_latency_cycles")))
    p_lat = float(mass.max())
    reasons = []
    if not fit.fits:
        bad = ", ".join(
            f"{k} = {v[0]:.4g} (simulated {v[1]:.4g}…{v[2]:.4g})" for k, v in fit.outside.items()
        )
        reasons.append(
            "no cell of the prior fits this log: "
            + (f"summaries outside the simulations' range: {bad}; " if bad else "")
            + f"Mahalanobis distance {fit.mahalanobis:.3g} (p = {fit.p_value:.2g} among the "
            "prior's simulations)"
        )
        verdict = (
            "NO-GO: no cell of the prior fits this log — the cell is outside the plausible set "
            "(or the log is not of this pass/settings); use " + SAFE_SETTING
        )
        return Decision(False, verdict, reasons, width, p_lat)
    wide = []
    if width > STIFFNESS_WIDTH:
        wide.append(
            f"the series stiffness's 80 % interval is {width:.0%} of its median (limit "
            f"{STIFFNESS_WIDTH:.0%})"
        )
    if p_lat < LATENCY_PROBABILITY:
        wide.append(
            f"the latency's MAP has probability {p_lat:.2f} (limit {LATENCY_PROBABILITY:.2f})"
        )
    if wide:
        reasons.extend(wide)
        return Decision(
            False,
            "NO-GO: the posterior is too wide to choose a setting ("
            + "; ".join(wide)
            + "); use "
            + SAFE_SETTING,
            reasons,
            width,
            p_lat,
        )
    reasons.append(
        f"the log fits the prior's simulations (p = {fit.p_value:.2g}); stiffness 80 % interval "
        f"{width:.0%} of its median; latency MAP probability {p_lat:.2f}"
    )
    return Decision(True, "GO: " + reasons[-1], reasons, width, p_lat)


def map_index(fitted: Fitted, samples: np.ndarray, x: np.ndarray) -> int:
    """The index of the posterior draw with the highest posterior density (the MAP cell among
    the draws)."""
    lp = fitted.log_prob(samples, x)
    lp[~np.isfinite(lp)] = -np.inf
    return int(np.argmax(lp))


#: Unknowns the model ties to another: the pass sees them only together, so a posterior draw
#: keeps them joint (never redrawn apart from their partner). The noise's place: sensor.py's
#: ``noise_at_output`` scales the same filtered noise by 1/0.58 (the 15 Hz Butterworth's noise
#: gain at 100 Hz), so the log shows the product ``sensor_noise_scale`` × (1.72 if at the
#: output), not the two apart — a ridge in their joint posterior.
TIED: dict[str, str] = {"noise_at_output": "sensor_noise_scale"}


def not_seen_from_prior(samples: np.ndarray, seen: Mapping[str, bool], seed: int = 2) -> np.ndarray:
    """``samples`` with each unknown the pass does not see replaced by independent draws from
    its prior (the posterior claims nothing about it) — but an unknown :data:`TIED` to a seen
    one, which keeps the joint draw (its product with its partner is what the pass sees)."""
    out = samples.copy()
    rng = np.random.default_rng(seed)
    ranges = prior_ranges()
    for j, k in enumerate(NAMES):
        if seen.get(k, False) or seen.get(TIED.get(k, ""), False):
            continue
        if k in CONTINUOUS:
            lo, hi = ranges[k]
            out[:, j] = rng.uniform(float(lo), float(hi), len(out))
        else:
            out[:, j] = rng.integers(0, len(choices_of(k)), len(out))
    return out
