"""The fractional-order plant and its integrator (docs/plant.md)."""
import math

import numpy as np
import pytest

from dar_control.errors import DomainError
from dar_control.params import FrictionParams, load_yaml
from dar_sim.plant import Disturbance, DualArmPlant, PlantConfig

SCN = load_yaml()


def plant(friction_b=None, attach=None, dt=1e-3, dist=None):
    cfg = PlantConfig.from_scenario(SCN, attach_time=attach, dt=dt)
    if friction_b is not None:
        cfg = PlantConfig(cfg.robot, FrictionParams(b=[friction_b] * 4, mu=cfg.friction.mu, eta=cfg.friction.eta),
                          dist or cfg.disturbance, attach, dt)
    return DualArmPlant(cfg)


def free_fall(p, seconds, dt):
    for _ in range(int(round(seconds / dt))):
        p.step(np.zeros(4), dt)


@pytest.mark.parametrize("attach", [None, 0.0])
def test_energy_is_conserved_without_friction_and_torque(attach):
    """Trapezoid rule on a conservative system: the drift is O(dt^2) and small."""
    p = plant(friction_b=0.0, attach=attach)
    e0 = p.energy()
    free_fall(p, 2.0, 1e-3)
    drift = abs(p.energy() - e0)
    scale = abs(p.model.energy(p.q, p.qdot, with_object=attach is not None).kinetic) + 1e-3
    assert drift < 1e-4 * scale + 1e-7, (drift, scale)


def test_energy_drift_falls_as_dt_squared():
    drifts = []
    for dt in (2e-3, 1e-3, 5e-4):
        p = plant(friction_b=0.0)
        e0 = p.energy()
        free_fall(p, 1.0, dt)
        drifts.append(abs(p.energy() - e0))
    order = math.log2(drifts[0] / drifts[1]), math.log2(drifts[1] / drifts[2])
    assert min(order) > 1.5, (drifts, order)


def test_friction_dissipates():
    p = plant()
    e0 = p.energy()
    free_fall(p, 1.0, 1e-3)
    p0 = plant(friction_b=0.0)
    free_fall(p0, 1.0, 1e-3)
    assert p.energy() < p0.energy() <= e0 + 1e-6


def test_converges_at_second_order():
    """q(1 s) under a fixed torque, against a dt/8 reference."""
    tau = np.array([0.4, -0.1, -0.4, 0.1])

    def final(dt):
        p = plant(dt=dt)
        for _ in range(int(round(0.5 / dt))):
            p.step(tau, dt)
        return p.q.copy()

    ref = final(1.25e-4)
    e1 = np.abs(final(1e-3) - ref).max()
    e2 = np.abs(final(5e-4) - ref).max()
    assert math.log2(e1 / e2) > 1.6, (e1, e2)


def test_holding_torque_keeps_still():
    p = plant(friction_b=0.0)
    G = p.model.gravity(p.q)
    for _ in range(500):
        p.step(G)
    np.testing.assert_allclose(p.q, SCN["robot"]["q0"], atol=1e-12)


def test_disturbance_enters_as_torque():
    d = Disturbance(amplitude=[0.1, 0, 0, 0], frequency=[0, 0, 0, 0])
    assert np.all(d(3.0) == 0)             # sin(0) = 0: frequency 0 is a zero disturbance
    d = Disturbance(amplitude=[0.1, 0, 0, 0], frequency=[1, 1, 1, 1])
    assert d(0.25)[0] == pytest.approx(0.1)


def test_object_adds_load_from_attach_time():
    a, b = plant(friction_b=0.0, attach=0.5), plant(friction_b=0.0)
    G = a.model.gravity(a.q)
    for _ in range(1000):
        a.step(G)
        b.step(G)
    assert np.abs(b.q - SCN["robot"]["q0"]).max() < 1e-12
    assert np.abs(a.q - SCN["robot"]["q0"]).max() > 1e-3   # the grippers sag under m/2 each


def test_bad_inputs_are_named():
    p = plant()
    with pytest.raises(DomainError, match="torque"):
        p.step([0.0, np.nan, 0.0, 0.0])
    with pytest.raises(DomainError, match="torque"):
        p.step(np.zeros(3))
    with pytest.raises(DomainError, match="dt"):
        p.step(np.zeros(4), dt=0.0)
    with pytest.raises(DomainError, match="dt"):
        p.step(np.zeros(4), dt=-1e-3)
    np.testing.assert_array_equal(p.q, SCN["robot"]["q0"])   # nothing moved


def test_the_scenario_attaches_the_object_when_phase2_starts():
    """Docs and code agree (docs/paper_readings.md, 'object'): the arms take the
    object's weight at the end of the grasp hold, t = 3 s, not at the end of phase 1."""
    from dar_sim.scenario import build_scenario

    scn = build_scenario()
    phases = {name: (t0, t1) for name, t0, t1 in scn.trajectory.phases}
    assert scn.plant_config.attach_time == phases["phase2"][0] == phases["grasp"][1] == 3.0
    plant = scn.make_plant()
    for _ in range(2999):
        plant.step(np.zeros(4))
    assert not plant.holding
    plant.step(np.zeros(4))
    assert plant.holding
