"""What several dar_aifo nodes declare and build alike: the scenario file,
the time mode, labelled 2-D Float64MultiArray messages and a steady-clock
staleness watch."""
from __future__ import annotations

import array
import math
import struct
import time
from typing import Any, Sequence

import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, MultiArrayLayout

from dar_control.params import deep_update, load_yaml
from dar_control.recording.layout import JOINT_NAMES

from .common import JointArrays, MessageRejected, Reason, validate_float_array, validate_joint_state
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
# The nodes publish ``serialized()`` instead: CDR bytes from a template, which
# publish() passes on without converting a Python message (measured here,
# no subscriber: 6.1 against 16.0 us for a JointState, 3.5 against 10.8 us
# for a 4-vector).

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
        self._tmpl: bytearray | None = None

    def make(self, values: Any) -> Float64MultiArray:
        self.msg.data = _doubles(values)
        return self.msg

    def serialized(self, values: Any) -> bytes:
        """:meth:`make`, serialized (CDR) from a template: ``publish()`` takes the
        bytes as they are (measured: 3.5 us against 10.8 us for the message)."""
        x = np.ascontiguousarray(values, dtype="<f8").reshape(-1)
        if x.size != self.size:
            raise ValueError(f"{x.size} values for a layout of {self.size}")
        if self._tmpl is None:
            blob, self._off, _ = array_layout(self.make(np.zeros(self.size)))
            self._tmpl = bytearray(blob)
        self._tmpl[self._off:self._off + 8 * self.size] = x.tobytes()
        return bytes(self._tmpl)


class JointStateMessage:
    """A JointState with fixed names, refilled by :meth:`make`."""

    def __init__(self, names: Sequence[str] = JOINT_NAMES):
        self.msg = JointState()
        self.msg.name = list(names)
        self.names, self._tmpl = tuple(names), None

    def make(self, stamp_ns: int, position: Any, velocity: Any = (), effort: Any = ()) -> JointState:
        st = self.msg.header.stamp
        st.sec, st.nanosec = divmod(int(stamp_ns), 1_000_000_000)
        m = self.msg
        m.position, m.velocity, m.effort = _doubles(position), _doubles(velocity), _doubles(effort)
        return m

    def serialized(self, stamp_ns: int, position: Any, velocity: Any, effort: Any) -> bytes:
        """:meth:`make` with every array full, serialized (CDR) from a template:
        ``publish()`` takes the bytes as they are (6.1 us against 16.0 us)."""
        n = len(self.names)
        arrs = [np.ascontiguousarray(x, dtype="<f8").reshape(-1) for x in (position, velocity, effort)]
        if any(a.size != n for a in arrs):
            raise ValueError(f"arrays of {[a.size for a in arrs]} values for {n} names")
        if self._tmpl is None:
            blob, self._offs, _ = joint_state_layout(self.names)
            self._tmpl = bytearray(blob)
        t = self._tmpl
        struct.pack_into("<iI", t, 4, *divmod(int(stamp_ns), 1_000_000_000))
        for off, a in zip(self._offs, arrs):
            t[off:off + 8 * n] = a.tobytes()
        return bytes(t)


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
# no frame_id, little-endian CDR) is read at fixed offsets, bytes outside the
# stamp and the values compared with a template; anything else goes through
# rclpy's deserializer and the full checks, so a malformed message is
# rejected with the same reason as before.

class _CdrTemplate:
    """Where the bytes that carry meaning lie in a little-endian CDR message of
    a fixed shape: walking it with the CDR alignment rules marks padding
    (whatever the serializer left there, often not zero) as free."""

    def __init__(self, blob: bytes):
        self.blob, self.pos, self.runs = blob, 4, [(0, 4)]      # encapsulation header (0x00 0x01: CDR_LE)

    def take(self, size: int, align: int = 1) -> int:
        self.pos += -(self.pos - 4) % align                    # alignment counts from the end of the header
        at = self.pos
        self.runs.append((at, at + size))
        self.pos += size
        return at

    def string(self) -> None:
        n = struct.unpack_from("<I", self.blob, self.take(4, 4))[0]
        self.take(n)

    def doubles(self) -> int:
        n = struct.unpack_from("<I", self.blob, self.take(4, 4))[0]
        return self.take(8 * n, 8)

    def fixed(self, free: Sequence[tuple[int, int]]) -> list[tuple[int, int, bytes]]:
        """The meaningful runs outside ``free`` (the values read per message), merged."""
        out: list[list[int]] = []
        for a, b in sorted(self.runs):
            if any(a >= fa and b <= fb for fa, fb in free):
                continue
            if out and out[-1][1] == a:
                out[-1][1] = b
            else:
                out.append([a, b])
        return [(a, b, self.blob[a:b]) for a, b in out]


