"""dar-analyze (dar_control.analysis.cli/report/plots) and sweeps (dar_sim.sweep) on
bags written by write_run from short offline runs. The metric functions
themselves are tested in test_metrics.py; here: the report says the same
numbers as the session, covers every joint and phase, draws real pictures,
refuses to overwrite, survives a truncated bag and never needs rclpy."""
from __future__ import annotations

import csv
import io
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from matplotlib import image as mpimg

from dar_control.analysis import plots
from dar_control.analysis.cli import main as analyze
from dar_control.analysis.metrics import run_metrics
from dar_control.analysis.report import EXTRA_ROWS, SCHEMA, auto_labels
from dar_control.analysis.table import PHASE_ROWS, RUN_ROWS
from dar_control.recording.run_io import load_run, write_run
from dar_sim.offline import run_offline
from dar_sim.scenario import RunOptions, build_scenario
from dar_sim.sweep import SweepError, parse_sweep, run_sweep, value_label

ALPHAS = (0.9, 0.95)
DURATION = 3.5          # reaches phase 2 (from 3 s), so both phases have numbers
JOINTS = ["q1", "q2", "q3", "q4"]
PHASES = ("phase1", "phase2")


def _json(x):
    return json.loads(json.dumps(x))


@pytest.fixture(scope="module")
def runs():
    return {a: run_offline(build_scenario(RunOptions(alpha=a, duration=DURATION))).run for a in ALPHAS}


@pytest.fixture(scope="module")
def bags(runs, tmp_path_factory):
    d = tmp_path_factory.mktemp("bags")
    return [write_run(runs[a], d / f"alpha{a}", config=runs[a].meta) for a in ALPHAS]


@pytest.fixture(scope="module")
def report(bags, tmp_path_factory):
    """dar-analyze over both bags, plots included: over 3 s, so the tests using it are marked slow."""
    out = tmp_path_factory.mktemp("rep") / "report"
    assert analyze([str(b) for b in bags] + ["--out", str(out)]) == 0
    return out


@pytest.mark.slow
def test_metrics_json_is_run_metrics_of_the_bag_and_of_the_session(report, bags, runs):
    doc = json.loads((report / "metrics.json").read_text())
    assert doc["schema"] == SCHEMA and len(doc["runs"]) == len(bags)
    for entry, bag, a in zip(doc["runs"], bags, ALPHAS):
        expected = _json(run_metrics(load_run(bag)))
        assert {k: entry[k] for k in expected} == expected
        assert {k: entry[k] for k in expected} == _json(run_metrics(runs[a]))   # the same numbers as the run
        assert entry["label"] == f"alpha={a}" and entry["source"] == str(bag)
        assert entry["config"]["alpha"] == a and entry["load_warnings"] == []


@pytest.mark.slow
def test_tables_have_every_joint_phase_and_run(report):
    labels = [f"alpha={a}" for a in ALPHAS]
    rows = list(csv.reader(io.StringIO((report / "metrics.csv").read_text())))
    assert rows[0] == ["phase", "metric", "run", *JOINTS]
    have = {(r[0], r[1], r[2]) for r in rows[1:]}
    for lab in labels:
        for phase in PHASES:
            for key in [k for k, _, _ in PHASE_ROWS] + [k for k, _, _ in EXTRA_ROWS]:
                assert (phase, key, lab) in have, (phase, key, lab)
        for key, _, _ in RUN_ROWS:
            assert ("run", key, lab) in have
    assert all(len(r) == 3 + len(JOINTS) for r in rows[1:])
    paper = [r for r in rows if r[2].startswith("Table V")]
    assert {(r[0], r[1]) for r in paper} >= {("phase1", "settling_time_q_s"), ("phase2", "overshoot_deg"),
                                             ("phase1", "steady_max_error_deg")}
    md = (report / "metrics.md").read_text()
    for section in ("First phase", "Second phase", "Whole run", "IAE", "ITAE", "Settling time of q",
                    "Recovery time", "Steady max \\|e\\|, last 1 s", "Residual e p-p", "NOT COMPARABLE",
                    "the old 'steady error'"):
        assert section in md, section
    header = md.splitlines()[2]
    for lab in labels:
        for j in JOINTS:
            assert f"{lab} {j}" in header
    # a number in the markdown is the JSON's, rounded
    doc = json.loads((report / "metrics.json").read_text())
    st = doc["runs"][0]["phases"]["phase1"]["settling_time_s"]
    line = next(x for x in md.splitlines() if x.startswith("| Settling time of q"))
    assert line.split("|")[2:6] == [f" {v:.3f} " for v in st]
    sm = doc["runs"][0]["phases"]["phase1"]["steady_max_error_deg"]
    line = next(x for x in md.splitlines() if x.startswith("| Steady max"))
    assert line.split("\\|")[-1].split("|")[1:5] == [f" {v:.3f} " for v in sm]


