"""The summaries of an identification pass: numbers designed from the physics of each segment.

The pass (``surftrack_env/ident_pass.py``) stands at one point of the part and excites the loop
in segments (the log's ``segment`` column). Each summary below reads one mechanism; the
inference (:mod:`agents.identify.inference`) learns how the cell's unknowns map onto them, so a
summary need not be an unbiased estimate, only informative and robust to the noise.

Geometry: the commanded and the measured tool position come from the logged joints through the
TX90's kinematics (:class:`~surftrack_env.kinematics.TX90Kinematics`), linearised at the settle
pose (Δp = J_p(q₀)·(q − q₀); the pass moves ≲ 1 mm, where the linearisation's error is ≪ 1 %).
The contact normal n is the first principal direction of the commanded motion at a standstill
(the only motion there is along the normal), signed so that F grows along it; z = n·Δp [mm].

**Standstill noise** (``settle`` after its first half, the last 40 % of each step's hold and of
``recover``; each window's linear trend removed):

- ``noise_std_n`` [N]: the force's spread at a standstill — the sensor's noise (× its scale) as
  the loop, at the approach's low gain, leaves it;
- ``noise_rho1``, ``noise_rho3``: its autocorrelation at lags 1 and 3 cycles — the DAQ's
  15 Hz Butterworth colours it (ρ₁ ≈ 0.75 at 100 Hz), the loop adds its slow answer. Where the
  noise enters does not change this colour in the model: ``noise_at_output`` rescales the same
  filtered noise (sensor.py: the raw noise ÷ the filter's noise gain 0.58), so the spread reads
  the product of the noise scale and that factor, and the two are seen only together
  (:data:`agents.identify.inference.TIED`).

**The F_d steps** (``step_up``, ``step_down``, ``step_back``: ±20 % F_d on the approach's P
loop, an integrating plant k·K_p·s behind the loop delay D): y = (F − F_before)/ΔF_d, smoothed
over 5 cycles (centred); ``<step>_t20_s``, ``<step>_t50_s``, ``<step>_t80_s`` [s] — the first
time y reaches 0.2, 0.5, 0.8: the dead time is D, the rise after it 1/(k·K_p·s·Δt⁻¹) (the series
stiffness with the known gains); ``<step>_overshoot`` — max y − 1: the loop's phase margin
(delay × gain); the CS8's ramp adds a fraction of a cycle.

**The static stiffness** ``k_static_n_mm`` [N/mm]: the force per mm of commanded motion along
the normal between the up and the down step's settled holds (ΔF / Δz_cmd, the last 40 % of each
hold): the series stiffness seen by the command, friction's wedging included (1/k_n =
nᵀC(n + μ t_f), sim/compliant.py); independent of the delay.

**The relay** (``relay``: v_pid = ±u on the sign of the error with hysteresis h, u ramped in
levels): the force is a triangle wave of half-period 2D + 2h/(k u) and swing h + k u D
(module docstring of ``ident_pass.py``). Per level i (u_i from ``relay_mm_s``):
``relay<i>_half_period_s`` [s] (median time between switches, the first switch left out),
``relay<i>_swing_n`` [N] (median |F − F_d| at the half cycles' extremes); a level that did not
run (the ramp stopped on the band) repeats the last level that did, and ``relay_levels_run``
counts them. A level that switched fewer than three times (on a soft cell the first levels'
half-period, 2h/(k u), outlasts the level) gives its length per switch (a lower bound of the
half-period) and its largest error. Closed form per level that cycled, from h and u:
D_i = T_i (A_i − h)/(2 A_i), k_i = (A_i − h)/(u_i D_i); ``relay_delay_s`` and ``relay_k_n_mm``
are their medians across levels (none cycled: the bounds T ≥ 2D and A ≥ h + k u D).

**The joint read's lag** ``q_lag_cycles``: the lag of z_meas behind z_cmd in the relay (the
peak of the cross-correlation of their increments, refined by a parabola): the command latency
+ the read's age + the servo's lag (the issue's caution: not the latency alone). Its whole part
moves by one per cycle of latency; its fractional part is the servo's response within a cycle,
which the CS8's 4 ms ramp shifts by ≈ 0.6 cycle against the held target (measured on the servo
plant: 3.05 held, 3.65 ramped at one cycle of latency). ``q_lag_cos``, ``q_lag_sin`` =
cos, sin(2π·q_lag) give that phase without a threshold: without them, one MNPE read a latency of
2 held as 1 ramped (both ≈ 4 cycles) on a held-out cell; with them the latency and the
interpolation were right on all 197 held-out cells.

**The approach** ``approach_rise_s`` [s]: from F > 0.1 F_d to F > 0.9 F_d on the approach's P
loop (k × the approach's gain; the contact's damping slows the first touch).

**The tracking stretch** (``track`` after its first second, the feed on at the tracking gains,
the guard on): ``track_std_n`` [N], ``track_rho1``, ``track_mean_err_n`` [N] of F − F_d: the
part's roughness and the ball's stick/slip (friction) add to the noise's spread here alone.

:func:`pass_summaries` returns them in :data:`SUMMARY_NAMES` order; a pass that lacks a
segment (stopped early, or no identification pass) raises :class:`SummaryError`.
"""

