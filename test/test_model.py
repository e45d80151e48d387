"""Rigid-body model: closed forms, Lagrangian identities, object point masses, validation."""
import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from dar_control import model as mdl
from dar_control.errors import DimensionError, DomainError
from dar_control.kinematics import forward_kinematics, jacobian_dots, jacobians
from dar_control.params import RobotParams, load_yaml

ROBOT = RobotParams.from_dict(load_yaml()["robot"])
MODEL = mdl.DualArmModel(ROBOT)
P = mdl.pack(ROBOT)
RNG = np.random.default_rng(20240)

angles = arrays(np.float64, 4, elements=st.floats(-2 * math.pi, 2 * math.pi))
rates = arrays(np.float64, 4, elements=st.floats(-5.0, 5.0))
FAST = settings(max_examples=60, deadline=None)


def random_state(n=20):
    for _ in range(n):
        yield RNG.uniform(-math.pi, math.pi, 4), RNG.uniform(-3, 3, 4), RNG.uniform(-10, 10, 4)


def reference_terms(q, qd):
    """DESIGN §3 formulas, written out independently of the kernels."""
    m, l, I, k, g = ROBOT.m, ROBOT.l, ROBOT.I, ROBOT.k, ROBOT.g
    M, C, G = np.zeros((4, 4)), np.zeros((4, 4)), np.zeros(4)
    for a, b in ((0, 1), (2, 3)):
        A = I[a] + I[b] + m[a] * k[a] ** 2 + m[b] * (l[a] ** 2 + k[b] ** 2)
        B = m[b] * l[a] * k[b]
        D = I[b] + m[b] * k[b] ** 2
        cb, sb = math.cos(q[b]), math.sin(q[b])
        M[np.ix_([a, b], [a, b])] = [[A + 2 * B * cb, D + B * cb], [D + B * cb, D]]
        C[np.ix_([a, b], [a, b])] = B * sb * np.array([[-qd[b], -(qd[a] + qd[b])], [qd[a], 0.0]])
        G[[a, b]] = g * np.array([(m[a] * k[a] + m[b] * l[a]) * math.cos(q[a]) + m[b] * k[b] * math.cos(q[a] + q[b]),
                                  m[b] * k[b] * math.cos(q[a] + q[b])])
    return M, C, G


def full_jacobian(q, qd=None):
    J = jacobians(P, q, np.empty((2, 2, 2)))
    out = np.zeros((4, 4))
    out[:2, :2], out[2:, 2:] = J
    if qd is None:
        return out
    Jd = jacobian_dots(P, q, qd, np.empty((2, 2, 2)))
    outd = np.zeros((4, 4))
    outd[:2, :2], outd[2:, 2:] = Jd
    return out, outd


def total_energy(q, qd, obj):
    return MODEL.energy(q, qd, with_object=obj).total


# --- packed layout and closed forms ---------------------------------------------------------------

def test_pack_layout():
    assert P.shape == (mdl.P_SIZE,) and P.dtype == np.float64
    np.testing.assert_array_equal(P[mdl.P_M:mdl.P_M + 4], ROBOT.m)
    np.testing.assert_array_equal(P[mdl.P_L:mdl.P_L + 4], ROBOT.l)
    np.testing.assert_array_equal(P[mdl.P_I:mdl.P_I + 4], ROBOT.I)
    np.testing.assert_array_equal(P[mdl.P_K:mdl.P_K + 4], ROBOT.k)
    assert P[mdl.P_G] == ROBOT.g
    np.testing.assert_array_equal(P[mdl.P_BASE1:mdl.P_BASE1 + 2], ROBOT.base1)
    np.testing.assert_array_equal(P[mdl.P_BASE2:mdl.P_BASE2 + 2], ROBOT.base2)
    assert P[mdl.P_OBJ_MASS] == ROBOT.object_mass
    assert mdl.pack(ROBOT, object_mass=0.5)[mdl.P_OBJ_MASS] == 0.5
    with pytest.raises(DomainError, match="object_mass"):
        mdl.pack(ROBOT, object_mass=-1.0)


