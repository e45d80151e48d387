"""The Optuna study of dar-tune: storage, worker processes, budget, resume.

* Storage: Optuna's journal file ``<out>/study.journal`` by default (safe for
  several processes on one machine); ``--storage URL`` any Optuna RDB URL
  (``sqlite:///``, ``postgresql://``, ``mysql://``) so that workers on several
  machines share one study (Optuna's distributed mode: every worker asks the
  storage for its next trial), or a path to another journal file.
* Budget: ``trials`` is the study's total of finished (complete or pruned)
  trials, counted across every worker and every run of the command: a rerun
  of an interrupted command completes the same study; a larger ``trials``
  extends it. The study remembers its settings (controller, scenarios,
  cost) and refuses to mix in trials of other settings.
* Workers are processes (``jobs``, default: every CPU). Ctrl-C stops them
  between two runs (the trial in progress is stored as FAIL, not counted).
"""
from __future__ import annotations

import json
import multiprocessing as mp
import os
import signal
import socket
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from dar_control.errors import ConfigError

from ..sensor import SensorConfig, rig_encoder

FINISHED = ("COMPLETE", "PRUNED")


@dataclass(frozen=True)
class TuneConfig:
    controller: str
    out: str
    trials: int = 300
    jobs: int = 0                      # 0: os.cpu_count()
    seed: int = 0
    n_random: int = 7                  # random fault scenarios beside the paper's
    n_heldout: int = 8
    duration: float | None = None      # None: the whole path (10 s)
    encoder: bool = False
    sampler: str = "tpe"
    pruner: str = "none"               # none | median
    storage: str | None = None
    study_name: str | None = None
    space_file: str | None = None
    weights: dict = field(default_factory=dict)   # overrides of the space file's cost weights

    def sensor(self) -> SensorConfig:
        return rig_encoder() if self.encoder else SensorConfig()

    @property
    def name(self) -> str:
        return self.study_name or f"dar-tune-{self.controller}"

    @property
    def storage_url(self) -> str:
        return self.storage or str(Path(self.out) / "study.journal")

    def fingerprint(self) -> dict:
        """What makes two runs the same study (budget, jobs, storage may differ)."""
        return {"controller": self.controller, "seed": self.seed, "n_random": self.n_random,
                "duration": self.duration, "encoder": self.sensor.filter if self.encoder else False,
                "space_file": self.space_file,
                "weights": dict(sorted(self.weights.items()))}


def make_storage(url: str):
    import optuna

    if "://" in url:
        kw = {"connect_args": {"timeout": 60}} if url.startswith("sqlite") else {}
        return optuna.storages.RDBStorage(url, engine_kwargs=kw, heartbeat_interval=20, grace_period=120)
    from optuna.storages.journal import JournalFileBackend

    Path(url).parent.mkdir(parents=True, exist_ok=True)
    return optuna.storages.JournalStorage(JournalFileBackend(url))


def make_sampler(name: str, seed: int):
    import optuna

    if name == "tpe":
        return optuna.samplers.TPESampler(seed=seed, n_startup_trials=20)
    if name == "cmaes":
        return optuna.samplers.CmaEsSampler(seed=seed, n_startup_trials=10, warn_independent_sampling=False)
    if name == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    raise ConfigError(f"sampler = {name!r} is unknown; allowed ['cmaes', 'random', 'tpe']")


def make_pruner(name: str):
    import optuna

    if name == "none":
        return optuna.pruners.NopPruner()
    if name == "median":
        return optuna.pruners.MedianPruner(n_startup_trials=20, n_warmup_steps=1)
    raise ConfigError(f"pruner = {name!r} is unknown; allowed ['median', 'none']")


def count(study, states=FINISHED) -> int:
    return len(study.get_trials(deepcopy=False, states=_states(states)))


def open_study(cfg: TuneConfig, space, default_point: dict | None):
    """Create or load the study; check it was made with the same settings."""
    import optuna

    study = _retry_first_contact(lambda: optuna.create_study(
        study_name=cfg.name, storage=make_storage(cfg.storage_url), direction="minimize", load_if_exists=True))
    fp = json.loads(json.dumps(cfg.fingerprint()))
    have = study.user_attrs.get("settings")
    if have is None:
        study.set_user_attr("settings", fp)
        study.set_user_attr("space", [asdict(p) for p in space.params])
        if default_point is not None and not study.trials:
            study.enqueue_trial(default_point, user_attrs={"default_gains": True})
    elif have != fp:
        diff = sorted(k for k in set(fp) | set(have) if fp.get(k) != have.get(k))
        raise ConfigError(f"study {cfg.name!r} in {cfg.storage_url} was made with other settings ({', '.join(diff)}: "
                          f"{ {k: have.get(k) for k in diff} } there, { {k: fp.get(k) for k in diff} } now); "
                          "use the same options, another --out or --study-name")
    _fail_orphans(study)
    return study


def _retry_first_contact(make, attempts: int = 6):
    """``make()``, again after a short wait when another process is creating the
    same RDB schema or study at that moment (two workers starting on an empty
    database: 'table ... already exists', a duplicated study row)."""
    from optuna.exceptions import DuplicatedStudyError
    from sqlalchemy.exc import IntegrityError, OperationalError

    for k in range(attempts):
        try:
            return make()
        except (OperationalError, IntegrityError, DuplicatedStudyError):
            if k == attempts - 1:
                raise
            time.sleep(0.2 * (k + 1))