def _colour_pixels(img: np.ndarray, rgb) -> int:
    return int(np.count_nonzero(np.all(np.abs(img[..., :3] - np.array(rgb)) < 0.06, axis=-1)))


@pytest.mark.slow
@pytest.mark.parametrize("stem", plots.FIGURES)
def test_figures_are_real_pictures(report, stem):
    img = mpimg.imread(report / f"{stem}.png")
    h, w = img.shape[:2]
    assert w >= 800 and h >= 400
    assert float(img[..., :3].std()) > 0.05          # not blank
    # the runs are drawn in their tab10 colours (blue, orange; the second may hide the first)
    drawn = _colour_pixels(img, (0.122, 0.467, 0.706)) + _colour_pixels(img, (1.0, 0.498, 0.055))
    assert drawn > 500, f"{drawn} pixels of the run colours"


@pytest.mark.slow
def test_report_md_puts_tables_and_figures_together(report):
    md = (report / "report.md").read_text()
    assert "## Table V metrics" in md and "Fig. 20" in md and "Figs. 18-19" in md
    for stem in plots.FIGURES:
        assert f"({stem}.png)" in md


def test_refuses_to_overwrite(bags, tmp_path, capsys):
    out = tmp_path / "out"
    assert analyze([str(bags[0]), "--out", str(out), "--no-figures"]) == 0
    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    assert analyze([str(bags[0]), "--out", str(out), "--no-figures"]) == 2
    assert "exists already, not overwriting" in capsys.readouterr().err
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == before
    assert analyze([str(bags[0]), "--out", str(out), "--no-figures", "--overwrite", "--labels", "only"]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    assert [e["label"] for e in doc["runs"]] == ["only"]
    assert not list(out.glob("*.png"))


def test_bad_arguments(bags, tmp_path, capsys):
    assert analyze([str(bags[0]), str(bags[1]), "--out", str(tmp_path / "a"), "--labels", "x"]) == 2
    assert "one label per bag" in capsys.readouterr().err
    assert analyze([str(tmp_path / "nope"), "--out", str(tmp_path / "b")]) == 2
    assert "does not exist" in capsys.readouterr().err


@pytest.mark.slow
def test_truncated_bag_warns_and_still_reports(runs, tmp_path, capsys):
    full = write_run(runs[0.95], tmp_path / "full", config=runs[0.95].meta, chunk_size=16 * 1024)
    cut = tmp_path / "cut"
    cut.mkdir()
    data = next(full.glob("*.mcap")).read_bytes()
    (cut / "cut_0.mcap").write_bytes(data[:int(len(data) * 0.5)])   # no footer, no metadata.yaml
    out = tmp_path / "out"
    assert analyze([str(cut), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "TruncatedBagWarning" in err and "TruncatedRunWarning" in err
    entry = json.loads((out / "metrics.json").read_text())["runs"][0]
    assert entry["load_warnings"] and 0 < entry["n_samples"] < runs[0.95].n_samples
    assert entry["phases"]["phase1"]["rms_error_deg"][0] is not None   # as far as it goes
    assert "## Warnings" in (out / "report.md").read_text()
    for stem in plots.FIGURES:
        assert (out / f"{stem}.png").stat().st_size > 10_000


@pytest.mark.slow
def test_analysis_never_imports_rclpy(bags, tmp_path):
    code = ("import sys; sys.modules['rclpy'] = None\n"   # any `import rclpy` now raises ImportError
            "from dar_control.analysis.cli import main\n"
            f"rc = main([{str(bags[0])!r}, '--out', {str(tmp_path / 'o')!r}])\n"
            "assert not any(m.startswith('rclpy.') for m in sys.modules), 'rclpy submodule imported'\n"
            "sys.exit(rc)\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                         env={**os.environ, "MPLBACKEND": "Agg"})
    assert res.returncode == 0, res.stderr


def test_auto_labels_name_what_differs():
    base = {"controller": "scheme2-adaptive", "alpha": 0.95, "fault_spec": "paper"}
    assert auto_labels([base], ["b"]) == ["scheme2-adaptive alpha=0.95 faults=paper"]
    assert auto_labels([base, {**base, "controller": "scheme1-adaptive"}], ["a", "b"]) == \
        ["scheme2-adaptive", "scheme1-adaptive"]
    assert auto_labels([base, base], ["a", "b"]) == [f"{auto_labels([base], ['x'])[0]} ({n})" for n in "ab"]


def test_uncertainty_figure_says_when_u_is_missing(runs, bags):
    from_bag = plots.uncertainty([("bag", load_run(bags[0]))])
    assert "not recorded" in " ".join(t.get_text() for t in from_bag.texts)
    assert len(from_bag.axes) == 4
    simulated = plots.uncertainty([("sim", runs[0.9])])
    assert len(simulated.axes) == 8                       # U and U - Û column


# ----------------------------------------------------------------- sweeps
@pytest.mark.parametrize("spec, expected", [
    ("alpha=0.8,0.9,0.95", ("alpha", (0.8, 0.9, 0.95))),
    ("controller=scheme1-adaptive,scheme2-adaptive", ("controller", ("scheme1-adaptive", "scheme2-adaptive"))),
    ("controller=scheme2-robust,scheme2-adaptive", ("controller", ("scheme2-robust", "scheme2-adaptive"))),
    ("faults=paper,none", ("faults", ("paper", "none"))),
    ("arc_angle=30,45", ("arc_angle_deg", (30.0, 45.0))),
])
def test_parse_sweep(spec, expected):
    assert parse_sweep(spec) == expected


@pytest.mark.parametrize("spec, match", [
    ("gamma=1,2", "unknown; allowed"),
    ("alpha=0.8,1.2", r"alpha = 1.2 is out of range; allowed \(0.0, 1.0\)"),
    ("alpha=0.8,x", "'x' is not a number"),
    ("controller=scheme3", "'scheme3' is not allowed"),
    ("faults=paper,missing.yaml", "allowed paper, none or an existing YAML file"),
    ("alpha=", "empty value"),
    ("alpha=0.8,,0.9", "empty value"),
    ("alpha=0.9,0.9", "repeats"),
    ("alpha", "PARAM=V1,V2"),
])
def test_parse_sweep_errors(spec, match):
    with pytest.raises(SweepError, match=match):
        parse_sweep(spec)


def test_value_labels():
    assert value_label("alpha", 0.8) == "alpha=0.8"
    assert value_label("controller", "scheme1-robust") == "scheme1-robust"
    assert value_label("faults", "/x/y/motor.yaml") == "faults=motor"


@pytest.mark.slow
def test_run_sweep_records_bags_and_reports(tmp_path):
    out = tmp_path / "sweep"
    res = run_sweep("alpha", ["0.9", "0.95"], base=RunOptions(duration=1.0), out_dir=out, workers=2,
                    progress=False)
    assert [b.name for b in res.bags] == ["alpha=0.9", "alpha=0.95"] and all(b.is_dir() for b in res.bags)
    doc = json.loads((out / "report" / "metrics.json").read_text())
    assert [e["label"] for e in doc["runs"]] == ["alpha=0.9", "alpha=0.95"]
    assert [e["config"]["alpha"] for e in doc["runs"]] == [0.9, 0.95]
    for entry, bag in zip(doc["runs"], res.bags):      # the report is the bags' numbers
        expected = _json(run_metrics(load_run(bag)))
        assert {k: entry[k] for k in expected} == expected
    assert all(r.run.U_true is not None for r in res.report.runs)   # U from the simulation for Fig. 20
    assert (out / "report" / "report.md").is_file()
    with pytest.raises(SweepError, match="exists already"):
        run_sweep("alpha", [0.9], base=RunOptions(duration=1.0), out_dir=out, progress=False)
    with pytest.raises(SweepError, match="mode"):
        run_sweep("alpha", [0.9], out_dir=tmp_path / "m", mode="hardware", progress=False)
    with pytest.raises(SweepError, match="unknown"):
        run_sweep("beta", [1.0], out_dir=tmp_path / "u", progress=False)


def test_extra_rows_read_run_metrics_phase_keys(runs):
    """The supplementary table reads run_metrics' phase entries; a rename there must fail here."""
    assert {k for k, _, _ in EXTRA_ROWS} <= set(run_metrics(runs[0.9])["phases"]["phase1"])


def _status_bag(path, msgs):
    """A bag with ``msgs`` (Float64MultiArray) on /dar/bridge_status, 100 ms apart."""
    from dar_control.recording import layout
    from dar_control.recording.bag import BagWriter

    with BagWriter(path, config={}) as bag:
        bag.add_topic(layout.BRIDGE_STATUS, layout.TOPIC_TYPES[layout.BRIDGE_STATUS])
        for i, msg in enumerate(msgs):
            bag.write_message(layout.BRIDGE_STATUS, msg, (i + 1) * 100_000_000)
    return path


def _bridge_bag(path, rows):
    """/dar/bridge_status rows (dicts of BRIDGE_STATUS_FIELDS) as the bridge publishes them."""
    from dar_control.hardware.bridge_core import BRIDGE_STATUS_FIELDS
    from dar_control.recording import msgdefs

    return _status_bag(path, [msgdefs.float64_multiarray([r.get(f, 0.0) for f in BRIDGE_STATUS_FIELDS],
                                                         [("field", BRIDGE_STATUS_FIELDS)]) for r in rows])


def test_link_health_reads_the_bridge_status_of_active_windows(tmp_path, bags):
    import math

    from dar_control.analysis.link import health_dict, link_health
    from dar_control.errors import DomainError
    from dar_control.recording import msgdefs

    rows = [dict(stamp=0.1 * k, state=2 if 2 <= k < 12 else 1, state_rate_hz=1000.0,
                 command_rate_hz=(300.0 if k < 7 else 990.0) if 2 <= k < 12 else 50.0,
                 rtt_us_p50=800.0 + k, rtt_us_p99=math.nan if k == 3 else 2000.0) for k in range(14)]
    h = link_health(_bridge_bag(tmp_path / "a", rows))
    # the ACTIVE windows only: k = 2..11, commands 300 x5 and 990 x5
    assert h.command_rate_hz == pytest.approx(645.0) and h.state_rate_hz == 1000.0
    assert h.rtt_us_p50 == pytest.approx(806.5) and h.rtt_us_p99 == 2000.0     # NaN windows skipped
    assert h.active_s == pytest.approx(1.0)
    nan_rtt = link_health(_bridge_bag(tmp_path / "b", [dict(r, rtt_us_p50=math.nan) for r in rows]))
    assert health_dict(nan_rtt)["rtt_us_p50"] is None and health_dict(h)["command_rate_hz"] == pytest.approx(645.0)
    assert link_health(_bridge_bag(tmp_path / "c", [dict(r, state=1) for r in rows])) is None
    assert link_health(bags[0]) is None          # a simulated plant's recording has no link
    with pytest.raises(DomainError, match="bridge status layout"):
        link_health(_status_bag(tmp_path / "d", [msgdefs.float64_multiarray([1.0, 2.0], ["x"])]))


@pytest.mark.slow
def test_report_shows_the_link_of_runs_through_the_bridge(tmp_path, runs):
    """A run recorded through the myRIO bridge gets its link figures in
    metrics.json and report.md, and the link_status figure; others do not."""
    from dar_control.analysis.report import LoadedRun, write_report

    rows = [dict(stamp=0.1 * k, state=2 if k >= 2 else 1, state_rate_hz=1000.0, command_rate_hz=400.0,
                 rtt_us_p50=1500.0, rtt_us_p99=6000.0) for k in range(20)]
    bridge = _bridge_bag(tmp_path / "rig", rows)
    rep = write_report([LoadedRun("rig", runs[0.95], source=str(bridge)), LoadedRun("sim", runs[0.9])],
                       tmp_path / "out", figures=True)
    doc = json.loads((tmp_path / "out" / "metrics.json").read_text())
    by = {e["label"]: e for e in doc["runs"]}
    assert by["rig"]["link"]["command_rate_hz"] == 400.0 and by["rig"]["link"]["rtt_us_p99"] == 6000.0
    assert "link" not in by["sim"]
    md = (tmp_path / "out" / "report.md").read_text()
    assert "## myRIO link" in md and "| rig | 1000 | 400 | 1500 | 6000 | 1.8 |" in md
    img = mpimg.imread(rep.files["link_status"])
    assert img.shape[0] > 300 and img.std() > 0.01        # drawn, not blank
