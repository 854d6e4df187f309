"""Tests of surftrack_env.kinematics and of the tx90_polish.urdf it is built from."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pybullet as p
import pytest

from assets import asset_path
from surftrack_env.kinematics import KinematicsError, TX90Kinematics

URDF = str(asset_path("urdf", "tx90_polish.urdf"))
R_DOWN = np.diag([1.0, -1.0, -1.0])  # Rx(pi): tool x = base x, tool z = -base z
TOOL_LENGTH_M = 0.230  # flange -> ball centre, docs/model.md
# Working line reported in docs/model.md: ball centre y = 0.05 m, z = 0.30 m, x in [0.45, 0.70] m.
WORK_Y_M, WORK_Z_M, WORK_X_M = 0.05, 0.30, (0.45, 0.70)
Q_WORK_SEED = np.array([0.0, 0.4, 1.8, 0.0, 1.0, math.pi])


@pytest.fixture(scope="module")
def kin() -> TX90Kinematics:
    return TX90Kinematics()


def random_configs(kin: TX90Kinematics, n: int, seed: int, shrink: float = 1.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    mid = 0.5 * (kin.q_min_rad + kin.q_max_rad)
    half = 0.5 * (kin.q_max_rad - kin.q_min_rad) * shrink
    return rng.uniform(mid - half, mid + half, size=(n, 6))


def work_q(kin: TX90Kinematics, x_m: float, z_m: float = WORK_Z_M) -> np.ndarray:
    return kin.inverse_kinematics(np.array([x_m, WORK_Y_M, z_m]), R_DOWN, Q_WORK_SEED)


# --------------------------------------------------------------------------- model facts
def test_zero_pose_frames(kin: TX90Kinematics) -> None:
    q0 = np.zeros(6)
    p_fl, R_fl = kin.frame_pose(q0, "flange")
    np.testing.assert_allclose(p_fl, [0.05, 0.05, 1.428], atol=1e-12)
    np.testing.assert_allclose(R_fl, np.eye(3), atol=1e-12)
    p_l6, _ = kin.frame_pose(q0, "link_6")
    np.testing.assert_allclose(p_l6, p_fl, atol=1e-12)
    p_tool, R_tool = kin.tool_pose(q0)
    np.testing.assert_allclose(p_tool, [0.05, 0.05, 1.428 + TOOL_LENGTH_M], atol=1e-12)
    np.testing.assert_allclose(R_tool, np.eye(3), atol=1e-12)
    p_s, _ = kin.frame_pose(q0, "ft_sensor")
    np.testing.assert_allclose(p_s, [0.05, 0.05, 1.428 + 0.0315], atol=1e-12)
    np.testing.assert_allclose(kin.sensor_rotation_in_tool(), np.eye(3), atol=1e-12)


def test_limits_read_from_urdf(kin: TX90Kinematics) -> None:
    assert kin.nq == 6
    assert kin.joint_names == tuple(f"joint_{i}" for i in range(1, 7))
    lo = [-180, -130, -145, -270, -115, -270]
    hi = [180, 147.5, 145, 270, 140, 270]
    np.testing.assert_allclose(np.degrees(kin.q_min_rad), lo, atol=1e-9)
    np.testing.assert_allclose(np.degrees(kin.q_max_rad), hi, atol=1e-9)
    np.testing.assert_allclose(np.degrees(kin.v_max_rad_s), [400, 400, 430, 540, 475, 760])
    np.testing.assert_allclose(kin.effort_nm, [318, 166, 76, 34, 29, 11])


# --------------------------------------------------------------------------- Jacobian
@pytest.mark.parametrize("frame", ["tool_ball", "link_6"])
def test_jacobian_matches_finite_differences(kin: TX90Kinematics, frame: str) -> None:
    h = 1e-6
    for q in random_configs(kin, 4, seed=1, shrink=0.9):
        J = kin.jacobian(q, frame)
        J_fd = np.empty((6, 6))
        for i in range(6):
            dq = np.zeros(6)
            dq[i] = h
            p_plus, R_plus = kin.frame_pose(q + dq, frame)
            p_minus, R_minus = kin.frame_pose(q - dq, frame)
            J_fd[:3, i] = (p_plus - p_minus) / (2 * h)
            J_fd[3:, i] = pin.log3(R_plus @ R_minus.T) / (2 * h)  # omega in base axes
        np.testing.assert_allclose(J, J_fd, atol=1e-7)


def test_jacobian_reference_frames_consistent(kin: TX90Kinematics) -> None:
    q = random_configs(kin, 1, seed=2)[0]
    p_tool, R_tool = kin.tool_pose(q)
    J_lwa = kin.jacobian(q)
    J_local = kin.jacobian(q, reference="local")
    J_world = kin.jacobian(q, reference="world")
    np.testing.assert_allclose(J_local[:3], R_tool.T @ J_lwa[:3], atol=1e-12)
    np.testing.assert_allclose(J_local[3:], R_tool.T @ J_lwa[3:], atol=1e-12)
    # world: velocity of the point at the base origin = v_tool + p_tool x omega
    np.testing.assert_allclose(
        J_world[:3], J_lwa[:3] + np.cross(p_tool, J_lwa[3:], axis=0), atol=1e-12
    )
    np.testing.assert_allclose(J_world[3:], J_lwa[3:], atol=1e-12)


# --------------------------------------------------------------------------- PyBullet agreement
def _pb_frames(body: int, link: int, client: int) -> tuple[np.ndarray, ...]:
    """URDF link frame two ways: worldLinkFrame* (computed in single precision by the
    pybullet 3.2.7 client) and rebuilt in double precision from the COM frame and the
    local inertial frame (world_link = world_com * local_inertial^-1)."""
    ls = p.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=client)
    R_com = np.reshape(p.getMatrixFromQuaternion(ls[1]), (3, 3))
    R_loc = np.reshape(p.getMatrixFromQuaternion(ls[3]), (3, 3))
    R_link = R_com @ R_loc.T
    p_link = np.asarray(ls[0]) - R_link @ np.asarray(ls[2])
    R_direct = np.reshape(p.getMatrixFromQuaternion(ls[5]), (3, 3))
    return np.asarray(ls[4]), R_direct, p_link, R_link


@pytest.fixture(scope="module")
def bullet_client():
    client = p.connect(p.DIRECT)
    yield client
    p.disconnect(client)


@pytest.mark.parametrize("merge", [False, True], ids=["separate_links", "merged_fixed_links"])
def test_fk_matches_pybullet(kin: TX90Kinematics, bullet_client: int, merge: bool) -> None:
    flags = p.URDF_MERGE_FIXED_LINKS if merge else 0
    body = p.loadURDF(URDF, useFixedBase=True, flags=flags, physicsClientId=bullet_client)
    try:
        names = [
            p.getJointInfo(body, i, physicsClientId=bullet_client)[12].decode()
            for i in range(p.getNumJoints(body, physicsClientId=bullet_client))
        ]
        assert names[:6] == [f"link_{i}" for i in range(1, 7)]
        links = ["link_6"] if merge else ["link_6", "tool_ball", "ft_sensor"]
        if merge:
            assert len(names) == 6  # flange .. tool_ball merged into link_6
        for q in random_configs(kin, 20, seed=3):
            for j in range(6):
                p.resetJointState(body, j, q[j], physicsClientId=bullet_client)
            for link in links:
                p_pin, R_pin = kin.frame_pose(q, link)
                p_dir, R_dir, p_dbl, R_dbl = _pb_frames(body, names.index(link), bullet_client)
                np.testing.assert_allclose(p_dbl, p_pin, atol=1e-9, err_msg=link)
                np.testing.assert_allclose(R_dbl, R_pin, atol=1e-9, err_msg=link)
                # worldLinkFramePosition/Orientation are single precision in pybullet 3.2.7
                np.testing.assert_allclose(p_dir, p_pin, atol=2e-7, err_msg=link)
                np.testing.assert_allclose(R_dir, R_pin, atol=1e-6, err_msg=link)
    finally:
        p.removeBody(body, physicsClientId=bullet_client)


def test_merged_tool_ball_makes_contact_force(kin: TX90Kinematics) -> None:
    """The ball sphere, merged into link_6, must push on a workpiece with a real normal force."""
    client = p.connect(p.DIRECT)
    try:
        p.setGravity(0, 0, -9.81, physicsClientId=client)
        p.setTimeStep(1e-3, physicsClientId=client)
        robot = p.loadURDF(
            URDF, useFixedBase=True, flags=p.URDF_MERGE_FIXED_LINKS, physicsClientId=client
        )
        x, z_ball = 0.575, WORK_Z_M
        q_start = work_q(kin, x, z_ball)
        for j in range(6):
            p.resetJointState(robot, j, q_start[j], physicsClientId=client)
        top_z = z_ball - 0.007 - 0.001  # box top 1 mm below the ball
        half = [0.1, 0.1, 0.02]
        box = p.createMultiBody(
            0,
            p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client),
            basePosition=[x, WORK_Y_M, top_z - half[2]],
            physicsClientId=client,
        )
        p.changeDynamics(  # 1e4 N/m = 10 N/mm against the (rigid) ball
            box, -1, contactStiffness=1e4, contactDamping=200.0, physicsClientId=client
        )
        q_press = work_q(kin, x, z_ball - 0.003)  # command 2 mm into the surface
        p.setJointMotorControlArray(
            robot,
            list(range(6)),
            p.POSITION_CONTROL,
            targetPositions=q_press.tolist(),
            forces=kin.effort_nm.tolist(),
            physicsClientId=client,
        )
        for _ in range(400):
            p.stepSimulation(physicsClientId=client)
        contacts = p.getContactPoints(robot, box, physicsClientId=client)
        assert contacts, "the tool ball did not touch the box"
        assert {c[3] for c in contacts} == {5}  # link_6 carries the merged ball
        force_n = sum(c[9] for c in contacts)
        penetration_m = -min(c[8] for c in contacts)
        assert force_n > 1.0
        assert penetration_m == pytest.approx(0.002, abs=2e-4)  # the commanded 2 mm
        assert force_n == pytest.approx(1e4 * penetration_m, rel=0.05)  # k * delta
        normal = np.asarray(contacts[0][7])  # on the box, towards the robot
        np.testing.assert_allclose(normal, [0, 0, 1], atol=1e-3)
        ls = p.getLinkState(robot, 5, computeForwardKinematics=True, physicsClientId=client)
        R6 = np.reshape(p.getMatrixFromQuaternion(ls[5]), (3, 3))
        ball_z = (np.asarray(ls[4]) + R6 @ [0, 0, TOOL_LENGTH_M])[2]
        assert ball_z - 0.007 > top_z - 0.004  # pressed in, not sunk through
    finally:
        p.disconnect(client)


# --------------------------------------------------------------------------- eq. (27)
def test_joint_increment_reproduces_twist(kin: TX90Kinematics) -> None:
    rng = np.random.default_rng(4)
    dt = 0.01
    for x in np.linspace(*WORK_X_M, 4):
        q = work_q(kin, x)
        twist = np.concatenate([rng.normal(scale=0.01, size=3), rng.normal(scale=0.05, size=3)])
        dq = kin.joint_increment(q, twist, dt)
        np.testing.assert_allclose(kin.jacobian(q) @ dq / dt, twist, atol=1e-12)
    # the motion it produces is v*dt to first order
    q = work_q(kin, 0.575)
    v = np.array([0.0012, 0.0, -0.0005, 0.0, 0.0, 0.0])
    p0, R0 = kin.tool_pose(q)
    p1, R1 = kin.tool_pose(q + kin.joint_increment(q, v, dt))
    np.testing.assert_allclose(p1 - p0, v[:3] * dt, atol=1e-9)
    np.testing.assert_allclose(R1, R0, atol=1e-8)


@pytest.mark.parametrize("q5", [0.0, 1e-6, 1e-3, 0.05])
def test_joint_increment_bounded_near_wrist_singularity(kin: TX90Kinematics, q5: float) -> None:
    q = np.array([0.0, 0.3, 1.5, 0.2, q5, 0.1])
    dt = 0.01
    rng = np.random.default_rng(5)
    for _ in range(5):
        twist = rng.normal(scale=0.05, size=6)
        dq = kin.joint_increment(q, twist, dt)
        assert np.all(np.isfinite(dq))
        bound = np.linalg.norm(twist) * dt / kin.sigma_threshold
        assert np.linalg.norm(dq) <= bound * (1 + 1e-9)
        dq0 = kin.joint_increment(q, twist, dt, damping=0.0)  # pseudo-inverse, still finite
        assert np.all(np.isfinite(dq0))
    if q5 == 0.0:
        assert kin.min_singular_value(q) < 1e-12


def test_dls_gain_is_continuous_at_threshold(kin: TX90Kinematics) -> None:
    """σ_min just below and just above ε: the damped and the exact inverse agree."""
    from surftrack_env.kernels.chain import dls_increment

    eps = kin.sigma_threshold
    rng = np.random.default_rng(5)
    U, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    V, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    v = U[:, -1] + 0.1 * U[:, 0]  # mostly along the smallest singular direction
    out = []
    for s_min in (eps * (1 - 1e-9), eps * (1 + 1e-9)):
        J = U @ np.diag([1.0, 0.8, 0.6, 0.5, 0.3, s_min]) @ V.T
        out.append(dls_increment(J, v, 1.0, -1.0, eps, kin.lambda_max))
    np.testing.assert_allclose(out[0], out[1], rtol=1e-6)


# --------------------------------------------------------------------------- limits
def test_limit_checks_name_the_joint(kin: TX90Kinematics) -> None:
    q = work_q(kin, 0.575)
    assert kin.within_limits(q, margin_rad=math.radians(20))
    kin.check_limits(q)
    bad = q.copy()
    bad[4] = math.radians(-120.0)
    assert not kin.within_limits(bad)
    with pytest.raises(KinematicsError, match=r"joint_5 = -120\.000 deg .*\[-115\.000, 140\.000\]"):
        kin.check_limits(bad)
    near = q.copy()
    near[1] = kin.q_max_rad[1] - 0.005  # inside the limits, not inside a 0.01 rad margin
    assert kin.within_limits(near)
    with pytest.raises(KinematicsError, match=r"joint_2 .*margin"):
        kin.check_limits(near, margin_rad=0.01)
    clamped = kin.clamp_to_limits(bad, margin_rad=0.01)
    assert clamped[4] == pytest.approx(kin.q_min_rad[4] + 0.01)
    np.testing.assert_array_equal(np.delete(clamped, 4), np.delete(bad, 4))
    with pytest.raises(KinematicsError, match="margin_rad"):
        kin.within_limits(q, margin_rad=-0.1)


def test_limit_increment_scales_uniformly(kin: TX90Kinematics) -> None:
    dt = 0.01
    dq = np.array([0.2, -0.01, 0.0, 0.05, 0.0, 0.0])  # 20 rad/s on joint 1: too fast
    out = kin.limit_increment(dq, dt, speed_fraction=0.5)
    ratio = np.abs(out) / dt / (0.5 * kin.v_max_rad_s)
    assert ratio.max() == pytest.approx(1.0)
    np.testing.assert_allclose(out / np.linalg.norm(out), dq / np.linalg.norm(dq))
    small = np.full(6, 1e-4)
    np.testing.assert_array_equal(kin.limit_increment(small, dt), small)
    with pytest.raises(KinematicsError, match="speed_fraction"):
        kin.limit_increment(dq, dt, speed_fraction=1.5)


# --------------------------------------------------------------------------- inverse kinematics
def test_ik_round_trip(kin: TX90Kinematics) -> None:
    rng = np.random.default_rng(6)
    for q_true in random_configs(kin, 8, seed=7, shrink=0.8):
        if kin.min_singular_value(q_true) < 0.05:
            continue
        p_t, R_t = kin.tool_pose(q_true)
        q = kin.inverse_kinematics(p_t, R_t, q_true + rng.normal(scale=0.05, size=6))
        p_ik, R_ik = kin.tool_pose(q)
        np.testing.assert_allclose(p_ik, p_t, atol=1e-9)
        np.testing.assert_allclose(R_ik, R_t, atol=1e-9)
        assert kin.within_limits(q)


def test_working_line(kin: TX90Kinematics) -> None:
    """The workpiece line of docs/model.md: tool down, well-conditioned, far from limits."""
    for x in np.linspace(*WORK_X_M, 6):
        q = work_q(kin, x)
        p_t, R_t = kin.tool_pose(q)
        np.testing.assert_allclose(p_t, [x, WORK_Y_M, WORK_Z_M], atol=1e-9)
        np.testing.assert_allclose(R_t, R_DOWN, atol=1e-9)
        assert abs(q[0]) < 1e-9
        assert abs(q[4]) > math.radians(45)
        assert kin.within_limits(q, margin_rad=math.radians(20))
        assert kin.min_singular_value(q) > 0.19


def test_ik_errors_say_why(kin: TX90Kinematics) -> None:
    seed = Q_WORK_SEED
    with pytest.raises(KinematicsError, match=r"unreachable.*reach 0\.8500 m"):
        kin.inverse_kinematics([1.5, 0.0, 0.3], R_DOWN, seed)
    with pytest.raises(KinematicsError, match="did not converge"):
        kin.inverse_kinematics([0.6, 0.05, 0.3], R_DOWN, seed, max_iter=1)
    q_out = np.array([0.0, 0.3, 2.7, 0.0, 0.8, 0.0])  # joint_3 beyond +145 deg
    p_t, R_t = kin.tool_pose(q_out)
    with pytest.raises(KinematicsError, match=r"joint limits.*joint_3"):
        kin.inverse_kinematics(p_t, R_t, q_out + 0.01)
    with pytest.raises(KinematicsError, match="rotation matrix"):
        kin.inverse_kinematics([0.6, 0.05, 0.3], 2 * R_DOWN, seed)


def test_ik_wraps_by_two_pi(kin: TX90Kinematics) -> None:
    q_true = work_q(kin, 0.6)
    p_t, R_t = kin.tool_pose(q_true)
    q_far = q_true.copy()
    q_far[5] -= 2 * math.pi  # same pose, joint_6 at -180 deg
    q = kin.inverse_kinematics(p_t, R_t, q_far)
    assert q[5] == pytest.approx(q_far[5], abs=1e-8)


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "call",
    [
        lambda k: k.tool_pose(np.full(6, np.nan)),
        lambda k: k.tool_pose(np.zeros(5)),
        lambda k: k.tool_pose(["a"] * 6),
        lambda k: k.frame_pose(np.zeros(6), "no_such_link"),
        lambda k: k.jacobian(np.zeros(6), reference="base"),
        lambda k: k.joint_increment(np.zeros(6), np.zeros(6), 0.0),
        lambda k: k.joint_increment(np.zeros(6), np.zeros(6), -0.01),
        lambda k: k.joint_increment(np.zeros(6), np.array([np.inf, 0, 0, 0, 0, 0]), 0.01),
        lambda k: k.joint_increment(np.zeros(6), np.zeros(6), float("nan")),
        lambda k: k.joint_increment(np.zeros(6), np.zeros(6), 0.01, damping=-1.0),
        lambda k: k.limit_increment(np.zeros(6), 0.0),
        lambda k: k.inverse_kinematics([0.6, 0.0], R_DOWN, np.zeros(6)),
        lambda k: k.min_singular_value(np.zeros((6, 1))),
    ],
)
def test_bad_input_raises(kin: TX90Kinematics, call) -> None:
    with pytest.raises(KinematicsError):
        call(kin)


def test_unknown_frame_at_construction() -> None:
    with pytest.raises(KinematicsError, match="unknown frame 'tcp'"):
        TX90Kinematics(tool_frame="tcp")
