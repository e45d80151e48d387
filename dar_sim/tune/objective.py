"""The tuning cost: one trial's gains run on every training scenario.

Cost of a trial = mean over the scenarios of the weighted sum of the terms
of :func:`cost_terms` (weights and units: ``config/tune_spaces.yaml``,
docs/tuning.md). A run whose |e| passes the space's ``abort_error_deg`` is
stopped there (the compiled loop) and charged as if every joint's error had
stayed at that limit to the end of the run: a finite cost that grows the
earlier the run fails, so the sampler learns where the stable gains are (a
training scenario that aborts most of the space no longer prunes nearly every
trial). A run whose plant diverges or whose controller gets a non-finite
input, and gains the controller refuses, prune the trial.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from dar_control.errors import ConfigError, DarError
from dar_control.params import deep_update

from .. import fastloop
from ..scenario import RunOptions, Scenario, build_scenario
from ..sensor import SensorConfig
from .scenarios import FaultScenario

DEG = 180.0 / math.pi
FINAL_WINDOW_S = 1.0          # the window of the 'final' term: the last second of the run [s]


def controller_config(name: str, data: Mapping[str, Any], dt: float):
    """The validated config of controller ``name`` for the scenario mapping ``data``."""
    try:
        from dar_control import registry
    except ImportError:
        from dar_control.controllers import ControllerConfig

        return ControllerConfig.from_scenario(data, name, dt=dt)
    return registry.controller_config(name, data, dt=dt)


def controller_names() -> tuple[str, ...]:
    try:
        from dar_control import registry
    except ImportError:
        from dar_control.controllers import CONTROLLERS

        return tuple(CONTROLLERS)
    return registry.controller_names()


def check_controller(name: str) -> str:
    names = controller_names()
    if name not in names:
        raise ConfigError(f"controller = {name!r} is unknown; allowed {list(names)}")
    return name


def cost_terms(rec: np.ndarray, q_ref: np.ndarray, dt: float, onset: float | None, *,
               steps: int | None = None, limit_deg: float = 0.0) -> dict:
    """The cost terms of one run from fastloop records [deg, s, N m]. A run
    stopped before ``steps`` ticks (at the error limit) counts every joint's
    |e| as ``limit_deg`` over the ticks it did not run; ``tv`` and ``sat`` are
    those of the ticks it ran."""
    ran = rec.shape[1]
    e = (rec[fastloop.R_QT] - q_ref[:ran]) * DEG
    if steps is not None and steps > ran:
        e = np.vstack([e, np.full((steps - ran, e.shape[1]), float(limit_deg))])
    a = np.abs(e)
    duration = ran * dt
    fault = 0.0
    if onset is not None:
        k = int(math.ceil(onset / dt - 1e-9))
        if k < a.shape[0]:
            pre = float(a[:k].max()) if k > 0 else 0.0
            fault = max(float(a[k:].max()) - pre, 0.0)
    tau = rec[fastloop.R_TAU]
    tail = a[-max(1, int(round(FINAL_WINDOW_S / dt))):]      # run_metrics' final_max_error_deg window
    return {"iae": float(np.mean(a.sum(axis=0)) * dt), "ise": float(np.mean((e * e).sum(axis=0)) * dt),
            "fault": fault, "final": float(tail.max()), "tv": float(np.abs(np.diff(tau, axis=0)).sum() / duration),
            "sat": float(np.mean(rec[fastloop.R_SAT])), "max_error_deg": float(a.max())}


def weighted(terms: Mapping[str, float], weights: Mapping[str, float]) -> float:
    return float(sum(w * terms[k] for k, w in weights.items() if w))


class Diverged(Exception):
    """A run's plant diverged or its controller got a non-finite input (the trial is pruned)."""


@dataclass
class Outcome:
    cost: float | None            # None: diverged (an aborted run has its charged cost)
    terms: dict | None
    status: int
    stopped_s: float | None = None   # an aborted run: when it passed the error limit [s]


class Evaluator:
    """Runs one controller, with override gains, over a list of fault scenarios.

    The scenarios share the plant, path, torque limit, sensor and duration;
    they differ only by their faults. The reference is sampled once.
    """

    def __init__(self, controller: str, scenarios: Sequence[FaultScenario], *, duration: float | None = None,
                 sensor: SensorConfig | None = None, params: str | None = None,
                 weights: Mapping[str, float] | None = None, abort_error_deg: float = 30.0):
        self.controller = check_controller(controller)
        base = build_scenario(RunOptions(controller=controller, faults="none", duration=duration, params=params,
                                         sensor=sensor or SensorConfig()))
        self.base = base
        self.ref = base.trajectory.sample_many(np.arange(base.steps) * base.dt)
        self.fault_sets = list(scenarios)
        self.weights = dict(weights or {"iae": 1.0, "fault": 1.0})
        self.abort_rad = abort_error_deg / DEG
        self.runs = 0                  # runs started by :meth:`run` (a stopped run counts)
        self.sim_s = 0.0               # simulated time of those runs [s] (a stopped run: up to its stop)

    @property
    def data(self) -> dict:
        return self.base.data

    def scenario(self, fs: FaultScenario, override: Mapping[str, Any] | None) -> Scenario:
        """The run of fault set ``fs`` with the gains of ``override`` (a --params mapping)."""
        scn = fs.apply(self.base)
        if override:
            data = deep_update(self.base.data, override)
            scn = dataclasses.replace(scn, data=data, controller_config=controller_config(self.controller, data,
                                                                                           self.base.dt))
        return scn

    def run(self, fs: FaultScenario, override=None, *, make_run: bool = False, abort: bool = True):
        """(Outcome, FastResult) of one scenario."""
        scn = self.scenario(fs, override)
        res = fastloop.run_fast(scn, make_run=make_run, reference=self.ref,
                                abort_error_rad=self.abort_rad if abort else math.inf)
        self.runs += 1
        self.sim_s += res.steps * scn.dt
        if res.status not in (fastloop.OK, fastloop.ABORTED) or res.steps < 2:
            return Outcome(None, None, res.status), res
        onset = min((f.onset for f in fs.faults), default=None)
        terms = cost_terms(res.rec, self.ref[0], scn.dt, onset, steps=scn.steps, limit_deg=self.abort_rad * DEG)
        stopped = res.steps * scn.dt if res.status == fastloop.ABORTED else None
        return Outcome(weighted(terms, self.weights), terms, res.status, stopped), res

    def evaluate(self, override, *, report=None, should_stop=None) -> tuple[float, list[dict]]:
        """Mean cost over the scenarios (an aborted run's entry has its
        ``aborted_at_s``); raises :class:`Diverged` on the first diverged
        run. ``report(step, mean so far)`` after each scenario (a
        pruner's hook: it may raise to stop); ``should_stop()`` is polled between runs."""
        costs, per = [], []
        for i, fs in enumerate(self.fault_sets):
            if should_stop is not None and should_stop():
                raise KeyboardInterrupt
            try:
                out, res = self.run(fs, override)
            except DarError as exc:             # gains the controller refuses (e.g. out of its range)
                raise Diverged(f"{fs.name}: invalid gains ({exc})") from None
            if out.cost is None:
                raise Diverged(f"{fs.name}: {fastloop.STATUS_NAMES[out.status]} at t = {res.steps * self.base.dt:.3f} s")
            costs.append(out.cost)
            per.append({"scenario": fs.name, "cost": out.cost, **out.terms,
                        **({"aborted_at_s": out.stopped_s} if out.stopped_s is not None else {})})
            if report is not None:
                report(i, float(np.mean(costs)))
        return float(np.mean(costs)), per
