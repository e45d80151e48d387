"""Every reader finds every channel of a bag wherever its record stands (issue 15, item 6).

Bags of four writers: hand-built MCAP files (a channel record after the first
chunk, with and without summary; channels only in the summary), the ``mcap``
library's Writer (channels inside chunks, with and without their copy in the
summary), rosbags' writer (a connection added after messages were written)
and our BagWriter (a topic added after a chunk went out, as the realtime
recorder does; closed, killed and recovered).  Each reader of ours --
``bag_topics`` (the player), ``read_messages``, ``read_topic_arrays``,
``recover_bag`` -- must find every topic with every message the bag holds.
"""
from __future__ import annotations

import os
import subprocess
import sys
import warnings
import zlib
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from mcap.data_stream import RecordBuilder
from mcap.reader import make_reader
from mcap.records import (Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Message, Schema,
                          Statistics)
from mcap.writer import Writer as McapWriter

from dar_control.nodes.player import bag_topics, messages
from dar_control.recording import TruncatedBagWarning, msgdefs, read_messages, read_topic_arrays, recover_bag
from dar_control.recording.bag import BagWriter
from dar_control.recording.channels import file_channels, summary_channels

MAGIC = b"\x89MCAP0\r\n"
JS, FA = msgdefs.JOINT_STATE, msgdefs.FLOAT64_MULTI_ARRAY
A, B = "/a/joint_states", "/b/late"             # B's channel record comes late (or only in the summary)
JSE = msgdefs.JointStateEncoder(["q1", "q2"])
FAE = msgdefs.MultiArrayEncoder((2,), [("joint", ["q1", "q2"])])


def payload(topic: str, k: int) -> bytes:
    return JSE.encode(k * 1_000_000, [k, -k], [0.0, 0.0], [1.0, 1.0]) if topic == A \
        else FAE.encode(np.array([k, 2.0 * k]))


def _bytes(*records) -> bytes:
    b = RecordBuilder()
    for r in records:
        r.write(b)
    return b.end()


SCHEMAS = {i: Schema(id=i, name=t, encoding="ros2msg", data=msgdefs.msgdef(t)[0].encode())
           for i, t in ((1, JS), (2, FA))}
CHANNELS = {i: Channel(id=i, topic=t, message_encoding="cdr", metadata={}, schema_id=i) for i, t in ((1, A), (2, B))}


def _msg(cid: int, k: int) -> Message:
    return Message(channel_id=cid, sequence=k, log_time=k * 1_000_000, publish_time=k * 1_000_000,
                   data=payload(A if cid == 1 else B, k))


def synthetic(path: Path, layout: list, *, summary: bool = True, summary_channels: bool = True) -> dict[str, int]:
    """Write an MCAP file whose data section is ``layout``: records, or lists of records
    (one chunk each); the summary repeats schemas and channels (if ``summary_channels``)
    and indexes the chunks. Returns the messages per topic the file holds."""
    out = bytearray(MAGIC + _bytes(Header(profile="ros2", library="test")))
    chunk_indexes, counts = [], Counter()
    for item in layout:
        if isinstance(item, list):
            data = _bytes(*item)
            logs = [r.log_time for r in item if isinstance(r, Message)]
            chunk = Chunk(compression="", data=data, message_start_time=min(logs), message_end_time=max(logs),
                          uncompressed_crc=zlib.crc32(data), uncompressed_size=len(data))
            raw = _bytes(chunk)
            chunk_indexes.append(ChunkIndex(
                chunk_start_offset=len(out), chunk_length=len(raw), compression="", compressed_size=len(data),
                uncompressed_size=len(data), message_start_time=min(logs), message_end_time=max(logs),
                message_index_offsets={}, message_index_length=0))
            out += raw
            counts.update(CHANNELS[r.channel_id].topic for r in item if isinstance(r, Message))
        else:
            out += _bytes(item)
    out += _bytes(DataEnd(data_section_crc=0))
    if summary:
        start = len(out)
        stats = Statistics(message_count=sum(counts.values()), schema_count=len(SCHEMAS),
                           channel_count=len(CHANNELS), attachment_count=0, metadata_count=0,
                           chunk_count=len(chunk_indexes), message_start_time=0, message_end_time=10**9,
                           channel_message_counts={c: counts[CHANNELS[c].topic] for c in CHANNELS})
        out += _bytes(*SCHEMAS.values(), *(CHANNELS.values() if summary_channels else ()), stats, *chunk_indexes)
        out += _bytes(Footer(summary_start=start, summary_offset_start=0, summary_crc=0))
    else:
        out += _bytes(Footer(summary_start=0, summary_offset_start=0, summary_crc=0))
    path.write_bytes(bytes(out + MAGIC))
    return dict(counts)


