"""The compiled per-cycle kernels against independent references (Pinocchio, numpy, scipy)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import lfilter

from surftrack_env.kernels import chain
from surftrack_env.kinematics import TX90Kinematics
from surftrack_env.sensor import STATUS_OK, STATUS_SATURATED, ForceSensorModel, SensorConfig
from surftrack_env.sim.world import SimConfigError, World, WorldConfig


@pytest.fixture(scope="module")
def kin() -> TX90Kinematics:
    return TX90Kinematics()


def _random_q(kin: TX90Kinematics, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(0.8 * kin.q_min_rad, 0.8 * kin.q_max_rad, size=(n, 6))


def test_chain_pose_and_jacobian_match_pinocchio(kin: TX90Kinematics) -> None:
    args = kin.chain("tool")
    for q in _random_q(kin, 50):
        p, R, J = chain.pose_jacobian(q, args)
        M = kin._placement(q, kin._tool_id)
        np.testing.assert_allclose(p, M.translation, atol=1e-12)
        np.testing.assert_allclose(R, M.rotation, atol=1e-12)
        np.testing.assert_allclose(J, kin.jacobian(q), atol=1e-12)
    ps, Rs = chain.frame_pose(q, kin.chain("sensor"))
    ref = kin.frame_pose(q, "ft_sensor")
    np.testing.assert_allclose(ps, ref[0], atol=1e-12)
    np.testing.assert_allclose(Rs, ref[1], atol=1e-12)


def _svd_dls(J: np.ndarray, v: np.ndarray, dt: float, lam2: float) -> np.ndarray:
    U, s, Vt = np.linalg.svd(J)
    return Vt.T @ (s / (s * s + lam2) * (U.T @ v)) * dt


def test_dls_fast_path_is_the_exact_inverse(kin: TX90Kinematics) -> None:
    """Far from singularities the LU path gives J⁻¹ v Δt, as the SVD rule does (λ = 0)."""
    rng = np.random.default_rng(1)
    for q in _random_q(kin, 30, seed=2):
        J = kin.jacobian(q)
        if np.linalg.svd(J, compute_uv=False)[-1] < 0.1:
            continue
        v = rng.normal(size=6) * 0.01
        got = chain.dls_increment(J, v, 0.01, -1.0, 0.04, 0.04)
        np.testing.assert_allclose(got, _svd_dls(J, v, 0.01, 0.0), rtol=1e-9, atol=1e-15)


def test_dls_damps_near_a_singularity() -> None:
    """σ_min below ε: λ² = (1 − (σ_min/ε)²) λ_max², and ‖Δθ‖ ≤ ‖v‖ Δt / ε."""
    rng = np.random.default_rng(3)
    U, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    V, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    s = np.array([1.5, 1.0, 0.7, 0.4, 0.2, 0.01])
    J = U @ np.diag(s) @ V.T
    v = rng.normal(size=6)
    got = chain.dls_increment(J, v, 0.01, -1.0, 0.04, 0.04)
    lam2 = (1.0 - (0.01 / 0.04) ** 2) * 0.04**2
    np.testing.assert_allclose(got, _svd_dls(J, v, 0.01, lam2), rtol=1e-9)
    assert np.linalg.norm(got) <= np.linalg.norm(v) * 0.01 / 0.04 + 1e-12
    const = chain.dls_increment(J, v, 0.01, 0.05, 0.04, 0.04)  # a constant λ
    np.testing.assert_allclose(const, _svd_dls(J, v, 0.01, 0.05**2), rtol=1e-9)
    singular = J - s[-1] * np.outer(U[:, -1], V[:, -1])  # σ_min = 0 exactly
    assert np.all(np.isfinite(chain.dls_increment(singular, v, 0.01, -1.0, 0.04, 0.04)))


#: a sensor without noise, bias or drift (the datasheet's filter, range and counts)
QUIET = dict.fromkeys(
    (
        "noise_force_n",
        "noise_force_z_n",
        "noise_torque_nm",
        "bias_force_n",
        "bias_torque_nm",
        "drift_force_n_per_sqrt_s",
    ),
    0.0,
)


def test_sensor_filter_matches_scipy_lfilter() -> None:
    """No noise, bias or counts: the compiled filter is scipy's lfilter started settled."""
    cfg = SensorConfig(**QUIET, resolution_force_n=1e-12, resolution_torque_nm=1e-12)
    sensor = ForceSensorModel(cfg, rng=np.random.default_rng(0))
    rng = np.random.default_rng(4)
    x = rng.normal(size=(200, 6)) + np.array([10.0, -5.0, 15.0, 0.5, -0.5, 1.0])  # in range
    got = np.array([sensor.sample(row) for row in x])
    b, a = sensor._b, sensor._a
    zi = sensor._zi_unit[:, None] * x[0][None, :]
    ref, _ = lfilter(b, a, x, axis=0, zi=zi)
    np.testing.assert_allclose(got, ref, atol=1e-9)


def test_sensor_counts_and_saturation() -> None:
    cfg = SensorConfig(**QUIET, filter_cutoff_hz=None)
    sensor = ForceSensorModel(cfg, rng=np.random.default_rng(0))
    out = sensor.sample(np.array([1.23456, -0.00004, 250.0, 0.0, 0.0, 0.0]))
    assert sensor.status == STATUS_SATURATED
    np.testing.assert_allclose(out[:3], [1.2346, 0.0, 200.0], atol=1e-12)
    sensor.sample(np.zeros(6))
    assert sensor.status == STATUS_OK
    with pytest.raises(ValueError, match="shape"):
        sensor.sample(np.zeros(3))


def test_batched_engine_substeps_step_the_same_physics() -> None:
    """One engine call of n substeps = n single steps with the same held inputs."""
    from surftrack_env.env import SurfTrackEnv

    q_runs = []
    for batch in (True, False):
        env = SurfTrackEnv(profile="exp1", action_mode="eps", cell={"batch_substeps": batch})
        env.reset(seed=0)
        for _ in range(8):
            env.step(env.tuning.action_for(env.tuning.base).astype(np.float32))
        assert env.cell.world.engine_substeps == (10 if batch else 1)
        q_runs.append(env.cell.q_true_rad)
        env.close()
    np.testing.assert_allclose(q_runs[0], q_runs[1], atol=1e-6)


def test_world_step_must_be_a_multiple_of_the_engine_substeps() -> None:
    world = World(WorldConfig())
    try:
        world.reset(engine_substeps=10)
        with pytest.raises(SimConfigError, match="multiple"):
            world.step(5)
        with pytest.raises(SimConfigError, match="engine_substeps"):
            world.reset(engine_substeps=0)
    finally:
        world.close()
