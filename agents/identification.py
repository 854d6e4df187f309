"""System identification of the simulated cell from the paper's fifteen published numbers.

The paper gives, for five runs (exp. I at ε 0 and 0.12, exp. II at ε 0, 0.15 and 0.5, its gains),
the variance of the measured normal force and its band (min, max): 5 variances and 10 band edges.
The cell's unknowns — the series stiffness of each experiment, the friction, the robot link (where
θ_c comes from in each use, the joint read's poll, its latency and what a stale read returns, the
command latency and the CS8's interpolator), the part's roughness and the sensor's noise — are
fitted to all fifteen at once:

    J = mean over the 5 runs of ln²(var_sim / var_paper)
        + mean over the 10 edges of ((edge_sim − edge_paper) / band_paper)²

with the simulated statistics the seed means (the paper's trim windows, ``agents.evaluation.metrics``), and
band_paper = max − min of that run in the paper. A ratio is capped at 10³ (a diverged run).

:data:`SEARCH_SPACE` holds the unknowns with their ranges and sources: the cell's unknowns read
the one table of them (:data:`surftrack_env.cells.UNKNOWNS`, the plausible set: the prior), the
link's and the controller's options are the identification's own. Optuna's TPE sampler
(categorical choices included) searches it on SQLite storage, so a study resumes where it stopped
(a study begun on the earlier, wider box — stiffness 8–150 N/mm, latency 1–8 cycles — is not
resumed on this one: start a new study). :func:`plausible` keeps every
candidate whose cost is within :data:`PLAUSIBLE_MARGIN` of the best.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from surftrack_env.cells import UNKNOWNS
from surftrack_env.experiments import EXPERIMENTS
from surftrack_env.paper import published_rows

log = logging.getLogger(__name__)

__all__ = [
    "PAPER",
    "PLAUSIBLE_MARGIN",
    "SEARCH_SPACE",
    "Param",
    "cell_overrides",
    "cost",
    "plausible",
    "run_job",
    "run_setting",
]

#: the paper's published numbers (Tables 2 and 5, surftrack_env/paper.py): (experiment, ε) →
#: (variance N², min N, max N)
PAPER: dict[tuple[str, float], tuple[float, float, float]] = {
    key: (row.var_n2, row.min_n, row.max_n) for key, row in published_rows().items()
}
#: a candidate is plausible when its confirmed cost is at most this × the best one (a stated
#: choice, docs/physics.md)
PLAUSIBLE_MARGIN = 1.5
_RATIO_CAP = 1e3


@dataclass(frozen=True)
class Param:
    """One unknown of the cell.

    Attributes:
        kind: ``"float"``, ``"int"`` or ``"cat"``.
        low, high: the range (floats and ints).
        log: sample a float on a log scale.
        choices: the categories.
        source: where the range comes from (docs/physics.md repeats it).
    """

    kind: str
    low: float = 0.0
    high: float = 0.0
    log: bool = False
    choices: tuple[Any, ...] = ()
    source: str = ""


def _from_table(name: str) -> Param:
    """The search range of one unknown of the cells' table (surftrack_env/cells.py): the
    identification's prior is the plausible set."""
    u = next(u for u in UNKNOWNS if u.name == name)
    src = f"{u.source} (surftrack_env/cells.py{', assumption' if u.assumption else ''})"
    if u.categorical:
        return Param("cat", choices=tuple(u.choices), source=src)
    if u.integer:
        return Param("int", int(u.low), int(u.high), source=src)
    return Param("float", float(u.low), float(u.high), source=src)


_K1 = EXPERIMENTS["exp1"].series_stiffness_n_mm
_SCALE = next(u for u in UNKNOWNS if u.name == "stiffness_scale")

#: The unknowns with their search ranges: the cell's unknowns are the plausible set's
#: (:data:`surftrack_env.cells.UNKNOWNS`; exp. I's stiffness its ratio × 19 N/mm), the rest —
#: exp. II's stiffness relative to exp. I's, where θ_c comes from, the joint read's poll — the
#: identification's own (options of the controller and the link, not on the table).
SEARCH_SPACE: dict[str, Param] = {
    "k1_n_mm": Param(
        "float", _SCALE.low * _K1, _SCALE.high * _K1, log=True,
        source=f"exp. I series stiffness: the plausible ratio {_SCALE.low:g}–{_SCALE.high:g} × "
        f"the calibrated {_K1:g} N/mm (surftrack_env/cells.py: {_SCALE.source})",
    ),
    "k2_over_k1": Param(
        "float", 1.0, 4.0,
        source="the paper: sensor+tool stiffness lower in exp. I; K_p halved in exp. II",
    ),
    "friction": _from_table("friction"),
    "theta_fk": Param("cat", choices=(0.0, 1.0), source="θ_c of FK and φ: commanded or SOAP-measured"),
    "theta_x16": Param("cat", choices=(0.0, 1.0), source="eq. (16)'s x_c: commanded or measured"),
    "theta_base": Param("cat", choices=(0.0, 1.0), source="eq. (28)'s base: commanded or measured"),
    "state_refresh_cycles": Param(
        "int", 1, 10, source="SOAP poll 10–100 ms (CURG staubli_tx60_controller: 10–20 Hz)"
    ),
    "state_refresh_jitter_cycles": Param("int", 0, 1, source="±1 cycle (assumption)"),
    "stale_read": Param("cat", choices=("hold", "commanded"), source="the driver's choice"),
    "state_latency_cycles": Param("int", 0, 3, source="a SOAP reply's age, 0–30 ms (assumption)"),
    "cmd_latency_cycles": _from_table("cmd_latency_cycles"),
    "cmd_interpolation": _from_table("cmd_interpolation"),
    "roughness_scale": _from_table("roughness_scale"),
    "sensor_noise_scale": _from_table("sensor_noise_scale"),
    "noise_at_output": _from_table("noise_at_output"),
}  # fmt: skip