_Runs = list[tuple[int, int, bytes]]


def joint_state_layout(names: Sequence[str] = JOINT_NAMES) -> tuple[bytes, list[int], _Runs]:
    """CDR template of a JointState with ``names`` and every array full, the
    offsets of position, velocity and effort, and its fixed runs (all but the
    stamp, at bytes 4-11, and the values)."""
    from rclpy.serialization import serialize_message

    n = len(names)
    msg = JointState()
    msg.name = list(names)
    msg.position = msg.velocity = msg.effort = [0.0] * n
    w = _CdrTemplate(serialize_message(msg))
    stamp = w.take(8, 4)
    w.string()                                                 # frame_id
    count = w.take(4, 4)
    for _ in range(struct.unpack_from("<I", w.blob, count)[0]):
        w.string()
    offsets = [w.doubles() for _ in range(3)]
    return w.blob, offsets, w.fixed([(stamp, stamp + 8)] + [(o, o + 8 * n) for o in offsets])


def array_layout(msg: Float64MultiArray) -> tuple[bytes, int, _Runs]:
    """CDR template of ``msg`` (its layout and data length), the offset of the
    data and the fixed runs (all but the data)."""
    from rclpy.serialization import serialize_message

    w = _CdrTemplate(serialize_message(msg))
    dims = w.take(4, 4)
    for _ in range(struct.unpack_from("<I", w.blob, dims)[0]):
        w.string()                                             # label
        w.take(8, 4)                                           # size, stride
    w.take(4, 4)                                               # data_offset
    offset = w.doubles()
    return w.blob, offset, w.fixed([(offset, offset + 8 * len(msg.data))])


class RawJointStateReader:
    """Serialized ``sensor_msgs/JointState`` -> :class:`JointArrays` (see above)."""

    def __init__(self, required: Sequence[str] = ("position", "velocity"), names: Sequence[str] = JOINT_NAMES):
        self.required, self.names, self.n = tuple(required), tuple(names), len(names)
        tmpl, self.offsets, self.fixed = joint_state_layout(names)
        self.size = len(tmpl)

    def read(self, raw: bytes) -> JointArrays:
        if len(raw) == self.size and all(raw[a:b] == t for a, b, t in self.fixed):
            # copies: a read-only view of the bytes would make numba compile a
            # second signature of every kernel it reaches (a stall mid-run)
            arrs = [np.frombuffer(raw, "<f8", self.n, off).copy() for off in self.offsets]
            if math.isfinite(float(arrs[0].sum() + arrs[1].sum() + arrs[2].sum())):
                sec, nsec = struct.unpack_from("<iI", raw, 4)
                return JointArrays(sec * 1_000_000_000 + nsec, *arrs)
        return read_joint_state(_deserialize(raw, JointState), self.required, self.names)


class RawArrayReader:
    """Serialized ``std_msgs/Float64MultiArray`` of ``size`` values -> array: the
    layout the nodes publish (``joint:q1,...``) at a fixed offset, anything
    else (a hand-made ``data=[...]`` too) through
    :func:`~dar_control.nodes.common.validate_float_array`."""

    def __init__(self, size: int = len(JOINT_NAMES), what: str = "data"):
        self.n, self.what = size, what
        tmpl, self.offset, self.fixed = array_layout(ArrayMessage().make(np.zeros(size)))
        self.size = len(tmpl)

    def read(self, raw: bytes) -> np.ndarray:
        if len(raw) == self.size and all(raw[a:b] == t for a, b, t in self.fixed):
            x = np.frombuffer(raw, "<f8", self.n, self.offset).copy()
            if math.isfinite(float(x.sum())):
                return x
        return validate_float_array(_deserialize(raw, Float64MultiArray), self.n, self.what)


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
