"""The bag readers: :func:`read_messages`, :func:`read_topic_arrays` (numpy, one
array per field), :func:`read_config`, :class:`Scan` (records and chunks).

Readers work on a bag directory or a bare ``.mcap`` by one linear pass
(mcap's StreamReader for the record framing, a tight loop for chunk
contents); a file without footer is read as far as its complete chunks go,
with a :class:`TruncatedBagWarning`.
"""
from __future__ import annotations

import dataclasses
import itertools
import json
import os
import struct
import warnings
import zlib
from collections.abc import Iterable, Iterator, Mapping
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from dar_control.errors import BagError, DomainError
from dar_control.recording import msgdefs
from dar_control.recording.bagformat import _MAGIC, _MSG, _REC, CONFIG_RECORD, CUSTOM_DATA_PREFIX
from dar_control.recording.channels import FileChannels, summary_channels


class MissingTopicError(DomainError):
    """A topic asked of :func:`read_topic_arrays` is not in the recording."""


class TruncatedBagWarning(UserWarning):
    """A bag whose MCAP file has no footer (writer killed or still writing)."""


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

    def _register(self, opcode: int, data: bytes, pos: int, length: int) -> None:
        """A schema (opcode 3) or channel (4) record at ``pos`` of a chunk's ``data``; others are skipped."""
        if opcode in (3, 4):
            rec = (Schema if opcode == 3 else Channel).read(ReadDataStream(BytesIO(data[pos + 9:pos + 9 + length])))
            (self.schemas if opcode == 3 else self.channels)[rec.id] = rec

    def register_in(self, data: bytes) -> None:
        """Register the schema and channel records of one chunk's ``data``, skipping its messages."""
        pos, end, unpack_rec = 0, len(data), _REC.unpack_from
        try:
            while pos < end:
                opcode, length = unpack_rec(data, pos)
                self._register(opcode, data, pos, length)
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
                    self._register(opcode, data, pos, length)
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
