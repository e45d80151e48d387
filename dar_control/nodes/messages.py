"""Messages of the dar_aifo nodes: stamps, builders, readers and validation.

One place for what goes on the wire: :func:`joint_state_msg` /
:class:`JointStateMessage` build JointStates (a Python message, or the CDR
bytes the nodes publish), :func:`validate_joint_state` and the raw readers
(:class:`RawJointStateReader`, :class:`RawArrayReader`,
:class:`RawClockReader`) take them apart and reject what is malformed with a
:class:`Reason`; :class:`RejectCounter` counts and logs the rejects.
"""
from __future__ import annotations

import array
import math
import operator
import struct
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

import numpy as np
from builtin_interfaces.msg import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, MultiArrayLayout

from dar_control.errors import DimensionError, DomainError
from dar_control.params import JOINT_NAMES
from dar_control.recording import msgdefs

_INT32_MAX = 2**31 - 1


# --------------------------------------------------------------------- stamps
def ns_to_stamp(ns: int) -> Time:
    """Nanoseconds (>= 0) to ``builtin_interfaces/Time`` (int32 sec, uint32 nanosec)."""
    ns = int(ns)
    if ns < 0 or ns // 1_000_000_000 > _INT32_MAX:
        raise DomainError(f"stamp_ns = {ns} is outside [0, {_INT32_MAX}e9 + 999999999] ns")
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def stamp_to_ns(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


# ------------------------------------------------------------------- messages
def _doubles(values: Any, what: str, n: int | None = None) -> array.array:
    a = np.ascontiguousarray(values, dtype=np.float64)
    if a.ndim != 1:
        raise DimensionError(f"{what} must be 1-D; got shape {a.shape}")
    if n is not None and a.shape[0] != n:
        raise DimensionError(f"{what} has {a.shape[0]} elements; expected {n} (one per name)")
    out = array.array("d")
    out.frombytes(a.tobytes())
    return out


def joint_state_msg(names: Sequence[str], stamp_ns: int, position: Any,
                    velocity: Any = None, effort: Any = None, frame_id: str = "") -> JointState:
    """A JointState with every given field of ``len(names)``; ``None`` leaves a field empty."""
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.name = list(names)
    n = len(msg.name)
    msg.position = _doubles(position, "position", n)
    if velocity is not None:
        msg.velocity = _doubles(velocity, "velocity", n)
    if effort is not None:
        msg.effort = _doubles(effort, "effort", n)
    return msg


def reference_msg(stamp_ns: int, q_d: Any, qd_d: Any, qdd_d: Any,
                  names: Sequence[str] = JOINT_NAMES) -> JointState:
    """Reference point as JointState: position = q_d [rad], velocity = q̇_d [rad/s],
    effort = q̈_d, the desired *acceleration* in rad/s² (not a torque);
    ``header.stamp`` is the time the point applies (DESIGN §5)."""
    return joint_state_msg(names, stamp_ns, q_d, qd_d, qdd_d)


def float_array_msg(data: Any, labels: Sequence[tuple[str, int]]) -> Float64MultiArray:
    """Concatenated labelled segments, e.g. ``[('e', 4), ('s', 4), ('U', 4), ('sat', 4)]``.

    The ROS convention (std_msgs/MultiArrayLayout) describes one dense tensor:
    ``dim[0].stride`` = number of elements, ``dim[i].stride = dim[i].size *
    dim[i+1].stride``. Our payloads are a concatenation of 1-D blocks, so each
    dim is one segment with ``size`` = its length and ``stride`` = the number
    of elements from the segment's start to the end of the data (sizes of this
    and all following segments). Hence ``dim[0].stride`` is the total as the
    convention requires, a single segment is exactly the conventional 1-D
    layout, and segment i starts at ``data_offset + dim[0].stride - dim[i].stride``.
    ``data_offset`` is 0.
    """
    sizes = [int(s) for _, s in labels]
    names = [str(lbl) for lbl, _ in labels]
    if not labels or any(s < 0 for s in sizes) or len(set(names)) != len(names) or "" in names:
        raise DimensionError(f"labels must be unique non-empty (label, size >= 0) pairs; got {labels!r}")
    msg = Float64MultiArray()
    msg.data = _doubles(data, "data", sum(sizes))
    remaining = sum(sizes)
    for name, size in zip(names, sizes):
        msg.layout.dim.append(MultiArrayDimension(label=name, size=size, stride=remaining))
        remaining -= size
    msg.layout.data_offset = 0
    return msg


# ----------------------------------------------------------------- validation
class MessageRejected(DomainError):
    """An incoming message that cannot be used; ``reason`` is a short key for counting."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


class Reason:
    DUPLICATE_NAME = "duplicate_name"
    UNEXPECTED_NAME = "unexpected_name"
    MISSING_NAME = "missing_name"
    WRONG_LENGTH = "wrong_length"
    NON_FINITE = "non_finite"
    STAMP_BACKWARDS = "stamp_backwards"
    BAD_LAYOUT = "bad_layout"
    UNDECODABLE = "undecodable"


def _finite(a: np.ndarray, what: str) -> np.ndarray:
    if not np.isfinite(a).all():
        bad = np.flatnonzero(~np.isfinite(a)).tolist()
        raise MessageRejected(Reason.NON_FINITE, f"{what} has non-finite values at indices {bad}")
    return a


@dataclass(frozen=True)
class JointArrays:
    """Validated JointState content in the expected name order; ``None`` = field was empty."""
    stamp_ns: int
    position: np.ndarray | None
    velocity: np.ndarray | None
    effort: np.ndarray | None


def validate_joint_state(msg: JointState, names: Sequence[str] = JOINT_NAMES, *,
                         required: Iterable[str] = ("position",)) -> JointArrays:
    """Check a JointState and return its arrays reordered to ``names``.

    Names must be exactly ``names`` in any order (duplicates, extra and missing
    names are rejected). Each of position/velocity/effort is either empty
    (allowed unless listed in ``required``) or one value per name, all finite.
    Raises :class:`MessageRejected` with the reason.
    """
    got = list(msg.name)
    expected = tuple(names)
    if tuple(got) == expected:
        order = None
    else:
        if len(set(got)) != len(got):
            dup = sorted({n for n in got if got.count(n) > 1})
            raise MessageRejected(Reason.DUPLICATE_NAME, f"names {dup} appear more than once")
        extra = [n for n in got if n not in expected]
        if extra:
            raise MessageRejected(Reason.UNEXPECTED_NAME, f"names {extra} not in {list(expected)}")
        missing = [n for n in expected if n not in got]
        if missing:
            raise MessageRejected(Reason.MISSING_NAME, f"names {missing} missing")
        order = np.array([got.index(n) for n in expected])
    req = set(required)
    out = {}
    for field in ("position", "velocity", "effort"):
        raw = getattr(msg, field)
        if len(raw) == 0 and field not in req:
            out[field] = None
            continue
        if len(raw) != len(got):
            raise MessageRejected(Reason.WRONG_LENGTH,
                                  f"{field} has {len(raw)} values for {len(got)} names")
        a = np.frombuffer(raw, dtype=np.float64) if isinstance(raw, array.array) \
            else np.asarray(raw, dtype=np.float64)
        a = a[order] if order is not None else a.copy()
        out[field] = _finite(a, field)
    return JointArrays(stamp_to_ns(msg.header.stamp), **out)


def validate_reference(msg: JointState, names: Sequence[str] = JOINT_NAMES) -> JointArrays:
    """A reference needs q_d, q̇_d and q̈_d (position, velocity, effort), see :func:`reference_msg`."""
    return validate_joint_state(msg, names, required=("position", "velocity", "effort"))


def validate_float_array(msg: Float64MultiArray, size: int, what: str = "data") -> np.ndarray:
    """Exactly ``size`` finite values (the layout is not required: a hand-made
    ``[τ1, τ2, τ3, τ4]`` command is accepted)."""
    if len(msg.data) != size:
        raise MessageRejected(Reason.WRONG_LENGTH, f"{what} has {len(msg.data)} values; expected {size}")
    return _finite(np.array(msg.data, dtype=np.float64), what)


def decode_float_array(msg: Float64MultiArray,
                       expected: Sequence[tuple[str, int]] | None = None) -> dict[str, np.ndarray]:
    """Inverse of :func:`float_array_msg`: label -> array (copies), layout checked.

    With ``expected`` the labels and sizes must match it exactly (in order).
    """
    dims = list(msg.layout.dim)
    if not dims:
        raise MessageRejected(Reason.BAD_LAYOUT, "layout has no labelled dimensions")
    sizes = [int(d.size) for d in dims]
    labels = [d.label for d in dims]
    strides = [int(d.stride) for d in dims]
    want = [sum(sizes[i:]) for i in range(len(sizes))]
    if strides != want or len(set(labels)) != len(labels) or "" in labels:
        raise MessageRejected(Reason.BAD_LAYOUT,
                              f"labels {labels}, sizes {sizes}, strides {strides}; expected strides {want} "
                              "and unique non-empty labels")
    if expected is not None and list(zip(labels, sizes)) != [(str(a), int(b)) for a, b in expected]:
        raise MessageRejected(Reason.BAD_LAYOUT, f"layout {list(zip(labels, sizes))} != expected {list(expected)}")
    off = int(msg.layout.data_offset)
    if len(msg.data) != off + want[0]:
        raise MessageRejected(Reason.WRONG_LENGTH, f"{len(msg.data)} values for data_offset {off} + {want[0]}")
    data = np.array(msg.data, dtype=np.float64)
    out, start = {}, off
    for label, size in zip(labels, sizes):
        out[label] = data[start:start + size]
        start += size
    return out


class MonotonicStamp:
    """Rejects stamps that go backwards (equal stamps too unless ``allow_equal``).

    Call :meth:`check` after the content has been validated: only accepted
    stamps move the tracker. :meth:`reset` after a deliberate time jump.
    """

    def __init__(self, allow_equal: bool = True):
        self.allow_equal = allow_equal
        self.last_ns: int | None = None

    def check(self, stamp: Time | int) -> int:
        ns = stamp if isinstance(stamp, int) else stamp_to_ns(stamp)
        last = self.last_ns
        if last is not None and (ns < last or (ns == last and not self.allow_equal)):
            raise MessageRejected(Reason.STAMP_BACKWARDS, f"stamp {ns} ns after {last} ns")
        self.last_ns = ns
        return ns

    def reset(self) -> None:
        self.last_ns = None


class RejectCounter:
    """Counts rejected messages per reason; warns at most once per ``period_s``
    per reason through ``logger`` with the running count. Never raises."""

    def __init__(self, logger: Any, *, what: str = "message", period_s: float = 1.0,
                 clock: Callable[[], float] = time.monotonic):
        self._logger, self._what, self._period, self._clock = logger, what, period_s, clock
        self.counts: dict[str, int] = {}
        self._last_log: dict[str, float] = {}
        self._at_last_log: dict[str, int] = {}

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def reject(self, reason: str, detail: str = "") -> None:
        try:
            n = self.counts[reason] = self.counts.get(reason, 0) + 1
            now = self._clock()
            last = self._last_log.get(reason)
            if last is None or now - last >= self._period:
                since = n - self._at_last_log.get(reason, 0)
                self._last_log[reason], self._at_last_log[reason] = now, n
                self._logger.warning(f"rejected {self._what} ({reason}): {detail} "
                                     f"[{n} so far, {since} since last report]")
        except Exception:  # a logging failure must not take the control loop down
            pass

    def call(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        """``fn(*args, **kwargs)``, or ``None`` after counting a DomainError it raised."""
        try:
            return fn(*args, **kwargs)
        except DomainError as err:
            self.reject(getattr(err, "reason", type(err).__name__), getattr(err, "detail", str(err)))
            return None


# Building rclpy messages field by field costs 20-40 us each (every setter
# checks its value); the builders below keep one message per publisher and
# refill it, ~1-8 us (measured). publish() serialises at once, so reuse is safe.
# The nodes publish ``serialized()`` instead: CDR bytes from the recording's
# template encoders (msgdefs.JointStateEncoder / MultiArrayEncoder), which
# publish() passes on without converting a Python message (measured here,
# no subscriber: a JointState 16.0 us as a message, 6.1 us as bytes).

def _raw_doubles(x: Any) -> array.array:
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
        self.msg.data = _raw_doubles(values)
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
        m.position, m.velocity, m.effort = _raw_doubles(position), _raw_doubles(velocity), _raw_doubles(effort)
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
    """:func:`~dar_control.nodes.messages.validate_joint_state` with a fast path for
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
# (measured: ``python -m dar_sim.bench.graph reads``). The readers below take the bytes: a message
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
    :func:`~dar_control.nodes.messages.validate_float_array`."""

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


