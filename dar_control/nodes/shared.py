"""What several dar_aifo nodes declare and build alike: the scenario file,
the time mode, labelled 2-D Float64MultiArray messages and a steady-clock
staleness watch."""
from __future__ import annotations

import array
import math
import operator
import struct
import time
from typing import Any, Sequence

import numpy as np
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, MultiArrayLayout

from dar_control.params import deep_update, load_yaml
from dar_control.recording import msgdefs
from dar_control.recording.layout import JOINT_NAMES

from dar_control.realtime import PRIORITY_HELP, PRIORITY_RANGE

from .common import JointArrays, MessageRejected, Reason, validate_float_array, validate_joint_state
from .params import ParamSpec

MODES = ("lockstep", "realtime")

SCENARIO_SPECS = (
    ParamSpec("params_file", "", "Scenario YAML merged over the packaged config/paper.yaml ('' = the paper's)",
              read_only=True),
    ParamSpec("mode", "lockstep", "lockstep: advance on sim time one step per command; realtime: wall-clock rate",
              choices=MODES, read_only=True),
)


#: the realtime loop nodes' priority (plant, controller, fault injector,
#: planner, myRIO bridge); lockstep ignores it (it runs flat out: SCHED_FIFO
#: would starve the recorder and the session)
RT_PRIORITY_SPEC = ParamSpec("rt_priority", 0, "In realtime mode: " + PRIORITY_HELP, range=PRIORITY_RANGE,
                             read_only=True)


def realtime_priority(params: dict) -> int:
    """The SCHED_FIFO priority a loop node asks run_node for: ``rt_priority`` in realtime, 0 in lockstep."""
    return int(params["rt_priority"]) if params.get("mode", "realtime") == "realtime" else 0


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
# The nodes publish ``serialized()`` instead: CDR bytes from the recording's
# template encoders (msgdefs.JointStateEncoder / MultiArrayEncoder), which
# publish() passes on without converting a Python message (measured here,
# no subscriber: a JointState 16.0 us as a message, 6.1 us as bytes).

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
        jd = ("joint", tuple(joints))
        self.encoder = msgdefs.MultiArrayEncoder(nj, [jd]) if fields is None else \
            msgdefs.MultiArrayEncoder((len(fields), nj), [("field", tuple(fields)), jd])

    def make(self, values: Any) -> Float64MultiArray:
        self.msg.data = _doubles(values)
        return self.msg

    def serialized(self, values: Any) -> bytes:
        """:meth:`make`, serialized (CDR): ``publish()`` takes the bytes as they are."""
        return self.encoder.encode(values)


class JointStateMessage:
    """A JointState with fixed names, refilled by :meth:`make`."""

    def __init__(self, names: Sequence[str] = JOINT_NAMES):
        self.msg = JointState()
        self.msg.name = list(names)
        self.encoder = msgdefs.JointStateEncoder(names)

    def make(self, stamp_ns: int, position: Any, velocity: Any = (), effort: Any = ()) -> JointState:
        st = self.msg.header.stamp
        st.sec, st.nanosec = divmod(int(stamp_ns), 1_000_000_000)
        m = self.msg
        m.position, m.velocity, m.effort = _doubles(position), _doubles(velocity), _doubles(effort)
        return m

    def serialized(self, stamp_ns: int, position: Any, velocity: Any, effort: Any) -> bytes:
        """:meth:`make` with every array full, serialized (CDR): ``publish()``
        takes the bytes as they are."""
        n = len(self.encoder.names)
        if not np.size(position) == np.size(velocity) == np.size(effort) == n:
            raise ValueError(f"arrays of {[np.size(x) for x in (position, velocity, effort)]} values for {n} names")
        return self.encoder.encode(int(stamp_ns), position, velocity, effort)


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


# ------------------------------------------------------------ raw (CDR) reads
# A subscription that hands rclpy's Python message to the callback costs
# ~75 us more per message here than one that hands the serialized bytes
# (measured: ``python -m dar_sim.ros_bench reads``). The readers below take the bytes: a message
# laid out like the ones our nodes publish (the same names, every array full,
# no frame_id, little-endian CDR) is read at fixed offsets, its layout bytes
# (msgdefs.parse_*: counts and strings, not padding) compared with a
# template's; anything else goes through
# rclpy's deserializer and the full checks, so a malformed message is
# rejected with the same reason as before.

