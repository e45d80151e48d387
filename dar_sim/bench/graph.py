"""Bare ROS 2 baselines on this machine: what the transport and executors cost
with no control work, to read the node-graph figures against (DESIGN §9: the
VM stalls now and then, so realtime figures need a bare run beside them).

- :func:`bare_ring_steps_per_s` — a ring of ``n_procs`` rclpy processes
  passing one Float64MultiArray token (4 values, like a command); a *step* is
  one full lap, the lockstep analogue of planner → controller → fault
  injector → plant. ``in_process=True`` puts all ring nodes in one process
  and one executor.
- :func:`bare_loop_on_time_fraction` — a publisher timer at ``rate_hz`` and a
  subscriber in another process measuring inter-arrival times. A tick is *on
  time* when its interval is within ±``tolerance`` (default 20 %) of the ideal
  period; the same figure is given for the publisher's send times.
- :func:`loop_on_time_fraction` — the same subscriber process timing a
  running graph's JointState topic (``dar-bench``'s realtime figures: one
  measuring code for the graph and its bare baseline).
- :func:`read_cost_us` — CPU per received JointState [us] in a subscriber
  process: rclpy's Python message + ``read_joint_state`` against a raw
  subscription + ``RawJointStateReader`` (what the controller and the fault
  injector use), and the two readers alone on serialized bytes, no DDS.

Every process runs through :func:`dar_control.nodes.runtime.run_node` (so the
figures include our spinning and signal handling), on a freshly leased
ROS_DOMAIN_ID with LOCALHOST discovery. Run ``python -m dar_sim.bench.graph
all`` (or ``ring`` / ``loop`` / ``reads``, ``--executor events|single|both``);
each function returns a dict of figures.
"""
from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

#: how a member process is started: this module, by name
MEMBER = (sys.executable, "-m", "dar_sim.bench.graph")
LOOP_TOPIC = "/bench/loop"
EXECUTORS = ("events", "single")


