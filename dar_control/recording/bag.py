"""rosbag2-compatible MCAP bags: :class:`BagWriter` and the readers.

A bag is a directory ``<dir>/`` holding ``<dir>_0.mcap`` and, once closed,
``metadata.yaml`` (rosbag2 version 9, storage ``mcap``), readable by rosbag2,
rosbags and the mcap tools.  The MCAP file has profile ``ros2``, one
``ros2msg`` schema per message type, ``cdr`` channels with the
``offered_qos_profiles`` / ``topic_type_hash`` metadata rosbag2 writes,
zstd-compressed chunks with message indexes, a summary section, a
``rosbag2`` metadata record and the run configuration as metadata record
``dar_aifo.config`` (every value a JSON string; also in ``custom_data`` of
metadata.yaml under keys ``dar_aifo.config.<key>``).

Write path.  Records are appended to an in-memory chunk; a message is
committed by a single list append, so an exception that lands inside
:meth:`BagWriter.write` (KeyboardInterrupt from a signal) leaves no torn
record behind.  A full chunk goes to the OS in one unbuffered write, so after
SIGKILL only the open chunk is lost and
:func:`dar_control.recording.recover.recover_bag` restores the rest.  Each
write to the file is a transaction whose bookkeeping (chunk index, message
counts) is applied in one step once its bytes are in the file, and settled
by the file position if an exception cut in between (see
:class:`BagWriter`), so the summary and metadata.yaml count exactly the
messages the file holds.  Schemas, channels and the configuration are
written outside chunks at once.

Readers work on a bag directory or a bare ``.mcap`` by one linear pass
(mcap's StreamReader for the record framing, a tight loop for chunk
contents); a file without footer is read as far as its complete chunks go,
with a :class:`TruncatedBagWarning`.
"""
from __future__ import annotations

import contextlib
import dataclasses
import enum
import itertools
import json
import os
import shutil
import signal
import struct
import threading
import warnings
import zlib
from collections.abc import Callable, Iterable, Iterator, Mapping
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.exceptions import McapError
from mcap.records import (Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Message, Metadata,
                          MetadataIndex, Schema, Statistics, SummaryOffset)
from mcap.stream_reader import StreamReader

from dar_control.errors import BagError, DomainError
from dar_control.recording import msgdefs
from dar_control.recording.channels import FileChannels, summary_channels

CONFIG_RECORD = "dar_aifo.config"
CUSTOM_DATA_PREFIX = "dar_aifo.config."
_MAGIC = b"\x89MCAP0\r\n"
_MSG = struct.Struct("<BQHIQQ")       # opcode, length, channel id, sequence, log time, publish time
_REC = struct.Struct("<BQ")
_MSG_INDEX = struct.Struct("<BQHI")   # opcode, length, channel id, byte length of (time, offset) pairs
_INFINITE = {"sec": 9223372036, "nsec": 854775807}   # RMW_DURATION_INFINITE as rosbag2 writes it
_QOS_NAMES = {  # rmw enum values (metadata version <= 8) -> version-9 names
    "history": ["system_default", "keep_last", "keep_all", "unknown"],
    "reliability": ["system_default", "reliable", "best_effort", "unknown", "best_available"],
    "durability": ["system_default", "transient_local", "volatile", "unknown", "best_available"],
    "liveliness": ["system_default", "automatic", "manual_by_node", "manual_by_topic", "unknown",
                   "best_available"],
}


class MissingTopicError(DomainError):
    """A topic asked of :func:`read_topic_arrays` is not in the recording."""


class TruncatedBagWarning(UserWarning):
    """A bag whose MCAP file has no footer (writer killed or still writing)."""


