"""BagWriter under interruption: wherever a signal lands, the counts in the MCAP summary
and in metadata.yaml equal the messages that third-party readers find in the file.

Regression for the flake of ``test_signal_finalises_the_bag[SIGTERM]`` (summary 1156
messages, chunks 1190).  ``_flush_chunk`` wrote a chunk, then updated the counts, "with
SIGINT/SIGTERM blocked" by ``pthread_sigmask``.  The mask is per thread: numpy's OpenBLAS
thread took the process-directed SIGTERM and Python ran the raising handler in the main
thread inside the section anyway.  ``close()`` from ``__exit__`` then wrote the same 34
messages again as a new chunk: 34 chunks x 34 counted, 35 x 34 in the file.

Points are injected with the tracing hooks, not real signals, so that each one is hit
exactly once: an exception before every bytecode the writer runs (a superset of where
Python runs a signal handler), and a ``close()`` wherever a handler can actually run
(function entry, return from a C call).  Left out: ``__exit__`` and the instructions of
``close`` before its ``try`` (no signal handler runs there but at their entry, and an
exception at the entry of a cleanup function skips the cleanup, whatever the code).
"""
from __future__ import annotations

import collections
import dis
import os
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader
from rosbags.highlevel import AnyReader

from dar_control.errors import BagError
from dar_control.recording import BagWriter, SignalInterrupt, msgdefs, raise_on_signals
from dar_control.recording import writer as bagmod

#: the run: a Clock flushed by flush(), a JointState that fills a chunk (flushed by write),
#: a Clock flushed by close()
SENT = [("/clock", 0), ("/dar/joint_states", 0), ("/clock", 1)]
CHUNK = 200   # bytes: more than a Clock record (43), less than a JointState record (203)
ENC = msgdefs.JointStateEncoder(["q1", "q2", "q3", "q4"])
YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
#: bytecode offsets before which an exception skips close(): all of __exit__, close up to its try
UNGUARDED = {"BagWriter.__exit__": 1 << 30,
             "BagWriter.close": min(e.start for e in dis.Bytecode(BagWriter.close).exception_entries)}
#: code that only prepares a transaction (no side effects): every 5th bytecode there
PREPARE_ONLY = {"BagWriter._chunk_tx", "BagWriter._summary_tx", "BagWriter._summary_tx.<locals>.<dictcomp>",
                "BagWriter.bag_metadata", "BagWriter.bag_metadata.<locals>.<listcomp>",
                "BagWriter.bag_metadata.<locals>.<dictcomp>", "BagWriter.add_topic",
                "BagWriter.add_topic.<locals>.prepare"}
PREPARE_STRIDE = 5


@pytest.fixture(autouse=True)
def fast_runs(monkeypatch):
    """Thousands of runs: the same YAML text cached (PyYAML's emitter was 85 % of a run), no
    fsync, no package metadata lookup.  What the file holds does not change."""
    real, cache = bagmod._yaml, {}

    def memo(data):
        key = repr(data)
        if key not in cache:
            cache[key] = real(data)
        return cache[key]
    monkeypatch.setattr(bagmod, "_yaml", memo)
    monkeypatch.setattr(bagmod.os, "fsync", lambda fd: None)
    monkeypatch.setattr(bagmod, "_version", lambda: "0+test")


def writer_code(code) -> bool:
    """BagWriter's own code, but for __del__ (garbage of an earlier run may be collected any time)."""
    return code.co_filename == bagmod.__file__ and code.co_qualname.startswith("BagWriter.") \
        and code.co_qualname != "BagWriter.__del__"


class Run:
    """One recording (:meth:`record`) with ``action(run)`` called at writer point ``point``."""

    def __init__(self, path: Path, point: int, action, *, opcodes: bool) -> None:
        self.path, self.point, self.action, self.opcodes = path, point, action, opcodes
        self.bag: BagWriter | None = None
        self.returned: list[tuple[str, int]] = []   # messages whose write() returned
        self.points = 0
        self._prepare_ops = 0
        self.returned_at_close: list[tuple[str, int]] | None = None   # close_from_handler's record
        self.count_at_close: int | None = None

    def record(self) -> None:
        with BagWriter(self.path, config={"run": "interrupted"}, chunk_size=CHUNK) as bag:
            self.bag = bag
            bag.add_topic("/clock", msgdefs.CLOCK)
            bag.add_topic("/dar/joint_states", msgdefs.JOINT_STATE)
            for topic, i in SENT:
                t = 1_000_000 * i
                if topic == "/clock":
                    bag.write(topic, msgdefs.encode_clock(t), t)
                else:
                    bag.write(topic, ENC.encode(t, np.full(4, float(i)), np.zeros(4), np.zeros(4)), t)
                self.returned.append((topic, i))
                if len(self.returned) == 1:
                    bag.flush()

    def _fire(self) -> None:
        self.points += 1
        if self.points == self.point:
            self.action(self)

    def _tracer(self, frame, event, arg):
        code = frame.f_code
        if not writer_code(code):
            return None
        frame.f_trace_opcodes = True
        guard_from = UNGUARDED.get(code.co_qualname, 0)
        prepare_only = code.co_qualname in PREPARE_ONLY

        def local(frame, event, arg):
            if event == "opcode" and frame.f_lasti >= guard_from:
                if prepare_only:
                    self._prepare_ops += 1
                    if self._prepare_ops % PREPARE_STRIDE:
                        return local
                self._fire()
            return local
        return local

    def _profiler(self, frame, event, arg):
        if event in ("call", "c_return") and writer_code(frame.f_code):
            self._fire()

    def __call__(self, *expected: type[BaseException]) -> Run:
        """Record with points counted (opcodes: ``sys.settrace``, else ``sys.setprofile``)."""
        try:
            if self.opcodes:
                sys.settrace(self._tracer)
            else:
                sys.setprofile(self._profiler)
            self.record()
        except expected:
            pass
        finally:
            sys.settrace(None)
            sys.setprofile(None)
        return self


