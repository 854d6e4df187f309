"""Reference runs and sample tuners for checking a cell end to end (the driver against the virtual
cell: tests, ``benchmarks/driver_cycle.py``, ``benchmarks/e2e_virtual_cell.py``,
``benchmarks/soak_virtual_cell.py``).

- :func:`sim_log`, :func:`sim_track_stats`, :func:`track_stats`: one fixed-gain episode of the
  in-process simulator and the normal-force statistics over the samples the evaluation counts,
  what a drive against the virtual cell should reproduce (``DriveResult.track``);
- :func:`make_schedule`: a small ``eps_gains`` gain schedule over a profile;
  :func:`constant_schedule`: fixed gains as a schedule;
- :func:`write_dummy_policy`: a ``surftrack-onnx-policy/1`` policy (an SB3-shaped tanh MLP with a
  chosen constant action) for rehearsals and timing.

Units: forces N, x mm, Δx mm per cycle, Δt s.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypedDict, Unpack

import numpy as np

from ..controller import ControllerGains
from ..episode import Phase
from ..observation import obs_dim as _obs_dim
from ..paper import DT_S, DX_MM
from ..profiles import Profile
from ..tuners.schedule import GainSchedule
from ..tuning import TuningLimits

__all__ = [
    "SimRun",
    "constant_schedule",
    "make_schedule",
    "sim_log",
    "sim_track_stats",
    "track_stats",
    "write_dummy_policy",
]


def sim_log(
    profile: Profile,
    gains: ControllerGains,
    force_d_n: float = 15.0,
    dx_mm: float = DX_MM,
    seed: int = 0,
    cell: Mapping[str, Any] | None = None,
) -> dict[str, np.ndarray]:
    """The whole log of one episode of the in-process simulator (the env's cell) with fixed
    gains (F_d [N], Δx [mm per cycle]; ``seed`` the cell's); ``cell``: flat cell options (the
    env's ``cell={...}``, a cell file's) on the calibrated cell of the profile's settings (exp2's
    for "exp2", else exp1's: the virtual cell's default), to compare with a virtual cell served
    with the same options (``surftrack-virtual-cell --cell FILE``)."""
    from ..sim.cell import CellConfig, PolishingCell

    config = None
    if cell:
        settings = "exp2" if profile.name == "exp2" else "exp1"
        config = CellConfig.for_experiment(settings).with_overrides(**cell)
    ctrl = {"force_d_n": force_d_n, "dx_mm": dx_mm}
    cell_ = PolishingCell(profile, config, gains=gains, controller=ctrl)
    try:
        cell_.reset(seed=seed)
        return cell_.run()
    finally:
        cell_.close()


class SimRun(TypedDict, total=False):
    """The options of one run of :func:`sim_log` (F_d [N], Δx [mm per cycle], the cell's seed,
    flat cell options), by keyword; what is not given takes :func:`sim_log`'s default."""

    force_d_n: float
    dx_mm: float
    seed: int
    cell: Mapping[str, Any]


def sim_track_stats(
    profile: Profile, gains: ControllerGains, **run: Unpack[SimRun]
) -> dict[str, float]:
    """F_n statistics of the in-process simulator with fixed gains (:func:`track_stats` of
    :func:`sim_log` with the options `run`), as ``DriveResult.track``."""
    return track_stats(sim_log(profile, gains, **run), profile)


def track_stats(log: Mapping[str, np.ndarray], profile: Profile) -> dict[str, float]:
    """Count, mean [N] and variance [N²] of the measured normal force over the samples the
    evaluation counts (``agents.evaluation.metrics.track_mask``: TRACK cycles with x_d outside every trim
    window) of a cell's or an env's log (``phase``, ``x_d_mm``, ``force_meas_n``)."""
    x = np.asarray(log["x_d_mm"], dtype=float)
    keep = np.asarray(log["phase"]) == Phase.TRACK
    for lo, hi in profile.trim_windows_mm:
        keep &= ~((x >= lo) & (x <= hi))
    f = np.asarray(log["force_meas_n"])[keep]
    return {"n": int(f.size), "mean_n": float(f.mean()), "var_n2": float(f.var())}


def make_schedule(profile: Profile, force_d_n: float = 15.0, dx_mm: float = DX_MM) -> GainSchedule:
    """An ``eps_gains`` schedule over the profile: ε 0.08 → 0.16, K_p 1.0 → 0.9 × base (F_d [N],
    Δx [mm per cycle] it claims to be made for)."""
    base = ControllerGains.paper_exp1()
    x = _knots(profile)
    s = (x - x[0]) / (x[-1] - x[0])
    eps, kp = 0.08 + 0.08 * s, base.kp * (1.0 - 0.1 * s)
    command = "surftrack_env.devices.reference.make_schedule"
    return _schedule(profile, x, eps, kp, base, force_d_n, dx_mm, command)


def constant_schedule(
    profile: Profile,
    base: ControllerGains,
    eps: float,
    force_d_n: float = 15.0,
    dx_mm: float = DX_MM,
    command: str = "surftrack_env.devices.reference.constant_schedule",
) -> GainSchedule:
    """An ``eps_gains`` schedule with ε = `eps` and `base`'s K_p, K_i, K_d at every x (F_d [N],
    Δx [mm per cycle] it claims to be made for; `command` recorded as its export command)."""
    x = _knots(profile)
    kp = np.full_like(x, base.kp)
    return _schedule(profile, x, np.full_like(x, eps), kp, base, force_d_n, dx_mm, command)


