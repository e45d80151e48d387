"""Fault scenarios for tuning and comparison: the paper's, plus random ones from a seed.

A random scenario holds one or two actuator faults of :mod:`dar_sim.faults`
(any of its ``KINDS``: ``paper_phi1``, ``loss_of_effectiveness``, ``bias``, ``stuck``, ``drift``,
``locked``) on random
motors, with random onsets, evolution rates and magnitudes (ranges in
:data:`RANGES`). Training and held-out sets come from separate streams of
one seed (``numpy.random.SeedSequence(seed).spawn``), so a held-out
scenario is never a training one (checked).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from dar_control.errors import ConfigError
from dar_control.params import N_JOINTS

from ..faults import KINDS, Fault
from ..scenario import Scenario

#: ranges of the random faults (units: s, 1/s, N m, fraction)
RANGES = {
    "faults_per_scenario": (1, 2),
    "onset_s": (1.0, 8.0),                 # within the 10 s path: phase 1, grasp, phase 2, hold
    "rate_per_s": (0.5, 10.0),             # log-uniform; 1 in 4 faults abrupt (rate = inf)
    "kappa_nm": (0.005, 0.05),             # log-uniform, paper_phi1
    "loss": (0.3, 0.7),                    # loss_of_effectiveness (an abrupt 0.8 loss of a shoulder
                                           # motor mid-path drops the arm past 90 deg whatever the gains)
    "bias_nm": (0.2, 1.5),                 # |bias|, random sign
    "stuck_s": (0.2, 1.0),                 # a stuck or locked motor frees itself after this long (one
                                           # stuck for good leaves its joint uncontrollable: no test)
    "drift_nm_per_s": (0.1, 0.5),          # |slope| of a drift, random sign
    "drift_s": (1.0, 3.0),                 # a drift lasts this long (then clears)
}
#: the magnitude field of each kind (summary() prints that one)
MAGNITUDE = {"paper_phi1": "kappa", "loss_of_effectiveness": "loss", "bias": "bias", "stuck": "until",
             "drift": "slope", "locked": "until"}
#: the fields each kind takes besides kind, joint, onset, rate, until
try:
    from ..faults import _OWN as OWN_FIELDS
except ImportError:                       # an older faults.py: the four first kinds
    OWN_FIELDS = {"paper_phi1": ("kappa",), "loss_of_effectiveness": ("loss",), "bias": ("bias",), "stuck": ()}


@dataclass(frozen=True)
class FaultScenario:
    name: str                              # "paper", "train-03", "heldout-01"
    faults: tuple[Fault, ...]

    def apply(self, base: Scenario) -> Scenario:
        """``base`` with these faults (same plant, path, controller, sensor)."""
        return dataclasses.replace(base, faults=self.faults)

    def describe(self) -> list[dict]:
        """The faults as mappings (a --faults YAML list), only the fields of each kind."""
        keep = ("kind", "joint", "onset", "rate")
        return [{k: (None if isinstance(x, float) and math.isinf(x) else x) for k, x in dataclasses.asdict(f).items()
                 if k in keep or k in OWN_FIELDS.get(f.kind, ()) or (k == "until" and not math.isinf(x))}
                for f in self.faults]

    def summary(self) -> str:
        """One line: 'bias 1.31 N m on motor 3 at 1.40 s; ...'."""
        units = {"kappa": "N m", "loss": "", "bias": "N m", "until": "s", "slope": "N m/s"}
        parts = []
        for f in self.faults:
            m = MAGNITUDE.get(f.kind, "until")
            val = getattr(f, m)
            mag = f"until {val:.2f} s" if m == "until" else f"{m} {val:.3g}{(' ' + units[m]) if units[m] else ''}"
            rate = "abrupt" if math.isinf(f.rate) else f"rate {f.rate:.2g}/s"
            parts.append(f"{f.kind} motor {f.joint} at {f.onset:.2f} s ({mag}, {rate})")
        return "; ".join(parts) or "no fault"


def random_faults(rng: np.random.Generator, duration: float) -> tuple[Fault, ...]:
    lo, hi = RANGES["faults_per_scenario"]
    count = int(rng.integers(lo, hi + 1))
    motors = rng.choice(N_JOINTS, size=count, replace=False) + 1
    out = []
    for joint in motors:
        kind = KINDS[int(rng.integers(len(KINDS)))]
        onset = float(rng.uniform(*RANGES["onset_s"])) * min(1.0, duration / 10.0)
        rate = math.inf if rng.random() < 0.25 else float(np.exp(rng.uniform(*np.log(RANGES["rate_per_s"]))))
        kw = {}
        if kind == "paper_phi1":
            kw["kappa"] = float(np.exp(rng.uniform(*np.log(RANGES["kappa_nm"]))))
        elif kind == "loss_of_effectiveness":
            kw["loss"] = float(rng.uniform(*RANGES["loss"]))
        elif kind == "bias":
            kw["bias"] = float(rng.choice((-1.0, 1.0)) * rng.uniform(*RANGES["bias_nm"]))
        elif kind == "drift":
            kw["slope"] = float(rng.choice((-1.0, 1.0)) * rng.uniform(*RANGES["drift_nm_per_s"]))
        onset = round(onset, 3)
        if kind in ("stuck", "locked"):
            kw["until"] = round(onset + float(rng.uniform(*RANGES["stuck_s"])), 3)
        elif kind == "drift":
            kw["until"] = round(onset + float(rng.uniform(*RANGES["drift_s"])), 3)
        out.append(Fault(kind=kind, joint=int(joint), onset=onset, rate=rate, **kw))
    return tuple(sorted(out, key=lambda f: f.onset))


def scenario_sets(seed: int, n_random: int, n_heldout: int, duration: float, paper_faults) -> tuple[list, list]:
    """(training, held-out) lists of :class:`FaultScenario`. Training: the
    paper's faults first, then ``n_random`` random; held-out: ``n_heldout``
    random from another stream of the same seed."""
    if n_random < 0 or n_heldout < 0:
        raise ConfigError(f"random scenarios = {n_random}, held-out = {n_heldout}; allowed >= 0")
    s_train, s_held = np.random.SeedSequence(seed).spawn(2)
    r_train, r_held = np.random.default_rng(s_train), np.random.default_rng(s_held)
    train = [FaultScenario("paper", tuple(paper_faults))]
    train += [FaultScenario(f"train-{i + 1:02d}", random_faults(r_train, duration)) for i in range(n_random)]
    seen = {s.faults for s in train}
    held = []
    while len(held) < n_heldout:
        f = random_faults(r_held, duration)
        if f not in seen:
            held.append(FaultScenario(f"heldout-{len(held) + 1:02d}", f))
            seen.add(f)
    return train, held
