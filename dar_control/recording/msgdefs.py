"""ROS 2 message definitions, building and CDR (de)serialization without rclpy.

Everything here goes through the rosbags Jazzy typestore, so a bag written by
the offline simulator carries the same schemas and byte layout as one recorded
from the ROS graph.  Three kinds of helpers:

* builders (:func:`joint_state`, :func:`float64_multiarray`, :func:`clock`,
  :func:`string`) returning rosbags message objects, serialized by
  :func:`serialize`;
* encoders (:class:`JointStateEncoder`, :class:`MultiArrayEncoder`,
  :func:`encode_clock`) producing the same bytes ~10x faster, for the
  1 kHz write path (they patch a template serialized once by rosbags);
* :func:`deserialize` (tolerant of the over-long buffers that
  ``rclpy.serialization.serialize_message`` returns) and the layout parsers
  used by the vectorized numpy reader in :mod:`.bag`.

Float64MultiArray label convention
----------------------------------
Each ``MultiArrayDimension`` is a true row-major dimension (``size``,
``stride`` as the ROS docs define them).  Its ``label`` is either an axis
name (``"joint"``) or an axis name and the names of its entries,
``"joint:q1,q2,q3,q4"``.  :func:`dim_label` builds and
:func:`parse_dim_label` reads such labels.
"""
from __future__ import annotations

import functools
import operator
import struct
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
from rosbags.serde import SerdeError

from dar_control.errors import DomainError

JOINT_STATE = "sensor_msgs/msg/JointState"
FLOAT64_MULTI_ARRAY = "std_msgs/msg/Float64MultiArray"
CLOCK = "rosgraph_msgs/msg/Clock"
STRING = "std_msgs/msg/String"

_CDR_LE = b"\x00\x01\x00\x00"
_NS = 1_000_000_000
_STAMP = struct.Struct("<iI")
_F8 = np.dtype("<f8")


