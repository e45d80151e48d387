"""The closed loop of the paper's scenario, offline (issue 2's figures).

Figures the issue asks for and we do not reach are marked xfail(strict=True)
with the reason: the test still runs and fails loudly if the figure is ever
reached (then drop the mark). The thresholds are never loosened. The two
arm-2 figures of issue 2 are met since the torque_space adaptation law
(issue 12); the max-based figures are in test/test_control_quality.py.
"""
import json

import numpy as np
import pytest

from dar_control.analysis.metrics import run_metrics
from dar_sim.cli import main as dar_sim_main
from dar_sim.offline import run_offline
from dar_sim.scenario import RunOptions, build_scenario

NO_OVERSHOOT_DEG = 0.1   # "no overshoot": below the metrics' resolution floor (one encoder count = 0.088°)


@pytest.fixture(scope="module")
def default_run():
    res = run_offline(build_scenario(RunOptions()))
    return res, run_metrics(res.run)


def test_default_is_the_paper_scenario(default_run):
    res, m = default_run
    cfg = res.run.meta
    assert (cfg["controller"], cfg["alpha"], cfg["fault_spec"]) == ("scheme2-adaptive", 0.95, "paper")
    assert [f["kind"] for f in cfg["faults"]] == ["paper_phi1", "loss_of_effectiveness"]
    assert cfg["faults"][0]["kappa"] == 0.01


def test_phase1_steady_error_and_no_overshoot(default_run):
    _, m = default_run
    p1 = m["phases"]["phase1"]
    assert max(p1["steady_state_error_deg"]) <= 0.05
    assert max(p1["overshoot_deg"]) < NO_OVERSHOOT_DEG


def test_peak_torque(default_run):
    _, m = default_run
    assert max(m["peak_torque_nm"]) <= 5.0


def test_fault_deviation_of_arm1(default_run):
    _, m = default_run
    assert max(m["fault_deviation_deg"][:2]) <= 0.5


def test_fault_deviation_of_arm2(default_run):
    _, m = default_run
    assert max(m["fault_deviation_deg"][2:]) <= 0.5


def test_phase2_steady_error_arms_without_the_lossy_motor(default_run):
    _, m = default_run
    ss = m["phases"]["phase2"]["steady_state_error_deg"]
    assert max(ss[0], ss[1]) <= 0.05


def test_phase2_steady_error_arm2(default_run):
    _, m = default_run
    ss = m["phases"]["phase2"]["steady_state_error_deg"]
    assert max(ss[2], ss[3]) <= 0.05


@pytest.mark.parametrize("scheme", ["scheme1", "scheme2"])
@pytest.mark.parametrize("alpha", [0.8, 0.9, 0.95])
def test_stable_for_every_alpha_and_scheme(scheme, alpha):
    res = run_offline(build_scenario(RunOptions(controller=f"{scheme}-adaptive", alpha=alpha)))
    e = np.degrees(np.abs(res.run.e))
    assert e.max() < 1.0, f"max |e| = {e.max():.3f} deg"
    assert np.all(np.abs(res.run.torque_cmd) <= 5.0)
    # no growth: the last second's envelope is below the two seconds before it
    assert e[-1000:].max() <= e[-3000:-1000].max()


def test_same_options_same_run():
    a = run_offline(build_scenario(RunOptions(duration=1.0)))
    b = run_offline(build_scenario(RunOptions(duration=1.0)))
    np.testing.assert_array_equal(a.run.q, b.run.q)


def test_cli_writes_the_metrics_contract(tmp_path, capsys):
    out = tmp_path / "m.json"
    assert dar_sim_main(["--mode", "offline", "--duration", "6", "--metrics-json", str(out), "--no-progress"]) == 0
    m = json.loads(out.read_text())
    for key in ("joints", "sim_time_s", "wall_time_s", "steps", "fault_deviation_deg", "peak_torque_nm",
                "torque_total_variation"):
        assert key in m
    assert m["joints"] == ["q1", "q2", "q3", "q4"] and m["steps"] == 6000
    for phase in ("phase1", "phase2"):
        for key in ("settling_time_s", "overshoot_deg", "steady_state_error_deg", "rms_error_deg", "max_error_deg"):
            assert len(m["phases"][phase][key]) == 4
    assert "Second phase" in capsys.readouterr().out


