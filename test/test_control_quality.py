"""Control quality of the default controller (issue 12, "Must show"): offline,
scheme 2 adaptive, alpha = 0.95, the paper's faults, the max-based figures of
docs/metrics.md (run_metrics: steady max |e| over the last 1 s of a phase
window, residual peak-to-peak over the last 2 s of the run).

Criteria the default does not meet are xfail(strict=True) with the measured
figure in the reason: they run, and fail loudly once met (then drop the mark).
"""
import math

import numpy as np
import pytest

from dar_control.adaptation import estimate_weight, linear_s_loop
from dar_control.analysis.metrics import run_metrics
from dar_sim.offline import run_offline
from dar_sim.scenario import RunOptions, build_scenario
from dar_sim.sensor import rig_encoder
from encoder_sensitivity import steady_per_joint as _steady

STEADY_DEG = 0.02
FAULT_DEV_DEG = 0.15
RESIDUAL_DEG = 0.01
TORQUE_LIMIT_NM = 5.0
ENCODER = rig_encoder()         # dar-sim --encoder: 4096 counts read through the bridge's observer


def _metrics(**kw):
    res = run_offline(build_scenario(RunOptions(**kw)))
    return res.run, run_metrics(res.run)


@pytest.fixture(scope="module")
def default():
    return _metrics()


@pytest.fixture(scope="module")
def default_30s():
    return _metrics(duration=30.0)


@pytest.fixture(scope="module")
def encoder():
    return _metrics(sensor=ENCODER)


def test_the_default_is_torque_space(default):
    run, _ = default
    assert (run.meta["controller"], run.meta["adaptation"], run.meta["alpha"]) == ("scheme2-adaptive",
                                                                                   "torque_space", 0.95)


def test_steady_max_error_phase1_and_hold(default):
    _, m = default
    assert max(_steady(m)) <= STEADY_DEG, _steady(m)


def test_fault_deviation(default):
    _, m = default
    assert max(m["fault_deviation_deg"]) <= FAULT_DEV_DEG, m["fault_deviation_deg"]


def test_residual_oscillation_of_a_30s_run(default_30s):
    _, m = default_30s
    assert max(m["residual_p2p_deg"]) <= RESIDUAL_DEG, m["residual_p2p_deg"]


def test_peak_torque(default):
    _, m = default
    assert max(m["peak_torque_nm"]) <= TORQUE_LIMIT_NM


def test_torque_total_variation_not_above_the_previous_default(default):
    """Summed over the joints against derivative_integral, the default before
    issue 12 (per joint, arm 1 is 4-6 % above it: the estimate answers the
    object's weight at 3 s faster; docs/performance.md, "Control quality")."""
    _, m = default
    _, old = _metrics(adaptation="derivative_integral")
    assert sum(m["torque_total_variation"]) <= sum(old["torque_total_variation"])


def test_the_oracle_bounds_the_adaptive_scheme(default):
    _, m = default
    _, o = _metrics(controller="scheme2-oracle")
    assert max(o["fault_deviation_deg"]) < 0.2 * max(m["fault_deviation_deg"])
    assert max(_steady(o)) < max(_steady(m))


@pytest.mark.xfail(strict=True, reason="4096 counts + the bridge's observer, the arms' true error: phase 1 "
                   "0.044 deg, hold 0.125 deg (q4; 1.4 counts; 0.121-0.214 over a 1 % neighbourhood of g and the "
                   "observer's memory, test/encoder_sensitivity.py): with motor 3 at 20 % the s-loop has a "
                   "2.7 Hz pair at damping 0.5 that the quantisation keeps ringing (docs/paper_readings.md)")
def test_encoder_steady_error(encoder):
    _, m = encoder
    assert max(_steady(m)) <= 0.1, _steady(m)


def test_encoder_fault_deviation(encoder):
    _, m = encoder
    assert max(m["fault_deviation_deg"]) <= 0.3, m["fault_deviation_deg"]


