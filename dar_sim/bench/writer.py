"""BagWriter alone (the recorder's writer without DDS): messages per second
through ``BagWriter.write``, and the memory an open bag keeps per message
written (the recorder's RSS growth over a long run)."""
from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from dar_control.recording import BagWriter, msgdefs

from .proc import rss_bytes


def bench_writer(n: int = 100_000, *, topics: int = 5, directory: str | os.PathLike[str] | None = None) -> float:
    """Messages per second through BagWriter.write (172-byte JointStates, ``topics`` channels, close included)."""
    enc = msgdefs.JointStateEncoder(["q1", "q2", "q3", "q4"])
    data = enc.encode(0, np.zeros(4), np.zeros(4), np.zeros(4))
    names = [f"/dar/bench_{i}" for i in range(topics)]
    with tempfile.TemporaryDirectory(dir=directory) as tmp:
        bag = BagWriter(Path(tmp) / "bench")
        for name in names:
            bag.add_topic(name, msgdefs.JOINT_STATE)
        t0 = time.perf_counter()
        write = bag.write
        for i in range(n):
            write(names[i % topics], data, 1_000_000 * i)
        bag.close()
        return n / (time.perf_counter() - t0)


def writer_memory_per_message(n: int = 1_400_000, *, topics: int = 7, chunk_kib: int = 64) -> float:
    """RSS growth [B] per message of an open bag: ``n`` JointStates on ``topics``
    channels in the recorder's default chunks (64 KiB), after a 20k-message warm-up.
    The summary's chunk indexes grow with the run; the default, 200 s of 7 x 1 kHz."""
    enc = msgdefs.JointStateEncoder(["q1", "q2", "q3", "q4"])
    data = enc.encode(0, np.zeros(4), np.zeros(4), np.zeros(4))
    names = [f"/dar/bench_{i}" for i in range(topics)]
    warm = 20_000
    with tempfile.TemporaryDirectory() as tmp:
        bag = BagWriter(Path(tmp) / "bench", chunk_size=chunk_kib * 1024)
        for name in names:
            bag.add_topic(name, msgdefs.JOINT_STATE)
        write = bag.write
        for i in range(warm):
            write(names[i % topics], data, 1_000_000 * i)
        r0 = rss_bytes(os.getpid())
        for i in range(warm, warm + n):
            write(names[i % topics], data, 1_000_000 * i)
        grown = rss_bytes(os.getpid()) - r0
        bag.close()
    return grown / n