class _LayoutCheck:
    """Whether serialized bytes have a template's length and layout bytes: the
    encapsulation header and ``keep`` (msgdefs' layout ranges: counts and
    strings, not padding), adjacent ranges merged, compared in one go."""

    def __init__(self, tmpl: bytes, keep: Sequence[tuple[int, int]]):
        runs: list[list[int]] = []
        for a, b in sorted([(0, 4), *keep]):
            if runs and runs[-1][1] == a:
                runs[-1][1] = b
            else:
                runs.append([a, b])
        self.size = len(tmpl)
        cuts = [slice(a, b) for a, b in runs]
        self._take = operator.itemgetter(*cuts)
        self._want = self._take(tmpl)

    def __call__(self, raw: bytes) -> bool:
        return len(raw) == self.size and self._take(raw) == self._want


class RawJointStateReader:
    """Serialized ``sensor_msgs/JointState`` -> :class:`JointArrays` (see above)."""

    def __init__(self, required: Sequence[str] = ("position", "velocity"), names: Sequence[str] = JOINT_NAMES):
        self.required, self.names, self.n = tuple(required), tuple(names), len(names)
        z = np.zeros(self.n)
        tmpl = msgdefs.JointStateEncoder(names).encode(0, z, z, z)
        lay = msgdefs.parse_joint_state(tmpl)                  # keep: counts and strings, not padding
        self.layout_check = _LayoutCheck(tmpl, lay.keep)
        # one unpack: the stamp (bytes 4..12) and the three arrays at their offsets
        fmt, pos = "<4xiI", 12
        for off, _ in lay.arrays:
            fmt, pos = fmt + f"{off - pos}x{self.n}d", off + 8 * self.n
        self.unpack = struct.Struct(fmt).unpack_from

    def read(self, raw: bytes) -> JointArrays:
        if self.layout_check(raw):
            v = self.unpack(raw)
            if math.isfinite(sum(v[2:])):          # a NaN or an Inf anywhere makes the sum non-finite
                # an owned, writable array: a read-only view of the bytes would
                # make numba compile a second signature of every kernel it
                # reaches (a stall mid-run); its rows are C-contiguous views
                a = np.array(v[2:]).reshape(3, self.n)
                return JointArrays(v[0] * 1_000_000_000 + v[1], a[0], a[1], a[2])
        return read_joint_state(_deserialize(raw, JointState), self.required, self.names)


class RawArrayReader:
    """Serialized ``std_msgs/Float64MultiArray`` of ``size`` values -> array: the
    layout the nodes publish (``joint:q1,...``) at a fixed offset, anything
    else (a hand-made ``data=[...]`` too) through
    :func:`~dar_control.nodes.common.validate_float_array`."""

    def __init__(self, size: int = len(JOINT_NAMES), what: str = "data"):
        self.n, self.what = size, what
        tmpl = ArrayMessage().serialized(np.zeros(size))
        lay = msgdefs.parse_multiarray(tmpl)
        self.layout_check = _LayoutCheck(tmpl, lay.keep)
        self.unpack = struct.Struct(f"<{lay.data[0]}x{size}d").unpack_from

    def read(self, raw: bytes) -> np.ndarray:
        if self.layout_check(raw):
            v = self.unpack(raw)
            if math.isfinite(sum(v)):
                return np.array(v)
        return validate_float_array(_deserialize(raw, Float64MultiArray), self.n, self.what)


class RawClockReader:
    """Serialized ``rosgraph_msgs/Clock`` -> its time [ns]: little-endian CDR
    read at a fixed offset (the plant's /clock, msgdefs.encode_clock), anything
    else through rclpy's deserializer. rclpy's Python message cost the planner
    74-81 against 63-67 us of main-thread CPU per lockstep step (perf:
    ``clock__convert_to_py``, attribute lookups)."""

    _stamp = struct.Struct("<4xiI").unpack_from

    def read(self, raw: bytes) -> int:
        if len(raw) >= 12 and raw[:2] == b"\x00\x01":     # CDR, little-endian
            sec, nsec = self._stamp(raw)
        else:
            t = _deserialize(raw, Clock).clock
            sec, nsec = t.sec, t.nanosec
        return sec * 1_000_000_000 + nsec


def _deserialize(raw: bytes, msgtype: Any) -> Any:
    from rclpy.serialization import deserialize_message

    try:
        return deserialize_message(raw, msgtype)
    except Exception as err:  # noqa: BLE001 - whatever the C deserializer raises
        raise MessageRejected(Reason.UNDECODABLE, f"{len(raw)} bytes do not decode as {msgtype.__name__}: "
                              f"{err}") from None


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