def test_cli_rejects_bad_options(capsys):
    assert dar_sim_main(["--mode", "offline", "--alpha", "1.5", "--no-progress"]) == 2
    assert "alpha" in capsys.readouterr().err
    assert dar_sim_main(["--encoder", "--duration", "1", "--no-progress"]) == 2     # lockstep: no sensor model
    assert "--encoder is simulated in --mode offline only, not lockstep" in capsys.readouterr().err


def test_cli_encoder_reads_through_the_chosen_filter(tmp_path):
    out = tmp_path / "m.json"
    for kind in ("observer", "lowpass"):
        assert dar_sim_main(["--mode", "offline", "--encoder", "--feedback-filter", kind, "--duration", "0.5",
                             "--metrics-json", str(out), "--no-progress"]) == 0
        sensor = json.loads(out.read_text())["config"]["sensor"]
        assert (sensor["counts_per_rev"], sensor["filter"]) == (4096, kind)


def test_warm_up_leaves_each_core_as_it_was():
    """Nodes warm their cores before spinning; a warmed core steps exactly like a fresh one."""
    scn = build_scenario(RunOptions(duration=0.1))
    q_d, qd_d, qdd_d = scn.trajectory.sample(0.05)
    for make in (scn.make_controller, scn.make_plant, scn.make_injector):
        warmed, fresh = make(), make()
        warmed.warm_up()
        outs = []
        for core in (warmed, fresh):
            if hasattr(core, "U_hat"):                 # controller
                r = [core.step(q_d + 0.01, qd_d, q_d, qd_d, qdd_d, 1e-3).copy() for _ in range(3)]
            elif hasattr(core, "qdot"):                # plant
                for _ in range(3):
                    core.step(np.full(4, 0.2), 1e-3)
                r = [core.q.copy(), core.qdot.copy()]
            else:                                      # fault injector, past every onset
                r = [core.apply(9.0, q_d, qd_d, np.full(4, 0.5))[0].copy()]
            outs.append(np.array(r))
        np.testing.assert_array_equal(outs[0], outs[1], err_msg=make.__name__)


def test_disturbed_scenario_runs(tmp_path):
    """config/disturbed.yaml (the paper's scenario plus D(t) of 0.1 N m per joint) through dar-sim."""
    from dar_control.params import config_dir

    out = tmp_path / "m.json"
    params = config_dir() / "disturbed.yaml"
    assert dar_sim_main(["--mode", "offline", "--params", str(params), "--metrics-json", str(out),
                         "--no-progress"]) == 0
    m = json.loads(out.read_text())
    assert m["config"]["params_file"] == str(params)
    assert max(m["max_error_deg"]) < 0.5                     # bounded: 0.25 deg measured
    assert max(m["phases"]["phase2"]["steady_max_error_deg"]) < 0.3
    res = run_offline(build_scenario(RunOptions(params=str(params), duration=2.0)))
    base = run_offline(build_scenario(RunOptions(duration=2.0))).run
    assert 0.09 < np.abs(res.run.U_true - base.U_true).max() < 0.2      # D(t) of 0.1 N m is in U


def test_oracle_is_handed_the_true_U_one_tick_late():
    run = run_offline(build_scenario(RunOptions(controller="scheme2-oracle", duration=5.0))).run
    np.testing.assert_array_equal(run.U_hat[0], np.zeros(4))
    np.testing.assert_allclose(run.U_hat[1:], run.U_true[:-1], rtol=0, atol=1e-12)
    assert run.meta["controller"] == "scheme2-oracle"


def test_oracle_is_offline_only(capsys):
    assert dar_sim_main(["--mode", "lockstep", "--controller", "scheme2-oracle", "--duration", "0.1"]) == 2
    assert "offline" in capsys.readouterr().err
