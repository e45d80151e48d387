"""dar-bench's tuning figures: offline_loop_overhead_ratio and tune_evaluations_per_s are measured, not made up."""
import json
import math

import pytest

from dar_sim.bench import cli as bench


def test_tune_evaluations_are_the_runs_of_a_real_study():
    out = bench.bench_tune(trials=4, jobs=2, n_random=1, duration=0.5)
    assert out["tune_trials"] >= 4 and out["tune_jobs"] == 2
    # every trial runs 1 to 2 scenarios (a pruned one stops at the first diverged run)
    assert out["tune_trials"] <= out["tune_runs"] <= 2 * out["tune_trials"]
    assert out["tune_evaluations_per_s"] == pytest.approx(out["tune_runs"] / out["tune_wall_s"])
    assert 0 < out["tune_sim_real_time_factor"] <= out["tune_evaluations_per_s"] * 0.5 + 1e-9


def test_dar_bench_prints_the_figures_with_units(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(bench, "bench_offline", lambda: {})          # keep the test short: only the two figures
    monkeypatch.setattr(bench, "bench_full_memory_gl", lambda: {})
    monkeypatch.setattr(bench, "bench_controller", lambda ticks: {})
    monkeypatch.setattr(bench, "bench_tune", lambda trials, jobs: {"tune_evaluations_per_s": 12.5})
    js = tmp_path / "b.json"
    assert bench.main(["--no-ros", "--loop-repeats", "1", "--json", str(js)]) == 0
    lines = capsys.readouterr().out.splitlines()
    got = json.loads(js.read_text())
    ratio = got["offline_loop_overhead_ratio"]
    assert math.isfinite(ratio) and ratio > 0.5
    assert got["fast_run_wall_s"] == pytest.approx(ratio * sum(got[f"kernel_{k}_s"] for k in
                                                                ("controller", "plant", "faults", "sensor")))
    assert any(ln.startswith("offline_loop_overhead_ratio") and ln.endswith("- (<= 1.3)") for ln in lines)
    assert any(ln.startswith("tune_evaluations_per_s") and ln.endswith("runs/s") for ln in lines)
