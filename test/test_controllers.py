"""AIFO-FTSMC controllers (eq. 22-23, 36-37, 52-54) and their input checks."""
import numpy as np
import pytest

from dar_control.controllers import CONTROLLERS, AifoFtsmc, ControllerConfig, Gains
from dar_control.errors import ConfigError, DimensionError, DomainError
from dar_control.model import DualArmModel
from dar_control.params import RobotParams, load_yaml

SCENARIO = load_yaml()
ROBOT = RobotParams.from_dict(SCENARIO["robot"])
Q0 = np.array(ROBOT.q0)
Z = np.zeros(4)


def make(name="scheme2-adaptive", **kw):
    return AifoFtsmc(DualArmModel(ROBOT), ControllerConfig.from_scenario(SCENARIO, name, **kw))


@pytest.mark.parametrize("name", CONTROLLERS)
def test_zero_error_gives_computed_torque(name):
    """With e = 0 from the start the law reduces to M q̈_d + C q̇ + G (Û = 0)."""
    c = make(name)
    model = DualArmModel(ROBOT)
    qdd = np.array([0.1, -0.2, 0.05, 0.3])
    for _ in range(5):
        tau = c.step(Q0, Z, Q0, Z, qdd)
    M, C, G = model.terms(Q0, Z)
    np.testing.assert_allclose(tau, M @ qdd + G, atol=1e-12)
    np.testing.assert_array_equal(c.last.s, Z)


def test_positive_error_pushes_back():
    """q above q_d: the torque falls below gravity compensation on that joint."""
    c = make("scheme2-robust")
    G = DualArmModel(ROBOT).gravity(Q0)
    c.step(Q0, Z, Q0, Z, Z)
    e = np.array([1e-3, 0, 0, 0])
    for _ in range(20):
        tau = c.step(Q0 + e, Z, Q0, Z, Z)
    assert tau[0] < G[0]
    assert c.last.s[0] > 0


def test_sliding_variable_is_the_integral_of_eq37():
    """s = ∫(D^α e + β e + γ e³): for a constant e from t = 0, D^α e = 0."""
    c = make("scheme2-robust")
    e = np.array([1e-3, -2e-3, 5e-4, 0.0])
    dt = 1e-3
    for k in range(101):
        c.step(Q0 + e, Z, Q0, Z, Z, dt)
    g = c.config.gains
    np.testing.assert_allclose(c.last.s, (g.beta * e + g.gamma * e**3) * 0.1, rtol=1e-9)


def test_adaptive_estimate_moves_only_when_adaptive():
    e = np.array([1e-3, 0, 0, 0])
    for name, moves in (("scheme2-robust", False), ("scheme2-adaptive", True)):
        c = make(name)
        c.step(Q0, Z, Q0, Z, Z)
        for _ in range(50):
            c.step(Q0 + e, Z, Q0, Z, Z)
        assert (abs(c.last.U_hat[0]) > 0) == moves


def test_torque_is_saturated():
    c = make()
    c.step(Q0, Z, Q0, Z, Z)
    tau = c.step(Q0 + 1.0, Z + 50, Q0, Z, Z)
    assert np.all(np.abs(tau) <= 5.0) and c.last.saturated.any()


def test_dt_zero_holds_and_negative_raises():
    c = make()
    c.step(Q0, Z, Q0, Z, Z)
    t1 = c.step(Q0 + 1e-3, Z, Q0, Z, Z)
    np.testing.assert_array_equal(c.step(Q0 + 0.5, Z, Q0, Z, Z, dt=0.0), t1)
    with pytest.raises(DomainError, match="dt"):
        c.step(Q0, Z, Q0, Z, Z, dt=-1e-3)


def test_reset_restarts():
    c = make()
    ref = [c.step(Q0 + 1e-3 * k, Z, Q0, Z, Z) for k in range(10)]
    c.reset()
    again = [c.step(Q0 + 1e-3 * k, Z, Q0, Z, Z) for k in range(10)]
    np.testing.assert_array_equal(np.array(ref), np.array(again))


