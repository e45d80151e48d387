"""The recorder node under load (``recorder_msgs_per_s`` of ``dar-bench``): a
publisher process (:func:`pump_main`) sends every layout topic at 1 kHz with
the nodes' QoS to a ``recorder`` process on a leased domain; the figure is
what the bag holds per second of publishing (7000 when nothing is lost).
Tests use the same publisher (:func:`pump_argv`)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

from dar_control.nodes.recorder import MSG_CLASSES, PUB_QOS, matched_topics, received_count, recorder_argv
from dar_control.recording import layout, msgdefs


def pump_main(argv: Sequence[str] | None = None) -> int:
    """A publisher process: ``--count`` messages on each of ``--topics`` at ``--rate`` Hz, with
    the QoS the nodes publish with (:data:`PUB_QOS`).

    Waits until every publisher matched ``--subscribers`` subscriptions, prints
    ``ready``, waits for ``--go-file`` to exist (the recorder's side matched
    too: see :func:`matched_topics`), then publishes message k (stamp k ms,
    every value k, ``stamp`` rows k ms) on every topic per tick, prints
    ``sent <messages> <seconds>`` and waits (bounded) for the acknowledgements.
    """
    import argparse

    import numpy as np
    import rclpy
    from rclpy.duration import Duration
    from rclpy.signals import SignalHandlerOptions


    ap = argparse.ArgumentParser(prog="recorder-pump")
    ap.add_argument("--count", type=int, required=True)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--topics", default=",".join(layout.RUN_TOPICS))
    ap.add_argument("--subscribers", type=int, default=1)
    ap.add_argument("--timeout", type=float, default=30.0)
    ap.add_argument("--go-file", default=None)
    a = ap.parse_args(argv)
    topics = [t for t in a.topics.split(",") if t]
    js = msgdefs.JointStateEncoder(layout.JOINT_NAMES)
    encoders = {layout.CONTROLLER_STATE: msgdefs.MultiArrayEncoder((6, 4), layout.field_dims(layout.CONTROLLER_FIELDS)),
                layout.FAULT: msgdefs.MultiArrayEncoder((3, 4), layout.field_dims(layout.FAULT_FIELDS)),
                layout.EFFORT_COMMAND: msgdefs.MultiArrayEncoder(4, [layout.JOINT_DIM]),
                layout.EFFORT_APPLIED: msgdefs.MultiArrayEncoder(4, [layout.JOINT_DIM])}

    def payload(topic: str, k: int) -> bytes:
        ns, x = k * 1_000_000, np.full(4, float(k))
        if topic == layout.CLOCK:
            return msgdefs.encode_clock(ns)
        if layout.TOPIC_TYPES[topic] == layout.JOINT_STATE_TYPE:
            return js.encode(ns, x, x, x)
        enc = encoders[topic]
        data = np.full(enc.shape, float(k))
        if len(enc.shape) == 2:
            data[0] = k * 1e-3          # the stamp row [s]
        return enc.encode(data)

    def wait(cond: Any, what: str) -> None:
        deadline = time.monotonic() + a.timeout
        while not cond():
            if time.monotonic() > deadline:
                raise SystemExit(f"recorder-pump: timed out after {a.timeout} s waiting for {what}")
            time.sleep(0.005)

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = rclpy.create_node(f"recorder_pump_{os.getpid()}")
        pubs = [node.create_publisher(MSG_CLASSES[layout.TOPIC_TYPES[t]], t, PUB_QOS[t]) for t in topics]
        wait(lambda: all(p.get_subscription_count() >= a.subscribers for p in pubs), "subscribers")
        print("ready", flush=True)
        if a.go_file:
            wait(lambda: os.path.exists(a.go_file), a.go_file)
        publish = [p.publish for p in pubs]
        t0 = time.perf_counter()
        for k in range(a.count):
            data = [payload(t, k) for t in topics]
            ahead = t0 + k / a.rate - time.perf_counter()
            if ahead > 0:
                time.sleep(ahead)
            for pub, d in zip(publish, data):
                pub(d)
        print(f"sent {a.count * len(topics)} {time.perf_counter() - t0:.6f}", flush=True)
        for p in pubs:
            p.wait_for_all_acked(Duration(seconds=5))
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    return 0


_PUMP = "import sys; from dar_sim.bench.recorder import pump_main; sys.exit(pump_main(sys.argv[1:]))"


def pump_argv(count: int, rate_hz: float = 1000.0, topics: Sequence[str] | None = None, *,
              subscribers: int = 1, go_file: str | os.PathLike[str] | None = None) -> list[str]:
    """Command line of the bench publisher (:func:`pump_main`)."""
    argv = [sys.executable, "-c", _PUMP, "--count", str(count), "--rate", str(rate_hz),
            "--topics", ",".join(topics or layout.RUN_TOPICS), "--subscribers", str(subscribers)]
    return argv + (["--go-file", str(go_file)] if go_file else [])


def record_bench_report(seconds: float = 5.0, *, rate_hz: float = 1000.0, topics: Sequence[str] | None = None,
                        directory: str | None = None, **recorder_params: Any) -> dict[str, Any]:
    """Publisher process (:func:`pump_main`) -> recorder process over real DDS on a leased domain.

    Returns ``{'sent', 'recorded', 'lost', 'seconds', 'msgs_per_s', 'topics'}``;
    ``msgs_per_s`` = messages in the bag / publishing time (``len(topics) *
    rate_hz`` when nothing is lost).
    """
    from dar_control.nodes.runtime import DomainLease, ros_env_vars
    from dar_control.recording import read_topic_arrays

    topics = list(topics or layout.RUN_TOPICS)
    count = max(1, int(round(seconds * rate_hz)))
    with DomainLease() as lease, tempfile.TemporaryDirectory(dir=directory) as tmp:
        env = ros_env_vars(lease.domain_id) | {"PYTHONUNBUFFERED": "1", "ROS_LOG_DIR": tmp}
        bag, go = Path(tmp) / "bench", Path(tmp) / "go"
        logs = {"recorder": Path(tmp) / "recorder.log", "pump": Path(tmp) / "pump.log"}
        argv = {"recorder": recorder_argv(bag, topics=topics, report_period_s=0.1, **recorder_params),
                "pump": pump_argv(count, rate_hz, topics, go_file=go)}
        procs: dict[str, subprocess.Popen] = {}
        try:
            for name in ("recorder", "pump"):
                with open(logs[name], "wb") as f:
                    procs[name] = subprocess.Popen(argv[name], env=env, stdout=f, stderr=subprocess.STDOUT,
                                                   start_new_session=True)
            text = lambda name: logs[name].read_text(errors="replace")  # noqa: E731
            _poll(lambda: matched_topics(text("recorder")) >= set(topics), 30.0, "the recorder to match", procs)
            go.touch()
            _poll(lambda: "sent " in text("pump"), 30.0 + 3 * seconds, "the publisher to finish", procs)
            line = next(ln for ln in text("pump").splitlines() if ln.startswith("sent "))
            sent, elapsed = int(line.split()[1]), float(line.split()[2])
            try:
                _poll(lambda: received_count(text("recorder")) == sent, 5.0, "the last messages", procs)
            except TimeoutError:
                pass   # lost messages: count what the bag holds
            procs["recorder"].send_signal(signal.SIGINT)
            if procs["recorder"].wait(timeout=30.0) != 0:
                raise RuntimeError(f"recorder exited with {procs['recorder'].returncode}:\n{text('recorder')[-2000:]}")
        finally:
            for p in procs.values():
                if p.poll() is None:
                    p.kill()
                    p.wait()
        arrays = read_topic_arrays(bag)
        per_topic = {t: len(arrays[t]) if t in arrays else 0 for t in topics}
    recorded = sum(per_topic.values())
    return {"sent": sent, "recorded": recorded, "lost": sent - recorded, "seconds": elapsed,
            "msgs_per_s": recorded / elapsed, "topics": per_topic}


def _poll(cond: Any, timeout: float, what: str, procs: Mapping[str, subprocess.Popen]) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        dead = {n: p.returncode for n, p in procs.items() if p.poll() is not None and p.returncode != 0}
        if dead:
            raise RuntimeError(f"{sorted(dead)} exited ({dead}) while waiting for {what}")
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.02)


def record_bench(seconds: float = 5.0) -> float:
    """Messages per second the recorder wrote while every layout topic was published at 1 kHz
    from another process: 7000 when nothing is lost (see :func:`record_bench_report`)."""
    return float(record_bench_report(seconds)["msgs_per_s"])
