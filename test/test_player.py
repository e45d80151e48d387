"""dar-play (dar_control.nodes.player): a recorded bag republished on its topics.

The ROS tests start the player as a real process and receive with an
in-process probe; every wait has a timeout. Timing is checked on arrival:
the spacing of consecutive messages at the probe against the spacing of
their log times in the bag.
"""
from __future__ import annotations

import gc
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from dar_control.errors import BagError, ConfigError
from dar_control.recording import layout, read_messages
from dar_control.recording.run_io import write_run
from dar_control.nodes.player import PlayOptions, bag_topics, check_options, messages, select_topics
from dar_sim.offline import run_offline
from dar_sim.scenario import RunOptions, build_scenario

MODULE = "dar_control.nodes.player"
JS = layout.JOINT_STATES
NS = 1_000_000_000


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    run = run_offline(build_scenario(RunOptions(duration=2.0))).run
    return write_run(run, tmp_path_factory.mktemp("play") / "run", config=run.meta)


def recorded(bag, topic):
    return [(log, data) for _, _, log, data in read_messages(bag, [topic], raw=True)]


# ------------------------------------------------------------- ROS-free parts
def test_window_and_filter_select_the_recorded_messages(bag):
    allmsgs = list(read_messages(bag, raw=True))
    t0 = allmsgs[0][2]
    got = list(messages(bag, {JS}, 0.25, 0.5))
    want = [(tp, log, d) for tp, _, log, d in allmsgs if tp == JS and 0.25e9 <= log - t0 <= 0.5e9]
    assert got == want and len(got) == 251


def test_topics_and_qos_come_from_the_bag(bag):
    info = bag_topics(bag)
    assert set(info) == {tp for tp, _, _, _ in read_messages(bag, raw=True)}
    assert all(info[tp].msgtype == layout.TOPIC_TYPES[tp] for tp in info)
    assert info[JS].msgtype == layout.JOINT_STATE_TYPE
    assert info[JS].qos["reliability"] == "reliable" and info[layout.CLOCK].qos["depth"] == 1


@pytest.mark.parametrize("kw, match", [
    ({"rate": 0.0}, "--rate"), ({"rate": float("nan")}, "--rate"), ({"start": -1.0}, "--start"),
    ({"start": 2.0, "end": 1.0}, "before --start"), ({"delay": -1.0}, "--delay"),
])
def test_bad_options(kw, match):
    with pytest.raises(ConfigError, match=match):
        check_options(PlayOptions(bag="x", **kw))


def test_unknown_topic_or_bag(bag, tmp_path):
    with pytest.raises(ConfigError, match="not in the bag"):
        select_topics(PlayOptions(bag=str(bag), topics=("/nope",)))
    with pytest.raises(BagError, match="does not exist"):
        select_topics(PlayOptions(bag=str(tmp_path / "missing")))


# ----------------------------------------------------------------- ROS tests
def _timed_subscription(probe, topic, msgtype):
    """Raw subscription that stamps each arrival with the monotonic clock; deep
    history so that a slow probe thread never drops (that would be the probe's loss)."""
    from rclpy.qos import QoSProfile
    got = []
    probe.node.create_subscription(msgtype, topic, lambda m: got.append((time.monotonic_ns(), m)),
                                   QoSProfile(depth=5000), raw=True)
    return got


def _play(ros_env, bag, *args, timeout=60.0):
    p = ros_env.start_module(MODULE, str(bag), "--no-progress", "--wait-for-subscribers", "1", "--delay", "0.3",
                             *args)
    code = p.wait(timeout)
    assert code == 0, p.output()
    return p


def _wait_for(got, n, timeout=10.0):
    from ros_harness import wait_until
    wait_until(lambda: len(got) >= n, timeout, f"{n} messages (got {len(got)})")


JITTER = """
import sys, time
import numpy as np
late, t0, k = [], time.monotonic_ns(), 0
while time.monotonic_ns() - t0 < float(sys.argv[1]) * 1e9:
    k += 1
    d = t0 + k * 1_000_000
    time.sleep(max(0.0, (d - time.monotonic_ns()) / 1e9))
    late.append(time.monotonic_ns() - d)
print(np.percentile(late, 99) / 1e6)
"""


def wakeup_jitter(seconds: float) -> subprocess.Popen:
    """The machine's own scheduling noise meanwhile: a separate process sleeping to 1 ms
    deadlines (no spinning) prints its p99 wake-up latency [ms] when done."""
    return subprocess.Popen([sys.executable, "-c", JITTER, str(seconds)], stdout=subprocess.PIPE, text=True)