def late_channel_layout() -> list:
    return [SCHEMAS[1], SCHEMAS[2], CHANNELS[1], [_msg(1, k) for k in range(5)],
            CHANNELS[2], [m for k in range(5, 10) for m in (_msg(1, k), _msg(2, k))]]


def summary_only_layout() -> list:
    return [[m for k in range(10) for m in (_msg(1, k), _msg(2, k))]]


def mcap_writer(path: Path, *, repeat_channels: bool = True) -> dict[str, int]:
    """The mcap library's Writer: schema and channel records inside the chunk of their first message;
    B registered after the first chunk was closed (chunk_size 1 byte: one message a chunk)."""
    with open(path, "wb") as f:
        w = McapWriter(f, chunk_size=1, repeat_channels=repeat_channels)
        w.start("ros2", "test")
        ids = {A: w.register_channel(A, "cdr", w.register_schema(JS, "ros2msg", SCHEMAS[1].data))}
        for k in range(10):
            if k == 4:
                ids[B] = w.register_channel(B, "cdr", w.register_schema(FA, "ros2msg", SCHEMAS[2].data))
            for topic in ids:
                w.add_message(ids[topic], k * 1_000_000, payload(topic, k), k * 1_000_000, k)
        w.finish()
    return {A: 10, B: 6}


def rosbags_writer(path: Path) -> dict[str, int]:
    """rosbags' rosbag2 writer (mcap storage): B's connection added after 500 messages of A."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        ca = w.add_connection(A, JS, typestore=msgdefs.typestore())
        for k in range(500):
            w.write(ca, k * 1_000_000, payload(A, k))
        cb = w.add_connection(B, FA, typestore=msgdefs.typestore())
        for k in range(500, 600):
            w.write(ca, k * 1_000_000, payload(A, k))
            w.write(cb, k * 1_000_000, payload(B, k))
    return {A: 600, B: 100}


def bagwriter_late_topic(path: Path, *, close: bool = True) -> dict[str, int]:
    """BagWriter as the realtime recorder uses it: B added after chunks of A went out."""
    w = BagWriter(path, chunk_size=4096, compression="zstd")
    w.add_topic(A, JS)
    for k in range(100):
        w.write(A, payload(A, k), k * 1_000_000)
    w.add_topic(B, FA)
    for k in range(100, 200):
        w.write(A, payload(A, k), k * 1_000_000)
        w.write(B, payload(B, k), k * 1_000_000)
    if close:
        w.close()
    return {A: 200, B: 100}


KILLED = """
import os, sys
sys.path.insert(0, {test_dir!r})
from pathlib import Path
from test_bag_channels import bagwriter_late_topic
bagwriter_late_topic(Path(sys.argv[1]), close=False)
os._exit(0)                                   # as SIGKILL: no close, the open chunk lost
"""


def killed_bag(path: Path) -> Path:
    code = KILLED.format(test_dir=str(Path(__file__).parent))
    subprocess.run([sys.executable, "-c", code, str(path)], check=True, timeout=60)
    return path


def count_ours(path) -> dict[str, int]:
    return dict(Counter(t for t, _, _, _ in read_messages(path, raw=True)))


def count_mcap(path: Path) -> dict[str, int]:
    """The mcap library's own reader (indexed through the summary when there is one)."""
    with open(path, "rb") as f:
        return dict(Counter(ch.topic for _, ch, _ in make_reader(f).iter_messages()))


