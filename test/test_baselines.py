"""Baseline controllers (issue 14): tracking on the fault-free path, the torque
limit and anti-windup, degenerate inputs and bad gains, itsmc against the
integer-order formula written out by hand, and every baseline's lockstep
session equal to its offline run."""
import math

import numpy as np
import pytest

from dar_control import registry
from dar_control.baselines import AdaptiveGainSmc, BaselineConfig, IntegerOrderBank, Itsmc, ItsmcConfig, RbfSmc
from dar_control.controllers import AifoFtsmc, ControllerConfig
from dar_control.errors import ConfigError, DimensionError, DomainError
from dar_control.model import DualArmModel, coriolis_matrix, gravity, mass_matrix
from dar_control.params import RobotParams, load_yaml
from dar_sim.offline import run_offline
from dar_sim.scenario import RunOptions, build_scenario

SCENARIO = load_yaml()
MODEL = DualArmModel(RobotParams.from_dict(SCENARIO["robot"]))
BASELINES = ("pd-ctc", "smc", "itsmc", "rbf-smc", "asmc")
Q0 = np.array(MODEL.robot.q0, dtype=float)
Z = np.zeros(4)

#: max |e| [deg] on the fault-free paper path (10 s, ideal sensor) with the gains of
#: config/baselines.yaml; measured 0.68, 0.15, 0.15, 0.061, 0.42 deg: bounds ~1.5x
FAULT_FREE_BOUND_DEG = {"pd-ctc": 1.0, "smc": 0.25, "itsmc": 0.25, "rbf-smc": 0.1, "asmc": 0.6}


def make(name, **kw):
    return registry.make_controller(name, SCENARIO, MODEL, **kw)


@pytest.mark.parametrize("name", BASELINES)
def test_baseline_tracks_the_fault_free_path(name):
    run = run_offline(build_scenario(RunOptions(controller=name, faults="none"))).run
    err = np.degrees(np.abs(run.q - run.q_ref)).max()
    assert err <= FAULT_FREE_BOUND_DEG[name], f"{name}: max |e| {err:.3f} deg"
    assert not run.saturated.any()
    assert np.abs(run.torque_cmd).max() < 1.0          # the path needs < 0.8 N m


@pytest.mark.parametrize("name", BASELINES)
def test_baseline_saturates_at_the_limit_and_holds_on_dt_zero(name):
    c = make(name)
    c.set_torque_limit([0.05, 0.05, 0.05, 0.05])
    q = Q0 + 0.2                                       # a large error: every joint wants more than 0.05 N m
    tau = c.step(q, Z, Q0, Z, Z, 0.0).copy()
    for _ in range(5):
        tau = c.step(q, Z, Q0, Z, Z, 1e-3).copy()
    assert np.all(np.abs(tau) <= 0.05 + 1e-15)
    np.testing.assert_array_equal(np.abs(tau), 0.05)
    np.testing.assert_array_equal(c.last.saturated, 1.0)
    before = c.last.U_hat.copy(), c.last.s.copy()
    held = c.step(q + 1.0, Z, Q0, Z, Z, 0.0)            # dt == 0: the last torque, no state change
    np.testing.assert_array_equal(held, tau)
    np.testing.assert_array_equal(c.last.U_hat, before[0])
    np.testing.assert_array_equal(c.last.s, before[1])
    with pytest.raises(DomainError, match="torque_limit"):
        c.set_torque_limit([1.0, 1.0, -1.0, 1.0])


def test_adaptation_is_frozen_while_saturated():
    """Anti-windup: asmc's K̂ and rbf-smc's weights do not integrate on a saturated joint."""
    for c, state in ((make("asmc"), lambda c: c.switching_gain.copy()), (make("rbf-smc"), lambda c: c.weights.copy())):
        c.set_torque_limit([1e-3] * 4)
        q = Q0 + 0.3
        c.step(q, Z, Q0, Z, Z, 1e-3)                   # first tick: saturates, adapts nothing
        start = state(c)
        for _ in range(50):
            c.step(q, Z, Q0, Z, Z, 1e-3)
        np.testing.assert_array_equal(state(c), start)
        c.set_torque_limit([50.0] * 4)                 # unsaturated: now it adapts
        c.step(q, Z, Q0, Z, Z, 1e-3)
        c.step(q, Z, Q0, Z, Z, 1e-3)
        assert np.any(state(c) != start)


