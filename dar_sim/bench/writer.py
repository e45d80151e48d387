"""BagWriter alone: messages per second through ``BagWriter.write`` (the
recorder's writer without DDS)."""
from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from dar_control.recording import BagWriter, msgdefs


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
