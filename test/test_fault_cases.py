"""Fault cases beyond the paper's (issue 12): other motors and onsets, abrupt
and incipient loss of effectiveness, bias, drift, a locked (stuck in place)
motor, two motors at once. The default controller (scheme 2 adaptive,
torque_space, alpha = 0.95), offline, ideal sensor: no divergence and a fault
deviation (max |e| after the first onset, every joint) of at most 0.3 deg.

Cases outside that bound, measured and documented in docs/paper_readings.md
("Fault cases"), are not in this set: an abrupt 80 % loss (0.8-1.5 deg, it
stays bounded), a 90 % loss of motor 3 (needs more than the 5 N m limit), a
motor whose torque freezes (``stuck``) on a gravity-loaded joint, a joint
locked while its reference moves.
"""
import numpy as np
import pytest

from dar_control.analysis.metrics import run_metrics
from dar_sim.offline import run_offline
from dar_sim.scenario import RunOptions, build_scenario

FAULT_DEV_DEG = 0.3

CASES = {
    "loss motor 2, abrupt 50 %, phase 2": [dict(kind="loss_of_effectiveness", joint=2, onset=4.2, loss=0.5)],
    "loss motor 4, incipient 80 %, hold": [dict(kind="loss_of_effectiveness", joint=4, onset=5.5, rate=0.3,
                                                loss=0.8)],
    "loss motor 1, abrupt 50 %, phase 1": [dict(kind="loss_of_effectiveness", joint=1, onset=1.0, loss=0.5)],
    "bias motor 3, +0.5 N m, hold": [dict(kind="bias", joint=3, onset=6.0, bias=0.5)],
    "bias motor 2, incipient -0.3 N m, object lift": [dict(kind="bias", joint=2, onset=3.5, rate=2.0, bias=-0.3)],
    "bias motor 1 that clears": [dict(kind="bias", joint=1, onset=3.2, bias=0.4, until=6.0)],
    "drift motor 2, 0.1 N m/s for 3 s": [dict(kind="drift", joint=2, onset=5.0, slope=0.1, until=8.0)],
    "locked motor 4, hold": [dict(kind="locked", joint=4, onset=7.0)],
    "locked motor 1, hold": [dict(kind="locked", joint=1, onset=6.0)],
    "two motors: loss 60 % motor 1 and 70 % motor 4": [
        dict(kind="loss_of_effectiveness", joint=1, onset=4.5, loss=0.6),
        dict(kind="loss_of_effectiveness", joint=4, onset=4.5, loss=0.7)],
}


@pytest.mark.parametrize("name", list(CASES))
def test_fault_case(name, tmp_path):
    import yaml

    path = tmp_path / "faults.yaml"
    path.write_text(yaml.safe_dump({"faults": CASES[name]}))
    run = run_offline(build_scenario(RunOptions(faults=str(path)))).run
    m = run_metrics(run)
    assert np.all(np.isfinite(run.q))
    assert max(m["fault_deviation_deg"]) <= FAULT_DEV_DEG, m["fault_deviation_deg"]
    assert max(m["phases"]["phase2"]["steady_max_error_deg"]) <= FAULT_DEV_DEG   # settled again by the end
