"""The bag writer, :class:`BagWriter` (rosbag2-compatible MCAP, see
:mod:`dar_control.recording.bag`), and :func:`raise_on_signals`.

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

Over 500 lines: the transactions that keep the counts equal to the file
whatever a signal interrupts. Why this writer and not mcap's ``Writer``
(speed, memory per message, signals): docs/topics.md "Bags".
"""
from __future__ import annotations

import array
import contextlib
import dataclasses
import os
import shutil
import signal
import struct
import threading
import warnings
import weakref
import zlib
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from mcap.records import (Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Metadata, MetadataIndex, Schema,
                          Statistics, SummaryOffset)

from dar_control.errors import BagError, DomainError
from dar_control.recording import msgdefs
from dar_control.recording.bagformat import (_MAGIC, _MSG, _MSG_INDEX, _REC, CONFIG_RECORD, CUSTOM_DATA_PREFIX,
                                             _encode_config, _qos_list, _record_bytes, _yaml)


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
    ``append`` an index record ``(records, length before, record)`` (a list or :class:`_SpilledRecords`).  See
    :meth:`BagWriter._settle` for how they are applied.
    """

    start: int
    end: int
    blob: bytes
    attrs: dict[str, Any]
    append: tuple[Any, int, Any] | None = None


def _tx(start: int, blob: bytes, append: tuple[Any, int, Any] | None = None, **attrs: Any) -> _Tx:
    end = start + len(blob)
    return _Tx(start, end, blob, {**attrs, "_pos": end, "_pending": None}, append)


class _SpilledRecords:
    """Record bytes appended to an unnamed temporary file (the summary's chunk
    indexes: ~190 B per chunk, at 7 x 1 kHz in 64 KiB chunks ~15 MiB an hour
    that would stay in memory); the memory kept is one 8-byte end offset per record.

    ``records[n:] = [record]`` (how a transaction applies its index record,
    :meth:`BagWriter._settle`) stores ``record`` as the n-th and drops any
    after it; done again, from a signal handler that settles the same
    transaction halfway through it, it leaves the same state: the write is
    positional and the offsets change in one slice assignment.
    """

    def __init__(self, directory: Path) -> None:
        import tempfile

        self._file = tempfile.TemporaryFile(dir=directory)   # unnamed where the OS allows: gone with the process
        self._fd = self._file.fileno()
        self._ends = array.array("Q")
        weakref.finalize(self, self._file.close)             # closed with the writer, not by the collector's warning

    def __len__(self) -> int:
        return len(self._ends)

    def __setitem__(self, where: slice, records: list[bytes]) -> None:
        (record,) = records
        n = where.start
        at = self._ends[n - 1] if n else 0
        os.pwrite(self._fd, record, at)
        self._ends[n:] = array.array("Q", [at + len(record)])

    def __iter__(self) -> Iterator[bytes]:
        start = 0
        for end in self._ends:
            yield os.pread(self._fd, end - start, start)
            start = end

    def discard(self) -> None:
        """Free the disk space (the file stays open: a settle that a close() cut into may still write)."""
        os.ftruncate(self._fd, 0)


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
        self._chunk_indexes = _SpilledRecords(self.path)     # for the summary, on disk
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
        return _tx(start, b"".join(parts), (indexes, len(indexes), _record_bytes(index)), _stats=new,
                   _chunk=bytearray(), _idx=[])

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
        self._chunk_indexes.discard()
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
                    body += r if isinstance(r, bytes) else _record_bytes(r)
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


