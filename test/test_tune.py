"""dar-tune: search spaces, the cost, pruning, resume after SIGINT, shared storage, --params round trip."""
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from dar_control.errors import ConfigError
from dar_sim.scenario import RunOptions, build_scenario
from dar_sim.tune.objective import Diverged, Evaluator
from dar_sim.tune.scenarios import scenario_sets
from dar_sim.tune.space import load_space

TINY = ["--duration", "0.4", "--scenarios", "1", "--held-out", "1", "--no-progress"]


def _tune(*args, **kw):
    return subprocess.run([sys.executable, "-m", "dar_sim.tune.cli", *args], capture_output=True, text=True,
                          timeout=300, **kw)


def _study(storage, name="dar-tune-scheme2-adaptive"):
    import optuna

    from dar_sim.tune.study import make_storage

    return optuna.load_study(study_name=name, storage=make_storage(storage))


def _finished(study):
    return [t for t in study.trials if t.state.name in ("COMPLETE", "PRUNED")]


def _space_file(tmp_path, entries, cost=None):
    p = tmp_path / "spaces.yaml"
    p.write_text(yaml.safe_dump({"controllers": {"scheme2-adaptive": entries}, **({"cost": cost} if cost else {})}))
    return p


@pytest.fixture(scope="module")
def data():
    return build_scenario(RunOptions()).data


def test_packaged_spaces_load_for_every_listed_controller(data):
    from dar_sim.tune.objective import controller_names

    doc = yaml.safe_load(Path("config/tune_spaces.yaml").read_text())
    for name in controller_names():
        assert name in doc["controllers"], name
        space = load_space(name, data)
        assert space.params and space.weights["iae"] > 0


@pytest.mark.parametrize("entry,message", [
    ({"low": 2.0, "high": 1.0}, "low = 2.0 must be < high = 1.0"),
    ({"low": 0.0, "high": 1.0, "log": True}, "out of range for a log scale"),
    ({"low": 1.0}, "high = None; required"),
    ({"low": 1.0, "high": 2.0, "step": 1}, "unknown key(s) ['step']"),
    ({"low": 1.0, "high": 2.0, "log": "yes"}, "log = 'yes'; allowed true or false"),
])
def test_bad_search_space_entries(tmp_path, data, entry, message):
    p = _space_file(tmp_path, {"gains.scheme2.K": entry})
    with pytest.raises(ConfigError, match="gains.scheme2.K") as err:
        load_space("scheme2-adaptive", data, p)
    assert message in str(err.value)


def test_unknown_parameter_path_and_controller(tmp_path, data):
    p = _space_file(tmp_path, {"gains.scheme2.kappa": {"low": 1.0, "high": 2.0}})
    with pytest.raises(ConfigError, match=r"'gains.scheme2.kappa' is not a parameter.*known there: \['K', 'Upsilon'"):
        load_space("scheme2-adaptive", data, p)
    with pytest.raises(ConfigError, match="has no search space"):
        load_space("scheme1-robust", data, p)
    res = _tune("--controller", "nope", "--out", str(tmp_path / "o"), *TINY)
    assert res.returncode == 2
    assert "controller = 'nope' is unknown; allowed [" in res.stderr and "scheme2-adaptive" in res.stderr
    with pytest.raises(ConfigError, match="cost.weights has unknown term"):
        load_space("scheme2-adaptive", data, _space_file(tmp_path, {"controller.alpha": {"low": 0.5, "high": 0.9}},
                                                          cost={"weights": {"speed": 1.0}}))


def test_training_and_heldout_scenarios_are_disjoint_and_seeded(data):
    base = build_scenario(RunOptions())
    a = scenario_sets(3, 7, 8, 10.0, base.faults)
    b = scenario_sets(3, 7, 8, 10.0, base.faults)
    assert [s.faults for s in a[0] + a[1]] == [s.faults for s in b[0] + b[1]]
    assert a[0][0].name == "paper" and a[0][0].faults == base.faults
    assert not {s.faults for s in a[0]} & {s.faults for s in a[1]}
    assert scenario_sets(4, 7, 8, 10.0, base.faults)[0][1].faults != a[0][1].faults


