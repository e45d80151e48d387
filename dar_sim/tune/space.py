"""Search spaces of dar-tune, read from YAML (``config/tune_spaces.yaml``).

A space maps dotted paths of the scenario mapping (what ``dar-sim --params``
merges over ``config/paper.yaml``) to ranges. A trial's values become an
override mapping of that shape, so the tuned result *is* a ``--params`` file.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import yaml

from dar_control.errors import ConfigError
from dar_control.params import N_JOINTS, config_dir, deep_update

ENTRY_KEYS = {"low", "high", "log", "per_joint", "int"}
COST_TERMS = ("iae", "ise", "fault", "final", "tv", "sat")


@dataclass(frozen=True)
class Param:
    path: str                 # dotted path, e.g. gains.scheme2.beta
    low: float
    high: float
    log: bool = False
    per_joint: bool = True
    integer: bool = False
    vector: bool = True       # the default value is a 4-vector (else a scalar)

    def names(self) -> list[str]:
        """Optuna parameter names of this entry."""
        return [f"{self.path}[{i + 1}]" for i in range(N_JOINTS)] if self.vector and self.per_joint else [self.path]


@dataclass(frozen=True)
class Space:
    controller: str
    params: tuple[Param, ...]
    weights: dict
    abort_error_deg: float
    source: str

    def suggest(self, trial) -> dict:
        """Sample one point; return the override mapping (a --params document)."""
        values = {}
        for p in self.params:
            got = [(trial.suggest_int if p.integer else trial.suggest_float)(n, p.low, p.high, log=p.log)
                   for n in p.names()]
            values[p.path] = got if len(got) > 1 else (got * N_JOINTS if p.vector else got[0])
        return overrides(values)

    def point(self, values: Mapping[str, Any]) -> dict | None:
        """Optuna parameters of a default point (path -> value), None if outside the space."""
        out = {}
        for p in self.params:
            val = values[p.path]
            vec = [float(x) for x in np.broadcast_to(np.asarray(val, dtype=float), (N_JOINTS,))] if p.vector else [float(val)]
            if not p.per_joint and len(set(vec)) > 1:
                return None
            for name, x in zip(p.names(), vec):
                if not p.low <= x <= p.high:
                    return None
                out[name] = int(x) if p.integer else x
        return out


def overrides(values: Mapping[str, Any]) -> dict:
    """{'a.b.c': v} -> {'a': {'b': {'c': v}}} (plain floats and lists, YAML-safe)."""
    out: dict = {}
    for path, val in values.items():
        *head, last = path.split(".")
        node = out
        for k in head:
            node = node.setdefault(k, {})
        node[last] = [float(x) for x in val] if isinstance(val, (list, tuple, np.ndarray)) else float(val)
    return out


def lookup(view: Mapping[str, Any], path: str):
    node: Any = view
    done = []
    for k in path.split("."):
        if not isinstance(node, Mapping) or k not in node:
            where = ".".join(done) or "the top level"
            known = sorted(node) if isinstance(node, Mapping) else []
            raise KeyError(f"'{path}' is not a parameter of the scenario (no '{k}' under {where}; known there: {known})")
        node = node[k]
        done.append(k)
    return node


def default_view(data: Mapping[str, Any]) -> dict:
    """The scenario mapping with the baselines' gains in effect (packaged
    config/baselines.yaml + the scenario's own section) and itsmc's gains
    (its scheme's Table III gains unless overridden) filled in."""
    try:
        from dar_control import registry
    except ImportError:                       # no baselines in this checkout
        return dict(data)
    section = registry.baseline_section(data)
    its = dict(section.get("itsmc") or {})
    its["gains"] = deep_update(data["gains"][f"scheme{its.get('scheme', 2)}"], its.get("gains") or {})
    return deep_update(data, {"baselines": {**section, "itsmc": its}})


def default_spaces_file() -> Path:
    return config_dir() / "tune_spaces.yaml"


def load_space(controller: str, data: Mapping[str, Any], path: str | Path | None = None) -> Space:
    """The validated space of ``controller``; ``data`` is the scenario mapping
    (paths and default values are checked against it)."""
    p = Path(path) if path is not None else default_spaces_file()
    try:
        doc = yaml.safe_load(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"search space file {p}: cannot read it ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"search space file {p} is not valid YAML: {exc}") from None
    if not isinstance(doc, Mapping) or not isinstance(doc.get("controllers"), Mapping):
        raise ConfigError(f"search space file {p} must hold a 'controllers:' mapping (and optionally 'cost:')")
    spaces = doc["controllers"]
    if controller not in spaces:
        raise ConfigError(f"controller = {controller!r} has no search space in {p}; spaces exist for {sorted(spaces)}")
    entries = spaces[controller]
    if not isinstance(entries, Mapping) or not entries:
        raise ConfigError(f"{p}: the space of {controller} must be a non-empty mapping of parameter: range")
    view = default_view(data)
    params = tuple(_param(p, controller, k, e, view) for k, e in entries.items())
    weights, abort = _cost(p, doc.get("cost") or {})
    return Space(controller, params, weights, abort, str(p))


def _param(p, controller, key, e, view) -> Param:
    where = f"{p}: {controller}.{key}"
    if not isinstance(e, Mapping):
        raise ConfigError(f"{where} must be a mapping with low and high, got {e!r}")
    unknown = sorted(set(e) - ENTRY_KEYS)
    if unknown:
        raise ConfigError(f"{where} has unknown key(s) {unknown}; allowed {sorted(ENTRY_KEYS)}")
    for k in ("low", "high"):
        if k not in e or isinstance(e[k], bool) or not isinstance(e[k], (int, float)) or not math.isfinite(e[k]):
            raise ConfigError(f"{where}.{k} = {e.get(k)!r}; required, a finite number")
    low, high = float(e["low"]), float(e["high"])
    flags = {k: e.get(k, d) for k, d in (("log", False), ("per_joint", True), ("int", False))}
    for k, val in flags.items():
        if not isinstance(val, bool):
            raise ConfigError(f"{where}.{k} = {val!r}; allowed true or false")
    if not low < high:
        raise ConfigError(f"{where}: low = {low} must be < high = {high}")
    if flags["log"] and low <= 0:
        raise ConfigError(f"{where}: low = {low} is out of range for a log scale; allowed > 0")
    try:
        default = lookup(view, key)
    except KeyError as exc:
        raise ConfigError(f"{where}: {exc.args[0]}") from None
    vector = isinstance(default, (list, tuple))
    if vector and len(default) != N_JOINTS:
        raise ConfigError(f"{where}: the default has {len(default)} values; a tuned vector needs {N_JOINTS}")
    if not vector and not isinstance(default, (int, float)):
        raise ConfigError(f"{where}: the default {default!r} is not a number or a {N_JOINTS}-vector")
    return Param(key, low, high, flags["log"], flags["per_joint"], flags["int"], vector)


def _cost(p, cost: Mapping) -> tuple[dict, float]:
    unknown = sorted(set(cost) - {"weights", "abort_error_deg"})
    if unknown:
        raise ConfigError(f"{p}: cost has unknown key(s) {unknown}; allowed ['abort_error_deg', 'weights']")
    w = dict(cost.get("weights") or {"iae": 1.0, "fault": 1.0})
    bad = sorted(set(w) - set(COST_TERMS))
    if bad:
        raise ConfigError(f"{p}: cost.weights has unknown term(s) {bad}; allowed {list(COST_TERMS)}")
    for k, val in w.items():
        if isinstance(val, bool) or not isinstance(val, (int, float)) or not val >= 0 or not math.isfinite(val):
            raise ConfigError(f"{p}: cost.weights.{k} = {val!r} is out of range; allowed a finite number >= 0")
    abort = cost.get("abort_error_deg", 30.0)
    if isinstance(abort, bool) or not isinstance(abort, (int, float)) or not abort > 0:
        raise ConfigError(f"{p}: cost.abort_error_deg = {abort!r} is out of range; allowed > 0 deg")
    return {k: float(w.get(k, 0.0)) for k in COST_TERMS}, float(abort)


def parse_weights(text: str, base: dict) -> dict:
    """``iae=1,tv=0.01`` over ``base``."""
    out = dict(base)
    for item in filter(None, (s.strip() for s in text.split(","))):
        k, sep, val = item.partition("=")
        if not sep or k not in COST_TERMS:
            raise ConfigError(f"--weights {text!r}: {item!r} must be TERM=VALUE with TERM in {list(COST_TERMS)}")
        try:
            x = float(val)
        except ValueError:
            raise ConfigError(f"--weights: {k} = {val!r} is not a number") from None
        if not x >= 0 or not math.isfinite(x):
            raise ConfigError(f"--weights: {k} = {x} is out of range; allowed a finite number >= 0")
        out[k] = x
    return out