class SignalInterrupt(KeyboardInterrupt):
    """Raised by :func:`raise_on_signals` for SIGINT or SIGTERM; ``exit_code`` = 128 + signum."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum
        self.exit_code = 128 + signum


@contextlib.contextmanager
def raise_on_signals(signums: Iterable[int] = (signal.SIGINT, signal.SIGTERM)) -> Iterator[None]:
    """Turn SIGINT/SIGTERM into :class:`SignalInterrupt` so ``finally``/``with`` blocks run.

    Default SIGTERM kills Python without unwinding; inside this context a
    ``with BagWriter(...)`` block finalises the bag on either signal.  Main
    thread only (a ``signal.signal`` rule).  ROS nodes do not need it: rclpy's
    own handlers end ``spin()`` on both signals and the node's ``finally``
    closes the bag.  The exception may land anywhere, also inside any
    ``BagWriter`` call (a message is committed by one list append, file writes
    are settled transactions, ``close`` finishes before it re-raises a signal
    that lands inside it), so nothing torn or miscounted is written.
    """
    def handler(signum: int, frame: Any) -> None:
        raise SignalInterrupt(signum)

    old = {s: signal.signal(s, handler) for s in signums}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


# --------------------------------------------------------------------------- QoS and config
def _duration(value: Any, what: str) -> dict[str, int]:
    if value is None:
        return dict(_INFINITE)
    if isinstance(value, Mapping):
        return {"sec": int(value["sec"]), "nsec": int(value["nsec"])}
    ns = getattr(value, "nanoseconds", value)  # rclpy Duration or int ns
    try:
        sec, nsec = divmod(int(ns), 1_000_000_000)
    except (TypeError, ValueError):
        raise DomainError(f"QoS {what} must be None, int ns, {{sec, nsec}} or a Duration; got {value!r}") from None
    return {"sec": sec, "nsec": nsec}


def _policy(kind: str, value: Any) -> str:
    names = _QOS_NAMES[kind]
    if isinstance(value, enum.Enum):
        value = value.name.lower()
    if isinstance(value, int) and 0 <= value < len(names):
        return names[value]
    if isinstance(value, str) and value.lower() in names:
        return value.lower()
    raise DomainError(f"QoS {kind} {value!r} not one of {names}")


def qos_profile(*, history: Any = "keep_last", depth: int = 10, reliability: Any = "reliable",
                durability: Any = "volatile", deadline: Any = None, lifespan: Any = None,
                liveliness: Any = "automatic", liveliness_lease_duration: Any = None,
                avoid_ros_namespace_conventions: bool = False) -> dict[str, Any]:
    """One offered QoS profile in the rosbag2 metadata-version-9 form (durations None = infinite)."""
    if int(depth) < 0:
        raise DomainError(f"QoS depth must be >= 0, got {depth}")
    return {
        "history": _policy("history", history), "depth": int(depth),
        "reliability": _policy("reliability", reliability), "durability": _policy("durability", durability),
        "deadline": _duration(deadline, "deadline"), "lifespan": _duration(lifespan, "lifespan"),
        "liveliness": _policy("liveliness", liveliness),
        "liveliness_lease_duration": _duration(liveliness_lease_duration, "liveliness_lease_duration"),
        "avoid_ros_namespace_conventions": bool(avoid_ros_namespace_conventions),
    }


def _qos_list(qos: Any) -> list[dict[str, Any]]:
    """None | dict | rclpy QoSProfile / TopicEndpointInfo | list of those -> list of profiles."""
    if qos is None:
        return [qos_profile()]
    if isinstance(qos, (list, tuple)):
        return [p for q in qos for p in _qos_list(q)]
    if isinstance(qos, Mapping):
        try:
            return [qos_profile(**qos)]
        except TypeError as exc:
            raise DomainError(f"bad QoS profile {dict(qos)!r}: {exc}") from None
    qos = getattr(qos, "qos_profile", qos)  # rclpy TopicEndpointInfo
    try:
        return [qos_profile(**{f: getattr(qos, f) for f in (
            "history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
            "liveliness_lease_duration", "avoid_ros_namespace_conventions")})]
    except AttributeError:
        raise DomainError(f"qos must be None, a dict, an rclpy QoSProfile or a list; got {qos!r}") from None


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, (set, frozenset)):
        return sorted(obj)
    if isinstance(obj, enum.Enum):
        return obj.value
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.asdict(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serializable")


def _encode_config(config: Mapping[str, Any] | None) -> dict[str, str]:
    if config is None:
        return {}
    if not isinstance(config, Mapping):
        raise DomainError(f"config must be a mapping, got {type(config).__name__}")
    out = {}
    for key, value in config.items():
        if not isinstance(key, str) or not key:
            raise DomainError(f"config keys must be non-empty strings, got {key!r}")
        try:
            out[key] = json.dumps(value, default=_json_default, sort_keys=True)
        except (TypeError, ValueError) as exc:
            raise DomainError(f"config[{key!r}] cannot be stored as JSON: {exc}") from None
    return out


def _record_bytes(record: Any) -> bytes:
    builder = RecordBuilder()
    record.write(builder)
    return builder.end()


def _yaml(data: Any) -> str:
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=False)


# --------------------------------------------------------------------------- writer
@dataclasses.dataclass(frozen=True)
class _Topic:
    id: int
    name: str
    msgtype: str
    qos: list[dict[str, Any]]
    type_hash: str


@dataclasses.dataclass(frozen=True)
class _Stats:
    """What the flushed chunks hold: messages per channel id, first and last log time."""

    counts: Mapping[int, int] = dataclasses.field(default_factory=dict)
    start: int | None = None
    end: int = 0


@dataclasses.dataclass(frozen=True, eq=False)
class _Tx:
    """Bytes to write at file offset ``start`` and the writer state once they are in the file.

    ``attrs`` are writer attributes, ``_pos`` and ``_pending`` included;
    ``append`` an index record ``(list, length before, record)``.  See
    :meth:`BagWriter._settle` for how they are applied.
    """

    start: int
    end: int
    blob: bytes
    attrs: dict[str, Any]
    append: tuple[list[Any], int, Any] | None = None


def _tx(start: int, blob: bytes, append: tuple[list[Any], int, Any] | None = None, **attrs: Any) -> _Tx:
    end = start + len(blob)
    return _Tx(start, end, blob, {**attrs, "_pos": end, "_pending": None}, append)


_CLOSE_ATTEMPTS = 10   # signals landing inside close() that it absorbs before it gives up (close() again resumes)


def _prepare_dir(path: Path, overwrite: bool) -> None:
    if path.exists() or path.is_symlink():
        if not overwrite:
            raise BagError(f"{path} exists already, not overwriting")
        if not path.is_dir():
            raise BagError(f"{path} exists and is not a bag directory, not overwriting")
        foreign = [p.name for p in path.iterdir()
                   if not (p.name.startswith("metadata.yaml") or p.suffix == ".mcap")]
        if foreign:
            raise BagError(f"{path} does not look like a bag (contains {sorted(foreign)[:3]}), not deleting it")
        shutil.rmtree(path)
    try:
        path.mkdir(parents=True)
    except FileExistsError:
        raise BagError(f"{path} exists already, not overwriting") from None


class BagWriter:
    """Writes one rosbag2-style MCAP bag directory.

    Parameters
    ----------
    path : bag directory to create (``<path>/<name>_0.mcap`` + ``metadata.yaml``)
    config : run configuration stored in the bag (any JSON-able mapping; numpy
        arrays, dataclasses, paths are converted), read back by :func:`read_config`
    overwrite : replace an existing bag directory (refused for other directories)
    chunk_size : uncompressed bytes per chunk; a SIGKILL loses at most one chunk
    compression : ``"zstd"`` (default), ``"lz4"`` or ``""``

    ``close()`` is idempotent and safe in ``finally`` blocks and from signal
    handlers; the context manager closes on any exit, exceptions included.
    An exception raised by a signal handler anywhere inside a writer call
    leaves the counts equal to what the file holds.  Thread-safe (one lock);
    writes after ``close()`` raise BagError.  Of the methods, only ``close``
    may be called from a signal handler: it finalises the bag at once, and
    a ``write`` it interrupted may or may not be in it.

    Notes
    -----
    Every change to the file is a transaction (:class:`_Tx`): its bytes and
    the bookkeeping that goes with them (chunk index, message counts, the
    emptied open chunk) are computed first, touching nothing; the bytes are
    written; then the bookkeeping is applied in one step.  If an exception
    lands between the write and that step, the next writer call (``close``
    from ``__exit__``) settles the transaction by the file position: all
    bytes there, apply it; none or some, cut the file back and forget it (its
    messages are still in the open chunk).  So a message is counted exactly
    when the chunk that stores it is in the file.  ``pthread_sigmask`` cannot
    give this: any thread may take a process-directed signal (numpy's
    OpenBLAS threads do not block it), and Python then runs the handler in
    the main thread at its next check, mask or not.
    """

    def __init__(self, path: str | os.PathLike[str], *, config: Mapping[str, Any] | None = None,
                 overwrite: bool = False, chunk_size: int = 1 << 20, compression: str | None = "zstd") -> None:
        self._fd = -1
        self._closed = True
        if not isinstance(chunk_size, int) or chunk_size <= 0:
            raise DomainError(f"chunk_size must be a positive int (bytes), got {chunk_size!r}")
        compression = (compression or "").lower()
        if compression == "none":
            compression = ""
        if compression == "zstd":
            import zstandard
            self._compress = zstandard.ZstdCompressor().compress
        elif compression == "lz4":
            import lz4.frame
            self._compress = lz4.frame.compress
        elif compression == "":
            self._compress = bytes
        else:
            raise DomainError(f"compression must be 'zstd', 'lz4' or '', got {compression!r}")
        self._compression = compression
        self._config = _encode_config(config)
        self.path = Path(path)
        _prepare_dir(self.path, overwrite)
        self.mcap_path = self.path / f"{self.path.name}_0.mcap"
        self._fd = os.open(self.mcap_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o644)
        self._closed = False
        self._closing = False
        self._phase = 0                          # close(): 1 = rosbag2 record written, 2 = summary and footer
        self._lock = threading.RLock()
        self._chunk_size = chunk_size
        self._pos = 0                            # file offset up to which every write is accounted for
        self._pending: _Tx | None = None         # a transaction written (perhaps partly) but not applied
        self._ids: dict[str, int] = {}           # topic -> channel id (hot path); emptied on close
        self._topics: dict[str, _Topic] = {}
        self._schemas: dict[str, Schema] = {}    # msgtype -> schema
        self._channels: list[Channel] = []
        self._chunk = bytearray()
        self._idx: list[tuple[int, int, int, int]] = []   # (channel, log time, offset, end) per message
        self._stats = _Stats()
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        header = _MAGIC + _record_bytes(Header(profile="ros2", library=f"dar_aifo/{_version()}"))
        self._run(lambda: _tx(0, header) if self._pos == 0 else None)
        self.add_metadata(CONFIG_RECORD, self._config)

    # ------------------------------------------------------------------ transactions
    def _run(self, prepare: Callable[[], _Tx | None]) -> None:
        """Write the transaction ``prepare()`` returns (None: nothing to do), preparing it again
        if a signal handler changed the file after it was prepared."""
        while True:
            self._settle()
            tx = prepare()
            if tx is None or self._transact(tx):
                return

    def _transact(self, tx: _Tx) -> bool:
        """Write ``tx`` and apply it; False, with nothing written, if the file moved on since ``tx``
        was prepared.  Between a check of ``_pending`` and the ``os.write`` that relies on it there is
        no call, hence no point where Python runs a signal handler."""
        if self._fd < 0:
            raise BagError(f"bag {self.path} is closed")
        if self._pos != tx.start or self._pending is not None:
            return False
        self._pending = tx
        view = memoryview(tx.blob)
        try:
            while view:
                if self._pending is not tx:   # a handler cut our partial write back (or closed the bag)
                    return False
                view = view[os.write(self._fd, view):]
        except OSError as exc:
            with contextlib.suppress(BagError):
                self._settle()
            raise BagError(f"writing {self.mcap_path}: {exc}") from exc
        self._settle()
        return True

    def _settle(self) -> None:
        """Apply the pending transaction if all its bytes are in the file, else cut the file back."""
        tx = self._pending
        if tx is None:
            return
        try:
            at = os.lseek(self._fd, 0, os.SEEK_CUR) if self._fd >= 0 else -1
            if self._pending is not tx:   # a signal handler settled it meanwhile
                return
            if at == tx.end:
                # From the check above to the end of update() there is no call, so no signal handler
                # (a close()) runs halfway through; ``attrs`` clears ``_pending`` in the same step.
                if tx.append is not None:
                    records, n, record = tx.append
                    records[n:] = [record]
                self.__dict__.update(tx.attrs)
                return
            if self._fd >= 0:
                os.lseek(self._fd, tx.start, os.SEEK_SET)
                if self._pending is not tx:
                    return
                os.ftruncate(self._fd, tx.start)
        except OSError as exc:
            raise BagError(f"writing {self.mcap_path}: {exc}") from exc
        if self._pending is tx:
            self._pending = None

    # ------------------------------------------------------------------ setup
    def _check_open(self) -> None:
        if self._closed or self._closing:
            raise BagError(f"bag {self.path} is closed")

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Write an MCAP metadata record (string keys and values) at once."""
        with self._lock:
            self._check_open()
            if not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
                raise DomainError(f"metadata {name!r} must map str to str")
            raw = _record_bytes(Metadata(name=name, metadata=dict(data)))
            self._run(lambda: self._metadata_tx(name, raw))

    def _metadata_tx(self, name: str, raw: bytes, **attrs: Any) -> _Tx:
        start, indexes = self._pos, self._metadata_indexes
        return _tx(start, raw, (indexes, len(indexes), MetadataIndex(offset=start, length=len(raw), name=name)),
                   **attrs)

    def add_topic(self, name: str, msgtype: str, qos: Any = None, *, msgdef: str | None = None,
                  type_hash: str | None = None, msgdef_encoding: str = "ros2msg") -> None:
        """Declare a topic (MCAP schema + channel).

        ``msgtype`` is ``pkg/msg/Type``; its definition comes from the rosbags
        Jazzy typestore unless ``msgdef`` (ros2msg text) is given.  ``qos``:
        None (reliable, volatile, keep_last 10), a dict of :func:`qos_profile`
        arguments, an rclpy QoSProfile / TopicEndpointInfo, or a list of them
        (one per publisher).
        """
        with self._lock:
            self._check_open()
            if not isinstance(name, str) or not name:
                raise DomainError(f"topic name must be a non-empty string, got {name!r}")
            parts = msgtype.split("/") if isinstance(msgtype, str) else []
            if len(parts) != 3 or not all(parts):
                raise DomainError(f"msgtype must look like 'pkg/msg/Type', got {msgtype!r}")
            if msgdef is None:
                msgdef, digest = msgdefs.msgdef(msgtype)
                type_hash = type_hash or digest
            profiles = _qos_list(qos)
            qos_text, encoded = _yaml(profiles), msgdef.encode()
            if name in self._topics:
                raise DomainError(f"topic {name!r} was added already")

            def prepare() -> _Tx:
                self._check_open()
                start, schemas, channels = self._pos, self._schemas, self._channels
                if name in self._topics:
                    raise DomainError(f"topic {name!r} was added already")
                schema = schemas.get(msgtype)
                blob = b""
                if schema is None:
                    schema = Schema(id=len(schemas) + 1, name=msgtype, encoding=msgdef_encoding, data=encoded)
                    blob = _record_bytes(schema)
                elif schema.data != encoded:
                    raise DomainError(f"msgtype {msgtype} added again with a different definition")
                channel = Channel(id=len(channels) + 1, topic=name, message_encoding="cdr", schema_id=schema.id,
                                  metadata={"offered_qos_profiles": qos_text,
                                            "topic_type_hash": type_hash or ""})
                topic = _Topic(channel.id, name, msgtype, profiles, type_hash or "")
                return _tx(start, blob + _record_bytes(channel), _schemas={**schemas, msgtype: schema},
                           _channels=[*channels, channel], _topics={**self._topics, name: topic},
                           _ids={**self._ids, name: channel.id})
            self._run(prepare)

    # ------------------------------------------------------------------ hot path
    def write(self, topic: str, data: bytes | bytearray | memoryview, log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        """Append one serialized (CDR) message; ``data`` is written unchanged.

        Times are integer nanoseconds (``publish_time_ns`` defaults to the log
        time).  The message reaches the file when its chunk fills, on
        :meth:`flush` or on :meth:`close`.
        """
        with self._lock:
            if self._pending is not None:   # an exception interrupted a flush: the open chunk depends on it
                self._settle()
            cid = self._ids.get(topic)
            if cid is None or self._closing:   # no call from this check to reading the open chunk
                self._check_open()
                raise DomainError(f"topic {topic!r} was not added (add_topic first); known: {sorted(self._ids)}")
            idx = self._idx
            buf = self._chunk
            off = idx[-1][3] if idx else 0
            if len(buf) != off:      # an exception tore the previous write: drop its bytes
                del buf[off:]
            try:
                head = _MSG.pack(5, 22 + len(data), cid, 0, log_time_ns,
                                 log_time_ns if publish_time_ns is None else publish_time_ns)
            except struct.error:
                raise DomainError(f"log/publish times must be ints in [0, 2**64) ns, got {log_time_ns!r}, "
                                  f"{publish_time_ns!r}") from None
            buf += head
            buf += data
            idx.append((cid, log_time_ns, off, len(buf)))   # the commit point
            if len(buf) >= self._chunk_size:
                self._run(self._chunk_tx)

    def write_message(self, topic: str, msg: Any, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Serialize and append a rosbags message (``msgdefs`` builders) or an rclpy message."""
        top = self._topics.get(topic)
        if top is None:
            self._check_open()
            raise DomainError(f"topic {topic!r} was not added (add_topic first)")
        msgtype = getattr(msg, "__msgtype__", None)
        if msgtype is not None:
            data = msgdefs.serialize(msg)
        else:  # an rclpy message; serialize_message over-allocates, so trim
            from rclpy.serialization import serialize_message
            mod = type(msg).__module__.split(".")
            msgtype = f"{mod[0]}/msg/{type(msg).__name__}"
            data = msgdefs.trim_cdr(serialize_message(msg), msgtype)
        if msgtype != top.msgtype:
            raise DomainError(f"topic {topic!r} carries {top.msgtype}, got a {msgtype}")
        self.write(topic, data, log_time_ns, publish_time_ns)

    def flush(self) -> None:
        """Write the open chunk now (e.g. from a 1 s timer: bounds what a SIGKILL can lose in time)."""
        with self._lock:
            self._check_open()
            self._run(self._chunk_tx)

    def _chunk_tx(self) -> _Tx | None:
        """The open chunk and its message indexes; applied, they count its messages and empty it."""
        start, buf, idx, stats, indexes = self._pos, self._chunk, self._idx, self._stats, self._chunk_indexes
        if not idx:
            return None
        data = bytes(memoryview(buf)[:idx[-1][3]])
        cids, times, offsets, _ = zip(*idx)
        t0, t1 = min(times), max(times)
        c = np.array(cids, dtype=np.uint16)
        pairs = np.empty((len(idx), 2), dtype="<u8")
        pairs[:, 0] = times
        pairs[:, 1] = offsets
        compressed = self._compress(data)
        chunk = _record_bytes(Chunk(compression=self._compression, data=compressed,
                                    message_start_time=t0, message_end_time=t1,
                                    uncompressed_crc=zlib.crc32(data), uncompressed_size=len(data)))
        parts = [chunk]
        index_offsets: dict[int, int] = {}
        counts = dict(stats.counts)
        pos = start + len(chunk)
        for cid in np.unique(c).tolist():
            sel = pairs[c == cid]
            rec = _MSG_INDEX.pack(7, 6 + sel.nbytes, cid, sel.nbytes) + sel.tobytes()
            index_offsets[cid] = pos
            counts[cid] = counts.get(cid, 0) + len(sel)
            pos += len(rec)
            parts.append(rec)
        index = ChunkIndex(
            message_start_time=t0, message_end_time=t1, chunk_start_offset=start, chunk_length=len(chunk),
            message_index_offsets=index_offsets, message_index_length=pos - start - len(chunk),
            compression=self._compression, compressed_size=len(compressed), uncompressed_size=len(data))
        new = _Stats(counts, t0 if stats.start is None else min(stats.start, t0), max(stats.end, t1))
        return _tx(start, b"".join(parts), (indexes, len(indexes), index), _stats=new, _chunk=bytearray(), _idx=[])

    # ------------------------------------------------------------------ close
    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def message_count(self) -> int:
        """Messages written so far (including the open chunk)."""
        with self._lock:
            stats, idx = self._stats, self._idx
            return sum(stats.counts.values()) + len(idx)

    def bag_metadata(self) -> dict[str, Any]:
        """The rosbag2 BagMetadata (metadata.yaml without its wrapper) as of the last flushed chunk."""
        stats, topics = self._stats, self._topics
        start = stats.start or 0
        duration = stats.end - start if stats.start is not None else 0
        total = sum(stats.counts.values())
        name = self.mcap_path.name
        return {
            "version": 9, "storage_identifier": "mcap", "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start}, "message_count": total,
            "topics_with_message_count": [
                {"topic_metadata": {"name": t.name, "type": t.msgtype, "serialization_format": "cdr",
                                    "offered_qos_profiles": t.qos, "type_description_hash": t.type_hash},
                 "message_count": stats.counts.get(t.id, 0)} for t in topics.values()],
            "compression_format": "", "compression_mode": "", "relative_file_paths": [name],
            "files": [{"path": name, "starting_time": {"nanoseconds_since_epoch": start},
                       "duration": {"nanoseconds": duration}, "message_count": total}],
            "custom_data": {CUSTOM_DATA_PREFIX + k: v for k, v in self._config.items()} or None,
            "ros_distro": "jazzy",
        }

    def close(self) -> None:
        """Finish the open chunk, write summary, footer and metadata.yaml. Idempotent.

        A KeyboardInterrupt or SystemExit raised inside (a second signal) is
        held back until the bag is finalised, then raised.  After any other
        error the bag stays unfinished and another ``close()`` resumes.
        """
        attempts, interrupt = 0, None
        while True:   # the try starts at once: no call before it where a signal handler could raise
            try:
                with self._lock:
                    if not self._closed:
                        self._finish()
                break
            except (KeyboardInterrupt, SystemExit) as exc:
                interrupt, attempts = exc, attempts + 1
                if attempts >= _CLOSE_ATTEMPTS:
                    raise
            except Exception:
                if not self._closed:   # else a close() from a signal handler finished meanwhile
                    raise
                break
        if interrupt is not None:
            raise interrupt

    def _finish(self) -> None:
        """The steps of close(); each is done once, so after an interruption it starts again safely."""
        self._closing = True
        self._ids = {}
        self._run(self._chunk_tx)
        self._run(self._rosbag2_tx)
        self._run(self._summary_tx)
        if self._fd >= 0:
            os.fsync(self._fd)
            fd, self._fd = self._fd, -1
            if fd >= 0:
                os.close(fd)
        if not self._closed:
            meta = self.path / "metadata.yaml"
            tmp = meta.with_name("metadata.yaml.tmp")
            tmp.write_text(_yaml({"rosbag2_bagfile_information": self.bag_metadata()}), encoding="utf-8")
            os.replace(tmp, meta)
        self._chunk, self._idx = bytearray(), []   # an interrupted write() appends to the old ones
        self._closed = True

    def _rosbag2_tx(self) -> _Tx | None:
        """The ``rosbag2`` metadata record (metadata.yaml as of the last chunk), once."""
        if self._phase >= 1:
            return None
        raw = _record_bytes(Metadata(name="rosbag2", metadata={"serialized_metadata": _yaml(self.bag_metadata())}))
        return self._metadata_tx("rosbag2", raw, _phase=1)

    def _summary_tx(self) -> _Tx | None:
        """Data End, summary section, footer and closing magic, once."""
        if self._phase >= 2:
            return None
        base, stats = self._pos, self._stats
        data_end = _record_bytes(DataEnd(data_section_crc=0))
        start = base + len(data_end)
        summary = Statistics(
            message_count=sum(stats.counts.values()), schema_count=len(self._schemas),
            channel_count=len(self._channels), attachment_count=0, metadata_count=len(self._metadata_indexes),
            chunk_count=len(self._chunk_indexes), message_start_time=stats.start or 0,
            message_end_time=stats.end, channel_message_counts={c.id: stats.counts.get(c.id, 0)
                                                                for c in self._channels})
        groups = [(0x03, list(self._schemas.values())), (0x04, self._channels), (0x0B, [summary]),
                  (0x08, self._chunk_indexes), (0x0D, self._metadata_indexes)]
        body = bytearray()
        offsets = []
        for opcode, records in groups:
            if records:
                group_start = len(body)
                for r in records:
                    body += _record_bytes(r)
                offsets.append(SummaryOffset(group_opcode=opcode, group_start=start + group_start,
                                             group_length=len(body) - group_start))
        offset_start = start + len(body)
        for o in offsets:
            body += _record_bytes(o)
        crc = zlib.crc32(_REC.pack(0x02, 20) + struct.pack("<QQ", start, offset_start), zlib.crc32(body))
        footer = _record_bytes(Footer(summary_start=start, summary_offset_start=offset_start, summary_crc=crc))
        return _tx(base, data_end + bytes(body) + footer + _MAGIC, _phase=2)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __del__(self) -> None:
        # not finalised here, left as a crash leaves it; getattr: __init__ may have been cut short
        if not getattr(self, "_closed", True) and self._fd >= 0:
            self._closed = True
            with contextlib.suppress(Exception):
                os.close(self._fd)
                warnings.warn(f"BagWriter({self.path}) was never closed; recover it with dar-bag-recover",
                              ResourceWarning, stacklevel=1)


def _version() -> str:
    try:
        from importlib.metadata import version
        return version("dar_aifo")
    except Exception:  # noqa: BLE001 - not installed: a source checkout
        return "0+unknown"


# --------------------------------------------------------------------------- reading
def mcap_files(path: str | os.PathLike[str]) -> list[Path]:
    """The .mcap files of a bag directory (metadata.yaml order, else sorted) or of a bare .mcap path."""
    path = Path(path)
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise BagError(f"{path} does not exist")
    meta = path / "metadata.yaml"
    if meta.is_file():
        try:
            info = yaml.safe_load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
            names = list(info["relative_file_paths"])
        except (yaml.YAMLError, KeyError, TypeError) as exc:
            raise BagError(f"{meta} is not rosbag2 metadata: {exc}") from None
        if info.get("storage_identifier") != "mcap" or info.get("compression_mode"):
            raise BagError(f"{path}: only uncompressed-file mcap bags are supported")
        files = [path / n for n in names]
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            raise BagError(f"{path}: files listed in metadata.yaml are missing: {missing}")
        return files
    files = sorted(path.glob("*.mcap"))
    if not files:
        raise BagError(f"{path} holds no .mcap file")
    return files


class _RawIndex:
    """A Message Index record left unparsed: channel id and its (log time, offset) pairs as bytes."""

    __slots__ = ("channel_id", "pairs")

    def __init__(self, channel_id: int, pairs: bytes) -> None:
        self.channel_id, self.pairs = channel_id, pairs


class _LinearReader(StreamReader):
    """StreamReader that hands Message Index records over raw.

    StreamReader decodes each index entry in Python (more than half of the
    read time); the numpy path reads them with one ``np.frombuffer``.  If
    mcap renames this private hook, the override is dead code: indexes are
    then parsed the slow way and ignored.
    """

    def _read_record(self, opcode: int, length: int) -> Any:
        if opcode == 0x07:
            cid = self._stream.read2()
            return _RawIndex(cid, self._stream.read(self._stream.read4()))
        return super()._read_record(opcode, length)


class Scan:
    """One linear pass over an MCAP file, complete or truncated.

    ``chunks()`` yields ``(data, index)`` per chunk in file order: the
    decompressed, CRC-checked records and the chunk's message indexes
    ``{channel id: pairs bytes}``; ``batches()`` yields the messages of each
    chunk as ``(channel id, log time, publish time, data)``.  ``schemas`` and
    ``channels`` start as ``known`` (default: the file's summary section, see
    :mod:`.channels`) and, like ``metadata``, fill as their records are met
    in the data section, between or inside chunks.  Afterwards ``complete`` says
    whether the footer was read, ``good_bytes`` where the last intact record
    ended, ``error`` why reading stopped early, ``corrupt_chunks`` how many
    chunks failed their CRC or decompression.
    """

    def __init__(self, path: str | os.PathLike[str], known: FileChannels | None = None) -> None:
        self.path = Path(path)
        if known is None:
            known = summary_channels(self.path)
        self.schemas: dict[int, Schema] = dict(known.schemas) if known else {}
        self.channels: dict[int, Channel] = dict(known.channels) if known else {}
        self.metadata: list[Metadata] = []
        self.complete = False
        self.good_bytes = 0
        self.error: str | None = None
        self.corrupt_chunks = 0
        self.size = self.path.stat().st_size
        self._zstd: Any = None

    def records(self) -> Iterator[Any]:
        """Top-level records (chunks unopened), stopping quietly at a truncated tail."""
        with open(self.path, "rb") as f:
            if f.read(8) != _MAGIC:
                raise BagError(f"{self.path} is not an MCAP file")
            f.seek(0)
            it = iter(_LinearReader(f, emit_chunks=True).records)
            while True:
                try:
                    rec = next(it)
                except StopIteration:
                    break
                except (McapError, struct.error, ValueError, UnicodeDecodeError) as exc:
                    self.error = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
                    break
                self.good_bytes = f.tell()
                if isinstance(rec, Schema):
                    self.schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    self.channels[rec.id] = rec
                elif isinstance(rec, Metadata):
                    self.metadata.append(rec)
                elif isinstance(rec, Footer):
                    self.complete = True
                yield rec

    def chunks(self) -> Iterator[tuple[bytes, dict[int, bytes]]]:
        pending: Chunk | None = None
        index: dict[int, bytes] = {}
        for rec in itertools.chain(self.records(), [None]):
            if isinstance(rec, _RawIndex):
                if pending is not None:
                    index[rec.channel_id] = rec.pairs
                continue
            if pending is not None:
                data = self._decompress(pending)
                if data is not None:
                    yield data, index
                pending, index = None, {}
            if isinstance(rec, Chunk):
                pending = rec
            elif isinstance(rec, Message):  # unchunked files: one record per "chunk"
                yield _MSG.pack(5, 22 + len(rec.data), rec.channel_id, rec.sequence, rec.log_time,
                                rec.publish_time) + rec.data, {}

    def batches(self) -> Iterator[list[tuple[int, int, int, memoryview]]]:
        for data, _ in self.chunks():
            batch = self.messages_in(data)
            if batch:
                yield batch

    def _decompress(self, chunk: Chunk) -> bytes | None:
        try:
            if chunk.compression == "zstd":
                if self._zstd is None:
                    import zstandard
                    self._zstd = zstandard.ZstdDecompressor()
                data = self._zstd.decompress(chunk.data, max_output_size=chunk.uncompressed_size)
            elif chunk.compression == "lz4":
                import lz4.frame
                data = lz4.frame.decompress(chunk.data)
            elif chunk.compression == "":
                data = chunk.data
            else:
                raise ValueError(f"unsupported compression {chunk.compression!r}")
            if len(data) != chunk.uncompressed_size or (
                    chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc):
                raise ValueError("size or CRC mismatch")
        except (ValueError, RuntimeError, McapError) as exc:  # zstd/lz4 errors subclass these
            self.corrupt_chunks += 1
            self.error = f"corrupt chunk: {exc}"
            return None
        return data

    def register_in(self, data: bytes) -> None:
        """Register the schema and channel records of one chunk's ``data``, skipping its messages."""
        pos, end, unpack_rec = 0, len(data), _REC.unpack_from
        try:
            while pos < end:
                opcode, length = unpack_rec(data, pos)
                if opcode in (3, 4):
                    rec = (Schema if opcode == 3 else Channel).read(
                        ReadDataStream(BytesIO(data[pos + 9:pos + 9 + length])))
                    (self.schemas if opcode == 3 else self.channels)[rec.id] = rec
                pos += 9 + length
        except (struct.error, McapError, UnicodeDecodeError):
            self.corrupt_chunks += 1
            self.error = "corrupt chunk: records overrun the chunk"

    def messages_in(self, data: bytes) -> list[tuple[int, int, int, memoryview]]:
        """Messages of one chunk by a plain loop; schema/channel records inside chunks are registered."""
        out = []
        view = memoryview(data)
        pos, end = 0, len(data)
        unpack_msg, unpack_rec = _MSG.unpack_from, _REC.unpack_from
        try:
            while pos < end:
                if data[pos] == 5:
                    _, length, cid, _, log, pub = unpack_msg(data, pos)
                    out.append((cid, log, pub, view[pos + 31:pos + 9 + length]))
                else:
                    opcode, length = unpack_rec(data, pos)
                    if opcode in (3, 4):
                        rec = (Schema if opcode == 3 else Channel).read(
                            ReadDataStream(BytesIO(data[pos + 9:pos + 9 + length])))
                        (self.schemas if opcode == 3 else self.channels)[rec.id] = rec
                pos += 9 + length
        except (struct.error, McapError, UnicodeDecodeError):
            pos = -1
        if pos != end:
            self.corrupt_chunks += 1
            self.error = "corrupt chunk: records overrun the chunk"
        return out


def _indexed_groups(data: bytes, index: dict[int, bytes]) -> dict[int, tuple[np.ndarray, Any]] | None:
    """Per channel ``(log times, payloads)`` of a chunk located through its message indexes.

    Payloads are an (n, L) uint8 matrix when all have length L, else a list.
    None unless the indexes account for every byte of the chunk (then the
    plain loop of :meth:`Scan.messages_in` takes over).
    """
    arr = np.frombuffer(data, dtype=np.uint8)
    view = memoryview(data)
    out: dict[int, tuple[np.ndarray, Any]] = {}
    covered = 0
    for cid, raw in index.items():
        pairs = np.frombuffer(raw, dtype="<u8").reshape(-1, 2)
        offs = pairs[:, 1].astype(np.intp)
        if offs.size == 0:
            continue
        if offs.max() + 31 > len(data) or (arr[offs] != 5).any() or \
                ((arr[offs + 9] | (arr[offs + 10].astype(np.intp) << 8)) != cid).any():
            return None
        lengths = arr[offs[:, None] + np.arange(1, 9)].copy().view("<u8")[:, 0].astype(np.intp)
        covered += int(lengths.sum()) + 9 * len(lengths)
        if covered > len(data) or (lengths < 22).any() or (offs + 9 + lengths).max() > len(data):
            return None
        size = lengths - 22
        starts = offs + 31
        step = np.diff(starts)
        if (size == size[0]).all():
            n = int(size[0])
            if len(step) and (step == step[0]).all() and step[0] >= n:  # topics written in a fixed cycle
                payloads: Any = np.lib.stride_tricks.as_strided(
                    arr[starts[0]:], shape=(len(starts), n), strides=(int(step[0]), 1), writeable=False)
            else:
                payloads = np.frombuffer(b"".join([view[o:o + n] for o in starts.tolist()]),
                                         dtype=np.uint8).reshape(len(starts), n)
        else:
            payloads = [view[o:o + n] for o, n in zip(starts.tolist(), size.tolist())]
        out[cid] = (pairs[:, 0].astype(np.int64), payloads)
    return out if covered == len(data) else None


def _warn_truncated(scan: Scan) -> None:
    warnings.warn(TruncatedBagWarning(
        f"{scan.path}: no MCAP footer (the writer was killed or is still writing); read the complete chunks "
        f"only, {scan.size - scan.good_bytes} trailing bytes ignored ({scan.error or 'clean end'}); "
        f"`dar-bag-recover` rewrites it as a valid bag"), stacklevel=3)


class _Decoder:
    """Deserializes with types registered from the bag's own schemas (rosbags)."""

    def __init__(self) -> None:
        from rosbags.typesys import Stores, get_typestore
        self._store = get_typestore(Stores.EMPTY)
        self._stores: dict[int, Any] = {}

    def store_for(self, schema: Schema | None) -> Any:
        if schema is None or schema.encoding != "ros2msg" or not schema.data:
            return msgdefs.typestore()
        store = self._stores.get(schema.id)
        if store is None:
            from rosbags.typesys import Stores, get_types_from_msg, get_typestore
            from rosbags.typesys.base import TypesysError
            typs = get_types_from_msg(schema.data.decode(), schema.name)
            try:
                self._store.register(typs)
                store = self._store
            except TypesysError:  # conflicting definitions in one bag: give this schema its own store
                store = get_typestore(Stores.EMPTY)
                store.register(typs)
            self._stores[schema.id] = store
        return store


def read_messages(path: str | os.PathLike[str], topics: Iterable[str] | None = None, *,
                  raw: bool = False) -> Iterator[tuple[str, str, int, Any]]:
    """``(topic, msgtype, log_time_ns, message)`` for every message, in file order.

    File order is log-time order for bags written with non-decreasing log
    times (all BagWriter users here).  ``message`` is a rosbags message object,
    or the CDR bytes with ``raw=True`` (e.g. for ``Publisher.publish``).  A
    truncated file is read as far as its complete chunks go, with a
    :class:`TruncatedBagWarning`.
    """
    wanted = None if topics is None else set(topics)
    decoder = None if raw else _Decoder()
    for file in mcap_files(path):
        scan = Scan(file)
        cache: dict[int, tuple[str, str, Any] | None] = {}
        for batch in scan.batches():
            for cid, log, _, data in batch:
                info = cache.get(cid, False)
                if info is False:
                    ch = scan.channels.get(cid)
                    if ch is None:               # no channel record (yet): not cached, one may follow
                        continue
                    schema = scan.schemas.get(ch.schema_id)
                    info = None if wanted is not None and ch.topic not in wanted else (
                        ch.topic, schema.name if schema else "", None if raw else decoder.store_for(schema))
                    cache[cid] = info
                if info is None:
                    continue
                topic, msgtype, store = info
                yield topic, msgtype, log, bytes(data) if raw else msgdefs.deserialize(data, msgtype, store)
        if not scan.complete:
            _warn_truncated(scan)


def read_config(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The run configuration stored by ``BagWriter(config=...)`` ({} if the bag has none)."""
    files = mcap_files(path)
    scan = Scan(files[0])
    for rec in scan.records():
        if isinstance(rec, Metadata) and rec.name == CONFIG_RECORD:
            return {k: json.loads(v) for k, v in rec.metadata.items()}
    meta = Path(path) / "metadata.yaml"
    if meta.is_file():
        custom = yaml.safe_load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"].get("custom_data")
        return {k[len(CUSTOM_DATA_PREFIX):]: json.loads(v) for k, v in (custom or {}).items()
                if k.startswith(CUSTOM_DATA_PREFIX)}
    return {}


def recorded_topics(path: str | os.PathLike[str]) -> set[str] | None:
    """The topics metadata.yaml lists (no MCAP read), None without a readable
    metadata.yaml (a bag whose writer was killed: scan it instead)."""
    meta = Path(path) / "metadata.yaml"
    try:
        info = yaml.safe_load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
        return {t["topic_metadata"]["name"] for t in info.get("topics_with_message_count") or ()}
    except (OSError, yaml.YAMLError, KeyError, TypeError):
        return None


# --------------------------------------------------------------------------- numpy fast path
@dataclasses.dataclass(frozen=True)
class TopicArrays:
    """One topic as arrays, rows in log-time order.

    ``stamp`` is header.stamp (JointState), clock (Clock) or the log time
    (Float64MultiArray, which has no header).  ``fields``: JointState
    ``position``, ``velocity``, ``effort`` of shape (N, n); Float64MultiArray
    ``data`` of shape (N, *dim sizes) (or (N, k) when the layout does not
    cover the data).  ``names``: JointState joint names; ``labels``:
    Float64MultiArray dimension labels (see :func:`msgdefs.parse_dim_label`).
    """

    topic: str
    msgtype: str
    log_time: np.ndarray
    stamp: np.ndarray
    fields: Mapping[str, np.ndarray]
    names: tuple[str, ...] = ()
    labels: tuple[str, ...] = ()

    def __getitem__(self, key: str) -> np.ndarray:
        return self.fields[key]

    def __len__(self) -> int:
        return len(self.log_time)

    @property
    def axes(self) -> tuple[tuple[str, tuple[str, ...] | None], ...]:
        return tuple(msgdefs.parse_dim_label(lb) for lb in self.labels)


ARRAY_TYPES = msgdefs.ARRAY_TYPES


def read_topic_arrays(path: str | os.PathLike[str], topics: Iterable[str] | None = None) -> dict[str, TopicArrays]:
    """Topics of type JointState, Float64MultiArray and Clock as numpy arrays (vectorized CDR decoding).

    ``topics=None`` takes every topic of those types.  Raises MissingTopicError
    (a DomainError) for a requested topic that is missing, DomainError for one
    of another type, or whose layout
    (joint names, array lengths, dim labels) changes mid-recording.
    """
    wanted = None if topics is None else set(topics)
    got: dict[str, dict[str, Any]] = {}
    for file in mcap_files(path):
        scan = Scan(file)
        for data, index in scan.chunks():
            groups = _indexed_groups(data, index) if index else None
            if groups is None:
                loose: dict[int, tuple[list[int], list[memoryview]]] = {}
                for cid, log, _, payload in scan.messages_in(data):
                    g = loose.setdefault(cid, ([], []))
                    g[0].append(log)
                    g[1].append(payload)
                groups = {cid: (np.array(g[0], dtype=np.int64), g[1]) for cid, g in loose.items()}
            for cid, (logs, payloads) in groups.items():
                ch = scan.channels.get(cid)
                schema = scan.schemas.get(ch.schema_id) if ch else None
                if ch is None or schema is None or (wanted is not None and ch.topic not in wanted):
                    continue
                acc = got.setdefault(ch.topic, {"msgtype": schema.name, "key": None, "parts": []})
                if schema.name not in ARRAY_TYPES:
                    continue
                key, fields, stamps = msgdefs.decode_batch(schema.name, payloads)
                if acc["parts"] and key != acc["key"]:
                    raise DomainError(f"topic {ch.topic}: layout changes from {acc['key']} to {key}; "
                                      f"use read_messages")
                acc["key"] = key
                acc["parts"].append((logs, stamps, fields))
        for ch in scan.channels.values():
            schema = scan.schemas.get(ch.schema_id)
            if schema is not None and (wanted is None or ch.topic in wanted):
                got.setdefault(ch.topic, {"msgtype": schema.name, "key": None, "parts": []})
        if not scan.complete:
            _warn_truncated(scan)
    for topic in sorted(wanted or ()):
        if topic not in got:
            raise MissingTopicError(f"topic {topic!r} is not in {path}; topics: {sorted(got)}")
        if got[topic]["msgtype"] not in ARRAY_TYPES:
            raise DomainError(f"topic {topic!r} is a {got[topic]['msgtype']}; arrays only for {ARRAY_TYPES}")
    return {topic: _assemble(topic, acc) for topic, acc in got.items() if acc["msgtype"] in ARRAY_TYPES}


def _assemble(topic: str, acc: dict[str, Any]) -> TopicArrays:
    msgtype, parts, key = acc["msgtype"], acc["parts"], acc["key"]
    if parts:
        log = np.concatenate([p[0] for p in parts])
        stamp = log if parts[0][1] is None else np.concatenate([p[1] for p in parts])
        fields = {f: np.concatenate([p[2][f] for p in parts]) for f in parts[0][2]}
    else:
        log = stamp = np.zeros(0, dtype=np.int64)
        fields = {f: np.zeros((0, 0)) for f in
                  {msgdefs.JOINT_STATE: ("position", "velocity", "effort"),
                   msgdefs.FLOAT64_MULTI_ARRAY: ("data",)}.get(msgtype, ())}
    if len(log) > 1 and np.any(np.diff(log) < 0):
        order = np.argsort(log, kind="stable")
        log, stamp = log[order], stamp[order]
        fields = {f: v[order] for f, v in fields.items()}
    return TopicArrays(topic, msgtype, log, stamp, fields,
                       names=key[0] if key and msgtype == msgdefs.JOINT_STATE else (),
                       labels=key[0] if key and msgtype == msgdefs.FLOAT64_MULTI_ARRAY else ())