def check_bag(path: Path, returned: list, *, anyreader: bool) -> int:
    """Every count the bag states equals what the readers find, and the file holds a prefix of
    the run, each message once, with every message whose write() returned.  Returns the count."""
    mcap = path / f"{path.name}_0.mcap"
    info = yaml.load((path / "metadata.yaml").read_text(), Loader=YAML_LOADER)["rosbag2_bagfile_information"]
    with open(mcap, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        indexed = sum(1 for _ in reader.iter_messages())
    with open(mcap, "rb") as f:   # every Message record in the file, indexed or not
        linear = [(summary.channels[r.channel_id].topic, r.log_time // 1_000_000)
                  for r in StreamReader(f, validate_crcs=True).records if isinstance(r, Message)]
    stats = summary.statistics
    in_file = collections.Counter(topic for topic, _ in linear)
    assert (stats.message_count, indexed, info["message_count"]) == (len(linear),) * 3
    assert {summary.channels[c].topic: n for c, n in stats.channel_message_counts.items() if n} == in_file
    assert {t["topic_metadata"]["name"]: t["message_count"]
            for t in info["topics_with_message_count"] if t["message_count"]} == in_file
    assert stats.chunk_count == len(summary.chunk_indexes)
    assert linear == SENT[:len(linear)] and len(linear) >= len(returned)
    if anyreader:
        with AnyReader([path]) as any_reader:
            assert any_reader.message_count == sum(1 for _ in any_reader.messages()) == len(linear)
    return len(linear)


def raise_interrupt(run: Run) -> None:
    raise SignalInterrupt(signal.SIGTERM)


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::ResourceWarning")   # BagWriter() itself interrupted: never closed
def test_an_exception_at_any_bytecode_keeps_the_counts_equal_to_the_file(tmp_path):
    total = Run(tmp_path / "count", 0, raise_interrupt, opcodes=True)().points
    assert total > 1500
    counts = collections.Counter()
    for point in range(1, total + 1):
        run = Run(tmp_path / f"p{point}" / "bag", point, raise_interrupt, opcodes=True)(KeyboardInterrupt)
        if run.bag is None:          # BagWriter() raised: no bag to finalise
            counts["no bag"] += 1
            continue
        counts[check_bag(run.path, run.returned, anyreader=point % 50 == 0)] += 1
    assert counts["no bag"] and counts[0] and counts[1] and counts[2] and counts[len(SENT)], counts


def test_sigterm_to_the_process_right_after_a_chunk_write(tmp_path, monkeypatch):
    """The flake itself: a SIGTERM sent to the process (as ``Popen.send_signal`` does) right
    after the os.write of the second chunk, with another thread there to take it, and
    raise_on_signals' handler."""
    real_write, chunks = bagmod.os.write, []
    other = threading.Event()
    taker = threading.Thread(target=other.wait, daemon=True)   # SIGTERM unblocked, like OpenBLAS'

    def write(fd, data):
        n = real_write(fd, data)
        if bytes(data[:1]) == b"\x06":   # a Chunk record
            chunks.append(n)
            if len(chunks) == 2:
                os.kill(os.getpid(), signal.SIGTERM)
                for _ in range(2000):    # until Python runs the handler, which raises out of here
                    time.sleep(0.001)
        return n
    monkeypatch.setattr(bagmod.os, "write", write)
    run = Run(tmp_path / "sig", 0, raise_interrupt, opcodes=False)
    taker.start()
    try:
        with raise_on_signals(), pytest.raises(SignalInterrupt):
            run.record()
    finally:
        other.set()
        monkeypatch.undo()
    assert check_bag(run.path, run.returned, anyreader=True) == 2   # the Clock, the JointState
    assert run.bag.message_count == 2
    assert len(chunks) == 2   # close() did not write the JointState's chunk again


def close_from_handler(run: Run) -> None:
    if run.bag is not None:
        run.returned_at_close = list(run.returned)
        run.bag.close()
        run.count_at_close = run.bag.message_count


def test_close_from_a_signal_handler_anywhere(tmp_path):
    """A handler that closes the bag, wherever Python may run it: the bag is final at once, and
    the interrupted call, when it resumes, neither corrupts it nor changes its counts."""
    total = Run(tmp_path / "count", 0, close_from_handler, opcodes=False)().points
    assert total > 100
    for point in range(1, total + 1):
        run = Run(tmp_path / f"c{point}" / "bag", point, close_from_handler, opcodes=False)(BagError)
        if run.returned_at_close is None:   # inside BagWriter(): no handler can reach it
            continue
        n = check_bag(run.path, run.returned_at_close, anyreader=point % 20 == 0)
        assert run.count_at_close == run.bag.message_count == n
