"""``dar-tune``: tune alpha and the gains of a controller with Optuna.

The cost is a weighted sum of error integrals, the fault deviation, the
torque total variation and a saturation penalty, averaged over the paper's
fault scenario plus N random ones (docs/tuning.md). The study is stored in
the output folder: Ctrl-C stops it, the same command resumes it; --storage
URL shares one study between machines. The result, best.yaml, is a
``dar-sim --params`` file; report/ holds the history plot and tuned vs
default gains on held-out scenarios.
"""
from __future__ import annotations

import argparse
import sys

from dar_control.errors import DarError


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dar-tune", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--controller", default="scheme2-adaptive",
                   help="controller to tune (dar-sim --list-controllers) (default: %(default)s)")
    p.add_argument("--out", default=None, metavar="DIR", help="output folder (default: tune/<controller>)")
    p.add_argument("--trials", type=int, default=300,
                   help="finished trials of the study in total, across runs and workers (default: %(default)s)")
    p.add_argument("--jobs", type=int, default=0, help="worker processes on this machine (default: every CPU)")
    p.add_argument("--scenarios", type=int, default=7, metavar="N",
                   help="random fault scenarios beside the paper's (default: %(default)s)")
    p.add_argument("--held-out", type=int, default=8, metavar="K",
                   help="held-out random fault scenarios of the report (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="seed of the scenarios and the sampler (default: %(default)s)")
    p.add_argument("--duration", type=float, default=None, help="simulated time per run [s] (default: the whole path)")
    p.add_argument("--encoder", action="store_true", help="tune with the 4096-count encoder model")
    p.add_argument("--sampler", choices=("tpe", "cmaes", "random"), default="tpe",
                   help="Optuna sampler (default: %(default)s)")
    p.add_argument("--pruner", choices=("none", "median"), default="none",
                   help="stop unpromising trials after each scenario (default: %(default)s; diverged runs are "
                        "always pruned)")
    p.add_argument("--storage", default=None, metavar="URL",
                   help="Optuna storage: an RDB URL (sqlite:///f.db, postgresql://...) shared by several machines, "
                        "or a journal file path (default: <out>/study.journal)")
    p.add_argument("--study-name", default=None, help="study name in the storage (default: dar-tune-<controller>)")
    p.add_argument("--space", default=None, metavar="FILE", help="search spaces YAML (default: config/tune_spaces.yaml)")
    p.add_argument("--weights", default="", metavar="TERM=W,...",
                   help="override cost weights (terms: iae, ise, fault, final, tv, sat)")
    p.add_argument("--no-report", action="store_true", help="skip the plot and the held-out comparison")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def config_from_args(a: argparse.Namespace):
    from .space import parse_weights
    from .study import TuneConfig

    return TuneConfig(controller=a.controller, out=a.out or f"tune/{a.controller}", trials=a.trials, jobs=a.jobs,
                      seed=a.seed, n_random=a.scenarios, n_heldout=a.held_out, duration=a.duration, encoder=a.encoder,
                      sampler=a.sampler, pruner=a.pruner, storage=a.storage, study_name=a.study_name,
                      space_file=a.space, weights=parse_weights(a.weights, {}))


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    import optuna

    from .runner import tune

    optuna.logging.set_verbosity(optuna.logging.WARNING)

    try:
        cfg = config_from_args(a)
        res = tune(cfg, progress=not a.no_progress, report=not a.no_report)
    except DarError as exc:
        print(f"dar-tune: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\ndar-tune: interrupted; the study is kept in {cfg.storage_url}: rerun the same command to resume",
              file=sys.stderr)
        return 130
    run = res["run"]
    print(f"{res['controller']}: {res['finished_trials']} finished trials ({res['states']['PRUNED']} pruned, "
          f"{res['trials_with_aborted_runs']} charged for a run stopped at the error limit) of "
          f"{res['budget_trials']}; best cost {res['best_cost']:.5g} (trial {res['best_trial']})"
          + (f"; default gains {res['default_cost']['cost']:.5g}" if res.get("default_cost") and
             res["default_cost"]["cost"] is not None else ""))
    if res["best_aborted"]:
        print(f"dar-tune: warning: the best trial's runs on {', '.join(res['best_aborted'])} passed the error limit "
              f"({res['abort_error_deg']:g} deg): no trial kept every training scenario stable", file=sys.stderr)
    if "wall_s" in run:
        runs = (f" ({run['new_runs']} runs, {run['new_sim_s']:.0f} s simulated, {run['new_runs'] / run['wall_s']:.1f} "
                "runs/s)" if run.get("new_runs") and run["wall_s"] > 0 else "")
        print(f"this run: {run['new_trials']} trials in {run['wall_s']:.1f} s on {run['jobs']} worker processes{runs}")
    print(f"best gains: {cfg.out}/best.yaml (dar-sim --controller {cfg.controller} --params {cfg.out}/best.yaml)")
    if "report" in res:
        print(f"report: {res['report']['heldout.md']}, {res['report']['history.png']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