from __future__ import annotations

import functools
import hashlib
import itertools
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from surftrack_env.episode import Phase
from surftrack_env.ident_pass import SEGMENTS, Segment

__all__ = [
    "SUMMARY_NAMES",
    "SUMMARY_VERSION",
    "SummaryError",
    "pass_summaries",
    "summary_dict",
]


class SummaryError(ValueError):
    """A pass whose summaries cannot be computed (a segment missing or too short, no contact);
    the message says which and what to do."""


_STEPS = (
    ("step_up", Segment.STEP_UP),
    ("step_down", Segment.STEP_DOWN),
    ("step_back", Segment.STEP_BACK),
)
_N_LEVELS = 5  # the default pass's relay levels (IdentPassConfig.relay_n_levels)

SUMMARY_NAMES: tuple[str, ...] = (
    "noise_std_n",
    "noise_rho1",
    "noise_rho3",
    *(f"{s}_{q}" for s, _ in _STEPS for q in ("t20_s", "t50_s", "t80_s", "overshoot")),
    "k_static_n_mm",
    *(f"relay{i}_{q}" for i in range(_N_LEVELS) for q in ("half_period_s", "swing_n")),
    "relay_levels_run",
    "relay_delay_s",
    "relay_k_n_mm",
    "q_lag_cycles",
    "q_lag_cos",
    "q_lag_sin",
    "approach_rise_s",
    "track_std_n",
    "track_rho1",
    "track_mean_err_n",
)


@functools.cache
def _source_hash() -> str:
    return hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:16]


#: The version of the summaries (a hash of this module): part of the simulation store's key, so
#: a change here never mixes summaries of two definitions.
SUMMARY_VERSION = "summaries-" + _source_hash()


@functools.cache
def _kinematics() -> Any:
    from surftrack_env.kinematics import TX90Kinematics

    return TX90Kinematics()


def _segments(lg: Any) -> np.ndarray:
    seg = getattr(lg, "segment", None)
    if seg is None:
        seg = lg.columns.get("segment")
    if seg is None:
        raise SummaryError(
            "no 'segment' column: not an identification pass log (drive one with "
            "`surftrack-drive --identify`)"
        )
    seg = np.asarray(seg)
    if seg.dtype.kind in "OUS":
        seg = np.array([SEGMENTS.index(str(s)) if str(s) in SEGMENTS else 0 for s in seg])
    return seg.astype(int)


def _windows(seg: np.ndarray, which: Segment) -> np.ndarray:
    """Indices of the cycles of segment ``which`` (its first contiguous run)."""
    idx = np.flatnonzero(seg == int(which))
    if idx.size == 0:
        return idx
    breaks = np.flatnonzero(np.diff(idx) > 1)
    return idx[: breaks[0] + 1] if breaks.size else idx