def test_diverged_run_is_pruned_not_raised(data):
    base = build_scenario(RunOptions())
    train, _ = scenario_sets(0, 1, 0, 3.0, base.faults)
    ev = Evaluator("scheme2-adaptive", train, duration=3.0, abort_error_deg=1e9)
    wild = {"gains": {"scheme2": {"K": [1e5] * 4, "beta": [50.0] * 4}}, "controller": {"torque_limit": [1e6] * 4}}
    with pytest.raises(Diverged, match="plant diverged"):
        ev.evaluate(wild)
    cost, per = Evaluator("scheme2-adaptive", train, duration=3.0).evaluate(None)
    assert cost > 0 and len(per) == 2 and not any("aborted_at_s" in r for r in per)


def test_a_run_past_the_error_limit_is_charged_not_pruned():
    """Stopped at the limit, a run is charged as if |e| stayed there to the end,
    and the trial's evaluation goes on (a finite cost, not a pruned trial)."""
    base = build_scenario(RunOptions())
    train, _ = scenario_sets(0, 1, 0, 3.0, base.faults)
    ev = Evaluator("scheme2-adaptive", train, duration=3.0, abort_error_deg=0.01)   # the default passes 0.01 deg
    cost, per = ev.evaluate(None)
    assert math.isfinite(cost) and len(per) == 2
    for r in per:
        assert 0.0 < r["aborted_at_s"] < 3.0 and r["final"] == pytest.approx(0.01)
        assert r["iae"] >= 0.01 * (3.0 - r["aborted_at_s"]) - 1e-9


def test_the_earlier_a_run_fails_the_more_it_is_charged():
    from dar_sim import fastloop
    from dar_sim.tune.objective import cost_terms

    dt, steps, limit = 1e-3, 1000, 30.0
    q_ref = np.zeros((steps, 4))
    charged = {}
    for ran in (200, 600):
        rec = np.zeros((11, ran, 4))
        rec[fastloop.R_QT] = np.radians(1.0)                  # 1 deg everywhere while it ran
        charged[ran] = cost_terms(rec, q_ref, dt, None, steps=steps, limit_deg=limit)
    assert charged[200]["iae"] == pytest.approx((200 * 1.0 + 800 * limit) * dt)
    assert charged[200]["iae"] > charged[600]["iae"] and charged[200]["final"] == charged[600]["final"] == limit


@pytest.mark.slow
def test_all_pruned_study_is_a_clear_error(tmp_path):
    p = _space_file(tmp_path, {"controller.alpha": {"low": 1.5, "high": 2.0}})     # gains the controller refuses
    out = tmp_path / "o"
    res = _tune("--space", str(p), "--out", str(out), "--trials", "3", "--jobs", "1", *TINY)
    assert res.returncode == 2, res.stderr
    assert "no trial of study" in res.stderr and "completed" in res.stderr
    trials = _study(str(out / "study.journal")).trials
    assert len(trials) == 3 and all(t.state.name == "PRUNED" for t in trials)
    assert all("invalid gains" in t.user_attrs["pruned_because"] for t in trials)


@pytest.mark.slow
def test_result_round_trips_through_params(tmp_path):
    out = tmp_path / "o"
    res = _tune("--out", str(out), "--trials", "4", "--jobs", "1", "--no-report", *TINY)
    assert res.returncode == 0, res.stderr
    summary = json.loads((out / "tune.json").read_text())
    best = yaml.safe_load((out / "best.yaml").read_text())
    assert best == summary["best_override"] and summary["finished_trials"] == 4
    scn = build_scenario(RunOptions(params=str(out / "best.yaml")))
    cc = scn.controller_config
    assert cc.alpha == best["controller"]["alpha"]
    for k in ("beta", "gamma", "K", "Upsilon"):
        assert getattr(cc.gains, k).tolist() == best["gains"]["scheme2"][k]
    mj = tmp_path / "m.json"
    from dar_sim.cli import main as dar_sim_main

    assert dar_sim_main(["--mode", "offline", "--params", str(out / "best.yaml"), "--duration", "0.4",
                         "--no-progress", "--metrics-json", str(mj)]) == 0
    cfg = json.loads(mj.read_text())["config"]
    assert cfg["alpha"] == best["controller"]["alpha"] and cfg["gains"]["K"] == best["gains"]["scheme2"]["K"]
    # the study's best, re-evaluated, is the stored cost
    from dar_sim.tune.runner import build_evaluator
    from dar_sim.tune.study import TuneConfig

    ev, _ = build_evaluator(TuneConfig("scheme2-adaptive", str(out), duration=0.4, n_random=1, n_heldout=1))
    assert ev.evaluate(best)[0] == pytest.approx(summary["best_cost"], rel=1e-12)