def _fail_orphans(study) -> None:
    """RUNNING trials of dead worker processes of this host (a killed run) -> FAIL."""
    from optuna.trial import TrialState

    host = socket.gethostname()
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        w = t.user_attrs.get("worker", "")
        h, _, pid = w.rpartition(":")
        if h == host and pid.isdigit() and not _alive(int(pid)):
            study._storage.set_trial_state_values(t._trial_id, TrialState.FAIL)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def worker(cfg: TuneConfig, index: int, stop, errors) -> None:
    """One worker process: ask, evaluate, tell, until the budget is reached or ``stop`` is set."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)         # the parent decides when to stop
    import optuna
    from optuna.trial import TrialState

    from .runner import build_evaluator

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        ev, space = build_evaluator(cfg)
        storage = make_storage(cfg.storage_url)
        probe = optuna.load_study(study_name=cfg.name, storage=storage)
        seed = cfg.seed * 1009 + index * 7919 + len(probe.trials) + os.getpid() % 1000
        study = optuna.load_study(study_name=cfg.name, storage=storage, sampler=make_sampler(cfg.sampler, seed),
                                  pruner=make_pruner(cfg.pruner))
    except Exception as exc:                              # report, do not hang the parent
        errors.put(f"worker {index}: {type(exc).__name__}: {exc}")
        return
    from .objective import Diverged

    me = f"{socket.gethostname()}:{os.getpid()}"
    while not stop.is_set():
        if count(study, FINISHED + ("RUNNING",)) >= cfg.trials:
            break
        trial = study.ask()
        trial.set_user_attr("worker", me)

        def report(step, value, trial=trial):
            trial.report(value, step)
            if trial.should_prune():
                raise optuna.TrialPruned(f"pruned by the {cfg.pruner} pruner after {step + 1} scenarios")

        t0 = time.perf_counter()
        runs0, sim0 = ev.runs, ev.sim_s

        def counted(trial=trial):
            # what the trial cost, whatever its end (dar-bench's tune_evaluations_per_s, tune.json's totals)
            trial.set_user_attr("runs", ev.runs - runs0)
            trial.set_user_attr("sim_s", ev.sim_s - sim0)

        try:
            value, per = ev.evaluate(space.suggest(trial), report=report, should_stop=stop.is_set)
        except Diverged as exc:
            trial.set_user_attr("pruned_because", str(exc))
            counted()
            study.tell(trial, state=TrialState.PRUNED)
            continue
        except optuna.TrialPruned as exc:
            trial.set_user_attr("pruned_because", str(exc))
            counted()
            study.tell(trial, state=TrialState.PRUNED)
            continue
        except KeyboardInterrupt:
            study.tell(trial, state=TrialState.FAIL)
            break
        except Exception as exc:
            trial.set_user_attr("error", f"{type(exc).__name__}: {exc}")
            study.tell(trial, state=TrialState.FAIL)
            errors.put(f"trial {trial.number}: {type(exc).__name__}: {exc}")
            continue
        counted()
        trial.set_user_attr("wall_s", time.perf_counter() - t0)
        trial.set_user_attr("scenarios", per)
        trial.set_user_attr("aborted", [r["scenario"] for r in per if "aborted_at_s" in r])
        study.tell(trial, value)


def run_workers(cfg: TuneConfig, *, progress: bool = True) -> dict:
    """Run the workers until the budget is reached. Returns counts; raises
    KeyboardInterrupt (after stopping the workers) on Ctrl-C."""
    import optuna

    jobs = cfg.jobs or os.cpu_count() or 1
    ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
    stop, errors = ctx.Event(), ctx.Queue()
    procs = [ctx.Process(target=worker, args=(cfg, i, stop, errors), name=f"dar-tune-{i}", daemon=True)
             for i in range(jobs)]
    for p in procs:
        p.start()
    study = optuna.load_study(study_name=cfg.name, storage=make_storage(cfg.storage_url))
    bar = _bar(cfg, study, progress)
    t0 = time.perf_counter()
    done0 = count(study)
    runs0, sim0 = work_done(study)
    msgs = []
    try:
        while any(p.is_alive() for p in procs):
            time.sleep(0.5)
            _drain(errors, msgs)
            if bar is not None:
                _update(bar, study)
    except KeyboardInterrupt:
        stop.set()
        for p in procs:
            p.join(timeout=30)
        for p in procs:
            if p.is_alive():
                p.terminate()
        if bar is not None:
            bar.close()
        raise
    finally:
        _drain(errors, msgs)
    if bar is not None:
        _update(bar, study)
        bar.close()
    wall = time.perf_counter() - t0
    runs, sim = work_done(study)
    return {"jobs": jobs, "wall_s": wall, "new_trials": count(study) - done0, "new_runs": runs - runs0,
            "new_sim_s": sim - sim0, "errors": msgs}


def work_done(study) -> tuple[int, float]:
    """(runs, simulated seconds) of the study's finished trials (their 'runs', 'sim_s' attributes)."""
    runs, sim = 0, 0.0
    for t in study.get_trials(deepcopy=False, states=_states(FINISHED)):
        runs += int(t.user_attrs.get("runs", 0))
        sim += float(t.user_attrs.get("sim_s", 0.0))
    return runs, sim


def _states(names):
    from optuna.trial import TrialState

    return tuple(getattr(TrialState, s) for s in names)


def _drain(q, msgs) -> None:
    import queue

    while True:
        try:
            m = q.get_nowait()
        except queue.Empty:
            return
        msgs.append(m)
        print(f"dar-tune: {m}", flush=True)


def _bar(cfg, study, enabled):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=cfg.trials, initial=count(study), desc=f"tune {cfg.controller}", unit="trial")


def _update(bar, study) -> None:
    n = count(study)
    bar.update(max(0, n - bar.n))
    try:
        bar.set_postfix_str(f"best {study.best_value:.4g}")
    except ValueError:
        pass