@functools.cache
def typestore() -> Any:
    """The rosbags ROS 2 Jazzy typestore (built once, ~0.1 s)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def msgdef(msgtype: str, store: Any = None) -> tuple[str, str]:
    """``(ros2msg text, RIHS01 hash)`` of a message type known to the typestore.

    The text is the top-level definition followed by every dependency, each
    after a line of 80 ``=`` and ``MSG: pkg/Type`` (the rosbag2 MCAP schema
    format).
    """
    from rosbags.typesys import TypesysError

    store = store or typestore()
    try:
        text, _ = store.generate_msgdef(msgtype, ros_version=2)
        digest = store.hash_rihs01(msgtype)
    except (KeyError, TypesysError):
        raise DomainError(
            f"msgtype {msgtype!r} is not in the ROS 2 Jazzy typestore; pass msgdef= explicitly"
        ) from None
    return text, digest


def split_stamp(stamp_ns: int) -> tuple[int, int]:
    """``(sec, nanosec)`` of a time in integer nanoseconds (ROS convention: nanosec >= 0)."""
    try:
        sec, nsec = divmod(operator.index(stamp_ns), _NS)
    except TypeError:
        raise DomainError(f"stamp_ns must be an integer number of nanoseconds, got {stamp_ns!r}") from None
    if not -(2**31) <= sec < 2**31:
        raise DomainError(f"stamp_ns={stamp_ns} does not fit builtin_interfaces/Time (int32 seconds)")
    return sec, nsec


def dim_label(axis: str, entries: Sequence[str] | None = None) -> str:
    """Label of one MultiArrayDimension: ``axis`` or ``axis:e1,e2,...``."""
    if not axis or ":" in axis or "," in axis:
        raise DomainError(f"axis name {axis!r} must be non-empty and contain no ':' or ','")
    if entries is None:
        return axis
    bad = [e for e in entries if not e or "," in e or ":" in e]
    if bad:
        raise DomainError(f"entry names {bad!r} of axis {axis!r} must be non-empty without ',' or ':'")
    return f"{axis}:{','.join(entries)}"


def parse_dim_label(label: str) -> tuple[str, tuple[str, ...] | None]:
    """Inverse of :func:`dim_label`: ``(axis, entries or None)``."""
    axis, sep, rest = label.partition(":")
    return axis, (tuple(rest.split(",")) if sep else None)


def _dims(shape: tuple[int, ...], dims: Sequence[Any] | None) -> list[tuple[str, int, int]]:
    """``(label, size, stride)`` per axis, row-major, from str labels or (axis, entries) pairs."""
    if dims is None:
        dims = [f"dim{i}" for i in range(len(shape))]
    if len(dims) != len(shape):
        raise DomainError(f"dims has {len(dims)} entries; expected {len(shape)} for data of shape {shape}")
    out = []
    stride = int(np.prod(shape)) if shape else 1
    for size, d in zip(shape, dims):
        if isinstance(d, str):
            label = d
        else:
            axis, entries = d
            label = dim_label(axis, list(entries))
            if len(entries) != size:
                raise DomainError(f"axis {axis!r} names {len(entries)} entries; data has {size} along it")
        out.append((label, int(size), int(stride)))
        stride //= max(size, 1)
    return out


# --------------------------------------------------------------------------- builders
def joint_state(stamp_ns: int, names: Sequence[str], position: Any = (), velocity: Any = (),
                effort: Any = (), frame_id: str = "") -> Any:
    """A rosbags ``sensor_msgs/msg/JointState``."""
    t = typestore().types
    sec, nsec = split_stamp(stamp_ns)
    return t[JOINT_STATE](
        header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
                                        frame_id=frame_id),
        name=list(names),
        position=np.asarray(position, dtype=np.float64).ravel(),
        velocity=np.asarray(velocity, dtype=np.float64).ravel(),
        effort=np.asarray(effort, dtype=np.float64).ravel(),
    )


def float64_multiarray(data: Any, dims: Sequence[Any] | None = None) -> Any:
    """A rosbags ``std_msgs/msg/Float64MultiArray`` with a row-major labelled layout.

    ``dims`` has one item per axis of ``data``: a label string, or an
    ``(axis, entry_names)`` pair that becomes ``"axis:e1,e2,..."``.
    """
    arr = np.asarray(data, dtype=np.float64)
    t = typestore().types
    dim_t = t["std_msgs/msg/MultiArrayDimension"]
    layout = t["std_msgs/msg/MultiArrayLayout"](
        dim=[dim_t(label=lb, size=sz, stride=st) for lb, sz, st in _dims(arr.shape, dims)],
        data_offset=0,
    )
    return t[FLOAT64_MULTI_ARRAY](layout=layout, data=arr.ravel())


def clock(stamp_ns: int) -> Any:
    """A rosbags ``rosgraph_msgs/msg/Clock``."""
    t = typestore().types
    sec, nsec = split_stamp(stamp_ns)
    return t[CLOCK](clock=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec))


def string(text: str) -> Any:
    """A rosbags ``std_msgs/msg/String``."""
    return typestore().types[STRING](data=str(text))


def serialize(msg: Any) -> bytes:
    """CDR bytes (little endian, with encapsulation header) of a rosbags message."""
    return bytes(typestore().serialize_cdr(msg, msg.__msgtype__))


def deserialize(data: bytes | memoryview, msgtype: str, store: Any = None) -> Any:
    """Message object from CDR bytes.

    ``rclpy.serialization.serialize_message`` (rmw_fastrtps) returns a buffer
    of the *estimated* size, up to several bytes longer than the message, which
    rosbags' strict size check rejects; such trailing bytes are accepted here.
    """
    store = store or typestore()
    try:
        return store.deserialize_cdr(data, msgtype)
    except SerdeError as exc:
        if "size mismatch" not in str(exc):
            raise DomainError(f"cannot deserialize {msgtype}: {exc}") from None
    md = store.get_msgdef(msgtype)
    func = md.deserialize_cdr_le if data[1] else md.deserialize_cdr_be
    return func(memoryview(data)[4:], 0, md.cls, store)[0]


# --------------------------------------------------------------------------- CDR layouts
class _Cursor:
    """Reads classic CDR (XCDR1) fields; alignment relative to the end of the 4-byte header."""

    __slots__ = ("buf", "pos", "e", "keep")

    def __init__(self, buf: bytes | memoryview) -> None:
        if len(buf) < 4 or buf[0] != 0 or buf[1] not in (0, 1):
            raise DomainError("not CDR data (bad encapsulation header)")
        self.buf, self.pos = buf, 4
        self.e = "<" if buf[1] else ">"
        self.keep: list[tuple[int, int]] = []  # byte ranges that carry layout (not padding)

    def align(self, n: int) -> None:
        self.pos += -(self.pos - 4) % n

    def u32(self) -> int:
        self.align(4)
        (v,) = struct.unpack_from(self.e + "I", self.buf, self.pos)
        self.keep.append((self.pos, self.pos + 4))
        self.pos += 4
        return v

    def text(self) -> str:
        n = self.u32()
        start = self.pos
        self.pos += n
        if self.pos > len(self.buf):
            raise DomainError("CDR string runs past the end of the message")
        self.keep.append((start, self.pos))
        return bytes(self.buf[start:self.pos - 1]).decode() if n else ""

    def f64seq(self) -> tuple[int, int]:
        n = self.u32()
        if n:
            self.align(8)
        off = self.pos
        self.pos += 8 * n
        if self.pos > len(self.buf):
            raise DomainError("CDR float64 sequence runs past the end of the message")
        return off, n


class JointStateLayout(NamedTuple):
    """Where the parts of one serialized JointState are."""

    endian: str
    frame_id: str
    names: tuple[str, ...]
    arrays: tuple[tuple[int, int], ...]  # (byte offset, length) of position, velocity, effort
    keep: tuple[tuple[int, int], ...]    # layout-bearing byte ranges (must match between messages)
    end: int


class MultiArrayLayout(NamedTuple):
    """Where the parts of one serialized Float64MultiArray are."""

    endian: str
    labels: tuple[str, ...]
    sizes: tuple[int, ...]
    data: tuple[int, int]                # (byte offset, length)
    keep: tuple[tuple[int, int], ...]
    end: int


def parse_joint_state(buf: bytes | memoryview) -> JointStateLayout:
    """Layout of a serialized ``sensor_msgs/msg/JointState`` (stamp at bytes 4..12)."""
    c = _Cursor(buf)
    c.pos = 12
    frame_id = c.text()
    names = tuple(c.text() for _ in range(c.u32()))
    arrays = (c.f64seq(), c.f64seq(), c.f64seq())
    return JointStateLayout(c.e, frame_id, names, arrays, tuple(c.keep), c.pos)


def parse_multiarray(buf: bytes | memoryview) -> MultiArrayLayout:
    """Layout of a serialized ``std_msgs/msg/Float64MultiArray``."""
    c = _Cursor(buf)
    labels, sizes = [], []
    for _ in range(c.u32()):
        labels.append(c.text())
        sizes.append(c.u32())
        c.u32()  # stride
    c.u32()  # data_offset
    data = c.f64seq()
    return MultiArrayLayout(c.e, tuple(labels), tuple(sizes), data, tuple(c.keep), c.pos)


# --------------------------------------------------------------------------- fast encoders
class JointStateEncoder:
    """Serializes JointState messages with fixed names and frame_id.

    ``encode(stamp_ns, position, velocity, effort)`` returns the same bytes as
    ``serialize(joint_state(...))``: a template per combination of array
    lengths is serialized once by rosbags, and encoding joins its constant
    segments with the stamp and the array bytes.
    """

    def __init__(self, names: Sequence[str], frame_id: str = "") -> None:
        self.names = tuple(names)
        self.frame_id = frame_id
        self._segments: dict[tuple[int, int, int], tuple[bytes, ...]] = {}

    def _template(self, lengths: tuple[int, int, int]) -> tuple[bytes, ...]:
        raw = serialize(joint_state(0, self.names, *(np.zeros(n) for n in lengths), frame_id=self.frame_id))
        cuts = [12]
        for off, n in parse_joint_state(raw).arrays:
            cuts += [off, off + 8 * n]
        cuts.append(len(raw))
        segs = tuple(raw[a:b] for a, b in zip(cuts[::2], cuts[1::2]))
        self._segments[lengths] = segs
        return segs

    def encode(self, stamp_ns: int, position: Any = (), velocity: Any = (), effort: Any = ()) -> bytes:
        p = np.asarray(position, _F8)
        v = np.asarray(velocity, _F8)
        e = np.asarray(effort, _F8)
        key = (p.size, v.size, e.size)
        segs = self._segments.get(key) or self._template(key)
        try:
            stamp = _STAMP.pack(*divmod(stamp_ns, _NS))
        except (struct.error, TypeError):
            split_stamp(stamp_ns)  # raises the DomainError that explains why
            raise
        return b"".join((_CDR_LE, stamp, segs[0], p.tobytes(), segs[1], v.tobytes(), segs[2],
                         e.tobytes(), segs[3]))


class MultiArrayEncoder:
    """Serializes Float64MultiArray messages of a fixed shape and labelled layout."""

    def __init__(self, shape: int | Sequence[int], dims: Sequence[Any] | None = None) -> None:
        self.shape = (int(shape),) if np.ndim(shape) == 0 else tuple(int(s) for s in shape)  # type: ignore[arg-type]
        self._raw = serialize(float64_multiarray(np.zeros(self.shape), dims))
        self.layout = parse_multiarray(self._raw)
        self.size = int(np.prod(self.shape))
        off = self.layout.data[0]
        self._head, self._tail = self._raw[:off], self._raw[off + 8 * self.size:]

    def encode(self, data: Any) -> bytes:
        arr = np.asarray(data, _F8)
        if arr.size != self.size:
            raise DomainError(f"data has {arr.size} values; expected {self.size} (shape {self.shape})")
        return b"".join((self._head, arr.tobytes(), self._tail))


def encode_clock(stamp_ns: int) -> bytes:
    """CDR bytes of ``rosgraph_msgs/msg/Clock`` (same as ``serialize(clock(stamp_ns))``)."""
    return _CDR_LE + _STAMP.pack(*split_stamp(stamp_ns))


def trim_cdr(data: bytes | memoryview, msgtype: str, store: Any = None) -> bytes:
    """``data`` cut to the length its message actually occupies.

    ``rclpy.serialization.serialize_message`` returns the rmw's *estimated*
    size (trailing garbage bytes); readers with a strict size check (rosbags)
    reject such records, so they are trimmed before they are written.  Raw
    subscription bytes are exact already.
    """
    store = store or typestore()
    md = store.get_msgdef(msgtype)
    func = md.deserialize_cdr_le if data[1] else md.deserialize_cdr_be
    try:
        _, pos = func(memoryview(data)[4:], 0, md.cls, store)
    except (struct.error, UnicodeDecodeError, ValueError) as exc:
        raise DomainError(f"data is not a serialized {msgtype}: {exc}") from None
    return bytes(data[:4 + pos])


# --------------------------------------------------------------------------- vectorized decoding
ARRAY_TYPES = (JOINT_STATE, FLOAT64_MULTI_ARRAY, CLOCK)


def _keep_index(keep: Sequence[tuple[int, int]]) -> np.ndarray:
    return np.concatenate([np.arange(a, b) for a, b in keep]) if keep else np.zeros(0, dtype=np.intp)


def _stamps(m: np.ndarray, e: str) -> np.ndarray:
    sec = m[:, 4:8].copy().view(e + "i4")[:, 0].astype(np.int64)
    return sec * _NS + m[:, 8:12].copy().view(e + "u4")[:, 0]


def _columns(m: np.ndarray, e: str, off: int, n: int) -> np.ndarray:
    return m[:, off:off + 8 * n].copy().view(e + "f8").astype(np.float64)


def decode_batch(msgtype: str, payloads: np.ndarray | Sequence[bytes | memoryview]
                 ) -> tuple[Any, dict[str, np.ndarray], np.ndarray | None]:
    """``(layout key, fields, stamps)`` of many serialized messages of one type in ARRAY_TYPES.

    ``payloads``: an (n, L) uint8 matrix or a list of bytes-likes.  One numpy
    pass when all messages have the same length and the same layout-bearing
    bytes (string lengths and contents, counts; padding and values excluded),
    else message by message.  ``key`` identifies the layout (JointState: names
    and array lengths; Float64MultiArray: labels, sizes, data length), so
    batches can be checked for consistency.  ``fields``: position/velocity/
    effort (n, k) or data (n, *sizes); ``stamps``: int64 ns or None
    (Float64MultiArray has no header).
    """
    if isinstance(payloads, np.ndarray):
        m = payloads
    elif payloads and all(len(p) == len(payloads[0]) for p in payloads):
        m = np.frombuffer(b"".join(payloads), dtype=np.uint8).reshape(len(payloads), len(payloads[0]))
    else:
        return _decode_rows(msgtype, [np.frombuffer(p, dtype=np.uint8)[None, :] for p in payloads])
    first = m[0].tobytes()
    e = "<" if first[1] else ">"
    if msgtype == CLOCK:
        if m.shape[1] < 12:
            raise DomainError("Clock message shorter than 12 bytes")
        return None, {}, _stamps(m, e)
    if msgtype == JOINT_STATE:
        lay: Any = parse_joint_state(first)
    elif msgtype == FLOAT64_MULTI_ARRAY:
        lay = parse_multiarray(first)
    else:
        raise DomainError(f"no array decoding for {msgtype}; supported: {ARRAY_TYPES}")
    keep = _keep_index(lay.keep)
    if len(m) > 1 and not (m[:, keep] == m[0, keep]).all():
        return _decode_rows(msgtype, [m[i:i + 1] for i in range(len(m))])
    if msgtype == JOINT_STATE:
        fields = {f: _columns(m, e, off, n) for f, (off, n) in zip(("position", "velocity", "effort"), lay.arrays)}
        return (lay.names, tuple(n for _, n in lay.arrays)), fields, _stamps(m, e)
    data = _columns(m, e, *lay.data)
    if lay.sizes and int(np.prod(lay.sizes)) == lay.data[1]:
        data = data.reshape(len(m), *lay.sizes)
    return (lay.labels, lay.sizes, lay.data[1]), {"data": data}, None


def _decode_rows(msgtype: str, rows: list[np.ndarray]) -> tuple[Any, dict[str, np.ndarray], np.ndarray | None]:
    parts = [decode_batch(msgtype, r) for r in rows]
    keys = {k for k, _, _ in parts}
    if len(keys) > 1:
        raise DomainError(f"{msgtype} layout changes between messages ({sorted(map(str, keys))[:2]}); "
                          f"use read_messages")
    fields = {f: np.concatenate([p[1][f] for p in parts]) for f in parts[0][1]}
    stamps = None if parts[0][2] is None else np.concatenate([p[2] for p in parts])
    return parts[0][0], fields, stamps
