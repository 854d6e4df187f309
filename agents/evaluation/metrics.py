"""Normal-force statistics of one episode, on the paper's terms, and their aggregation over seeds.

Which samples count (``docs/interfaces.md``): the track phase (``phase == TRACK_PHASE``) with the tool's
desired x (``x_d_mm``) outside every ``profile.trim_windows_mm`` window — the paper's exclusion of
the approach/contact and separation stretches. All statistics use the *measured* normal force
(``force_meas_n``, what the paper's HEX-70 reported).

Convex/concave variances use the samples whose **contact point** (``m_x_mm``) lies on a region of
``profile.regions``: the regions are CAD arcs, and the ball touches an arc when its contact point is
on it (its centre, ``x_d``/``x_c``, is offset by r·sin φ, up to 3 mm on exp1's 25° ramp).

Units: N, N², s, % (named in the keys).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from surftrack_env.profiles import Profile

from .rows import METRIC_KEYS, TRACK_PHASE, EpisodeMetrics

__all__ = [
    "METRIC_KEYS",
    "aggregate",
    "episode_metrics",
    "geo_mean",
    "mean_ci95",
    "pct_change",
    "track_mask",
]


def track_mask(log: Mapping[str, np.ndarray], profile: Profile) -> np.ndarray:
    """Boolean mask of the samples that enter the statistics.

    Track phase, and ``x_d_mm`` outside every trim window (windows are closed intervals [mm]).
    """
    phase = np.asarray(log["phase"])
    x = np.asarray(log["x_d_mm"], dtype=float)
    mask = phase == TRACK_PHASE
    for a, b in profile.trim_windows_mm:
        mask &= ~((x >= a) & (x <= b))
    return mask


def _region_mask(m_x: np.ndarray, profile: Profile, kind: str) -> np.ndarray:
    sel = np.zeros(m_x.shape, dtype=bool)
    for r in profile.regions:
        if r.kind == kind:
            sel |= (m_x >= r.x0_mm) & (m_x <= r.x1_mm)
    return sel


def _var(x: np.ndarray) -> float | None:
    return float(np.var(x)) if x.size else None


def episode_metrics(
    log: Mapping[str, np.ndarray], profile: Profile, force_d_n: float
) -> EpisodeMetrics:
    """Statistics of one episode's log.

    Args:
        log: per-cycle columns (``SurfTrackEnv.episode_log()``; needs ``t_s``, ``phase``,
            ``x_d_mm``, ``m_x_mm``, ``force_meas_n``, ``force_true_n``, ``eps``, ``kp``, ``ki``,
            ``kd``, ``n_contacts``).
        profile: the tracked profile (trim windows, regions, contact range).
        force_d_n: the set-point F_d [N] of the episode.

    Returns:
        :class:`~agents.evaluation.rows.EpisodeMetrics`: ``mean_n``, ``min_n``, ``max_n`` [N]; ``var_n2`` (population variance, ddof 0) [N²];
        ``std_n`` [N]; ``band_n`` = (max − min)/2 [N] and ``fluct_pct`` = band / F_d · 100 (the
        paper's Table 3 "±" rate); ``rms_err_n`` = √mean((F − F_d)²) [N]; ``var_convex_n2`` and
        ``var_concave_n2`` (None without such a region or samples in it); ``contact_loss_s``: time
        of counted samples with no engine contact [s]; ``peak_force_n`` / ``peak_true_force_n``:
        largest measured / true force over the *whole* episode, approach and lift-off included [N];
        ``eps_mean``, ``kp_mean``, ``ki_mean``, ``kd_mean``: mean gains over the counted samples;
        ``eps_change_per_s``: how much ε moves, Σ|Δε| between consecutive counted samples over
        their duration [1/s] (0 for a fixed ε; a tuner switching ε by 0.6 every 0.5 s has 1.2);
        ``coverage``: tracked fraction of the contact range (< 1 after a safety termination);
        ``n_samples`` and ``track_s`` (counted samples and their duration [s]). Force statistics
        are None when no sample counts (e.g. a termination during the first trim window).
    """
    fd = float(force_d_n)
    if not (math.isfinite(fd) and fd > 0):
        raise ValueError(f"force_d_n must be a positive number of newtons, got {force_d_n!r}")
    t = np.asarray(log["t_s"], dtype=float)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.01
    mask = track_mask(log, profile)
    f = np.asarray(log["force_meas_n"], dtype=float)
    ft = np.asarray(log["force_true_n"], dtype=float)
    fm = f[mask]
    out: dict[str, Any] = {"n_samples": int(fm.size), "track_s": float(fm.size * dt)}
    if fm.size:
        lo, hi = float(fm.min()), float(fm.max())
        band = (hi - lo) / 2.0
        out.update(
            mean_n=float(fm.mean()),
            min_n=lo,
            max_n=hi,
            var_n2=float(np.var(fm)),
            std_n=float(np.std(fm)),
            band_n=band,
            fluct_pct=100.0 * band / fd,
            rms_err_n=float(np.sqrt(np.mean((fm - fd) ** 2))),
        )
    m_x = np.asarray(log["m_x_mm"], dtype=float)[mask]
    out["var_convex_n2"] = _var(fm[_region_mask(m_x, profile, "convex")])
    out["var_concave_n2"] = _var(fm[_region_mask(m_x, profile, "concave")])
    n_c = np.asarray(log["n_contacts"])[mask]
    out["contact_loss_s"] = float(np.count_nonzero(n_c == 0) * dt)
    out["peak_force_n"] = float(f.max()) if f.size else None
    out["peak_true_force_n"] = float(ft.max()) if ft.size else None
    for key in ("eps", "kp", "ki", "kd"):
        g = np.asarray(log[key], dtype=float)[mask]
        out[f"{key}_mean"] = float(g.mean()) if g.size else None
    eps = np.asarray(log["eps"], dtype=float)
    both = mask[1:] & mask[:-1]  # consecutive counted samples (not across a trim window)
    if fm.size > 1:
        out["eps_change_per_s"] = float(np.abs(np.diff(eps))[both].sum() / (fm.size * dt))
    x_track = np.asarray(log["x_d_mm"], dtype=float)[np.asarray(log["phase"]) >= TRACK_PHASE]
    span = profile.contact_end_mm - profile.contact_start_mm
    reached = float(x_track.max()) if x_track.size else profile.contact_start_mm
    out["coverage"] = float(np.clip((reached - profile.contact_start_mm) / span, 0.0, 1.0))
    return EpisodeMetrics(**out)


def pct_change(value: float | None, reference: float | None) -> float | None:
    """Relative change (value − reference)/reference in % (the paper's "−60.03 %" sign: negative
    = lower than the reference); None when either is missing or the reference is 0."""
    if value is None or reference is None or reference == 0:
        return None
    return 100.0 * (value - reference) / reference


def geo_mean(ratios: Sequence[float]) -> float | None:
    """The geometric mean of positive ratios (None when there are none or one is ≤ 0)."""
    return float(np.exp(np.mean(np.log(ratios)))) if ratios and min(ratios) > 0 else None


def mean_ci95(values: Sequence[float]) -> tuple[float, float | None, float | None]:
    """(mean, sample std (ddof 1), half-width of the Student-t 95 % CI) of `values`.

    std and CI are None for fewer than two values.
    """
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        raise ValueError("mean_ci95 needs at least one value")
    m = float(a.mean())
    if a.size < 2:
        return m, None, None
    from scipy.stats import t as student_t

    s = float(a.std(ddof=1))
    half = float(student_t.ppf(0.975, a.size - 1) * s / math.sqrt(a.size))
    return m, s, half


def aggregate(rows: Sequence[Any], keys: Sequence[str] = METRIC_KEYS) -> dict:
    """Summary over seeds of rows (:class:`~agents.evaluation.rows.ResultRow`) of one controller × profile.

    Returns ``{"n": seeds, "terminated": count, key: {"mean", "std", "ci95", "n"}, ...}``; a key
    whose values are all None maps to None (missing values are left out of the summary).
    """
    out: dict[str, Any] = {
        "n": len(rows),
        "terminated": sum(1 for r in rows if r.terminated),
    }
    for k in keys:
        vals = [getattr(r, k) for r in rows if getattr(r, k) is not None]
        if not vals:
            out[k] = None
            continue
        m, s, h = mean_ci95(vals)
        out[k] = {"mean": m, "std": s, "ci95": h, "n": len(vals)}
    return out