@pytest.mark.ros
def test_every_message_in_order_with_the_recorded_spacing(ros_env, bag):
    """p99 of |inter-arrival - recorded spacing| <= 1 ms plus the machine's own p99
    wake-up latency at the same time (about 0.1 ms idle; other processes loading
    both cores push it to ms, and no user-space player can do better than the
    scheduler)."""
    from sensor_msgs.msg import JointState
    probe = ros_env.probe()
    got = _timed_subscription(probe, JS, JointState)
    rec = recorded(bag, JS)
    jitter = wakeup_jitter(5.0)
    gc.collect()
    gc.freeze()          # a full collection of this process (pytest, rclpy) stalls the probe ~20 ms
    try:
        p = _play(ros_env, bag)
        _wait_for(got, len(rec))
    finally:
        gc.unfreeze()
    machine = float(jitter.communicate(timeout=30)[0])
    assert [d for _, d in got] == [d for _, d in rec]          # every message, same bytes, in order
    arrival = np.diff([t for t, _ in got])
    spacing = np.diff([log for log, _ in rec])
    dev_ms = np.abs(arrival - spacing) / 1e6
    p99 = float(np.percentile(dev_ms, 99))
    print(f"spacing deviation p50 {np.median(dev_ms):.3f} ms, p99 {p99:.3f} ms, max {dev_ms.max():.3f} ms; "
          f"machine wake-up p99 {machine:.3f} ms; {p.output().splitlines()[-1]}")
    assert p99 <= 1.0 + machine, (
        f"inter-arrival deviates from the recorded spacing by {p99:.3f} ms at p99 (median "
        f"{np.median(dev_ms):.3f} ms, max {dev_ms.max():.3f} ms); machine wake-up p99 {machine:.3f} ms; "
        f"player: {p.output().splitlines()[-1]}")
    span = (got[-1][0] - got[0][0]) / NS
    assert abs(span - (rec[-1][0] - rec[0][0]) / NS) < 0.02     # no drift over the bag


@pytest.mark.ros
def test_topics_filter_plays_only_those(ros_env, bag):
    from sensor_msgs.msg import JointState
    probe = ros_env.probe()
    ref = _timed_subscription(probe, layout.REFERENCE, JointState)
    js = _timed_subscription(probe, JS, JointState)
    _play(ros_env, bag, "--topics", layout.REFERENCE)
    rec = recorded(bag, layout.REFERENCE)
    _wait_for(ref, len(rec))
    assert [d for _, d in ref] == [d for _, d in rec]
    assert js == [] and probe.node.count_publishers(JS) == 0


@pytest.mark.ros
def test_start_end_and_rate(ros_env, bag):
    from sensor_msgs.msg import JointState
    probe = ros_env.probe()
    got = _timed_subscription(probe, JS, JointState)
    _play(ros_env, bag, "--topics", JS, "--start", "0.5", "--end", "1.5", "--rate", "2")
    t0 = next(read_messages(bag, raw=True))[2]
    want = [(log, d) for log, d in recorded(bag, JS) if 0.5 * NS <= log - t0 <= 1.5 * NS]
    _wait_for(got, len(want))
    assert [d for _, d in got] == [d for _, d in want]
    span = (got[-1][0] - got[0][0]) / NS
    assert abs(span - 0.5) < 0.02                                # 1 s of bag at rate 2


@pytest.mark.ros
def test_clock_follows_the_bag_time(ros_env, bag):
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    probe = ros_env.probe()
    clock = _timed_subscription(probe, layout.CLOCK, Clock)
    js = _timed_subscription(probe, JS, JointState)
    _play(ros_env, bag, "--topics", JS, "--clock", "--end", "0.2")
    rec = [log for log, _ in recorded(bag, JS) if log <= 0.2 * NS]
    _wait_for(js, len(rec))
    _wait_for(clock, len(rec))
    from rclpy.serialization import deserialize_message
    stamps = [deserialize_message(d, Clock).clock for _, d in clock]
    assert [s.sec * NS + s.nanosec for s in stamps] == rec       # one tick per bag time, before its message


@pytest.mark.ros
def test_ctrl_c_stops_a_loop_cleanly(ros_env, bag):
    from sensor_msgs.msg import JointState
    probe = ros_env.probe()
    got = _timed_subscription(probe, JS, JointState)
    p = ros_env.start_module(MODULE, str(bag), "--no-progress", "--loop", "--topics", JS,
                             "--wait-for-subscribers", "1", "--rate", "4")
    n = len(recorded(bag, JS))
    _wait_for(got, n + 50, timeout=30.0)                         # into the second pass
    p.send_signal(signal.SIGINT)
    assert p.wait(10.0) == 0
    assert "published" in p.output()
    first_pass = [d for _, d in got[:n]]
    assert [d for _, d in got[n:n + 50]] == first_pass[:50]      # the loop starts over


@pytest.mark.ros
def test_bad_bag_exits_2(ros_env, tmp_path):
    p = ros_env.start_module(MODULE, str(tmp_path / "missing"))
    assert p.wait(30.0) == 2
    assert "does not exist" in p.output()