@pytest.mark.parametrize("name", BASELINES)
def test_baseline_rejects_bad_inputs(name):
    c = make(name)
    with pytest.raises(DomainError, match="qdot must be finite"):
        c.step(Q0, np.array([0.0, math.nan, 0.0, 0.0]), Q0, Z, Z, 1e-3)
    with pytest.raises(DomainError, match="qddot_d must be finite"):
        c.step(Q0, Z, Q0, Z, np.array([0.0, 0.0, math.inf, 0.0]), 1e-3)
    with pytest.raises(DimensionError, match="q_d has the wrong shape; expected 4, got 3"):
        c.step(Q0, Z, Q0[:3], Z, Z, 1e-3)
    with pytest.raises(DomainError, match=r"dt = -0.001 is out of range; allowed \[0, inf\) s"):
        c.step(Q0, Z, Q0, Z, Z, -1e-3)
    c.step(Q0, Z, Q0, Z, Z, 1e-3)                      # still usable after the refusals


@pytest.mark.parametrize("name", BASELINES)
def test_reset_and_warm_up(name):
    """reset() returns to t = 0 (a rerun repeats the torques); warm_up() touches no state."""
    c = make(name)
    t = np.arange(300) * 1e-3
    q_d = Q0 + 0.1 * np.sin(t)[:, None]
    qd_d = 0.1 * np.cos(t)[:, None] * np.ones(4)

    def run():
        return np.array([c.step(Q0 + 0.01, Z, q_d[k], qd_d[k], Z, 1e-3).copy() for k in range(t.size)])

    first = run()
    c.warm_up()
    c.reset()
    np.testing.assert_array_equal(run(), first)


@pytest.mark.parametrize("name, key, value, message", [
    ("pd-ctc", "kp", [900.0, -1.0, 900.0, 900.0], r"pd-ctc.kp = .* allowed > 0"),
    ("smc", "phi", [0.5, 0.5, 0.0, 0.5], r"smc.phi = .* allowed > 0"),
    ("smc", "K", [1.0, 2.0, 3.0], "smc.K has the wrong shape; expected 4, got 3"),
    ("smc", "lam", [1.0, math.nan, 1.0, 1.0], "smc.lam must be finite"),
    ("asmc", "delta", [0.3, 0.03, 0.03, 0.03], r"asmc.delta = .* allowed \(0, phi\)"),
    ("asmc", "K0", [500.0, 10.0, 10.0, 10.0], r"asmc.K0 = .* allowed \[K_min, K_max\]"),
    ("rbf-smc", "n_q", 0, r"rbf-smc.n_q = 0 is out of range; allowed an integer in \[1, 15\]"),
    ("rbf-smc", "sigma", [-0.1, 0.1, 0.1, 0.1], r"rbf-smc.sigma = .* allowed >= 0"),
    ("smc", "Kp", [1.0] * 4, r"controller smc does not take \['Kp'\]"),
])
def test_bad_gains_give_a_clear_error(name, key, value, message):
    with pytest.raises(DomainError, match=message):     # ConfigError, or DimensionError for a shape
        registry.controller_config(name, SCENARIO, **{key: value})


