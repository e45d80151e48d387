"""dar-tune's flow: open (or resume) the study, run the workers, write the result.

Output folder (``--out``)::

    study.journal      the Optuna study (unless --storage points elsewhere)
    best.yaml          the best gains as a ``dar-sim --params`` file
    tune.json          settings, budget, counts, best cost, scenarios
    report/history.png the optimisation history
    report/heldout.md  tuned vs default gains on held-out scenarios (and .json)
"""
from __future__ import annotations

import datetime as _dt
import json
import math
from pathlib import Path

import numpy as np
import yaml

from dar_control.errors import ConfigError

from ..scenario import RunOptions, build_scenario
from .objective import Evaluator, check_controller
from .scenarios import scenario_sets
from .space import default_view, load_space, lookup
from .study import TuneConfig, count, open_study, run_workers, work_done


def build_evaluator(cfg: TuneConfig, held_out: bool = False):
    """(Evaluator over the training scenarios, or the held-out ones; Space)."""
    check_controller(cfg.controller)
    base = build_scenario(RunOptions(controller=cfg.controller, duration=cfg.duration))
    space = load_space(cfg.controller, base.data, cfg.space_file)
    weights = {**space.weights, **cfg.weights}
    train, held = scenario_sets(cfg.seed, cfg.n_random, cfg.n_heldout, base.duration, base.faults)
    ev = Evaluator(cfg.controller, held if held_out else train, duration=cfg.duration, sensor=cfg.sensor(),
                   weights=weights, abort_error_deg=space.abort_error_deg)
    return ev, space


def default_values(ev: Evaluator, space) -> dict:
    """path -> the scenario's (paper / config) value of every tuned parameter."""
    view = default_view(ev.data)
    return {p.path: lookup(view, p.path) for p in space.params}


def tune(cfg: TuneConfig, *, progress: bool = True, report: bool = True) -> dict:
    """Run (or resume) the study to ``cfg.trials`` finished trials; write the result files."""
    if cfg.trials < 1:
        raise ConfigError(f"trials = {cfg.trials} is out of range; allowed >= 1")
    if cfg.jobs < 0:
        raise ConfigError(f"jobs = {cfg.jobs} is out of range; allowed >= 0 (0: every CPU)")
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    ev, space = build_evaluator(cfg)
    study = open_study(cfg, space, space.point(default_values(ev, space)))
    before = count(study)
    info = {"already_finished": before}
    if before < cfg.trials:
        info.update(run_workers(cfg, progress=progress))
    study = open_study(cfg, space, None)
    return finish(cfg, study, ev, space, info, report=report)


def finish(cfg: TuneConfig, study, ev: Evaluator, space, info: dict, *, report: bool = True) -> dict:
    from optuna.trial import TrialState

    states = {s: len(study.get_trials(deepcopy=False, states=(getattr(TrialState, s),)))
              for s in ("COMPLETE", "PRUNED", "FAIL", "RUNNING")}
    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if not complete:
        raise ConfigError(f"no trial of study {cfg.name!r} completed ({states}); widen the search space "
                          "(pruned: a plant divergence, a non-finite input or gains the controller refuses)")
    best = study.best_trial
    aborted = sum(1 for t in complete if t.user_attrs.get("aborted"))
    override = space.suggest(_Fixed(best.params))
    out = Path(cfg.out)
    _write_best(out / "best.yaml", cfg, best, override, sum(states[s] for s in ("COMPLETE", "PRUNED")))
    # ev trains on the paper's faults first (its base scenario carries none: each set applies its own)
    train, held = scenario_sets(cfg.seed, cfg.n_random, cfg.n_heldout, ev.base.duration, ev.fault_sets[0].faults)
    runs_total, sim_total = work_done(study)          # runs and simulated time of every finished trial
    summary = {
        "schema": "dar_aifo.tune/1",
        "controller": cfg.controller, "study": cfg.name, "storage": cfg.storage_url,
        "budget_trials": cfg.trials, "n_heldout": cfg.n_heldout, "finished_trials": states["COMPLETE"] + states["PRUNED"], "states": states,
        "trials_with_aborted_runs": aborted, "best_aborted": best.user_attrs.get("aborted", []),
        "runs_total": runs_total, "simulated_s_total": sim_total,
        "best_trial": best.number, "best_cost": best.value, "best_params_file": "best.yaml", "best_override": override,
        "default_cost": _default_cost(study), "settings": cfg.fingerprint(), "sampler": cfg.sampler,
        "pruner": cfg.pruner, "weights": ev.weights, "abort_error_deg": space.abort_error_deg,
        "space_file": space.source, "space": [vars(p) for p in space.params],
        "duration_s": ev.base.duration, "sensor": "encoder" if cfg.encoder else "ideal",
        "training_scenarios": [{"name": s.name, "faults": s.describe()} for s in train],
        "heldout_scenarios": [{"name": s.name, "faults": s.describe()} for s in held],
        "run": {k: v for k, v in info.items() if k != "errors"}, "errors": info.get("errors", [])[:20],
        "written": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }
    if report:
        from .report import write_report

        summary["report"] = write_report(cfg, study, space, override, out / "report")
    (out / "tune.json").write_text(json.dumps(summary, indent=2, allow_nan=False, default=_json))
    return summary


class _Fixed:
    """A stand-in trial that returns stored values (best params -> override mapping)."""

    def __init__(self, params: dict):
        self.params = params

    def suggest_float(self, name, low, high, log=False):
        return float(self.params[name])

    def suggest_int(self, name, low, high, log=False):
        return int(self.params[name])


def _default_cost(study):
    for t in study.trials:
        if t.user_attrs.get("default_gains"):
            return {"trial": t.number, "state": t.state.name, "cost": t.value}
    return None


def _write_best(path: Path, cfg: TuneConfig, best, override: dict, finished: int) -> None:
    head = (f"# dar-tune result: {cfg.controller}, best of {finished} finished trials (trial {best.number}, "
            f"cost {best.value:.6g}).\n# Study {cfg.name!r} in {cfg.storage_url}; settings in tune.json.\n"
            f"# Use: dar-sim --controller {cfg.controller} --params {path}\n")
    path.write_text(head + yaml.safe_dump(override, sort_keys=False, default_flow_style=None))


def _json(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    raise TypeError(f"not JSON: {type(x).__name__}")
