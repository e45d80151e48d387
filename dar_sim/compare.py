"""``dar-compare``: every controller with its tuned gains on the paper's
scenario and K held-out fault scenarios; a Table-V-style report.

Fair by construction: one plant, path, torque limit, sensor and set of
faults for every controller, each with the gains dar-tune found under the
same budget and cost (checked from each tune.json; a controller without a
tune result is refused, or with ``--allow-untuned`` run on its default gains
and flagged UNTUNED). ``--tune`` first runs dar-tune for every controller
(resumable), so one command regenerates everything (docs/tuning.md)::

    dar-compare --tune --trials 300 --out results/compare

Writes report.md, compare.json and overlay plots (tracking errors, torques,
Û) per sensor (ideal, and the 4096-count encoder) into ``--out``.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import yaml

from dar_control.errors import ConfigError, DarError

PAPER = "scheme2-adaptive"                 # the paper's controller (AIFO-FTSMC, scheme 2 adaptive)
SENSORS = ("ideal", "encoder")
#: (label, unit, getter on run_metrics) of the compared figures; worst joint (max over joints) per scenario
METRICS = (
    ("phase 1 settling T_s(q)", "s", ("phases", "phase1", "settling_time_q_s")),
    ("phase 1 overshoot", "deg", ("phases", "phase1", "overshoot_deg")),
    ("phase 1 steady max |e|", "deg", ("phases", "phase1", "steady_max_error_deg")),
    ("phase 2 settling T_s(q)", "s", ("phases", "phase2", "settling_time_q_s")),
    ("phase 2 overshoot", "deg", ("phases", "phase2", "overshoot_deg")),
    ("phase 2 steady max |e|", "deg", ("phases", "phase2", "steady_max_error_deg")),
    ("fault deviation", "deg", ("fault_deviation_deg",)),
    ("recovery time", "s", ("recovery_time_s",)),
    ("final max |e| (last 1 s)", "deg", ("final_max_error_deg",)),
    ("RMS error", "deg", ("rms_error_deg",)),
    ("max |e|", "deg", ("max_error_deg",)),
    ("peak torque", "N m", ("peak_torque_nm",)),
    ("torque TV (sum of joints)", "N m", ("torque_total_variation",)),
)
COST = ("tuning cost", "-")
#: figures whose None means "never" (else: not defined for this run, e.g. a phase past its end)
NEVER_IF_NONE = ("settling_time_q_s", "recovery_time_s")


def find_tuned(folder: Path) -> dict[str, dict]:
    """controller -> (tune.json summary + its folder) of every tune result under ``folder``."""
    out = {}
    for f in sorted(Path(folder).glob("*/tune.json")):
        s = json.loads(f.read_text())
        s["folder"] = str(f.parent)
        if s["controller"] in out:
            raise ConfigError(f"two tune results for {s['controller']}: {out[s['controller']]['folder']} and {f.parent}")
        out[s["controller"]] = s
    return out


def check_fair(tuned: dict[str, dict]) -> dict:
    """The settings every tune result shares (seed, scenarios, cost, budget); ConfigError if they differ."""
    keys = ("settings", "budget_trials", "weights", "duration_s", "abort_error_deg")
    ref_name, ref = next(iter(tuned.items()))
    for name, s in tuned.items():
        for k in keys:
            a, b = s[k], ref[k]
            if k == "settings":
                a, b = ({x: y for x, y in d.items() if x != "controller"} for d in (a, b))
            if a != b:
                raise ConfigError(f"unfair comparison: {name} was tuned with {k} = {a}, {ref_name} with {b}; "
                                  "tune every controller with the same options (dar-compare --tune)")
    return {k: ref[k] for k in keys} | {"settings": {x: y for x, y in ref["settings"].items() if x != "controller"}}


def tune_outcome(s: dict) -> dict:
    """What a controller's tune bought, from its tune.json: trial states, best
    against the enqueued default gains (training cost), and the flags a reader
    must see before trusting the comparison."""
    st = s.get("states", {})
    default = (s.get("default_cost") or {}).get("cost")
    flags = []
    if default is None:
        flags.append("default gains not a complete trial")
    elif s["best_cost"] >= default:
        flags.append("best = the default gains")
    if s.get("best_aborted"):
        flags.append(f"best passes the error limit on {', '.join(s['best_aborted'])}")
    held = _heldout(s, flags)
    return {"complete": st.get("COMPLETE", 0), "pruned": st.get("PRUNED", 0),
            "charged": s.get("trials_with_aborted_runs"), "best_cost": s["best_cost"],
            "best_trial": s["best_trial"], "default_cost": default, **held, "flags": flags}


def _heldout(s: dict, flags: list[str]) -> dict:
    """The tune's own held-out check (report/heldout.json: default vs tuned
    gains, no error limit): mean cost of each, and where the tuned gains lose
    an arm (max |e| over the tune's error limit) that the defaults keep."""
    f = Path(s["folder"]) / "report" / "heldout.json"
    if not f.exists():
        return {}
    rows = json.loads(f.read_text())
    limit = s.get("abort_error_deg", 30.0)
    cost = {tag: [r[tag].get("cost") for r in rows] for tag in ("default", "tuned")}
    lost = [r["scenario"] for r in rows
            if (r["tuned"].get("cost") is None or r["tuned"]["max_error_deg"] > limit)
            and r["default"].get("cost") is not None and r["default"]["max_error_deg"] <= limit]
    mean = {tag: (float(np.mean(v)) if v and None not in v else None) for tag, v in cost.items()}
    if lost:
        flags.append(f"tuned gains pass {limit:g} deg on held-out {', '.join(lost)} where the defaults do not")
    if None not in mean.values() and mean["tuned"] > mean["default"]:
        flags.append(f"tuned worse than the defaults on the held-out scenarios (mean cost {mean['tuned']:.4g} "
                     f"against {mean['default']:.4g})")
    return {"heldout_default_cost": mean["default"], "heldout_tuned_cost": mean["tuned"], "heldout_lost": lost}


def _worst(m: dict, path: tuple) -> float | None:
    node = m
    for k in path:
        node = node.get(k) if isinstance(node, dict) else None
    if node is None:
        return None
    vals = [x for x in node if x is not None] if isinstance(node, list) else [node]
    if isinstance(node, list) and len(vals) < len(node) and path[-1] in NEVER_IF_NONE:
        return math.inf                                  # a joint that never settled / recovered
    if not vals:
        return None
    return float(sum(vals)) if path[-1] == "torque_total_variation" else float(max(vals))


def run_all(controllers, tuned, common, scenarios, sensors, *, allow_untuned: bool, progress: bool = True):
    """{sensor: {controller: [per-scenario dict]}} and the runs of the paper scenario for the plots."""
    from dar_control.analysis.metrics import run_metrics

    from .tune.objective import Evaluator

    results, runs = {}, {}
    duration = common["duration_s"] if common else None
    weights = common["weights"] if common else None
    for sensor in sensors:
        from .sensor import SensorConfig, rig_encoder

        sc = rig_encoder() if sensor == "encoder" else SensorConfig()
        results[sensor], runs[sensor] = {}, {}
        for name in controllers:
            override = None
            if name in tuned:
                override = yaml.safe_load((Path(tuned[name]["folder"]) / "best.yaml").read_text())
            elif not allow_untuned:
                raise ConfigError(f"{name} has no tune result")
            ev = Evaluator(name, scenarios, duration=duration, sensor=sc, weights=weights)
            rows = []
            for fs in scenarios:
                out, res = ev.run(fs, override, make_run=True, abort=False)
                row = {"scenario": fs.name, "status": out.status, "cost": out.cost}
                if res.run is not None and out.cost is not None:
                    m = run_metrics(res.run)
                    row["metrics"] = {label: _worst(m, path) for label, _, path in METRICS}
                    if fs.name == "paper":
                        runs[sensor][name] = res.run
                rows.append(row)
            results[sensor][name] = rows
            if progress:
                print(f"  {sensor:7s} {name:18s} {sum(r['cost'] is not None for r in rows)}/{len(rows)} runs ok",
                      file=sys.stderr)
    return results, runs


_DIVERGED = "diverged"


def _stats(vals: list) -> dict:
    """mean ± sd of the finite values; counts of never (inf), diverged runs and undefined (None) figures."""
    ok = [v for v in vals if isinstance(v, float) and math.isfinite(v)]
    return {"mean": float(np.mean(ok)) if ok else None, "sd": float(np.std(ok, ddof=1)) if len(ok) > 1 else None,
            "n": len(ok), "never": sum(1 for v in vals if isinstance(v, float) and math.isinf(v)),
            "diverged": sum(1 for v in vals if v == _DIVERGED), "undefined": sum(1 for v in vals if v is None)}


def aggregate(rows: list[dict], held: bool) -> dict:
    sel = [r for r in rows if (r["scenario"] != "paper") == held]
    out = {}
    for label, _, _ in METRICS:
        out[label] = _stats([r["metrics"][label] if "metrics" in r else _DIVERGED for r in sel])
    out[COST[0]] = _stats([_DIVERGED if r["cost"] is None else r["cost"] for r in sel])
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="dar-compare", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tuned", default=None, metavar="DIR",
                   help="folder of dar-tune results, one subfolder per controller (default: <out>/tune)")
    p.add_argument("--out", default="results/compare", metavar="DIR", help="report folder (default: %(default)s)")
    p.add_argument("--controllers", default=None, metavar="A,B,...", help="default: every controller")
    p.add_argument("--held-out", type=int, default=None, metavar="K",
                   help="held-out fault scenarios (default: the tune results' number)")
    p.add_argument("--sensors", default="ideal,encoder", help="ideal, encoder or both (default: %(default)s)")
    p.add_argument("--allow-untuned", action="store_true",
                   help="run controllers without a tune result on their default gains, flagged UNTUNED")
    p.add_argument("--tune", action="store_true", help="first run dar-tune for every controller into <tuned>/<name> "
                   "(resumes what is there), with the options below")
    p.add_argument("--trials", type=int, default=300, help="--tune: trials per controller (default: %(default)s)")
    p.add_argument("--scenarios", type=int, default=7, help="--tune: random training scenarios (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="--tune: seed (default: %(default)s)")
    p.add_argument("--duration", type=float, default=None,
                   help="--tune: simulated time per run [s] (default: the whole path, 10 s)")
    p.add_argument("--jobs", type=int, default=0, help="--tune: worker processes (default: every CPU)")
    a = p.parse_args(argv)
    try:
        return _main(a)
    except DarError as exc:
        print(f"dar-compare: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\ndar-compare: interrupted (tune studies are kept; rerun to resume)", file=sys.stderr)
        return 130


def _main(a) -> int:
    from .compare_report import write_report
    from .scenario import RunOptions, build_scenario
    from .tune.objective import controller_names
    from .tune.scenarios import scenario_sets

    out = Path(a.out)
    tuned_dir = Path(a.tuned) if a.tuned else out / "tune"
    names = list(controller_names())
    controllers = [c.strip() for c in a.controllers.split(",")] if a.controllers else names
    unknown = [c for c in controllers if c not in names]
    if unknown:
        raise ConfigError(f"--controllers: {unknown} unknown; allowed {names}")
    sensors = [s.strip() for s in a.sensors.split(",") if s.strip()]
    if not sensors or set(sensors) - set(SENSORS):
        raise ConfigError(f"--sensors = {a.sensors!r}; allowed a comma list of {list(SENSORS)}")
    if a.tune:
        _tune_all(controllers, tuned_dir, a)
    tuned = {k: v for k, v in find_tuned(tuned_dir).items() if k in controllers} if tuned_dir.exists() else {}
    untuned = [c for c in controllers if c not in tuned]
    if untuned and not a.allow_untuned:
        raise ConfigError(f"no controller untuned: {untuned} have no tune result under {tuned_dir} "
                          f"(run dar-compare --tune, or dar-tune --controller NAME --out {tuned_dir}/NAME; "
                          "--allow-untuned flags them instead)")
    common = check_fair(tuned) if tuned else None
    seed = common["settings"]["seed"] if common else a.seed
    n_random = common["settings"]["n_random"] if common else a.scenarios
    k = a.held_out if a.held_out is not None else (next(iter(tuned.values())).get("n_heldout")
                                                   if tuned else None) or 8
    base = build_scenario(RunOptions(duration=common["duration_s"] if common else a.duration))
    train, held = scenario_sets(seed, n_random, k, base.duration, base.faults)
    scenarios = [train[0], *held]
    results, runs = run_all(controllers, tuned, common, scenarios, sensors, allow_untuned=a.allow_untuned)
    summary = {"schema": "dar_aifo.compare/1", "controllers": controllers, "untuned": untuned, "fair": common,
               "budget_trials": {c: tuned[c]["finished_trials"] for c in tuned},
               "tuning": {c: tune_outcome(tuned[c]) for c in tuned},
               "scenarios": [{"name": s.name, "faults": s.describe(), "summary": s.summary()} for s in scenarios],
               "sensors": sensors, "results": results,
               "aggregate": {s: {c: {"paper": aggregate(results[s][c], False), "heldout": aggregate(results[s][c], True)}
                                 for c in controllers} for s in sensors}}
    files = write_report(summary, runs, out)
    print(f"report: {files['report.md']}")
    return 0


def _tune_all(controllers, tuned_dir: Path, a) -> None:
    from .tune.runner import tune
    from .tune.study import TuneConfig

    for name in controllers:
        print(f"dar-compare: tuning {name} ({a.trials} trials)", file=sys.stderr)
        res = tune(TuneConfig(controller=name, out=str(tuned_dir / name), trials=a.trials, jobs=a.jobs, seed=a.seed,
                              n_random=a.scenarios, n_heldout=a.held_out or 8, duration=a.duration))
        print(f"dar-compare: {name}: best cost {res['best_cost']:.4g} after {res['finished_trials']} trials",
              file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
