"""Every controller by name: the four AIFO-FTSMC schemes and the baselines.

One place turns a name, a scenario mapping (``config/paper.yaml`` merged with
``--params``) and overrides into a config and a controller, so the offline
loop, the ROS controller node, sweeps and the tuner build the same thing::

    ctrl = make_controller("smc", scenario, model)
    cfg = controller_config("rbf-smc", scenario, K=[0.5] * 4)   # a gain override
    ctrl = build(model, cfg)

Baseline gains come from the ``baselines:`` section of the packaged
``config/baselines.yaml``, merged with the scenario's own ``baselines:``
section (a ``--params`` file, a tuned set), key by key. The torque limit
(``controller.torque_limit``) and the period (``sim.dt``) are the scenario's
for every controller.
"""
from __future__ import annotations

import dataclasses
import functools
import inspect
from typing import Any, Mapping

from .baselines import (AdaptiveGainSmc, AsmcGains, BaselineConfig, Itsmc, ItsmcConfig, PdCtc, PdCtcGains, RbfSmc,
                        RbfSmcGains, Smc, SmcGains)
from .baselines._common import gains_from_dict
from . import controllers as _aifo
from .controllers import CONTROLLERS, DEFAULT_CONTROLLER, AifoFtsmc, ControllerConfig
from .errors import ConfigError
from .model import DualArmModel
from .params import N_JOINTS, config_dir, deep_update, load_yaml

#: name -> (gains class, controller class) of the fixed-structure baselines
_BASELINES = {
    "pd-ctc": (PdCtcGains, PdCtc),
    "smc": (SmcGains, Smc),
    "asmc": (AsmcGains, AdaptiveGainSmc),
    "rbf-smc": (RbfSmcGains, RbfSmc),
}

DESCRIPTIONS: dict[str, str] = {
    "scheme1-robust": "AIFO-FTSMC scheme 1 (eq. 22-23): fractional integral terminal SMC, no adaptation",
    "scheme1-adaptive": "AIFO-FTSMC scheme 1 with the three-in-one estimate U_hat (eq. 52, 54)",
    "scheme2-robust": "AIFO-FTSMC scheme 2 (eq. 36-37): fractional integral fast terminal SMC, no adaptation",
    "scheme2-adaptive": "AIFO-FTSMC scheme 2 with the three-in-one estimate U_hat (eq. 53, 54); the paper's",
    "pd-ctc": "computed torque on the nominal model with a PD outer loop",
    "smc": "classical sliding mode: linear surface s = e_dot + lam e, boundary layer phi",
    "itsmc": "integer-order counterpart of scheme 1/2 (alpha = 1 through the AIFO-FTSMC tick)",
    "rbf-smc": "adaptive SMC with an RBF-network estimate of U (Lyapunov weight update, e-modification)",
    "asmc": "SMC with an adaptive switching gain (Plestan et al. 2010), the adaptive-SMC family",
}

#: AIFO names ControllerConfig.from_scenario builds: the four above and any
#: simulation-only ones it defines (the oracle schemes), which no node lists
_AIFO_NAMES = CONTROLLERS + tuple(getattr(_aifo, "ORACLE_CONTROLLERS", ()))
#: the AIFO options: every keyword of from_scenario (alpha, adaptation, dt, ...)
_AIFO_OPTIONS = tuple(k for k, p in inspect.signature(ControllerConfig.from_scenario).parameters.items()
                      if p.kind is inspect.Parameter.KEYWORD_ONLY)
#: overrides each controller takes besides its own gain names (None = not given)
_OPTIONS = {name: _AIFO_OPTIONS for name in _AIFO_NAMES}
_OPTIONS["itsmc"] = tuple(k for k in _AIFO_OPTIONS if k != "alpha")
_OPTIONS.update({name: ("dt", "torque_limit") for name in _BASELINES})


def controller_names() -> tuple[str, ...]:
    """Every name ``--controller`` and the controller node accept, AIFO first."""
    return tuple(DESCRIPTIONS)


def describe(name: str) -> str:
    """The one-line description of ``name``."""
    return DESCRIPTIONS.get(check_name(name), "AIFO-FTSMC, simulation only (ControllerConfig.from_scenario)")


def check_name(name: str) -> str:
    if name not in _OPTIONS:
        raise ConfigError(f"controller = {name!r} is unknown; allowed {list(_OPTIONS)}")
    return name


def options(name: str) -> tuple[str, ...]:
    """The run options (not gains) that controller ``name`` takes as overrides."""
    return _OPTIONS[check_name(name)]


@functools.lru_cache(maxsize=1)
def _packaged() -> dict:
    data = load_yaml(config_dir() / "baselines.yaml")
    section = data.get("baselines")
    if not isinstance(section, Mapping):
        raise ConfigError("config/baselines.yaml must hold a 'baselines:' mapping")
    return section


