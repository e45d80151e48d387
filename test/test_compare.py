"""dar-compare: fairness checks (no controller untuned, same budget), the report and its plots."""
import json
import math

import pytest

from dar_sim.compare import main as compare_main
from dar_sim.tune.runner import tune
from dar_sim.tune.study import TuneConfig

SMALL = dict(trials=2, jobs=1, n_random=1, n_heldout=2, duration=0.6)


def _baseline():
    try:
        from dar_control import registry
    except ImportError:
        return "scheme1-adaptive"
    return "pd-ctc" if "pd-ctc" in registry.controller_names() else "scheme1-adaptive"


@pytest.fixture(scope="module")
def tuned(tmp_path_factory):
    root = tmp_path_factory.mktemp("tuned")
    other = _baseline()
    for name in ("scheme2-adaptive", other):
        tune(TuneConfig(name, str(root / name), **SMALL), progress=False, report=False)
    return root, other


def test_untuned_controller_is_refused_or_flagged(tuned, tmp_path, capsys):
    root, other = tuned
    ctl = f"scheme2-adaptive,{other},scheme2-robust"
    assert compare_main(["--tuned", str(root), "--out", str(tmp_path / "a"), "--controllers", ctl]) == 2
    err = capsys.readouterr().err
    assert "no controller untuned: ['scheme2-robust'] have no tune result" in err
    assert compare_main(["--tuned", str(root), "--out", str(tmp_path / "b"), "--controllers", ctl,
                         "--allow-untuned", "--sensors", "ideal"]) == 0
    report = (tmp_path / "b" / "report.md").read_text()
    assert "scheme2-robust (UNTUNED)" in report and "UNTUNED (default gains, not a fair comparison)" in report


def test_unequal_budgets_are_refused(tuned, tmp_path, capsys):
    root, other = tuned
    import shutil

    mixed = tmp_path / "mixed"
    shutil.copytree(root / "scheme2-adaptive", mixed / "scheme2-adaptive")
    tune(TuneConfig(other, str(mixed / other), **{**SMALL, "trials": 3}), progress=False, report=False)
    assert compare_main(["--tuned", str(mixed), "--out", str(tmp_path / "o"),
                         "--controllers", f"scheme2-adaptive,{other}"]) == 2
    assert "unfair comparison" in capsys.readouterr().err


@pytest.mark.slow
def test_report_tables_plots_and_heldout_scenarios(tuned, tmp_path):
    root, other = tuned
    out = tmp_path / "cmp"
    assert compare_main(["--tuned", str(root), "--out", str(out), "--controllers", f"scheme2-adaptive,{other}"]) == 0
    s = json.loads((out / "compare.json").read_text())
    assert s["untuned"] == [] and s["budget_trials"] == {"scheme2-adaptive": 2, other: 2}
    names = [x["name"] for x in s["scenarios"]]
    assert names == ["paper", "heldout-01", "heldout-02"]
    train = json.loads((root / "scheme2-adaptive" / "tune.json").read_text())["training_scenarios"]
    assert not {json.dumps(x["faults"]) for x in train} & {json.dumps(x["faults"]) for x in s["scenarios"][1:]}
    for sensor in ("ideal", "encoder"):
        for kind in ("errors", "torques", "uhat"):
            assert (out / f"{kind}_{sensor}.png").stat().st_size > 10_000
        agg = s["aggregate"][sensor]["scheme2-adaptive"]["heldout"]
        assert agg["max |e|"]["n"] == 2 and math.isfinite(agg["max |e|"]["mean"])
    report = (out / "report.md").read_text()
    assert "## Sensor: ideal" in report and "## Sensor: encoder" in report
    assert "wins and loses" in report and "QUOTED, not re-run" in report and "MRAC-SMC" in report
    assert f"| max \\|e\\| | deg | " in report
    assert "## What each tune bought" in report
    t = s["tuning"]["scheme2-adaptive"]
    assert t["complete"] + t["pruned"] == 2 and t["default_cost"] is not None     # trial 0: the paper's gains
    assert ("best = the default gains" in t["flags"]) == (t["best_cost"] >= t["default_cost"])


def test_the_quoted_table_v_notes_are_filled_in():
    from dar_sim.compare_report import quoted_table_v

    text = "\n".join(quoted_table_v())
    assert "{" not in text and "last 1 s of the phase window" in text


def test_tune_outcome_flags_a_tune_that_overfits(tmp_path):
    """The tune's held-out check decides the flags: tuned gains that lose an arm the defaults keep, or
    cost more on the held-out scenarios, are said so in the report's first table."""
    from dar_sim.compare import tune_outcome

    (tmp_path / "report").mkdir()
    rows = [{"scenario": "heldout-01", "default": {"cost": 0.1, "max_error_deg": 0.2},
             "tuned": {"cost": 0.05, "max_error_deg": 0.1}},
            {"scenario": "heldout-02", "default": {"cost": 0.3, "max_error_deg": 0.5},
             "tuned": {"cost": 900.0, "max_error_deg": 400.0}}]
    (tmp_path / "report" / "heldout.json").write_text(json.dumps(rows))
    summary = {"folder": str(tmp_path), "states": {"COMPLETE": 10, "PRUNED": 0}, "best_cost": 1.0, "best_trial": 7,
               "default_cost": {"cost": 4.0}, "trials_with_aborted_runs": 3, "best_aborted": [],
               "abort_error_deg": 30.0}
    t = tune_outcome(summary)
    assert t["heldout_default_cost"] == pytest.approx(0.2) and t["heldout_tuned_cost"] == pytest.approx(450.025)
    assert t["heldout_lost"] == ["heldout-02"]
    assert any("pass 30 deg on held-out heldout-02" in f for f in t["flags"])
    assert any("tuned worse than the defaults" in f for f in t["flags"])
    assert not tune_outcome({**summary, "folder": str(tmp_path / "none")})["flags"]     # no held-out check: no flag
