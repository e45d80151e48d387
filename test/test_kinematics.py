"""Gripper kinematics: FK closed forms, Jacobians, IK branches and round trips, errors."""
import math

import numpy as np
import pytest

from dar_control import kinematics as kin
from dar_control.errors import DimensionError, DomainError
from dar_control.model import pack
from dar_control.params import RobotParams, load_yaml

ROBOT = RobotParams.from_dict(load_yaml()["robot"])
K = kin.DualArmKinematics(ROBOT)
P = pack(ROBOT)
RNG = np.random.default_rng(7)


def random_q(n=50, margin=0.2):
    """Joint vectors on the configured elbow branches (q2 > 0, q4 < 0), away from singularity."""
    q = RNG.uniform(-math.pi, math.pi, (n, 4))
    q[:, 1] = RNG.uniform(margin, math.pi - margin, n)
    q[:, 3] = -RNG.uniform(margin, math.pi - margin, n)
    return q


def test_fk_at_q0_matches_design():
    # DESIGN §3: (-80, 70) and (80, 70) mm; exact value -87.69 + 135 - 147 cos 30 = -79.9957 mm.
    p = K.fk(ROBOT.q0)
    np.testing.assert_allclose(p, [[-0.080, 0.070], [0.080, 0.070]], atol=5e-6)
    x1 = -0.08769 + 0.135 - 0.147 * math.cos(math.pi / 6)
    np.testing.assert_allclose(p, [[x1, 0.070], [-x1, 0.070]], atol=1e-15)


def test_fk_stretched_along_x_by_hand():
    np.testing.assert_allclose(K.fk(np.zeros(4)), [[-0.08769 + 0.282, -0.0035], [0.08769 + 0.282, -0.0035]],
                               atol=1e-15)


def test_jacobian_is_block_diagonal_and_matches_fk_differences():
    h = 1e-6   # central difference, error ~ h^2 (l1 + l2) / 6 ~ 5e-14
    for q in random_q(20):
        J = K.jacobian(q)
        np.testing.assert_array_equal(J[:2, 2:], 0.0)
        np.testing.assert_array_equal(J[2:, :2], 0.0)
        fd = np.column_stack([(K.fk(q + h * e) - K.fk(q - h * e)).ravel() / (2 * h) for e in np.eye(4)])
        np.testing.assert_allclose(J, fd, atol=1e-9)
        np.testing.assert_allclose(np.linalg.det(J[:2, :2]), 0.135 * 0.147 * math.sin(q[1]), atol=1e-15)


def test_jacobian_dot_matches_difference_of_jacobian():
    h = 1e-6
    for q in random_q(20):
        qd = RNG.uniform(-3, 3, 4)
        fd = (K.jacobian(q + h * qd) - K.jacobian(q - h * qd)) / (2 * h)
        np.testing.assert_allclose(K.jacobian_dot(q, qd), fd, atol=1e-8)
        np.testing.assert_allclose(K.gripper_velocities(q, qd).ravel(), K.jacobian(q) @ qd, atol=1e-15)


def test_ik_of_fk_returns_q_on_the_configured_branch():
    for q in random_q(200, margin=0.05):
        ref = q + RNG.uniform(-3.0, 3.0, 4)        # any reference within pi picks q's 2 pi branch
        np.testing.assert_allclose(K.ik(K.fk(q), q_ref=ref), q, atol=1e-9)


def test_ik_reproduces_q0_and_keeps_q3_near_pi():
    np.testing.assert_allclose(K.ik(K.fk(ROBOT.q0)), ROBOT.q0, atol=1e-14)
    for q3 in (math.pi - 0.1, math.pi, math.pi + 0.1):   # atan2 alone would give -pi + 0.1 for the last
        q = np.array([0.0, 2.6, q3, -2.6])
        assert K.ik(K.fk(q))[2] == pytest.approx(q3, abs=1e-12)


def test_ik_branch_follows_reference_by_two_pi():
    q = K.ik(K.fk(ROBOT.q0), q_ref=ROBOT.q0 + [2 * math.pi, 0.0, -2 * math.pi, 0.0])
    np.testing.assert_allclose(q, ROBOT.q0 + [2 * math.pi, 0.0, -2 * math.pi, 0.0], atol=1e-12)


def test_elbow_signs():
    q = K.ik([[-0.05, 0.15], [0.05, 0.15]])
    assert q[1] > 0 > q[3]
    assert kin.ELBOW_SIGMA == (1.0, -1.0)