def _tail(idx: np.ndarray, frac: float) -> np.ndarray:
    return idx[int(len(idx) * (1.0 - frac)) :]


def _detrended(x: np.ndarray) -> np.ndarray:
    t = np.arange(len(x), dtype=float)
    a, b = np.polyfit(t, x, 1)
    return x - (a * t + b)


def _autocorr(parts: list[np.ndarray], lag: int) -> float:
    num = den = 0.0
    for r in parts:
        if len(r) > lag + 2:
            num += float(np.dot(r[:-lag], r[lag:]))
            den += float(np.dot(r, r))
    return num / den if den > 0 else math.nan


def _smooth(x: np.ndarray, n: int = 5) -> np.ndarray:
    if len(x) < n:
        return x
    k = np.ones(n) / n
    y = np.convolve(x, k, mode="same")
    h = n // 2
    y[:h] = x[:h]
    y[-h:] = x[-h:]
    return y


def _first_cross(y: np.ndarray, level: float, dt: float) -> float:
    hit = np.flatnonzero(y >= level)
    return float(hit[0] * dt) if hit.size else float(len(y) * dt)


def _require(idx: np.ndarray, name: str, n_min: int) -> None:
    if len(idx) < n_min:
        raise SummaryError(
            f"the pass's {name!r} segment has {len(idx)} cycle(s), fewer than {n_min}: the pass "
            "stopped before it (force limit, time limit, or a lost contact) or it is no "
            "identification pass; drive it again"
        )