def _wait(cond, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.mark.slow
def test_sigint_then_rerun_continues_the_same_study(tmp_path):
    out = tmp_path / "o"
    journal = out / "study.journal"
    # trials of ~0.1 s (2 runs of the 10 s path) and a budget they take minutes to reach: the SIGINT
    # comes first (with TINY's ~2 ms trials a CI run finished 80 before it; with a budget of 10^6
    # the journal grew so fast that the stop took over a minute)
    cmd = [sys.executable, "-m", "dar_sim.tune.cli", "--out", str(out), "--trials", "2000", "--jobs", "2",
           "--no-report", "--duration", "10", "--scenarios", "1", "--held-out", "1", "--no-progress"]

    def finished():
        try:
            return len(_finished(_study(str(journal))))
        except Exception:                          # not created yet
            return 0

    # SIGINT as a terminal's Ctrl-C: a job started in the background by a non-interactive shell (a CI
    # runner's `cmd &`) inherits SIGINT ignored, and Python then installs no KeyboardInterrupt for it
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        _wait(lambda: finished() >= 4, 120, "4 finished trials")
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "rerun the same command to resume" in err
    study = _study(str(journal))
    n1, best1 = len(_finished(study)), study.best_value
    assert 4 <= n1 < 2000
    assert not [t for t in study.trials if t.state.name == "RUNNING"]
    more = n1 + 6                                    # the same study, a budget this rerun reaches
    res = subprocess.run([*cmd[:cmd.index("--trials") + 1], str(more), *cmd[cmd.index("--trials") + 2:]],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    study = _study(str(journal))
    assert len(_finished(study)) >= more > n1
    assert study.best_value <= best1
    assert sorted(t.number for t in study.trials) == list(range(len(study.trials)))   # one study, numbers continue


@pytest.mark.slow
def test_two_workers_share_one_rdb_storage(tmp_path):
    url = f"sqlite:///{tmp_path / 'shared.db'}"
    args = ["--storage", url, "--trials", "16", "--jobs", "1", "--no-report", *TINY]
    procs = [subprocess.Popen([sys.executable, "-m", "dar_sim.tune.cli", "--out", str(tmp_path / f"w{i}"), *args],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for i in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [o[1] for o in outs]
    study = _study(url)
    done = _finished(study)
    assert 16 <= len(done) <= 18                   # one shared budget (a race may add one per worker)
    workers = {t.user_attrs["worker"] for t in done}
    assert len(workers) == 2, workers


@pytest.mark.slow
def test_every_finished_trial_counts_its_runs(tmp_path):
    out = tmp_path / "o"
    res = _tune("--out", str(out), "--trials", "3", "--jobs", "1", "--no-report", *TINY)
    assert res.returncode == 0, res.stderr
    assert "runs/s)" in res.stdout
    done = _finished(_study(str(out / "study.journal")))
    for t in done:                                 # 2 scenarios of 0.4 s; a pruned trial stops at its first bad run
        if t.state.name == "COMPLETE":
            # a run stopped at the error limit is charged and the trial completes: it ran less
            # (seen in CI: 0.747 s of the 0.8)
            stopped = {r["scenario"]: r["aborted_at_s"] for r in t.user_attrs["scenarios"] if "aborted_at_s" in r}
            assert t.user_attrs["runs"] == 2 and sorted(stopped) == sorted(t.user_attrs["aborted"])
            if stopped:
                assert 0.0 < t.user_attrs["sim_s"] < 0.8
            else:
                assert t.user_attrs["sim_s"] == pytest.approx(0.8)
        else:
            assert 1 <= t.user_attrs["runs"] <= 2 and t.user_attrs["sim_s"] < 0.8
    summary = json.loads((out / "tune.json").read_text())
    assert summary["runs_total"] == sum(t.user_attrs["runs"] for t in done) == summary["run"]["new_runs"]
    assert summary["simulated_s_total"] == pytest.approx(sum(t.user_attrs["sim_s"] for t in done))
    paper = summary["training_scenarios"][0]
    assert paper["name"] == "paper" and len(paper["faults"]) >= 2, paper      # the paper's two motor faults