def test_mass_matrix_at_right_elbow_by_hand():
    # qb = pi/2: cos qb = 0, so M = [[A, D], [D, D]] with Table II numbers.
    A = 0.03 + 0.036 + 0.25 * 0.065 ** 2 + 0.27 * (0.135 ** 2 + 0.070 ** 2)
    D = 0.036 + 0.27 * 0.070 ** 2
    M = MODEL.mass_matrix([0.3, math.pi / 2, -1.0, math.pi / 2])
    np.testing.assert_allclose(M[:2, :2], [[A, D], [D, D]], rtol=0, atol=1e-15)
    np.testing.assert_allclose(M[2:, 2:], [[A, D], [D, D]], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(M[:2, 2:], 0.0)


def test_arm_pointing_up_gravity_and_potential_by_hand():
    # qa = pi/2, qb = 0: no gravity torque; V = g [(m1 + m2) y_base + m1 k1 + m2 (l1 + k2)].
    q = [math.pi / 2, 0.0, math.pi / 2, 0.0]
    np.testing.assert_allclose(MODEL.gravity(q), 0.0, atol=1e-15)
    arm = 9.81 * ((0.25 + 0.27) * -0.0035 + 0.25 * 0.065 + 0.27 * (0.135 + 0.070))
    assert MODEL.energy(q, np.zeros(4)).potential == pytest.approx(2 * arm, abs=1e-14)
    assert MODEL.energy(q, np.zeros(4)).kinetic == 0.0


@pytest.mark.parametrize("q, qd, _", list(random_state(10)))
def test_kernels_equal_reference_formulas(q, qd, _):
    Mr, Cr, Gr = reference_terms(q, qd)
    M, C, G = np.empty((4, 4)), np.empty((4, 4)), np.empty(4)
    mdl.dynamics_terms(P, q, qd, M, C, G)
    for got, want in ((M, Mr), (C, Cr), (G, Gr),
                      (mdl.mass_matrix(P, q, np.full((4, 4), np.nan)), Mr),
                      (mdl.coriolis_matrix(P, q, qd, np.full((4, 4), np.nan)), Cr),
                      (mdl.gravity(P, q, np.full(4, np.nan)), Gr)):
        np.testing.assert_allclose(got, want, rtol=1e-14, atol=1e-16)
    assert mdl.kinetic_energy(P, q, qd) == pytest.approx(0.5 * qd @ Mr @ qd, rel=1e-13)


def test_out_arrays_are_filled_and_returned():
    out = np.full((4, 4), np.nan)
    assert mdl.mass_matrix(P, ROBOT.q0.copy(), out) is out
    assert np.isfinite(out).all()


# --- identities -----------------------------------------------------------------------------------

@FAST
@given(q=angles, obj=st.booleans())
def test_mass_matrix_symmetric_positive_definite(q, obj):
    M = MODEL.mass_matrix(q, with_object=obj)
    np.testing.assert_array_equal(M, M.T)
    assert np.linalg.eigvalsh(M).min() > 1e-3   # inertias as printed dominate: lambda_min ~ 0.02


@FAST
@given(q=angles, qd=rates, obj=st.booleans())
def test_mdot_minus_2c_is_skew(q, qd, obj):
    N = MODEL.mass_matrix_dot(q, qd, with_object=obj) - 2 * MODEL.coriolis(q, qd, with_object=obj)
    np.testing.assert_allclose(N + N.T, 0.0, atol=1e-10)


@pytest.mark.parametrize("obj", [False, True])
def test_mdot_equals_finite_difference(obj):
    h = 1e-6   # central difference: error ~ h^2/6 |d3M/dt3| ~ 1e-12
    for q, qd, _ in random_state():
        fd = (MODEL.mass_matrix(q + h * qd, obj) - MODEL.mass_matrix(q - h * qd, obj)) / (2 * h)
        np.testing.assert_allclose(MODEL.mass_matrix_dot(q, qd, obj), fd, atol=1e-9)


@pytest.mark.parametrize("obj", [False, True])
def test_gravity_is_gradient_of_potential(obj):
    h = 1e-6
    for q, _, _ in random_state():
        grad = [(MODEL.energy(q + h * e, np.zeros(4), obj).potential
                 - MODEL.energy(q - h * e, np.zeros(4), obj).potential) / (2 * h) for e in np.eye(4)]
        np.testing.assert_allclose(MODEL.gravity(q, obj), grad, atol=1e-9)


@pytest.mark.parametrize("obj", [False, True])
def test_power_balance(obj):
    # Along q(t) = q + qd t + qdd t^2 / 2: d/dt (KE + PE) = qd^T (M qdd + C qd + G) at t = 0.
    h = 1e-5   # truncation ~ h^2 |E'''| ~ 1e-9 J/s, rounding ~ 1e-16 / h
    for q, qd, qdd in random_state():
        path = lambda t: (q + qd * t + 0.5 * qdd * t * t, qd + qdd * t)  # noqa: E731
        dE = (total_energy(*path(h), obj) - total_energy(*path(-h), obj)) / (2 * h)
        M, C, G = MODEL.terms(q, qd, obj)
        assert qd @ (M @ qdd + C @ qd + G) == pytest.approx(dE, rel=1e-7, abs=1e-9)


def test_object_terms_are_point_mass_equations():
    # (m/2) J^T (J qdd + Jdot qd + g y_hat) per gripper, with the gripper acceleration from FK.
    half = 0.5 * ROBOT.object_mass
    for q, qd, qdd in random_state():
        M0, C0, G0 = MODEL.terms(q, qd)
        M1, C1, G1 = MODEL.terms(q, qd, with_object=True)
        J, Jd = full_jacobian(q, qd)
        h = 1e-4
        fk = lambda t: forward_kinematics(P, q + qd * t + 0.5 * qdd * t * t, np.empty((2, 2))).ravel()  # noqa: E731
        pdd = (fk(h) - 2 * fk(0.0) + fk(-h)) / h ** 2
        np.testing.assert_allclose(J @ qdd + Jd @ qd, pdd, atol=1e-6)
        gy = np.tile([0.0, ROBOT.g], 2)
        expected = half * J.T @ (J @ qdd + Jd @ qd + gy)
        np.testing.assert_allclose((M1 - M0) @ qdd + (C1 - C0) @ qd + (G1 - G0), expected, atol=1e-14)
        np.testing.assert_allclose(M1 - M0, half * J.T @ J, atol=1e-16)
        np.testing.assert_allclose(C1 - C0, half * J.T @ Jd, atol=1e-16)


def test_object_energy_by_hand():
    q, qd = ROBOT.q0.copy(), np.array([0.4, -0.3, 0.2, 0.7])
    p = forward_kinematics(P, q, np.empty((2, 2)))
    v = (full_jacobian(q) @ qd).reshape(2, 2)
    ke, pe = mdl.object_energy(P, q, qd)
    assert pe == pytest.approx(0.15 * 9.81 * (p[0, 1] + p[1, 1]), rel=1e-14)
    assert ke == pytest.approx(0.5 * 0.15 * (v ** 2).sum(), rel=1e-14)


@pytest.mark.parametrize("obj", [False, True])
def test_forward_inverse_dynamics_round_trip(obj):
    for q, qd, qdd in random_state():
        tau = MODEL.inverse_dynamics(q, qd, qdd, obj)
        M, C, G = MODEL.terms(q, qd, obj)
        np.testing.assert_allclose(tau, M @ qdd + C @ qd + G, rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(MODEL.forward_dynamics(q, qd, tau, obj), qdd, rtol=1e-10, atol=1e-11)
        np.testing.assert_allclose(MODEL.mass_matrix_inverse(q, obj) @ M, np.eye(4), atol=1e-12)


# --- validation -----------------------------------------------------------------------------------

@pytest.mark.parametrize("call, name", [
    (lambda: MODEL.mass_matrix([0.0, np.nan, 0.0, 0.0]), "q"),
    (lambda: MODEL.coriolis(np.zeros(4), [0.0, 0.0, np.inf, 0.0]), "qd"),
    (lambda: MODEL.forward_dynamics(np.zeros(4), np.zeros(4), [np.nan] * 4), "tau"),
    (lambda: MODEL.inverse_dynamics(np.zeros(4), np.zeros(4), [0, 0, 0, np.nan]), "qdd"),
])
def test_non_finite_input_names_the_argument(call, name):
    with pytest.raises(DomainError, match=rf"^{name} must be finite"):
        call()


@pytest.mark.parametrize("bad", [np.zeros(3), np.zeros((4, 1)), 0.0, np.zeros(5)])
def test_wrong_shape_names_the_argument(bad):
    with pytest.raises(DimensionError, match="^q has the wrong shape; expected 4"):
        MODEL.gravity(bad)
    with pytest.raises(DimensionError, match="^qd has the wrong shape"):
        MODEL.energy(np.zeros(4), bad)


def test_fast_path_equals_validated_path_and_still_checks():
    q, qd, tau = np.array([0.3, 2.0, 3.0, -2.0]), np.array([0.1, -0.2, 0.3, 0.4]), np.ones(4)
    for a, b in zip(MODEL.terms(q, qd, True), MODEL.terms(list(q), tuple(qd), True)):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(MODEL.forward_dynamics(q, qd, tau, True),
                                  MODEL.forward_dynamics(list(q), qd, [1] * 4, True))
    # robot.q0 is read-only: it takes the copying path
    np.testing.assert_array_equal(MODEL.terms(ROBOT.q0, qd)[0], MODEL.terms(ROBOT.q0.copy(), qd)[0])
    bad = qd.copy()
    bad[3] = np.nan
    with pytest.raises(DomainError, match="^qd must be finite"):
        MODEL.terms(q, bad)
    with pytest.raises(DomainError, match="^tau must be finite"):
        MODEL.forward_dynamics(q, qd, bad)


def test_energy_converts_to_total():
    e = MODEL.energy(ROBOT.q0, [0.1, 0.2, 0.3, 0.4], with_object=True)
    assert float(e) == e.total == e.kinetic + e.potential


def test_with_object_must_be_bool():
    with pytest.raises(DomainError, match="with_object"):
        MODEL.terms(np.zeros(4), np.zeros(4), with_object="yes")


def test_pack_rejects_non_params():
    with pytest.raises(TypeError, match="RobotParams"):
        mdl.pack({"m": [1, 1, 1, 1]})


def test_core_imports_without_rclpy():
    code = ("import sys; sys.modules['rclpy'] = None\n"
            "import dar_control.model, dar_control.kinematics, dar_control.trajectory")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