def cell_overrides(params: Mapping[str, Any], experiment: str) -> dict[str, Any]:
    """``SurfTrack-v0``'s ``cell`` kwargs of a candidate `params` for `experiment`."""
    k1 = float(params["k1_n_mm"])
    k = k1 if experiment == "exp1" else k1 * float(params["k2_over_k1"])
    refresh = int(params["state_refresh_cycles"])
    jitter = min(int(params["state_refresh_jitter_cycles"]), refresh - 1)
    return {
        "stiffness_n_mm": k,
        "friction": float(params["friction"]),
        "state_feedback": [
            float(params["theta_fk"]),
            float(params["theta_x16"]),
            float(params["theta_base"]),
        ],
        "state_refresh_cycles": refresh,
        "state_refresh_jitter_cycles": jitter,
        "stale_read": str(params["stale_read"]),
        "state_latency_cycles": int(params["state_latency_cycles"]),
        "cmd_latency_cycles": int(params["cmd_latency_cycles"]),
        "cmd_interpolation": str(params["cmd_interpolation"]),
        "roughness_scale": float(params["roughness_scale"]),
        "sensor_noise_scale": float(params["sensor_noise_scale"]),
        "noise_at_output": bool(params["noise_at_output"]),
    }


def run_setting(
    params: Mapping[str, Any], experiment: str, eps: float, seed: int, plant: str = "servo"
) -> dict[str, Any]:
    """One episode of the paper's run (`experiment`, its gains, fixed `eps`) on the candidate cell:
    the variance, min and max of the measured normal force over the counted samples."""
    from surftrack_env.controller import ControllerGains
    from surftrack_env.env import SurfTrackEnv

    from .evaluation.metrics import track_mask

    env = SurfTrackEnv(
        profile=experiment,
        action_mode="eps",
        plant=plant,
        cell=cell_overrides(params, experiment),
    )
    try:
        env.reset(seed=int(seed))
        base = env.tuning.base
        a = env.tuning.action_for(ControllerGains(eps=eps, kp=base.kp, ki=base.ki, kd=base.kd))
        a = np.asarray(a, dtype=np.float32)
        terminated = truncated = False
        while not (terminated or truncated):
            _, _, terminated, truncated, _ = env.step(a)
        log_ = env.unwrapped.episode_log()
        f = np.asarray(log_["force_meas_n"])[track_mask(log_, env.unwrapped.profile)]
    finally:
        env.close()
    if f.size == 0:
        return {"var": math.inf, "min": 0.0, "max": 0.0, "terminated": True}
    return {  # a safety stop is a diverged run: the variance's cap, whatever it reached
        "var": math.inf if terminated else float(f.var()),
        "min": float(f.min()),
        "max": float(f.max()),
        "terminated": bool(terminated),
    }


def run_job(job: tuple[Mapping[str, Any], str, float, int, str]) -> dict[str, Any]:
    """:func:`run_setting` of one (params, experiment, ε, seed, plant), for a worker pool: a
    candidate that breaks the cell (an exception) scores as a diverged run."""
    params, exp, eps, seed, plant = job
    try:
        return run_setting(params, exp, eps, seed, plant)
    except Exception as exc:  # a candidate that breaks the cell is a bad fit
        log.debug("episode failed: %r", exc)
        return {"var": math.inf, "min": 0.0, "max": 0.0, "terminated": True, "error": repr(exc)}


def cost(stats: Mapping[tuple[str, float], Sequence[Mapping[str, Any]]]) -> dict[str, Any]:
    """The objective J of the seed-mean statistics of each run, and each number's residual.

    Args:
        stats: (experiment, ε) → the episodes' :func:`run_setting` results (one per seed).

    Returns:
        ``{"cost": J, "residuals": {name: residual}, "sim": {name: value}}`` with the variance
        residuals as ln(sim/paper) and the edges' as (sim − paper)/band_paper.
    """
    var_terms, edge_terms = [], []
    residuals: dict[str, float] = {}
    sim: dict[str, float] = {}
    for key, (v_p, lo_p, hi_p) in PAPER.items():
        runs = stats[key]
        v = float(np.mean([r["var"] for r in runs]))
        lo = float(np.mean([r["min"] for r in runs]))
        hi = float(np.mean([r["max"] for r in runs]))
        name = f"{key[0]}_eps{key[1]:g}"
        ratio = min(max(v / v_p, 1.0 / _RATIO_CAP), _RATIO_CAP) if math.isfinite(v) else _RATIO_CAP
        r_v = math.log(ratio)
        band = hi_p - lo_p
        r_lo, r_hi = (lo - lo_p) / band, (hi - hi_p) / band
        var_terms.append(r_v**2)
        edge_terms += [r_lo**2, r_hi**2]
        residuals.update({f"{name}_lnvar": r_v, f"{name}_min": r_lo, f"{name}_max": r_hi})
        sim.update({f"{name}_var": v, f"{name}_min": lo, f"{name}_max": hi})
    J = float(np.mean(var_terms) + np.mean(edge_terms))
    return {"cost": J, "residuals": residuals, "sim": sim}


def plausible(trials: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """The trials whose cost is at most :data:`PLAUSIBLE_MARGIN` × the best, best first."""
    done = sorted((t for t in trials if math.isfinite(t["cost"])), key=lambda t: t["cost"])
    if not done:
        return []
    bound = PLAUSIBLE_MARGIN * done[0]["cost"]
    return [t for t in done if t["cost"] <= bound]