def baseline_section(scenario: Mapping[str, Any]) -> dict:
    """The ``baselines:`` gains in effect: packaged, then the scenario's own."""
    own = scenario.get("baselines") or {}
    if not isinstance(own, Mapping):
        raise ConfigError(f"baselines must be a mapping, got {type(own).__name__}")
    unknown = sorted(set(own) - set(_BASELINES) - {"itsmc"})
    if unknown:
        raise ConfigError(f"baselines has unknown controller(s) {unknown}; allowed {sorted([*_BASELINES, 'itsmc'])}")
    return deep_update(_packaged(), own)


def controller_config(name: str, scenario: Mapping[str, Any], **overrides):
    """The validated config of controller ``name`` (a ControllerConfig, an
    ItsmcConfig or a BaselineConfig). ``overrides`` set to None are ignored;
    any other key must be one of :func:`options` or (baselines) a gain name."""
    check_name(name)
    given = {k: val for k, val in overrides.items() if val is not None}
    opts = _OPTIONS[name]
    if name in _AIFO_NAMES:
        _refuse(name, set(given) - set(opts), opts)
        return ControllerConfig.from_scenario(scenario, name, **given)
    ctl = scenario.get("controller", {})
    dt = given.pop("dt", scenario.get("sim", {}).get("dt", 1e-3))
    section = baseline_section(scenario)
    if name == "itsmc":
        _refuse(name, set(given) - set(opts), opts)
        return _itsmc(scenario, section.get("itsmc") or {}, dt, **given)
    gains_cls, _ = _BASELINES[name]
    limit = given.pop("torque_limit", ctl.get("torque_limit", [5.0] * N_JOINTS))
    gains = dict(section.get(name) or {})
    names = {f for f in gains_cls.__dataclass_fields__}
    _refuse(name, set(given) - names, opts + tuple(sorted(names)))
    gains.update(given)
    return BaselineConfig(name, gains_from_dict(gains_cls, gains, f"baselines.{name}"), torque_limit=limit, dt=dt)


def _itsmc(scenario, sec: Mapping[str, Any], dt: float, **given) -> ItsmcConfig:
    """``scheme{N}-adaptive`` at alpha = 1: built by ControllerConfig.from_scenario
    (the scheme's gains merged with ``baselines.itsmc.gains``, the scenario's
    reading of eq. 54 and every other AIFO option) at a stand-in alpha, then
    re-checked as an :class:`ItsmcConfig` with alpha = 1."""
    unknown = sorted(set(sec) - {"scheme", "gains"})
    if unknown:
        raise ConfigError(f"baselines.itsmc has unknown key(s) {unknown}; allowed ['gains', 'scheme']")
    scheme = sec.get("scheme", 2)
    if scheme not in (1, 2) or isinstance(scheme, bool):
        raise ConfigError(f"baselines.itsmc.scheme = {scheme!r} is out of range; allowed 1 or 2")
    key = f"scheme{scheme}"
    merged = deep_update(dict(scenario), {"gains": {key: deep_update(scenario["gains"][key], sec.get("gains") or {})}})
    if given.get("adaptation") == "none":
        raise ConfigError("itsmc is the adaptive counterpart (scheme N adaptive at alpha = 1); adaptation 'none' "
                          "is not one of its readings")
    base = ControllerConfig.from_scenario(merged, f"{key}-adaptive", alpha=0.5, dt=dt, **given)
    return ItsmcConfig(**{f.name: getattr(base, f.name) for f in dataclasses.fields(ControllerConfig)} | {"alpha": 1.0})


def _refuse(name: str, extra: set, allowed) -> None:
    if extra:
        raise ConfigError(f"controller {name} does not take {sorted(extra)}; allowed overrides {sorted(allowed)}")


def build(model: DualArmModel, config):
    """The controller object of a config from :func:`controller_config`."""
    if isinstance(config, ItsmcConfig):
        return Itsmc(model, config)
    if isinstance(config, ControllerConfig):
        return AifoFtsmc(model, config)
    if isinstance(config, BaselineConfig):
        return _BASELINES[config.controller][1](model, config)
    raise ConfigError(f"no controller for a config of type {type(config).__name__}")


def make_controller(name: str, scenario: Mapping[str, Any], model: DualArmModel, **overrides):
    """``build(model, controller_config(name, scenario, **overrides))``."""
    return build(model, controller_config(name, scenario, **overrides))


def listing() -> str:
    """One line per controller (``dar-sim --list-controllers``)."""
    width = max(map(len, DESCRIPTIONS))
    return "\n".join(f"{n:<{width}}  {d}{'  [default]' if n == DEFAULT_CONTROLLER else ''}"
                     for n, d in DESCRIPTIONS.items())
