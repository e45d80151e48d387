"""What several dar_aifo nodes declare and build alike: the scenario file,
the time mode, labelled 2-D Float64MultiArray messages and a steady-clock
staleness watch."""
from __future__ import annotations

import array
import math
import time
from typing import Any, Sequence

import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, MultiArrayLayout

from dar_control.params import deep_update, load_yaml
from dar_control.recording.layout import JOINT_NAMES

from .common import JointArrays, validate_joint_state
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


# Building rclpy messages field by field costs 20-40 us each (every setter
# checks its value); the builders below keep one message per publisher and
# refill it, ~1-8 us (measured). publish() serialises at once, so reuse is safe.

def _doubles(x: Any) -> array.array:
    return array.array("d", np.ascontiguousarray(x, dtype=np.float64).tobytes())


class ArrayMessage:
    """A Float64MultiArray of a fixed labelled layout, refilled by :meth:`make`.

    ``fields=None``: a 1-D ``joint:q1,...`` vector (the effort topics); else a
    (fields x joints) row-major array with dims ``field:...`` and ``joint:...``.
    """

    def __init__(self, fields: Sequence[str] | None = None, joints: Sequence[str] = JOINT_NAMES):
        nj = len(joints)
        jdim = MultiArrayDimension(label="joint:" + ",".join(joints), size=nj, stride=nj)
        if fields is None:
            dims = [jdim]
            self.size = nj
        else:
            nf = len(fields)
            dims = [MultiArrayDimension(label="field:" + ",".join(fields), size=nf, stride=nf * nj), jdim]
            self.size = nf * nj
        self.msg = Float64MultiArray(layout=MultiArrayLayout(dim=dims, data_offset=0))

    def make(self, values: Any) -> Float64MultiArray:
        self.msg.data = _doubles(values)
        return self.msg


class JointStateMessage:
    """A JointState with fixed names, refilled by :meth:`make`."""

    def __init__(self, names: Sequence[str] = JOINT_NAMES):
        self.msg = JointState()
        self.msg.name = list(names)

    def make(self, stamp_ns: int, position: Any, velocity: Any = (), effort: Any = ()) -> JointState:
        st = self.msg.header.stamp
        st.sec, st.nanosec = divmod(int(stamp_ns), 1_000_000_000)
        m = self.msg
        m.position, m.velocity, m.effort = _doubles(position), _doubles(velocity), _doubles(effort)
        return m


def read_joint_state(msg: JointState, required: Sequence[str] = ("position", "velocity"),
                     names: Sequence[str] = JOINT_NAMES) -> JointArrays:
    """:func:`~dar_control.nodes.common.validate_joint_state` with a fast path for
    the well-formed case (names in order, fields full, finite); anything else
    goes through the full check, which raises with the precise reason."""
    n = len(names)
    if list(msg.name) == list(names):
        arrs = [np.frombuffer(getattr(msg, f), dtype=np.float64) if len(getattr(msg, f)) == n else None
                for f in ("position", "velocity", "effort")]
        ok = all(a is not None for a, f in zip(arrs, ("position", "velocity", "effort")) if f in required)
        if ok and all(len(getattr(msg, f)) in (0, n) for f in ("position", "velocity", "effort")):
            total = sum(float(a.sum()) for a in arrs if a is not None)
            if math.isfinite(total):
                st = msg.header.stamp
                return JointArrays(st.sec * 1_000_000_000 + st.nanosec, *arrs)
    return validate_joint_state(msg, names, required=required)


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
