"""Faults (eq. 16, 63, 64) and the fault library."""
import math

import numpy as np
import pytest

from dar_control.errors import ConfigError, DomainError
from dar_sim.faults import Fault, FaultInjector, load_faults

Q = np.array([0.3, 2.0, 3.0, -2.0])
QD = np.array([0.1, -0.2, 0.05, 0.0])
T = np.array([0.5, -0.2, 1.0, 0.3])


def test_evolution_is_eq16():
    f = Fault("bias", joint=2, onset=4.0, rate=1.5, bias=0.1)
    assert f.evolution(3.999) == 0.0
    assert f.evolution(4.0) == 0.0
    assert f.evolution(5.0) == pytest.approx(1 - math.exp(-1.5))
    assert Fault("bias", joint=2, onset=1.0).evolution(1.0) == 1.0   # abrupt


def test_paper_faults_match_eq63_64():
    faults = load_faults("paper")
    assert [(f.kind, f.joint, f.onset, f.rate) for f in faults] == [
        ("paper_phi1", 1, 4.0, 1.5), ("loss_of_effectiveness", 3, 4.5, 1.2)]
    inj = FaultInjector(faults)
    t = 6.0
    applied, added = inj.apply(t, Q, QD, T)
    phi1 = 0.01 * (15 * math.sin(Q[0] * Q[1]) + 2 * math.cos(QD[0] * Q[1]) + 8 * math.cos(QD[0] * QD[1]))
    eta1 = 1 - math.exp(-1.5 * 2.0)
    eta3 = 1 - math.exp(-1.2 * 1.5)
    assert added[0] == pytest.approx(eta1 * phi1, rel=1e-12)
    assert added[2] == pytest.approx(eta3 * -0.8 * T[2], rel=1e-12)
    assert added[1] == added[3] == 0.0
    np.testing.assert_allclose(applied, T + added)


def test_before_onset_nothing_changes():
    applied, added = FaultInjector(load_faults("paper")).apply(3.9, Q, QD, T)
    np.testing.assert_array_equal(applied, T)
    assert not added.any()


def test_kappa_override_and_none():
    assert load_faults("paper", kappa=1.0)[0].kappa == 1.0
    assert load_faults("none") == ()


def test_stuck_holds_the_onset_torque_and_switch_off():
    inj = FaultInjector((Fault("stuck", joint=4, onset=1.0),))
    inj.apply(1.0, Q, QD, T)
    applied, _ = inj.apply(2.0, Q, QD, T * 3)
    assert applied[3] == pytest.approx(T[3])
    inj.enabled = False
    applied, added = inj.apply(2.0, Q, QD, T * 3)
    np.testing.assert_array_equal(applied, T * 3)


def test_fault_clears_at_until():
    f = Fault("bias", joint=1, onset=1.0, bias=0.2, until=2.0)
    assert f.evolution(1.5) == 1.0 and f.evolution(2.0) == 0.0


@pytest.mark.parametrize("bad, word", [
    ({"kind": "melt", "joint": 1, "onset": 1}, "kind"),
    ({"kind": "bias", "joint": 5, "onset": 1}, "joint"),
    ({"kind": "bias", "joint": 1, "onset": -1}, "onset"),
    ({"kind": "bias", "joint": 1, "onset": 1, "colour": 1}, "unknown"),
    ({"kind": "loss_of_effectiveness", "joint": 1, "onset": 1, "loss": 1.5}, "loss"),
    ({"kind": "bias", "joint": 1}, "onset"),
])
def test_bad_fault_is_named(bad, word):
    with pytest.raises(DomainError, match=word):
        Fault.from_dict(bad)


def test_fault_file(tmp_path):
    p = tmp_path / "f.yaml"
    p.write_text("faults:\n  - {kind: bias, joint: 2, onset: 0.5, rate: inf, bias: 0.05}\n")
    (f,) = load_faults(str(p))
    assert f.kind == "bias" and math.isinf(f.rate)
    with pytest.raises(ConfigError, match="cannot read"):
        load_faults(str(tmp_path / "missing.yaml"))


def test_drift_grows_with_time():
    inj = FaultInjector([Fault("drift", joint=2, onset=1.0, slope=0.2, until=3.0)])
    assert inj.apply(2.5, Q, QD, T)[1][1] == pytest.approx(0.2 * 1.5)
    assert inj.apply(3.5, Q, QD, T)[1][1] == 0.0       # cleared


def test_locked_brake_holds_the_onset_position():
    inj = FaultInjector([Fault("locked", joint=3, onset=1.0, stiffness=100.0, damping=2.0)])
    inj.apply(1.0, Q, QD, T)                            # the joint locks at Q[2]
    q = Q.copy()
    q[2] += 0.01
    applied, _ = inj.apply(1.5, q, QD, T)
    assert applied[2] == pytest.approx(100.0 * -0.01 - 2.0 * QD[2])   # the motor's torque is gone
    np.testing.assert_array_equal(applied[[0, 1, 3]], T[[0, 1, 3]])


@pytest.mark.parametrize("d, word", [
    ({"kind": "bias", "joint": 1, "onset": 1.0, "loss": 0.5}, "does not take"),
    ({"kind": "loss_of_effectiveness", "joint": 1, "onset": 1.0, "kappa": 1.0}, "does not take"),
    ({"kind": "stuck", "joint": 1, "onset": 1.0, "bias": 1.0}, "does not take"),
    ({"kind": "locked", "joint": 1, "onset": 1.0, "stiffness": 0.0}, "stiffness"),
    ({"kind": "drift", "joint": 1, "onset": 1.0, "slope": 1e3}, "slope"),
])
def test_a_kind_takes_only_its_own_parameters(d, word):
    with pytest.raises((ConfigError, DomainError), match=word):
        Fault.from_dict(d)


def test_torque_demand_warnings_name_what_no_limit_can_cancel():
    from dar_sim.faults import torque_demand_warnings

    lim = [5.0] * 4
    assert torque_demand_warnings(load_faults("paper"), lim) == []           # kappa 0.01: 0.25 N m
    w = torque_demand_warnings(load_faults("paper", kappa=1.0), lim)          # 25 N m
    assert len(w) == 1 and "motor 1" in w[0] and "25 N m" in w[0] and "5 N m" in w[0]
    assert len(torque_demand_warnings([Fault("bias", joint=2, onset=1.0, bias=-6.0)], lim)) == 1
    assert len(torque_demand_warnings([Fault("drift", joint=2, onset=1.0, slope=0.1)], lim)) == 1   # no end
    assert torque_demand_warnings([Fault("drift", joint=2, onset=1.0, slope=0.1, until=11.0)], lim) == []


def test_dar_sim_warns_when_a_fault_asks_more_than_the_limit(capsys):
    from dar_sim.cli import main

    assert main(["--mode", "offline", "--kappa", "1", "--duration", "0.2", "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "paper_phi1" in err and "torque limit" in err