def _normal_positions(
    lg: Any, q0_idx: np.ndarray, still: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """z_cmd and z_meas [mm]: the commanded and measured tool positions along the contact
    normal, relative to the settle pose (module docstring)."""
    qc = lg.q_cmd_rad()
    qm = lg.q_meas_rad()
    q0 = np.nanmean(qc[q0_idx], axis=0)
    _, _, J = _kinematics().tool_pose_jacobian(q0)
    Jp = np.asarray(J)[:3] * 1000.0  # mm/rad
    dpc = (qc - q0) @ Jp.T
    dpm = (qm - q0) @ Jp.T
    d = dpc[still] - dpc[still].mean(axis=0)
    _, _, vt = np.linalg.svd(d, full_matrices=False)
    n = vt[0]
    f = np.asarray(lg.columns["force_n"])[still]
    if np.corrcoef(d @ n, f)[0, 1] < 0:
        n = -n
    return dpc @ n, dpm @ n


def _lag_cycles(a: np.ndarray, b: np.ndarray, max_lag: int = 12) -> float:
    """The lag of ``b`` behind ``a`` [cycles]: the cross-correlation peak of their increments."""
    da, db = np.diff(a), np.diff(b)
    if len(da) < 4 * max_lag or not np.any(da):
        return math.nan
    cc = []
    for lag in range(max_lag + 1):
        cc.append(float(np.dot(da[: len(da) - lag], db[lag:])))
    cc_arr = np.asarray(cc)
    k = int(np.argmax(cc_arr))
    if 0 < k < max_lag:
        y0, y1, y2 = cc_arr[k - 1], cc_arr[k], cc_arr[k + 1]
        den = y0 - 2 * y1 + y2
        return float(k + (0.5 * (y0 - y2) / den if den != 0 else 0.0))
    return float(k)


def _relay(
    e: np.ndarray, u: np.ndarray, idx: np.ndarray, ident: Mapping[str, Any], dt: float
) -> tuple[list[float], list[float], int, float, float]:
    """Per-level half-periods [s] and swings [N], the levels run, the closed-form D [s] and
    k [N/mm] (module docstring)."""
    amps = list(ident.get("relay_amplitudes_mm_s") or [])
    h = float(ident.get("relay_hysteresis_n", 0.0))
    u0 = float(ident.get("relay_u0_mm_s", amps[0] if amps else 0.25))
    growth = float(ident.get("relay_growth", 2.0))
    uu = u[idx]
    ee = e[idx]
    mag = np.abs(uu)
    with np.errstate(divide="ignore"):
        level = np.where(
            mag > 0, np.rint(np.log(np.maximum(mag, 1e-12) / u0) / math.log(growth)), -1
        ).astype(int)
    hp: list[float] = []
    sw: list[float] = []
    d_est: list[float] = []
    k_est: list[float] = []
    for i in range(_N_LEVELS):
        sel = np.flatnonzero(level == i)
        if sel.size < 4:
            break  # the ramp stopped before this level
        s_u = np.sign(uu[sel])
        sw_at = sel[1:][np.diff(s_u) != 0]  # the cycles where the relay switched
        if sw_at.size >= 3:
            half = np.diff(sw_at)[1:] * dt if sw_at.size > 3 else np.diff(sw_at) * dt
            ext = [float(np.max(np.abs(ee[a:b]))) for a, b in itertools.pairwise(sw_at)]
            ext = ext[1:] if len(ext) > 1 else ext
            T = float(np.median(half))
            A = float(np.median(ext))
        else:
            # a limit cycle slower than the level (a soft cell at a small u): the level's
            # length per switch bounds the half-period from below, its largest error the swing
            T = float(sel.size * dt / (sw_at.size + 1))
            A = float(np.max(np.abs(ee[sel])))
        hp.append(T)
        sw.append(A)
        ui = u0 * growth**i
        if h * 1.05 < A and T > 0 and sw_at.size >= 3:
            Di = T * (A - h) / (2 * A)
            d_est.append(Di)
            k_est.append((A - h) / (ui * Di))
    run = len(hp)
    if run == 0:
        raise SummaryError(
            "the relay segment ran no amplitude level: the pass stopped before it — drive the "
            "pass again"
        )
    hp += [hp[-1]] * (_N_LEVELS - run)
    sw += [sw[-1]] * (_N_LEVELS - run)
    if d_est:
        D = float(np.median(d_est))
        K = float(np.median(k_est))
    else:  # no level cycled three times: the bounds T ≥ 2D and swing ≥ h + k·u·D
        D = 0.5 * min(hp)
        K = max(0.0, (max(sw) - h) / (u0 * growth ** (run - 1) * D)) if D > 0 else 0.0
    return hp, sw, run, D, K


def pass_summaries(lg: Any) -> np.ndarray:
    """The summaries of the identification pass ``lg`` (a
    :class:`~surftrack_env.pass_log.PassLog`: read from a file or simulated), in
    :data:`SUMMARY_NAMES` order.

    Raises:
        SummaryError: a segment missing or too short, no contact, a summary that is not finite.
    """
    c = lg.columns
    dt = float((lg.header.get("config") or {}).get("dt_s", 0.01))
    ident = lg.header.get("identification") or {}
    seg = _segments(lg)
    f = np.asarray(c["force_n"], dtype=float)
    fd = np.asarray(c["force_d_n"], dtype=float)
    phase = np.asarray(c["phase"]).astype(int)
    e = f - fd
    n_s = lambda s: max(3, round(s / dt))  # noqa: E731

    settle = _windows(seg, Segment.SETTLE)
    _require(settle, "settle", n_s(0.5))
    fd0 = float(np.nanmedian(fd[settle]))
    if not np.isfinite(fd0) or np.nanmean(f[settle]) < 0.5 * fd0:
        raise SummaryError(
            "no contact at the settle segment (the force is below half of F_d): the pass did not "
            "touch the part; check the start gap and drive it again"
        )
    # -- standstill noise
    steps = {name: _windows(seg, s) for name, s in _STEPS}
    recover = _windows(seg, Segment.RECOVER)
    for name, idx in steps.items():
        _require(idx, name, n_s(0.5))
    quiet = [settle[len(settle) // 2 :]] + [_tail(i, 0.4) for i in (*steps.values(), recover)]
    quiet = [q for q in quiet if len(q) >= 10]
    res = [_detrended(f[q]) for q in quiet]
    noise_std = float(np.sqrt(np.sum([np.dot(r, r) for r in res]) / np.sum([len(r) for r in res])))
    out: dict[str, float] = {
        "noise_std_n": noise_std,
        "noise_rho1": _autocorr(res, 1),
        "noise_rho3": _autocorr(res, 3),
    }
    # -- steps
    prev_end = {"step_up": settle, "step_down": steps["step_up"], "step_back": steps["step_down"]}
    for name, idx in steps.items():
        before = _tail(prev_end[name], 0.4)
        f_before = float(np.mean(f[before]))
        dfd = float(np.median(fd[idx]) - np.median(fd[before]))
        if abs(dfd) < 1e-6:
            raise SummaryError(
                f"the {name!r} segment has no step in F_d; is this an identification pass?"
            )
        y = _smooth((f[idx] - f_before) / dfd)
        out[f"{name}_t20_s"] = _first_cross(y, 0.2, dt)
        out[f"{name}_t50_s"] = _first_cross(y, 0.5, dt)
        out[f"{name}_t80_s"] = _first_cross(y, 0.8, dt)
        out[f"{name}_overshoot"] = float(np.max(y) - 1.0)
    # -- geometry: the normal and the static stiffness
    still = np.concatenate([settle, *steps.values()])
    z_cmd, z_meas = _normal_positions(lg, settle, still)
    up, down = _tail(steps["step_up"], 0.4), _tail(steps["step_down"], 0.4)
    dz = float(np.mean(z_cmd[up]) - np.mean(z_cmd[down]))
    dF = float(np.mean(f[up]) - np.mean(f[down]))
    out["k_static_n_mm"] = dF / dz if abs(dz) > 1e-9 else math.nan
    # -- relay
    relay = _windows(seg, Segment.RELAY)
    _require(relay, "relay", n_s(0.5))
    u = np.asarray(c.get("relay_mm_s", np.zeros(len(f))), dtype=float)
    hp, sw, run, D, K = _relay(e, u, relay, ident, dt)
    for i in range(_N_LEVELS):
        out[f"relay{i}_half_period_s"] = hp[i]
        out[f"relay{i}_swing_n"] = sw[i]
    out["relay_levels_run"] = float(run)
    out["relay_delay_s"] = D
    out["relay_k_n_mm"] = K
    out["q_lag_cycles"] = _lag_cycles(z_cmd[relay], z_meas[relay])
    out["q_lag_cos"] = math.cos(2 * math.pi * out["q_lag_cycles"])
    out["q_lag_sin"] = math.sin(2 * math.pi * out["q_lag_cycles"])
    # -- approach
    ap = np.flatnonzero(phase == int(Phase.APPROACH))
    fa = f[ap] if ap.size else np.zeros(0)
    lo, hi = np.flatnonzero(fa > 0.1 * fd0), np.flatnonzero(fa > 0.9 * fd0)
    out["approach_rise_s"] = float((hi[0] - lo[0]) * dt) if lo.size and hi.size else math.nan
    # -- tracking
    track = _windows(seg, Segment.TRACK)
    track = track[n_s(1.0) :]
    _require(track, "track", n_s(1.0))
    et = e[track]
    out["track_std_n"] = float(np.std(et))
    out["track_rho1"] = _autocorr([et - et.mean()], 1)
    out["track_mean_err_n"] = float(np.mean(et))
    x = np.array([out[k] for k in SUMMARY_NAMES], dtype=float)
    bad = [k for k, v in zip(SUMMARY_NAMES, x, strict=True) if not np.isfinite(v)]
    if bad:
        raise SummaryError(f"summaries not finite: {bad} (a segment without the expected response)")
    return x


def summary_dict(x: np.ndarray) -> dict[str, float]:
    """``{name: value}`` of a summary vector (JSON-able floats)."""
    return {k: float(v) for k, v in zip(SUMMARY_NAMES, np.asarray(x, dtype=float), strict=True)}
