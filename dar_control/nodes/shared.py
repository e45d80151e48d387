"""What several dar_aifo nodes declare and build alike: the scenario file,
the time mode, labelled 2-D Float64MultiArray messages and a steady-clock
staleness watch."""
from __future__ import annotations

import time
from typing import Any, Sequence

import numpy as np
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from dar_control.params import deep_update, load_yaml
from dar_control.recording.layout import JOINT_NAMES

from .params import ParamSpec

MODES = ("lockstep", "realtime")

SCENARIO_SPECS = (
    ParamSpec("params_file", "", "Scenario YAML merged over the packaged config/paper.yaml ('' = the paper's)",
              read_only=True),
    ParamSpec("mode", "lockstep", "lockstep: advance on sim time one step per command; realtime: wall-clock rate",
              choices=MODES, read_only=True),
)


def scenario_data(params_file: str, overrides: dict | None = None) -> dict:
    """``config/paper.yaml`` merged with ``params_file`` and ``overrides``."""
    data = load_yaml()
    if params_file:
        data = deep_update(data, load_yaml(params_file))
    if overrides:
        data = deep_update(data, overrides)
    return data


def labelled_array(rows: np.ndarray, fields: Sequence[str], joints: Sequence[str] = JOINT_NAMES) -> Float64MultiArray:
    """A (fields x joints) row-major array with dims ``field:...`` and ``joint:...``."""
    rows = np.ascontiguousarray(rows, dtype=np.float64)
    nf, nj = len(fields), len(joints)
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label="field:" + ",".join(fields), size=nf, stride=nf * nj),
                      MultiArrayDimension(label="joint:" + ",".join(joints), size=nj, stride=nj)]
    msg.data = rows.reshape(-1).tolist()
    return msg


def effort_msg(torque: Any) -> Float64MultiArray:
    """Four torques [N m] with dim ``joint:q1,q2,q3,q4``."""
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label="joint:" + ",".join(JOINT_NAMES), size=len(JOINT_NAMES),
                                          stride=len(JOINT_NAMES))]
    msg.data = [float(x) for x in torque]
    return msg


class Freshness:
    """When a stream last delivered a valid message, on the steady clock."""

    def __init__(self, timeout_s: float):
        self.timeout_s = float(timeout_s)
        self._last: float | None = None

    def mark(self) -> None:
        self._last = time.monotonic()

    def age_s(self) -> float:
        return float("inf") if self._last is None else time.monotonic() - self._last

    @property
    def fresh(self) -> bool:
        return self.age_s() <= self.timeout_s