@pytest.mark.parametrize("arg", ["q", "qdot", "q_d", "qdot_d", "qddot_d"])
def test_nan_and_shape_are_named(arg):
    c = make()
    args = dict(q=Q0, qdot=Z, q_d=Q0, qdot_d=Z, qddot_d=Z)
    with pytest.raises(DomainError, match=arg):
        c.step(**{**args, arg: np.full(4, np.nan)})
    with pytest.raises(DimensionError, match=arg):
        c.step(**{**args, arg: np.zeros(3)})


@pytest.mark.parametrize("alpha", [0.0, 1.0, -0.5, 1.5, float("nan")])
def test_alpha_out_of_range(alpha):
    with pytest.raises(DomainError, match="alpha"):
        make(alpha=alpha)


@pytest.mark.parametrize("zeta2", [2, 4, 0, 2.5, -1])
def test_zeta2_must_be_odd(zeta2):
    g = dict(SCENARIO["gains"]["scheme2"], zeta2=zeta2)
    with pytest.raises(DomainError, match="zeta2"):
        Gains.from_dict(g)


def test_unknown_controller_and_gain_key():
    with pytest.raises(ConfigError, match="controller"):
        ControllerConfig.from_scenario(SCENARIO, "scheme3-adaptive")
    with pytest.raises(ConfigError, match="unknown"):
        Gains.from_dict(dict(SCENARIO["gains"]["scheme2"], Kp=1.0))
    with pytest.raises(ConfigError, match="K"):
        Gains.from_dict(dict(SCENARIO["gains"]["scheme2"], K=[1, 1, -1, 1]))


def test_set_estimate_is_for_the_oracle_only():
    with pytest.raises(ConfigError, match="oracle"):
        make().set_estimate(np.ones(4))
    c = make("scheme2-oracle")
    assert c.config.name == "scheme2-oracle"
    c.set_estimate(np.array([0.1, 0.2, 0.3, 0.4]))
    tau = c.step(Q0, Z, Q0, Z, Z)
    G = DualArmModel(ROBOT).gravity(Q0)
    np.testing.assert_allclose(tau, G - [0.1, 0.2, 0.3, 0.4], atol=1e-12)     # Û as handed in, no update
    with pytest.raises(DomainError, match="U_hat"):
        c.set_estimate(np.full(4, np.nan))


def test_adaptive_names_refuse_the_oracle_and_bad_options():
    with pytest.raises(ConfigError, match="oracle"):
        make(adaptation="oracle")
    with pytest.raises(DomainError, match="switching"):
        make(switching="tanh")
    with pytest.raises(DomainError, match="adaptation_gain"):
        make(adaptation_gain=0.0)
    with pytest.raises(DomainError, match="torque_integral_gain"):
        make(torque_integral_gain=-1.0)


@pytest.mark.parametrize("switching", ["sat", "smooth"])
def test_switching_functions_agree_at_the_surface(switching):
    """sat(s/ε) and s/(|s|+ε) have the same slope 1/ε at s = 0: for a tiny error the
    two controllers give the same torque to first order."""
    e = np.array([1e-7, 0, 0, 0])
    out = {}
    for sw in ("sat", switching):
        c = make(switching=sw)
        c.step(Q0, Z, Q0, Z, Z)
        out[sw] = [c.step(Q0 + e, Z, Q0, Z, Z).copy() for _ in range(20)][-1]
    np.testing.assert_allclose(out[switching], out["sat"], rtol=1e-5, atol=1e-12)


def test_smooth_switching_differs_outside_the_layer():
    e = np.array([5e-2, 0, 0, 0])
    taus = []
    for sw in ("sat", "smooth"):
        c = make("scheme2-robust", switching=sw)
        c.step(Q0, Z, Q0, Z, Z)
        taus.append([c.step(Q0 + e, Z, Q0, Z, Z).copy() for _ in range(300)][-1])
    assert abs(taus[0][0] - taus[1][0]) > 1e-6
