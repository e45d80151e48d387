"""Lockstep writers hold what a reader outside the loop has not yet taken.

The recorder is not part of the lockstep ring: the loop runs on while it is
descheduled, so the loop's writers (and the controller_state / fault writers)
keep the samples it has not acknowledged, up to the recorder's own depth (1000).
Over shared memory the reader's port queue also buffers; over UDP loopback
the writer's history is the only buffer."""
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from rclpy.qos import QoSProfile
from std_msgs.msg import Float64MultiArray

from dar_control.nodes.topics import loop_qos, recorded_qos
from ros_harness import wait_until

pytestmark = pytest.mark.ros

N_SAMPLES = 3000
STOP_S = 0.6      # 600 samples at 1 kHz: within the writers' and the reader's depth (1000)

READER = textwrap.dedent("""
    import sys, time, rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64MultiArray
    rclpy.init()
    node = rclpy.create_node("stalled_reader")
    got = []
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(Float64MultiArray, sys.argv[1], lambda m: got.append(m.data[0]), qos)
    print("ready", flush=True)
    last, deadline = -1.0, time.monotonic() + 120
    while time.monotonic() < deadline and (not got or got[-1] < float(sys.argv[2]) - 1):
        rclpy.spin_once(node, timeout_sec=0.1)
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    print("got", len(set(got)), flush=True)
""")


@pytest.mark.parametrize("qos", [loop_qos(True), recorded_qos(True)], ids=["loop_writer", "recorded_writer"])
def test_lockstep_writer_keeps_samples_for_a_stopped_reader(ros_env, qos: QoSProfile):
    topic = "/dar_test/stalled"
    reader = subprocess.Popen([sys.executable, "-c", READER, topic, str(N_SAMPLES)], env=ros_env.env,
                              stdout=subprocess.PIPE, text=True)
    try:
        assert reader.stdout.readline().strip() == "ready"
        probe = ros_env.probe()
        pub = probe.publisher(topic, Float64MultiArray, qos)
        wait_until(lambda: pub.get_subscription_count() >= 1, 20, "the reader to match")
        stopped_at = None
        t0 = time.monotonic()
        for i in range(N_SAMPLES):
            if i == N_SAMPLES // 4:
                os.kill(reader.pid, signal.SIGSTOP)
                stopped_at = time.monotonic()
            if stopped_at is not None and time.monotonic() - stopped_at >= STOP_S:
                os.kill(reader.pid, signal.SIGCONT)
                stopped_at = None
            pub.publish(Float64MultiArray(data=[float(i)]))
            time.sleep(max(0.0, t0 + (i + 1) * 1e-3 - time.monotonic()))   # paced at 1 kHz like the loop
        if stopped_at is not None:
            os.kill(reader.pid, signal.SIGCONT)
        out, _ = reader.communicate(timeout=120)
    finally:
        if reader.poll() is None:
            os.kill(reader.pid, signal.SIGCONT)
            reader.kill()
    assert f"got {N_SAMPLES}" in out, out
