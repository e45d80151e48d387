"""The compiled offline loop (dar_sim.fastloop) against run_offline."""
import math

import numpy as np
import pytest
import yaml

from dar_control.errors import DomainError
from dar_sim import fastloop
from dar_sim.offline import run_offline
from dar_sim.scenario import RunOptions, build_scenario
from dar_sim.sensor import SensorConfig, rig_encoder

ENCODER = rig_encoder("lowpass")         # the compiled encoder model (the observer runs in Python)
FIELDS = ("q", "qdot", "torque_cmd", "torque_applied", "fault", "U_hat", "U_true", "s", "saturated")
MEASURED = ("q_measured", "qdot_measured")


@pytest.mark.parametrize("controller,sensor", [("scheme2-adaptive", SensorConfig()),
                                               ("scheme2-adaptive", ENCODER),
                                               ("scheme1-robust", SensorConfig())],
                         ids=["scheme2-adaptive", "scheme2-adaptive-encoder", "scheme1-robust"])
def test_compiled_loop_equals_offline(controller, sensor):
    # 5 s of the paper's scenario: both faults (4 s, 4.5 s) and the object (3 s) included
    scn = build_scenario(RunOptions(controller=controller, duration=5.0, sensor=sensor))
    assert fastloop.supports(scn)
    ref = run_offline(scn).run
    fast = fastloop.run_fast(scn)
    assert fast.ok and fast.steps == scn.steps
    for f in FIELDS + (MEASURED if not sensor.ideal else ()):
        np.testing.assert_allclose(getattr(fast.run, f), getattr(ref, f), rtol=0, atol=1e-9, err_msg=f)
    assert fast.max_abs_error == pytest.approx(np.max(np.abs(ref.q - ref.q_ref)), abs=1e-12)


def test_an_observer_encoder_runs_in_the_python_loop():
    scn = build_scenario(RunOptions(duration=1.0, sensor=rig_encoder("observer")))
    assert not fastloop.supports(scn)
    fast, ref = fastloop.run_fast(scn), run_offline(scn).run
    assert fast.ok and fast.steps == scn.steps
    for f in FIELDS + MEASURED:
        np.testing.assert_allclose(getattr(fast.run, f), getattr(ref, f), rtol=0, atol=0, err_msg=f)


def _baselines():
    try:
        from dar_control import registry
    except ImportError:
        return []
    return [n for n in registry.controller_names() if not n.startswith("scheme")]


@pytest.mark.parametrize("controller", _baselines())
def test_compiled_loop_equals_offline_for_baselines(controller):
    scn = build_scenario(RunOptions(controller=controller, duration=5.0))
    assert fastloop.supports(scn), f"{controller} has no compiled adapter"
    ref = run_offline(scn).run
    fast = fastloop.run_fast(scn)
    assert fast.ok
    for f in FIELDS:
        np.testing.assert_allclose(getattr(fast.run, f), getattr(ref, f), rtol=0, atol=1e-9, err_msg=f)


def test_abort_on_error_limit():
    scn = build_scenario(RunOptions(duration=2.0))
    res = fastloop.run_fast(scn, abort_error_rad=1e-6, make_run=False)
    assert res.status == fastloop.ABORTED
    assert 0 < res.steps < scn.steps and res.rec.shape[1] == res.steps
    assert res.max_abs_error > 1e-6


def test_diverged_plant_is_a_status_not_an_exception(tmp_path):
    p = tmp_path / "wild.yaml"
    p.write_text(yaml.safe_dump({"gains": {"scheme2": {"K": [1e5] * 4, "beta": [50.0] * 4}},
                                 "controller": {"torque_limit": [1e6] * 4}}))
    scn = build_scenario(RunOptions(params=str(p), duration=3.0))
    with pytest.raises(DomainError, match="diverged"):
        run_offline(scn)
    res = fastloop.run_fast(scn, make_run=False)
    assert res.status == fastloop.DIVERGED and res.steps < scn.steps


def test_literal_integral_falls_back_to_the_python_loop():
    scn = build_scenario(RunOptions(duration=0.2, adaptation="literal_integral"))
    assert not fastloop.supports(scn)
    res = fastloop.run_fast(scn)
    ref = run_offline(scn).run
    np.testing.assert_array_equal(res.run.q, ref.q)


def test_loop_overhead_figures():
    out = fastloop.loop_overhead(build_scenario(RunOptions(duration=1.0)), repeats=1)
    kernels = out["kernel_controller_s"] + out["kernel_plant_s"] + out["kernel_faults_s"]
    assert out["offline_loop_overhead_ratio"] == pytest.approx(out["fast_run_wall_s"] / kernels)
    assert math.isfinite(out["offline_loop_overhead_ratio"]) and out["kernel_plant_s"] > 0