def test_velocity_and_acceleration_ik_invert_forward_maps():
    for q in random_q(50):
        qd, qdd = RNG.uniform(-3, 3, 4), RNG.uniform(-20, 20, 4)
        J, Jd = K.jacobian(q), K.jacobian_dot(q, qd)
        pd = (J @ qd).reshape(2, 2)
        pdd = (J @ qdd + Jd @ qd).reshape(2, 2)
        np.testing.assert_allclose(K.ik_velocity(q, pd), qd, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(K.ik_acceleration(q, qd, pdd), qdd, rtol=1e-9, atol=1e-8)
        qf, qdf, qddf = K.ik_full(K.fk(q), pd, pdd, q_ref=q)
        np.testing.assert_allclose(qf, q, atol=1e-9)
        np.testing.assert_allclose(qdf, qd, rtol=1e-8, atol=1e-8)
        np.testing.assert_allclose(qddf, qdd, rtol=1e-7, atol=1e-7)


def test_vectorised_ik_equals_kernel():
    q = random_q(100)
    p = np.stack([K.fk(x) for x in q])
    pd, pdd = RNG.uniform(-0.2, 0.2, p.shape), RNG.uniform(-1, 1, p.shape)
    many = K.ik_many(p, pd, pdd)
    for n in range(len(q)):
        one = K.ik_full(p[n], pd[n], pdd[n])
        for a, b in zip(one, many):
            np.testing.assert_allclose(b[n], a, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("p, arm, what", [
    ([[0.5, 0.1], [0.05, 0.15]], "arm 1", "cannot reach"),
    ([[-0.05, 0.15], [0.5, 0.5]], "arm 2", "cannot reach"),
    ([[-0.08769, -0.0035], [0.05, 0.15]], "arm 1", "cannot reach"),          # at the base: inside |l1 - l2|
    ([[-0.08769 + 0.2819999, -0.0035], [0.05, 0.15]], "arm 1", "near-singular"),
    ([[-0.05, 0.15], [0.08769 - 0.281999, -0.0035]], "arm 2", "near-singular"),
])
def test_unreachable_and_singular_targets_name_arm_and_point(p, arm, what):
    with pytest.raises(DomainError, match=rf"^{arm} (is )?{what} (at )?p = \("):
        K.ik(p)
    with pytest.raises(DomainError, match=arm):
        K.ik_many(np.array([p, p]), np.zeros((2, 2, 2)), np.zeros((2, 2, 2)))


def test_velocity_ik_refuses_singular_configuration():
    with pytest.raises(DomainError, match="arm 2 is near-singular"):
        K.ik_velocity([0.0, 1.0, 0.3, 1e-4], np.zeros((2, 2)))
    with pytest.raises(DomainError, match="arm 1 is near-singular"):
        K.ik_acceleration([0.0, math.pi, 0.3, -1.0], np.zeros(4), np.zeros((2, 2)))


def test_min_sin_is_a_parameter():
    loose = kin.DualArmKinematics(ROBOT, min_sin=1e-6)
    loose.ik([[-0.08769 + 0.2819999, -0.0035], [0.05, 0.15]])
    with pytest.raises(DomainError, match="min_sin"):
        kin.DualArmKinematics(ROBOT, min_sin=0.0)


@pytest.mark.parametrize("call, err, msg", [
    (lambda: K.ik([[np.nan, 0.1], [0.0, 0.1]]), DomainError, "^p must be finite"),
    (lambda: K.ik([0.0, 0.1, 0.0, 0.1]), DimensionError, "^p has the wrong shape; expected 2x2, got 4"),
    (lambda: K.ik(K.fk(ROBOT.q0), q_ref=[0.0] * 3), DimensionError, "^q_ref has the wrong shape"),
    (lambda: K.fk([0.0, 0.0, np.nan, 0.0]), DomainError, "^q must be finite"),
    (lambda: K.ik_velocity(ROBOT.q0, np.zeros(4)), DimensionError, "^pd has the wrong shape"),
    (lambda: K.ik_many(np.zeros((3, 2, 2)), np.zeros((2, 2, 2)), np.zeros((3, 2, 2))), DimensionError,
     "^pd has the wrong shape; expected 3x2x2"),
])
def test_bad_inputs_name_the_argument(call, err, msg):
    with pytest.raises(err, match=msg):
        call()
