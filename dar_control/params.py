"""Frozen, validated parameter sets read from ``config/*.yaml``.

Fixed settings live here; mutable state (histories, integrals, the estimate
Û) lives in the objects that use them (STYLE §3). All values are SI.
"""
from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import yaml

from . import validate as v
from .errors import ConfigError

N_JOINTS = 4
JOINT_NAMES = ("q1", "q2", "q3", "q4")


def _vec(name: str, value, n: int = N_JOINTS) -> np.ndarray:
    arr = v.finite_array(name, value, (n,))
    arr.setflags(write=False)
    return arr


def _positive_vec(name: str, value, n: int = N_JOINTS) -> np.ndarray:
    arr = _vec(name, value, n)
    if np.any(arr <= 0):
        raise ConfigError(f"{name} = {arr.tolist()} must be > 0 element-wise")
    return arr


@dataclass(frozen=True)
class RobotParams:
    """Rigid-body parameters of the two 2-link arms (Table II, convention A).

    Arm 1 drives joints (q1, q2) from ``base1``; arm 2 drives (q3, q4) from
    ``base2``. q1, q3 are absolute link-1 angles from +x (counter-clockwise),
    q2, q4 relative elbow angles; gravity along -y.
    """

    m: np.ndarray                  # link masses [kg]
    l: np.ndarray                  # link lengths [m]
    I: np.ndarray                  # link inertias about the COM [kg m^2]
    k: np.ndarray                  # joint-to-COM distances [m]
    g: float = 9.81                # [m/s^2]
    base1: np.ndarray = field(default_factory=lambda: np.array([-0.08769, -0.0035]))
    base2: np.ndarray = field(default_factory=lambda: np.array([0.08769, -0.0035]))
    q0: np.ndarray = field(default_factory=lambda: np.array([0.0, 5 * math.pi / 6, math.pi, -5 * math.pi / 6]))
    object_mass: float = 0.3       # [kg]
    object_width: float = 0.010    # [m]

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "m", _positive_vec("robot.m", self.m))
        set_(self, "l", _positive_vec("robot.l", self.l))
        set_(self, "I", _positive_vec("robot.I", self.I))
        set_(self, "k", _positive_vec("robot.k", self.k))
        set_(self, "g", v.in_range("robot.g", self.g, 0.0, None))
        set_(self, "base1", _vec("robot.base1", self.base1, 2))
        set_(self, "base2", _vec("robot.base2", self.base2, 2))
        set_(self, "q0", _vec("robot.q0", self.q0))
        set_(self, "object_mass", v.in_range("robot.object_mass", self.object_mass, 0.0, None))
        set_(self, "object_width", v.in_range("robot.object_width", self.object_width, 0.0, None))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "RobotParams":
        return cls(**_known(cls, d, "robot", ignore=("unexplained",)))

    def replace(self, **changes) -> "RobotParams":
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class FrictionParams:
    """Nonlinear fractional viscoelastic friction, eq. 15: b |D^eta q|^mu D^eta q."""

    b: np.ndarray                  # [N m s^eta]
    mu: np.ndarray                 # [-], (0, 1)
    eta: float = 0.65              # [-], (0, 1)

    def __post_init__(self) -> None:
        object.__setattr__(self, "b", _vec("friction.b", self.b))
        mu = _vec("friction.mu", self.mu)
        if np.any(mu < 0) or np.any(mu >= 1):
            raise ConfigError(f"friction.mu = {mu.tolist()} is out of range; allowed [0, 1)")
        object.__setattr__(self, "mu", mu)
        if np.any(self.b < 0):
            raise ConfigError(f"friction.b = {self.b.tolist()} must be >= 0")
        object.__setattr__(self, "eta", v.in_range("friction.eta", self.eta, 0.0, 1.0, lo_open=True, hi_open=True))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "FrictionParams":
        return cls(**_known(cls, d, "friction"))


def _known(cls, d: Mapping[str, Any], section: str, ignore: tuple[str, ...] = ()) -> dict:
    """Keep the keys ``cls`` declares; an unknown key is an error (no silent typos)."""
    if not isinstance(d, Mapping):
        raise ConfigError(f"{section} must be a mapping, got {type(d).__name__}")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - names - set(ignore))
    if unknown:
        raise ConfigError(f"{section} has unknown key(s) {unknown}; allowed {sorted(names)}")
    return {k: val for k, val in d.items() if k in names}


def config_dir() -> Path:
    """The directory holding the packaged ``*.yaml`` files.

    Looked up beside the source tree (development / editable install), then in
    ``<prefix>/share/dar_aifo/config`` (pip or colcon install), then through
    the ament index when a ROS install provides it.
    """
    here = Path(__file__).resolve().parents[1] / "config"
    candidates = [here, Path(sys.prefix) / "share" / "dar_aifo" / "config"]
    try:  # a colcon/apt install; optional
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory("dar_aifo")) / "config")
    except Exception:  # noqa: BLE001 - ament_index missing or package not indexed
        pass
    for c in candidates:
        if (c / "paper.yaml").is_file():
            return c
    raise ConfigError(f"cannot find the dar_aifo config directory (looked in {[str(c) for c in candidates]})")


def load_yaml(path: str | Path | None = None) -> dict:
    """Read a scenario YAML (default: the paper's, ``config/paper.yaml``)."""
    p = Path(path) if path is not None else config_dir() / "paper.yaml"
    try:
        with open(p, encoding="utf-8") as fh:
            data = yaml.safe_load(fh)
    except OSError as exc:
        raise ConfigError(f"cannot read parameter file {p}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"parameter file {p} is not valid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"parameter file {p} must hold a mapping at top level")
    return data


def deep_update(base: dict, override: Mapping) -> dict:
    """A copy of ``base`` with ``override`` merged in recursively (override wins)."""
    out = dict(base)
    for key, val in override.items():
        if isinstance(val, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = deep_update(out[key], val)
        else:
            out[key] = val
    return out