def test_encoder_figures_are_the_arms_not_the_measurement(encoder):
    """run.q is the plant's state; what the controller saw is q_measured (quantised, filtered)."""
    run, _ = encoder
    assert run.q_measured is not None and run.qdot_measured is not None
    gap = np.abs(run.q_measured - run.q)
    assert 0.0 < gap.max() < 4 * 2 * math.pi / 4096          # differs, by a few counts at most


def test_the_observer_beats_the_papers_lowpass_on_the_encoder(encoder):
    _, m = encoder
    _, lp = _metrics(sensor=rig_encoder("lowpass"))
    for key in ("fault_deviation_deg", "residual_p2p_deg"):
        assert max(m[key]) < max(lp[key]), key
    assert max(_steady(m)) < max(_steady(lp))


def test_encoder_torque_rarely_saturated(encoder):
    run, _ = encoder
    assert float(np.mean(run.saturated)) < 0.01


@pytest.mark.parametrize("scheme", ["scheme1", "scheme2"])
@pytest.mark.parametrize("alpha", [0.8, 0.9, 0.95])
def test_schemes_and_orders_within_twice_the_figures(scheme, alpha):
    run, m = _metrics(controller=f"{scheme}-adaptive", alpha=alpha, duration=30.0)
    assert max(_steady(m)) <= 2 * STEADY_DEG
    assert max(m["fault_deviation_deg"]) <= 2 * FAULT_DEV_DEG
    assert max(m["residual_p2p_deg"]) <= 2 * RESIDUAL_DEG
    assert max(m["peak_torque_nm"]) <= TORQUE_LIMIT_NM
    assert np.all(np.isfinite(run.q)) and float(np.mean(run.saturated)) == 0.0


def test_torque_space_loop_gain_has_gammas_eigenvalues_whatever_the_posture():
    """M⁻¹ Γ M is similar to Γ; derivative_integral's M⁻¹ Υ⁻¹ M⁻¹ spreads ~75:1 on arm 2."""
    scn = build_scenario(RunOptions())
    model, g = scn.make_model(), scn.controller_config.gains
    for t in (0.0, 4.5, 10.0):
        M = model.terms(scn.trajectory.sample(t)[0], np.zeros(4))[0][2:, 2:]
        ts = np.linalg.inv(M) @ estimate_weight("torque_space", M, g.Upsilon[2:], 4000.0)
        np.testing.assert_allclose(np.sort(np.linalg.eigvals(ts).real), np.sort(4000.0 / g.Upsilon[2:]), rtol=1e-9)
        di = np.linalg.inv(M) @ estimate_weight("derivative_integral", M, g.Upsilon[2:])
        ev = np.sort(np.linalg.eigvals(di).real)
        assert ev[1] / ev[0] > 50


@pytest.mark.parametrize("keep", [(1.0, 1.0), (0.2, 1.0), (1.0, 0.2), (0.2, 0.2)])
def test_linearised_loop_is_stable_in_the_boundary_layer(keep):
    """The default gains (g = 4000 1/s², c = 1) keep the linearised s-loop of
    both arms Hurwitz, also with motors delivering 20 % (a 0.8 loss), along the
    path; outside the layer (k = β) c = 1 is the margin: c = 2 is unstable there."""
    scn = build_scenario(RunOptions())
    cc = scn.controller_config
    model, g = scn.make_model(), cc.gains
    for t in (0.0, 2.0, 4.5, 10.0):
        M = model.terms(scn.trajectory.sample(t)[0], np.zeros(4))[0]
        for sl in (slice(0, 2), slice(2, 4)):
            Ma = M[sl, sl]
            X = estimate_weight("torque_space", Ma, g.Upsilon[sl], cc.adaptation_gain)
            k = g.beta[sl] + g.K[sl] / g.epsilon
            ev = np.linalg.eigvals(linear_s_loop(Ma, X, k, g.beta[sl], cc.torque_integral_gain, keep))
            assert ev.real.max() < -1.0
            outside = np.linalg.eigvals(linear_s_loop(Ma, X, g.beta[sl], g.beta[sl], 2.0, keep))
            assert outside.real.max() > 0.0