CASES = {
    "late-channel, summary": lambda p: synthetic(p, late_channel_layout()),
    "late-channel, no summary": lambda p: synthetic(p, late_channel_layout(), summary=False),
    "channels only in the summary": lambda p: synthetic(p, summary_only_layout()),
    "mcap Writer": mcap_writer,
    "mcap Writer, summary without channels": lambda p: mcap_writer(p, repeat_channels=False),
}


#: where mcap's own reader gets every message too (a summary without channels: KeyError;
#: without summary it reads linearly, which the others pass)
MCAP_READS = {"late-channel, summary", "late-channel, no summary", "channels only in the summary", "mcap Writer"}


@pytest.mark.parametrize("case", CASES)
def test_every_reader_finds_every_channel_of_a_synthetic_file(case, tmp_path):
    path = tmp_path / "x.mcap"
    want = CASES[case](path)
    assert set(want) == {A, B}
    topics = bag_topics(path)
    assert {t: i.msgtype for t, i in topics.items()} == {A: JS, B: FA}
    assert count_ours(path) == want
    assert Counter(t for t, _, _ in messages(path, None, None, None)) == want     # the player's stream
    arrays = read_topic_arrays(path)
    assert {t: len(a) for t, a in arrays.items()} == want
    np.testing.assert_array_equal(arrays[B]["data"][:, 1], 2.0 * arrays[B]["data"][:, 0])
    rec = recover_bag(path, tmp_path / "recovered")
    assert rec.topics == want and rec.orphan_messages == 0
    assert count_ours(rec.dst) == want
    if case in MCAP_READS:
        assert count_mcap(path) == want


def test_summary_channels_and_the_scan_fallback(tmp_path):
    """The summary is taken as is only when it lists every channel; otherwise the file is scanned."""
    full, bare, none = tmp_path / "full.mcap", tmp_path / "bare.mcap", tmp_path / "none.mcap"
    synthetic(full, summary_only_layout())
    mcap_writer(bare, repeat_channels=False)
    synthetic(none, late_channel_layout(), summary=False)
    assert file_channels(full).source == "summary" and len(file_channels(full).channels) == 2
    assert summary_channels(bare) is not None and not summary_channels(bare).complete
    assert file_channels(bare).source == "scan" and {c.topic for c in file_channels(bare).channels.values()} == {A, B}
    assert summary_channels(none) is None and file_channels(none).source == "scan"
    assert len(file_channels(none).channels) == 2


def test_rosbags_writer_with_a_late_connection(tmp_path):
    from rosbags.highlevel import AnyReader
    want = rosbags_writer(tmp_path / "rb")
    with AnyReader([tmp_path / "rb"]) as r:
        assert {c.topic: c.msgcount for c in r.connections} == want
    assert {t: i.msgtype for t, i in bag_topics(tmp_path / "rb").items()} == {A: JS, B: FA}
    assert count_ours(tmp_path / "rb") == want
    assert {t: len(a) for t, a in read_topic_arrays(tmp_path / "rb").items()} == want
    assert recover_bag(tmp_path / "rb", tmp_path / "rec").topics == want


def test_bagwriter_topic_added_after_a_chunk_closed_killed_and_recovered(tmp_path):
    """Our writer, as the realtime recorder uses it: closed, and killed (no summary) then recovered."""
    from rosbags.highlevel import AnyReader
    want = bagwriter_late_topic(tmp_path / "closed")
    assert set(bag_topics(tmp_path / "closed")) == {A, B} and count_ours(tmp_path / "closed") == want
    with AnyReader([tmp_path / "closed"]) as r:
        assert {c.topic: c.msgcount for c in r.connections} == want

    killed = killed_bag(tmp_path / "killed")
    assert not (killed / "metadata.yaml").exists()
    assert set(bag_topics(killed)) == {A, B}                  # channels found by the scan, no summary
    with pytest.warns(TruncatedBagWarning):
        partial = count_ours(killed)
    assert set(partial) == {A, B} and 0 < partial[B] <= want[B]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TruncatedBagWarning)
        rec = recover_bag(killed, tmp_path / "recovered")
    assert rec.topics == partial and not rec.was_complete
    assert set(bag_topics(rec.dst)) == {A, B} and count_ours(rec.dst) == partial
    with AnyReader([rec.dst]) as r:
        assert {c.topic: c.msgcount for c in r.connections} == partial