def _knots(profile: Profile) -> np.ndarray:
    """9 knots over the contact range [mm]."""
    return np.linspace(profile.contact_start_mm, profile.contact_end_mm, 9)


def _schedule(
    profile: Profile,
    x: np.ndarray,
    eps: np.ndarray,
    kp: np.ndarray,
    base: ControllerGains,
    force_d_n: float,
    dx_mm: float,
    command: str,
) -> GainSchedule:
    return GainSchedule(
        x_mm=x,
        eps=eps,
        kp=kp,
        ki=np.full_like(x, base.ki),
        kd=np.full_like(x, base.kd),
        action_mode="eps_gains",
        base_gains=base,
        limits=TuningLimits(),
        profile_name=profile.name,
        profile_sha256=profile.sha256,
        force_d_n=force_d_n,
        dx_mm=dx_mm,
        dt_s=DT_S,
        source_model_sha256="0" * 64,
        export_command=command,
        contact_mm=(profile.contact_start_mm, profile.contact_end_mm),
    )


def write_dummy_policy(
    folder: Path,
    action: np.ndarray,
    *,
    obs_dim: int | None = None,
    hidden: tuple[int, ...] = (64, 64),
    weight_scale: float = 0.01,
    decision_interval: int = 25,
    seed: int = 0,
    observation_version: int = 2,
) -> Path:
    """Write ``policy.onnx`` + ``policy.json`` (schema ``surftrack-onnx-policy/1``): a tanh MLP
    (SB3's actor shape, ``hidden`` layers) whose output is ``action`` plus a small
    observation-dependent term (last-layer weights of scale ``weight_scale``), in mode
    ``eps_gains`` with the paper's exp1 base gains.

    Writing the graph needs the ``onnx`` package (the ``[train]`` extra); running it needs only
    onnxruntime.

    Raises:
        ModuleNotFoundError: without ``onnx``, saying so.
    """
    try:
        import onnx
        from onnx import TensorProto, helper, numpy_helper
    except ModuleNotFoundError as exc:
        raise ModuleNotFoundError(
            "write_dummy_policy builds the graph with the onnx package: pip install "
            "'surftrack[train]' (running a policy needs only onnxruntime)",
            name="onnx",
        ) from exc

    if obs_dim is None:  # the observation of the policy's version
        obs_dim = _obs_dim(observation_version)
    rng = np.random.default_rng(seed)
    act = np.asarray(action, dtype=np.float32).reshape(-1)
    sizes = (obs_dim, *hidden)
    nodes, inits = [], []
    x = "obs"
    for i, (n_in, n_out) in enumerate(itertools.pairwise(sizes)):
        w = (rng.standard_normal((n_in, n_out)) / math.sqrt(n_in)).astype(np.float32)
        inits += [
            numpy_helper.from_array(w, f"w{i}"),
            numpy_helper.from_array(np.zeros(n_out, np.float32), f"b{i}"),
        ]
        nodes += [
            helper.make_node("Gemm", [x, f"w{i}", f"b{i}"], [f"h{i}"]),
            helper.make_node("Tanh", [f"h{i}"], [f"a{i}"]),
        ]
        x = f"a{i}"
    w_out = (rng.standard_normal((sizes[-1], act.size)) * weight_scale).astype(np.float32)
    b_out = np.arctanh(np.clip(act, -0.999, 0.999)).astype(np.float32)
    inits += [numpy_helper.from_array(w_out, "w_out"), numpy_helper.from_array(b_out, "b_out")]
    nodes += [
        helper.make_node("Gemm", [x, "w_out", "b_out"], ["z"]),
        helper.make_node("Tanh", ["z"], ["action"]),
    ]
    graph = helper.make_graph(
        nodes,
        "dummy_actor",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, [None, obs_dim])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, [None, act.size])],
        inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "policy.onnx"
    path.write_bytes(model.SerializeToString())
    base = ControllerGains.paper_exp1()
    sidecar = {
        "schema": "surftrack-onnx-policy/1",
        "onnx": {
            "file": path.name,
            "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
            "opset": 17,
            "input": "obs",
            "output": "action",
        },
        "algo": "dummy",
        "observation": {"shape": [obs_dim], "dtype": "float32"},
        "action": {
            "shape": [int(act.size)],
            "low": [-1.0] * act.size,
            "high": [1.0] * act.size,
            "raw_output": "tanh",
        },
        "normalization": {"enabled": False},
        "postprocess": {"clip": [-1.0, 1.0]},
        "tuning": {
            "mode": "eps_gains",
            "limits": {
                "eps": [0.0, 0.6],
                "kp_scale": [0.4, 1.2],
                "ki_scale": [0.0, 2.0],
                "kd_scale": [0.0, 2.0],
            },
            "base_gains": {"kp": base.kp, "ki": base.ki, "kd": base.kd},
        },
        "env_kwargs": {"action_mode": "eps_gains", "decision_interval": decision_interval},
        "tuner_env_kwargs": {
            "decision_interval": decision_interval,
            "initial_eps": 0.0,
            "observation_version": observation_version,
        },
        "profile": {"name": "exp1", "sha256": "0" * 64},
        "source": {"model_sha256": "0" * 64, "export_command": "surftrack_env.devices.reference"},
    }
    path.with_suffix(".json").write_text(json.dumps(sidecar, indent=2))
    return path
