"""The bag writer alone (the recorder's writer without DDS): messages per
second, and the memory an open bag keeps per message written (the recorder's
RSS growth over a long run). Each figure for BagWriter and, on the same load,
for the ``mcap`` library's Writer (issue 15, item 4: docs/topics.md "Bags")."""
from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from dar_control.recording import BagWriter, msgdefs

from .proc import rss_bytes

#: the writers compared: "ours" (BagWriter) and "mcap" (mcap.writer.Writer)
WRITERS = ("ours", "mcap")


def _open(kind: str, directory: str, names: list[str], chunk_size: int) -> tuple[Callable, Callable]:
    """(write(i, data, t_ns), close()) of a bag of ``names`` (JointStates) in ``directory``."""
    if kind == "ours":
        bag = BagWriter(Path(directory) / "bench", chunk_size=chunk_size)
        for name in names:
            bag.add_topic(name, msgdefs.JOINT_STATE)
        write = bag.write
        return (lambda i, data, t: write(names[i], data, t)), bag.close
    if kind != "mcap":
        raise ValueError(f"writer must be one of {WRITERS}, got {kind!r}")
    from mcap.writer import CompressionType, Writer

    f = open(Path(directory) / "bench.mcap", "wb")  # noqa: SIM115 - closed by the close() returned
    w = Writer(f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
    w.start(profile="ros2", library="bench")
    text, _ = msgdefs.msgdef(msgdefs.JOINT_STATE)
    schema = w.register_schema(msgdefs.JOINT_STATE, "ros2msg", text.encode())
    ids = [w.register_channel(name, "cdr", schema) for name in names]
    add = w.add_message

    def close():
        w.finish()
        f.close()
    return (lambda i, data, t: add(ids[i], t, data, t)), close


def _load(topics: int) -> tuple[bytes, list[str]]:
    enc = msgdefs.JointStateEncoder(["q1", "q2", "q3", "q4"])
    return enc.encode(0, np.zeros(4), np.zeros(4), np.zeros(4)), [f"/dar/bench_{i}" for i in range(topics)]


def bench_writer(n: int = 100_000, *, topics: int = 5, directory: str | os.PathLike[str] | None = None,
                 writer: str = "ours") -> float:
    """Messages per second through the writer (172-byte JointStates, ``topics``
    channels, 1 MiB chunks, zstd, close included)."""
    data, names = _load(topics)
    with tempfile.TemporaryDirectory(dir=directory) as tmp:
        write, close = _open(writer, tmp, names, 1 << 20)
        t0 = time.perf_counter()
        for i in range(n):
            write(i % topics, data, 1_000_000 * i)
        close()
        return n / (time.perf_counter() - t0)


def writer_memory_per_message(n: int = 1_400_000, *, topics: int = 7, chunk_kib: int = 64,
                              writer: str = "ours") -> float:
    """RSS growth [B] per message of an open bag: ``n`` JointStates on ``topics``
    channels in the recorder's default chunks (64 KiB), after a 20k-message warm-up.
    The summary's chunk indexes grow with the run; the default, 200 s of 7 x 1 kHz."""
    data, names = _load(topics)
    warm = 20_000
    with tempfile.TemporaryDirectory() as tmp:
        write, close = _open(writer, tmp, names, chunk_kib * 1024)
        for i in range(warm):
            write(i % topics, data, 1_000_000 * i)
        r0 = rss_bytes(os.getpid())
        for i in range(warm, warm + n):
            write(i % topics, data, 1_000_000 * i)
        grown = rss_bytes(os.getpid()) - r0
        close()
    return grown / n