# ----------------------------------------------------------------- parent side
def _run_members(members: list[list[str]], result_path: Path, timeout_s: float,
                 leader: int = 0, env: dict[str, str] | None = None) -> dict[str, Any]:
    """Start member processes, wait for the leader to exit, stop the rest; on
    a freshly leased domain, or in ``env``'s (a graph already running)."""
    import contextlib

    from dar_control.dds import apply_transport
    from dar_control.nodes.runtime import DomainLease, ros_env_vars
    with contextlib.ExitStack() as stack:
        logs = stack.enter_context(tempfile.TemporaryDirectory(prefix="dar_bench_"))
        if env is None:
            lease = stack.enter_context(DomainLease())
            env = ros_env_vars(lease.domain_id)
        env = {**env, "ROS_LOG_DIR": logs}
        apply_transport(env)           # the sessions' DDS transport (DAR_DDS_TRANSPORT; dar_control/dds.py)
        procs = [subprocess.Popen([*MEMBER, *m], env=env, stdin=subprocess.DEVNULL,
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
                 for m in members]
        try:
            try:
                procs[leader].wait(timeout_s)
            except subprocess.TimeoutExpired:
                pass
        finally:
            outputs = []
            for p in procs:
                for sig, t in ((signal.SIGINT, 5.0), (signal.SIGKILL, 5.0)):
                    if p.poll() is None:
                        p.send_signal(sig)
                        try:
                            p.wait(t)
                        except subprocess.TimeoutExpired:
                            continue
                outputs.append(p.communicate()[0].decode(errors="replace"))
        if not result_path.exists():
            raise RuntimeError(f"benchmark leader produced no result within {timeout_s} s; "
                               f"outputs:\n" + "\n---\n".join(outputs))
        res = json.loads(result_path.read_text())
        res["domain_id"] = int(env["ROS_DOMAIN_ID"])
        return res


def bare_ring_steps_per_s(n_procs: int = 4, steps: int = 3000, executor: str = "events",
                          warmup: int = 200, in_process: bool = False,
                          timeout_s: float = 180.0) -> dict[str, Any]:
    """Laps per second of a token around a ring of ``n_procs`` nodes (no work)."""
    with tempfile.TemporaryDirectory(prefix="dar_ring_") as tmp:
        out = Path(tmp) / "ring.json"
        common = ["--n", str(n_procs), "--steps", str(steps), "--warmup", str(warmup),
                  "--executor", executor, "--out", str(out)]
        if in_process:
            members = [["_ring_all", *common]]
        else:
            members = [["_ring", "--index", str(i), *common] for i in range(n_procs)]
        t0 = time.monotonic()
        res = _run_members(members, out, timeout_s)
        res["wall_s"] = round(time.monotonic() - t0, 2)
        return res


def bare_loop_on_time_fraction(rate_hz: float, duration_s: float = 5.0, executor: str = "events",
                               tolerance: float = 0.2, timeout_s: float = 60.0,
                               rt_priority: int = 0) -> dict[str, Any]:
    """On-time fraction of a bare two-process timer loop at ``rate_hz``, both
    processes SCHED_FIFO at ``rt_priority`` (0: the normal scheduler)."""
    with tempfile.TemporaryDirectory(prefix="dar_loop_") as tmp:
        out = Path(tmp) / "loop.json"
        args = ["--rate", str(rate_hz), "--executor", executor, "--rt-priority", str(rt_priority)]
        members = [["_loop_sub", *args, "--duration", str(duration_s), "--tolerance", str(tolerance),
                    "--skip", "50", "--out", str(out)],
                   ["_loop_pub", *args]]
        return _run_members(members, out, timeout_s + duration_s)


def read_cost_us(n: int = 4000, timeout_s: float = 120.0) -> dict[str, Any]:
    """CPU per JointState received [us]: message path against raw path (see the module doc)."""
    import timeit

    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState

    from dar_control.nodes.messages import JointStateMessage, RawJointStateReader, read_joint_state

    q = np.arange(4.0)
    raw = serialize_message(JointStateMessage().make(123, q, q, q))
    reader = RawJointStateReader()
    reps = 20000
    out: dict[str, Any] = {
        "decode_message_us": timeit.timeit(lambda: read_joint_state(deserialize_message(raw, JointState)),
                                           number=reps) / reps * 1e6,
        "decode_raw_us": timeit.timeit(lambda: reader.read(raw), number=reps) / reps * 1e6}
    with tempfile.TemporaryDirectory(prefix="dar_reads_") as tmp:
        res = Path(tmp) / "reads.json"
        out.update(_run_members([["_reads_sub", "--steps", str(n), "--out", str(res)],
                                 ["_reads_pub", "--steps", str(n)]], res, timeout_s))
    return {k: round(v, 1) if isinstance(v, float) else v for k, v in out.items()}


# ----------------------------------------------------------------- member side
TOKEN_SIZE = 4


def _ring_nodes(n: int, indices: list[int], steps: int, warmup: int, out: str) -> list[Any]:
    from rclpy.node import Node
    from std_msgs.msg import Float64MultiArray
    from dar_control.nodes.runtime import request_stop
    from dar_control.nodes.topics import STATE_QOS

    class Member(Node):
        def __init__(self, i: int):
            super().__init__(f"ring_{i}")
            self.pub = self.create_publisher(Float64MultiArray, f"/bench/ring_{(i + 1) % n}", STATE_QOS)
            self.create_subscription(Float64MultiArray, f"/bench/ring_{i}",
                                     self.on_token if i else self.on_lap, STATE_QOS)
            if i == 0:
                self.gen, self.laps, self.t = 0, 0, []
                self.kicked = time.monotonic()
                self.create_timer(0.2, self.kick)

        def on_token(self, msg: Any) -> None:
            self.pub.publish(msg)

        def kick(self) -> None:
            # (Re)start the token until a lap completes: messages published before
            # every link of the ring matched are lost (volatile). Tokens of an older
            # generation are dropped in on_lap, so at most one circulates.
            if self.laps == 0 and time.monotonic() - self.kicked > 0.3:
                self.gen += 1
                self.kicked = time.monotonic()
                self.pub.publish(Float64MultiArray(data=[float(self.gen), 0.0, 0.0, 0.0]))

        def on_lap(self, msg: Any) -> None:
            if int(msg.data[0]) != self.gen:
                return
            self.laps += 1
            self.t.append(time.perf_counter_ns())
            if self.laps == warmup + steps:
                t = np.array(self.t[warmup - 1:], dtype=np.int64)
                lap = np.diff(t) / 1e3
                Path(out).write_text(json.dumps({
                    "n_procs": n if len(indices) == 1 else 1, "nodes": n, "steps": steps,
                    "steps_per_s": round(steps / ((t[-1] - t[0]) / 1e9), 1),
                    "lap_p50_us": round(float(np.percentile(lap, 50)), 1),
                    "lap_p99_us": round(float(np.percentile(lap, 99)), 1),
                    "lap_max_ms": round(float(lap.max()) / 1e3, 2)}))
                request_stop()
                return
            self.pub.publish(Float64MultiArray(data=[float(self.gen), float(self.laps), 0.0, 0.0]))

    return [Member(i) for i in indices]


def _member_ring(a: argparse.Namespace, all_in_one: bool) -> int:
    from dar_control.nodes.runtime import run_node
    indices = list(range(a.n)) if all_in_one else [a.index]
    return run_node(lambda: _ring_nodes(a.n, indices, a.steps, a.warmup, a.out), [], a.executor)


def _member_loop_pub(a: argparse.Namespace) -> int:
    from rclpy.node import Node
    from std_msgs.msg import Float64MultiArray
    from dar_control.nodes.runtime import run_node
    from dar_control.nodes.topics import STATE_QOS

    class Pub(Node):
        def __init__(self) -> None:
            super().__init__("loop_pub")
            self.rt_priority = a.rt_priority      # run_node raises the process to it
            self.seq = 0
            self.pub = self.create_publisher(Float64MultiArray, LOOP_TOPIC, STATE_QOS)
            self.create_timer(1.0 / a.rate, self.tick)

        def tick(self) -> None:
            self.seq += 1
            self.pub.publish(Float64MultiArray(data=[float(self.seq), time.monotonic(), 0.0, 0.0]))

    return run_node(Pub, [], a.executor)


def _on_time(intervals: np.ndarray, period: float, tol: float) -> float:
    return float(np.mean(np.abs(intervals - period) <= tol * period)) if intervals.size else 0.0


def _member_loop_sub(a: argparse.Namespace) -> int:
    """Inter-arrival times of ``--topic`` after ``--skip`` messages, for
    ``--duration`` s. /bench/loop (the bare loop's Float64MultiArray: sequence
    number, send time) gives losses and latency too; any other topic is taken
    as a JointState, raw (arrival times only): the graph's /dar/joint_states
    is measured by this same subscriber, so the two figures compare loops,
    not measuring code."""
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from dar_control.nodes.runtime import request_stop, run_node
    from dar_control.nodes.topics import STATE_QOS
    period = 1.0 / a.rate
    bare = a.topic == LOOP_TOPIC

    class Sub(Node):
        def __init__(self) -> None:
            super().__init__("loop_sub")
            self.rt_priority = a.rt_priority
            self.seen = 0
            self.arrive: list[float] = []
            self.sent: list[float] = []
            self.seq: list[float] = []
            if bare:
                self.create_subscription(Float64MultiArray, LOOP_TOPIC, self.on_msg, STATE_QOS)
            else:
                self.create_subscription(JointState, a.topic, self.on_msg, STATE_QOS, raw=True)

        def on_msg(self, msg: Any) -> None:
            now = time.monotonic()
            self.seen += 1
            if self.seen <= a.skip:                  # start-up: matching, first timer periods
                return
            self.arrive.append(now)
            if bare:
                self.seq.append(msg.data[0])
                self.sent.append(msg.data[1])
            if now - self.arrive[0] >= a.duration:
                self.report()
                request_stop()

        def report(self) -> None:
            arr = np.array(self.arrive)
            ia = np.diff(arr)
            out = {"topic": a.topic, "rate_hz": a.rate, "tolerance": a.tolerance,
                   "duration_s": round(arr[-1] - arr[0], 3), "received": int(arr.size),
                   "achieved_hz": round((arr.size - 1) / (arr[-1] - arr[0]), 1),
                   "on_time_fraction": round(_on_time(ia, period, a.tolerance), 4),
                   "interval_p50_us": round(float(np.percentile(ia, 50)) * 1e6, 1),
                   "interval_p99_us": round(float(np.percentile(ia, 99)) * 1e6, 1),
                   "max_gap_ms": round(float(ia.max()) * 1e3, 2)}
            if bare:
                sent, seq = np.array(self.sent), np.array(self.seq)
                lat = (arr - sent) * 1e6
                out.update({"lost": int(seq[-1] - seq[0] + 1 - seq.size),
                            "send_on_time_fraction": round(_on_time(np.diff(sent), period, a.tolerance), 4),
                            "latency_p50_us": round(float(np.percentile(lat, 50)), 1),
                            "latency_p99_us": round(float(np.percentile(lat, 99)), 1)})
            Path(a.out).write_text(json.dumps(out))

    return run_node(Sub, [], a.executor)


def loop_on_time_fraction(topic: str, rate_hz: float, duration_s: float = 5.0, executor: str = "events",
                          tolerance: float = 0.2, skip: int = 50, timeout_s: float = 60.0,
                          env: dict[str, str] | None = None, rt_priority: int = 0) -> dict[str, Any]:
    """On-time fraction of ``topic`` (a JointState stream at ``rate_hz``
    published by a graph already running in ``env``'s domain), measured by the
    bare loop's subscriber process (SCHED_FIFO at ``rt_priority``, as the bare loop's)."""
    with tempfile.TemporaryDirectory(prefix="dar_loop_") as tmp:
        out = Path(tmp) / "loop.json"
        member = ["_loop_sub", "--rate", str(rate_hz), "--executor", executor, "--topic", topic,
                  "--rt-priority", str(rt_priority),
                  "--skip", str(skip), "--duration", str(duration_s), "--tolerance", str(tolerance), "--out", str(out)]
        return _run_members([member], out, timeout_s + duration_s, env=env)


def _member_reads_pub(a: argparse.Namespace) -> int:
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from dar_control.nodes.runtime import request_stop, run_node
    from dar_control.nodes.topics import STATE_QOS
    from dar_control.nodes.messages import JointStateMessage

    class Pub(Node):       # a.steps + 200 messages on /bench/obj, then on /bench/raw, at 1 kHz
        def __init__(self) -> None:
            super().__init__("reads_pub")
            self.pubs = [self.create_publisher(JointState, f"/bench/{t}", STATE_QOS) for t in ("obj", "raw")]
            self.msg, self.k, self.q = JointStateMessage(), 0, np.arange(4.0)
            self.create_timer(1e-3, self.tick)

        def tick(self) -> None:
            if not all(p.get_subscription_count() for p in self.pubs):
                return
            if self.k >= 2 * a.steps + 400:
                request_stop()
                return
            phase = min(self.k // (a.steps + 200), 1)
            self.pubs[phase].publish(self.msg.make(self.k, self.q, self.q, self.q))
            self.k += 1

    return run_node(Pub, [], "events")


def _member_reads_sub(a: argparse.Namespace) -> int:
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from dar_control.nodes.runtime import request_stop, run_node
    from dar_control.nodes.messages import RawJointStateReader, read_joint_state

    deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)

    class Sub(Node):
        def __init__(self) -> None:
            super().__init__("reads_sub")
            self.count = {"obj": 0, "raw": 0}
            self.marks: dict[str, list[tuple[float, int]]] = {"obj": [], "raw": []}
            self.reader = RawJointStateReader()
            self.create_subscription(JointState, "/bench/obj", lambda m: self.on("obj", read_joint_state, m), deep)
            self.create_subscription(JointState, "/bench/raw", lambda m: self.on("raw", self.reader.read, m), deep,
                                     raw=True)

        def mark(self, kind: str) -> None:
            self.marks[kind].append((time.process_time(), self.count[kind]))

        def on(self, kind: str, read: Any, msg: Any) -> None:
            read(msg)
            self.count[kind] += 1
            if self.count[kind] == 100:                       # skip the first 100 (matching, caches)
                self.mark(kind)
            if kind == "raw" and self.count["raw"] == 1 and self.marks["obj"]:
                self.mark("obj")                              # the message phase is over
            if kind == "raw" and self.count["raw"] == a.steps:
                self.mark("raw")
                per = {k: (m[1][0] - m[0][0]) / (m[1][1] - m[0][1]) * 1e6 for k, m in self.marks.items()}
                Path(a.out).write_text(json.dumps({"callback_message_us": per["obj"], "callback_raw_us": per["raw"],
                                                   "messages": a.steps}))
                request_stop()

    return run_node(Sub, [], "events")


# ------------------------------------------------------------------------- CLI
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("what", choices=["ring", "ring_inproc", "loop", "reads", "all",
                                     "_ring", "_ring_all", "_loop_pub", "_loop_sub", "_reads_pub", "_reads_sub"])
    ap.add_argument("--executor", default="both", help="events, single or both")
    ap.add_argument("--n", type=int, default=4)
    ap.add_argument("--index", type=int, default=0)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--rate", type=float, nargs="+", default=[500.0, 1000.0])
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--tolerance", type=float, default=0.2)
    ap.add_argument("--out", default="")
    ap.add_argument("--topic", default=LOOP_TOPIC, help="_loop_sub: the topic to time")
    ap.add_argument("--skip", type=int, default=50, help="_loop_sub: messages ignored at the start")
    ap.add_argument("--rt-priority", type=int, default=0, help="loop: SCHED_FIFO priority of both processes")
    a = ap.parse_args(argv)
    if a.what.startswith("_"):
        if a.what in ("_loop_pub", "_loop_sub"):
            a.rate = a.rate[0]
        return {"_ring": lambda: _member_ring(a, False), "_ring_all": lambda: _member_ring(a, True),
                "_loop_pub": lambda: _member_loop_pub(a), "_loop_sub": lambda: _member_loop_sub(a),
                "_reads_pub": lambda: _member_reads_pub(a), "_reads_sub": lambda: _member_reads_sub(a)}[a.what]()
    if a.what == "reads":
        print(json.dumps({"bench": "reads", **read_cost_us(a.steps)}), flush=True)
        return 0
    executors = EXECUTORS if a.executor == "both" else (a.executor,)
    for ex in executors:
        if a.what in ("ring", "all"):
            print(json.dumps({"bench": "bare_ring", "executor": ex,
                              **bare_ring_steps_per_s(a.n, a.steps, ex, a.warmup)}), flush=True)
        if a.what in ("ring_inproc", "all"):
            print(json.dumps({"bench": "bare_ring_inproc", "executor": ex,
                              **bare_ring_steps_per_s(a.n, a.steps, ex, a.warmup, in_process=True)}),
                  flush=True)
        if a.what in ("loop", "all"):
            for rate in a.rate:
                print(json.dumps({"bench": "bare_loop", "executor": ex,
                                  **bare_loop_on_time_fraction(rate, a.duration, ex, a.tolerance,
                                                                 rt_priority=a.rt_priority)}),
                      flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