def test_bad_gains_from_a_params_file(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("baselines:\n  smc: {lam: [20.0, 20.0, 20.0, 20.0], Kgain: 3}\n")
    with pytest.raises(ConfigError, match=r"baselines.smc has unknown key\(s\) \['Kgain'\]"):
        build_scenario(RunOptions(controller="smc", params=str(p)))
    p.write_text("baselines:\n  smx: {}\n")
    with pytest.raises(ConfigError, match=r"baselines has unknown controller\(s\) \['smx'\]"):
        build_scenario(RunOptions(controller="smc", params=str(p)))


# ----------------------------------------------------------------- itsmc
def test_itsmc_equals_the_integer_order_formula():
    """Three ticks of itsmc (scheme 2, derivative_integral) against eq. 36/53 at
    alpha = 1 written out by hand: D¹e_k = (e_k − e_{k−1})/dt (L1 at order 1),
    s the trapezoid integral of ṡ = D¹e + βe + γe³, D^{2−α}w = ẇ_k − ẇ_0 and
    D^{2−α}s = ṡ_k − ṡ_0 (Caputo's order-0 operator), Û += dt Υ⁻¹M⁻¹(D^{2−α}s + cβs),
    T = M(q̈_d − D^{2−α}w) + Cq̇ + G − Û."""
    cfg = registry.controller_config("itsmc", SCENARIO, adaptation="derivative_integral")
    assert isinstance(cfg, ItsmcConfig) and cfg.alpha == 1.0 and cfg.scheme == 2
    g, c_int, dt = cfg.gains, cfg.integral_gain, 1e-3
    beta, gamma, K, eps, ups = g.beta, g.gamma, g.K, g.epsilon, g.Upsilon
    ctrl = Itsmc(MODEL, cfg)
    rng = np.random.default_rng(14)
    P = MODEL.P
    prev_e = s = sdot_prev = sdot0 = wdot0 = None
    U_hat = np.zeros(4)
    e_start, e_rate = rng.normal(0, 1e-3, 4), rng.normal(0, 1e-2, 4)     # a smooth error [rad], [rad/s]
    for k in range(3):
        q_d, qdot_d, qddot_d = Q0 + rng.normal(0, 1e-2, 4), rng.normal(0, 0.05, 4), rng.normal(0, 0.3, 4)
        q = q_d + e_start + e_rate * k * dt
        qdot = qdot_d + e_rate + rng.normal(0, 1e-3, 4)
        tau = ctrl.step(q, qdot, q_d, qdot_d, qddot_d, dt).copy()
        e, ed = q - q_d, qdot - qdot_d
        M, C, G = np.zeros((4, 4)), np.zeros((4, 4)), np.zeros(4)
        mass_matrix(P, q, M)
        coriolis_matrix(P, q, qdot, C)
        gravity(P, q, G)
        d1e = np.zeros(4) if k == 0 else (e - prev_e) / dt
        sdot = d1e + beta * e + gamma * e ** 3
        s = np.zeros(4) if k == 0 else s + 0.5 * dt * (sdot + sdot_prev)
        layer = np.where(np.abs(s) < eps, K / eps, 0.0)
        wdot = beta * ed + 3 * gamma * e ** 2 * ed + (beta + layer) * sdot
        if k == 0:
            sdot0, wdot0 = sdot, wdot
        else:
            U_hat = U_hat + dt * np.linalg.solve(M, (sdot - sdot0) + c_int * beta * s) / ups
        want = M @ (qddot_d - (wdot - wdot0)) + C @ qdot + G - U_hat
        assert np.all(np.abs(want) < cfg.torque_limit)          # unsaturated: the formula is the torque
        np.testing.assert_allclose(tau, want, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(ctrl.last.s, s, rtol=1e-10, atol=1e-15)
        np.testing.assert_allclose(ctrl.last.U_hat, U_hat, rtol=1e-9, atol=1e-15)
        prev_e, sdot_prev = e, sdot


def test_aifo_tends_to_itsmc_as_alpha_tends_to_one():
    """The same code path: AifoFtsmc's torque approaches itsmc's linearly in 1 − α
    (measured max |ΔT| over 2 s, derivative_integral: 1.3e-3, 1.3e-4, 1.3e-5 N m at
    1 − α = 1e-2, 1e-3, 1e-4; torque_space: 8.4e-3, 8.3e-4, 8.3e-5 N m)."""
    scn = build_scenario(RunOptions(faults="none"))
    t = np.arange(2000) * 1e-3
    q_d, qd_d, qdd_d = scn.trajectory.sample_many(t)
    wobble = 1e-3 * np.sin(7 * t[:, None] + np.arange(4)), 7e-3 * np.cos(7 * t[:, None] + np.arange(4))
    it = make("itsmc")
    ref = np.array([it.step(q_d[k] + wobble[0][k], qd_d[k] + wobble[1][k], q_d[k], qd_d[k], qdd_d[k], 1e-3).copy()
                    for k in range(t.size)])
    gaps = []
    for gap in (1e-2, 1e-4):
        ai = AifoFtsmc(MODEL, ControllerConfig.from_scenario(SCENARIO, "scheme2-adaptive", alpha=1.0 - gap))
        tau = np.array([ai.step(q_d[k] + wobble[0][k], qd_d[k] + wobble[1][k], q_d[k], qd_d[k], qdd_d[k],
                                1e-3).copy() for k in range(t.size)])
        gaps.append(np.abs(tau - ref).max())
    assert gaps[1] < 2e-4 and gaps[1] < gaps[0] / 30


def test_integer_order_bank_is_the_l1_limit():
    from dar_control._soe import caputo_tick

    x = np.array([0.0, 1.0, 3.0, 2.5])
    for order, want in ((1, np.diff(x) / 0.01), (0, x[1:] - x[0])):
        bank = IntegerOrderBank(order, 1)
        Y, E, B, prev = bank.kernel_arrays(0.01, True)
        prev[0], out, got = x[0], np.zeros(1), []
        for xk in x[1:]:
            Y, E, B, prev = bank.kernel_arrays(0.01, False)
            caputo_tick(Y, E, B, np.array([xk]), prev, out)
            got.append(out[0])
        np.testing.assert_allclose(got, want, rtol=1e-14)
    with pytest.raises(ConfigError, match="order = 2 is out of range"):
        IntegerOrderBank(2, 1)


def test_itsmc_config_takes_alpha_one_only():
    with pytest.raises(ConfigError, match="itsmc: alpha = 0.9 is out of range; allowed exactly 1"):
        ItsmcConfig(scheme=2, gains=registry.controller_config("itsmc", SCENARIO).gains, alpha=0.9)
    with pytest.raises(ConfigError, match=r"controller itsmc does not take \['alpha'\]"):
        registry.controller_config("itsmc", SCENARIO, alpha=0.95)
    with pytest.raises(ConfigError, match="Itsmc needs an ItsmcConfig"):
        Itsmc(MODEL, ControllerConfig.from_scenario(SCENARIO))
    with pytest.raises(ConfigError, match="needs a BaselineConfig"):
        RbfSmc(MODEL, ControllerConfig.from_scenario(SCENARIO))
    with pytest.raises(ConfigError, match="needs AsmcGains"):
        AdaptiveGainSmc(MODEL, BaselineConfig("asmc", registry.controller_config("smc", SCENARIO).gains))


# ----------------------------------------------------------------- lockstep == offline
@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize("name", BASELINES)
def test_lockstep_session_of_each_baseline_equals_offline(ros_env, tmp_path, name):
    """`dar-sim --controller NAME` (the lockstep session, every node a process):
    the bag's joint positions equal the offline run's to 1e-9 rad."""
    import json
    import subprocess

    from dar_control.recording.run_io import load_run
    from test_nodes_graph import console_script

    duration = 0.3
    bag, out = tmp_path / "bag", tmp_path / "m.json"
    env = {k: v for k, v in ros_env.env.items() if k != "ROS_DOMAIN_ID"}   # the session leases its own
    p = subprocess.run([console_script("dar-sim"), "--controller", name, "--duration", str(duration), "--record",
                        str(bag), "--metrics-json", str(out), "--no-progress"], env=env, capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "not matched" not in p.stderr, p.stderr          # the start-up gate passed, not timed out
    assert json.loads(out.read_text())["config"]["controller"] == name
    run = load_run(bag)
    off = run_offline(build_scenario(RunOptions(controller=name, duration=duration))).run
    n = off.q.shape[0]
    assert run.q.shape[0] >= n
    np.testing.assert_allclose(run.t[:n], off.t, rtol=0, atol=1e-12)     # stamps [ns] vs k dt
    assert np.abs(run.q[:n] - off.q).max() <= 1e-9
    assert np.abs(run.U_hat[:n] - off.U_hat).max() <= 1e-9
