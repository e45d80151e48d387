"""The node graph as real processes over DDS (issue 3): lockstep equals the
offline loop, each node survives malformed input, stale inputs give zero
torque, bad parameters stop start-up. Every wait has a timeout."""
import math

import numpy as np
import pytest
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from dar_control.nodes.messages import joint_state_msg
from dar_control.nodes.topics import LOCKSTEP_QOS, STATE_QOS
from dar_control.realtime import thread_policies
from dar_control.recording import layout as L
from dar_sim.offline import run_offline
from dar_sim.scenario import RunOptions, build_scenario
from dar_sim.session import cpu_times, steal_fraction
from ros_harness import plant_freeze_s, wait_until

pytestmark = pytest.mark.ros

NAMES = ("q1", "q2", "q3", "q4")
DEEP_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
Q0 = np.array([0.0, 5 * math.pi / 6, math.pi, -5 * math.pi / 6])
Z = np.zeros(4)
#: above this hypervisor steal a realtime run gives no verdict: the emulated rig
#: met 0.1 deg in every run at 0-9 %, and fell to 443 commands/s and 0.16 deg
#: off at 17 % (a CI run, 2026-12-12 20:15)
MAX_STEAL = 0.10
#: one count of the rig's 4096-count encoders [deg]
COUNT_DEG = 360.0 / 4096
#: the emulated rig's steady max |e| against the ideal offline run's [deg]: two
#: counts. Through the encoders the arms hunt by 1-2 counts, so a max over 1 s
#: cannot be judged finer: the in-process rig (the same encoders, bridge
#: observer and torque map, no ROS; `python -m dar_sim.rig --duration 6
#: --delay-ms D`) is 0.061 deg over the ideal run at 2 ms, 0.119 at 4-8 ms,
#: 0.119 at 1-8 ms, 0.118 at 2-5 ms with 40 % of the torques merged.
RIG_STEADY_TOL_DEG = 2 * COUNT_DEG
#: a realtime session on the direct plant (ideal sensor) against offline: the
#: max-based steady figures of phase 1 and the hold (issue 12 must-show)
REALTIME_STEADY_TOL_DEG = 0.02


def start(ros_env, name, **params):
    args = ["--ros-args"] + [a for k, val in params.items() for a in ("-p", f"{k}:={val}")]
    return ros_env.start_script(name, *args, name=name)


def test_lockstep_equals_offline(ros_env):
    """Joint positions of the ROS graph in lockstep equal the offline loop's to 1e-9 rad at every step."""
    duration = 0.3
    probe = ros_env.probe()
    # a deep reader queue: the probe's Python executor may lag the plant by more than 10 samples
    probe.subscribe(L.JOINT_STATES, JointState, DEEP_QOS)
    nodes = [start(ros_env, "plant", duration_s=duration, min_subscribers=3),
             start(ros_env, "fault_injector", use_sim_time="true"),
             start(ros_env, "controller", use_sim_time="true"),
             start(ros_env, "trajectory_planner", use_sim_time="true")]
    n = int(round(duration / 1e-3))

    def stamp(m):
        return m.header.stamp.sec * 10**9 + m.header.stamp.nanosec

    def unique(msgs):                  # the start handshake repeats the state at t = 0
        seen, out = set(), []
        for m in msgs:
            if stamp(m) not in seen:
                seen.add(stamp(m))
                out.append(m)
        return out

    # the plant stops itself after the last step; every state it sent must have arrived by then
    wait_until(lambda: len(unique(probe.messages(L.JOINT_STATES))) >= n + 1 or not nodes[0].alive(), 240.0,
               f"{n + 1} joint states or the plant's exit")
    assert nodes[0].wait(timeout=30.0) == 0
    try:
        wait_until(lambda: len(unique(probe.messages(L.JOINT_STATES))) >= n + 1, 5.0, "the last joint states")
    except TimeoutError:
        pytest.fail(f"{len(unique(probe.messages(L.JOINT_STATES)))} of {n + 1} joint states reached the probe")
    msgs = unique(probe.messages(L.JOINT_STATES))
    q_ros = np.array([m.position for m in msgs[:n]])
    stamps = np.array([stamp(m) for m in msgs[:n]])
    np.testing.assert_array_equal(stamps, np.arange(n) * 1_000_000)
    off = run_offline(build_scenario(RunOptions(duration=duration)))
    assert np.abs(q_ros - off.run.q).max() <= 1e-9


def _state(stamp_ns, q=Q0, names=NAMES, v=Z):
    return joint_state_msg(names, stamp_ns, q, v, Z)


def _malformed_states():
    bad = [_state(1, q=np.array([np.nan, 0, 0, 0])), _state(2, names=("q1", "q2", "q3", "x")),
           _state(3, names=("q1", "q1", "q3", "q4"))]
    short = _state(4)
    short.position = [0.0, 1.0]
    bad.append(short)
    return bad


def _feed_until_answered(probe, topic, stamp_ns, what):
    """Publish (reference, state) pairs 1 ms apart from ``stamp_ns`` until the
    realtime controller answers on ``topic``: it ticks on a state with a fresh
    reference already there, and the two topics' arrival order is not fixed."""
    stamp = [stamp_ns]

    def answered():
        if probe.messages(topic):
            return True
        probe.publish(L.REFERENCE, joint_state_msg(NAMES, stamp[0], Q0, Z, Z), STATE_QOS)
        probe.publish(L.JOINT_STATES, _state(stamp[0]), STATE_QOS)
        stamp[0] += 1_000_000
        return False

    wait_until(answered, 30.0, what, interval=0.05)


def test_controller_survives_malformed_input_and_goes_safe_when_stale(ros_env):
    probe = ros_env.probe()
    probe.subscribe(L.EFFORT_COMMAND, Float64MultiArray, STATE_QOS)
    node = start(ros_env, "controller", mode="realtime", stale_timeout_s=0.2)
    probe.wait_for_subscribers(L.JOINT_STATES, timeout=60.0)
    probe.wait_for_subscribers(L.REFERENCE, timeout=60.0)
    for m in _malformed_states():
        probe.publish(L.JOINT_STATES, m, STATE_QOS)
        probe.publish(L.REFERENCE, m, STATE_QOS)
    backwards = [_state(5_000_000), _state(4_000_000)]          # stamps going backwards
    for m in backwards:
        probe.publish(L.JOINT_STATES, m, STATE_QOS)
    node.wait_for_output("reject", timeout=30.0)
    assert node.alive()
    # a valid pair gives a command
    probe.clear(L.EFFORT_COMMAND)
    _feed_until_answered(probe, L.EFFORT_COMMAND, 6_000_000, "a command for a valid state and reference")
    cmds = probe.messages(L.EFFORT_COMMAND)
    assert len(cmds[-1].data) == 4 and all(math.isfinite(x) for x in cmds[-1].data)
    # then silence: the watchdog sends zero torque and says so
    node.wait_for_output("sending zero torque", timeout=30.0)
    wait_until(lambda: any(list(m.data) == [0.0] * 4 for m in probe.messages(L.EFFORT_COMMAND)), 30.0,
               "a zero-torque command")
    assert node.stop() == 0


def test_realtime_controller_answers_the_newest_state_after_a_stall(ros_env):
    """A realtime reader keeps the newest sample only (common.LATEST_QOS): a
    controller that stalled answers the last state, not a backlog of old ones
    (a keep-last-10 queue made the emulated rig's torques ~10 ms old)."""
    import signal

    probe = ros_env.probe()
    probe.subscribe(L.CONTROLLER_STATE, Float64MultiArray, DEEP_QOS)
    node = start(ros_env, "controller", mode="realtime", stale_timeout_s=30.0)
    probe.wait_for_subscribers(L.JOINT_STATES, timeout=60.0)
    probe.wait_for_subscribers(L.REFERENCE, timeout=60.0)

    def answered_stamps():
        return {round(m.data[0] * 1e9 / 1e6) for m in probe.messages(L.CONTROLLER_STATE)}   # field stamp [ms]

    _feed_until_answered(probe, L.CONTROLLER_STATE, 1_000_000, "the controller's first tick")
    first = 1000                                     # [ms]: well after the start-up pairs
    node.send_signal(signal.SIGSTOP)
    try:
        probe.publish(L.REFERENCE, joint_state_msg(NAMES, first * 1_000_000, Q0, Z, Z), STATE_QOS)
        for k in range(20):
            probe.publish(L.JOINT_STATES, _state((first + k) * 1_000_000), STATE_QOS)
    finally:
        node.send_signal(signal.SIGCONT)
    wait_until(lambda: first + 19 in answered_stamps(), 30.0, "an answer to the newest state")
    backlog = sorted(s for s in answered_stamps() if first <= s < first + 19)
    assert len(backlog) <= 4, f"answered {len(backlog)} of the 19 older states: {backlog}"


def test_fault_injector_survives_malformed_input(ros_env):
    probe = ros_env.probe()
    probe.subscribe(L.EFFORT_APPLIED, Float64MultiArray, STATE_QOS)
    node = start(ros_env, "fault_injector", mode="realtime")
    probe.wait_for_subscribers(L.EFFORT_COMMAND, timeout=60.0)
    for m in _malformed_states():
        probe.publish(L.JOINT_STATES, m, STATE_QOS)
    for data in ([1.0, 2.0], [float("nan")] * 4, []):
        probe.publish(L.EFFORT_COMMAND, Float64MultiArray(data=data), STATE_QOS)
    node.wait_for_output("reject", timeout=30.0)
    probe.publish(L.JOINT_STATES, _state(1_000_000), STATE_QOS)
    probe.publish(L.EFFORT_COMMAND, Float64MultiArray(data=[0.1, 0.2, 0.3, 0.4]), STATE_QOS)
    out = probe.wait_for_messages(L.EFFORT_APPLIED, Float64MultiArray, count=1, timeout=30.0)
    assert list(out[-1].data) == pytest.approx([0.1, 0.2, 0.3, 0.4])   # t = 0 < fault onsets
    # a runtime set that breaks an invariant is refused, a valid one applied
    bad = probe.set_parameters("fault_injector", {"kappa": -1.0})
    assert not bad[0].successful
    good = probe.set_parameters("fault_injector", {"enabled": False})
    assert good[0].successful
    assert node.alive() and node.stop() == 0


def test_plant_survives_malformed_commands(ros_env):
    probe = ros_env.probe()
    probe.subscribe(L.JOINT_STATES, JointState, STATE_QOS)
    node = start(ros_env, "plant", mode="realtime", rate_hz=200.0, duration_s=30.0, min_subscribers=1)
    probe.wait_for_subscribers(L.EFFORT_APPLIED, timeout=60.0)
    for data in ([1.0], [float("inf")] * 4, [0.0] * 5):
        probe.publish(L.EFFORT_APPLIED, Float64MultiArray(data=data), STATE_QOS)
    node.wait_for_output("reject", timeout=30.0)
    probe.wait_for_messages(L.JOINT_STATES, JointState, count=20, timeout=30.0)
    assert node.alive() and node.stop() == 0


def test_realtime_plant_streams_once_its_joint_states_have_their_readers(ros_env):
    """min_subscribers holds a realtime plant silent: a loop closed before the
    recorder has matched the states runs unrecorded, and the run judged from
    the bag starts late (seen: 0.45 s lost, the figures shifted onto the lift)."""
    first = ros_env.probe("first_reader")
    first.subscribe(L.JOINT_STATES, JointState, STATE_QOS)
    node = start(ros_env, "plant", mode="realtime", rate_hz=200.0, duration_s=30.0, min_subscribers=2)
    node.wait_for_output(f"publisher {L.JOINT_STATES} matched: 1", timeout=60.0)
    assert "graph ready" not in node.output()
    second = ros_env.probe("second_reader")
    second.subscribe(L.JOINT_STATES, JointState, STATE_QOS)
    node.wait_for_output("graph ready: streaming", timeout=60.0)
    got = first.wait_for_messages(L.JOINT_STATES, JointState, count=5, timeout=30.0)
    ready_ns = _log_time_ns(node.output(), "graph ready")
    assert min(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in got) >= ready_ns - 10**6
    assert node.stop() == 0


def _log_time_ns(log: str, text: str) -> int:
    """The wall stamp [ns] of the first ROS log line containing ``text``."""
    import re

    line = next(x for x in log.splitlines() if text in x)
    return int(float(re.search(r"\[(\d+\.\d+)\]", line).group(1)) * 1e9)


def test_planner_publishes_the_path_start_on_clock(ros_env):
    """... and survives a /clock that does not decode (it reads /clock raw)."""
    probe = ros_env.probe()
    probe.subscribe(L.REFERENCE, JointState, STATE_QOS)
    node = start(ros_env, "trajectory_planner")
    probe.wait_for_subscribers(L.CLOCK, timeout=60.0)
    probe.publisher(L.CLOCK, Clock, LOCKSTEP_QOS).publish(b"\x00\x01\x00\x00\x07")   # 1 byte of a Time
    node.wait_for_output("rejected message (undecodable)", timeout=30.0)
    assert not probe.messages(L.REFERENCE)
    probe.publish(L.CLOCK, Clock(), LOCKSTEP_QOS)         # what the lockstep plant offers
    (ref,) = probe.wait_for_messages(L.REFERENCE, JointState, count=1, timeout=30.0)[:1]
    assert list(ref.name) == list(NAMES)
    np.testing.assert_allclose(ref.position, Q0, atol=1e-12)
    np.testing.assert_allclose(ref.effort, 0.0, atol=1e-12)   # q̈_d at t = 0


def test_lockstep_links_deliver_samples_sent_before_their_reader_matched(ros_env):
    """A lockstep sample is sent once: if it went out before its reader matched
    (matching is per pair and asynchronous) a volatile link lost it and the loop
    hung (seen at t = 0: the controller's first command and the fault
    injector's reader). The loop's links are transient local in lockstep: the
    state and reference below are published, once, before the controller
    exists, and still get their command."""
    probe = ros_env.probe()
    probe.publish(L.JOINT_STATES, _state(0), LOCKSTEP_QOS)
    probe.publish(L.REFERENCE, joint_state_msg(NAMES, 0, Q0, Z, Z), LOCKSTEP_QOS)
    start(ros_env, "controller", use_sim_time="true")
    (cmd,) = probe.wait_for_messages(L.EFFORT_COMMAND, Float64MultiArray, count=1, timeout=60.0,
                                     qos=LOCKSTEP_QOS)
    assert len(cmd.data) == 4 and all(math.isfinite(x) for x in cmd.data)


def test_lockstep_controller_takes_reference_points_out_of_order(ros_env):
    """Lockstep looks reference points up by stamp, so a point may arrive after
    a later one (seen: the graph hung at t = 0 when a late-matched controller
    got the planner's t = 1 ms point first and rejected t = 0 as going
    backwards). Only a point at or before the answered state is rejected."""
    probe = ros_env.probe()
    node = start(ros_env, "controller")
    probe.wait_for_subscribers(L.REFERENCE, timeout=60.0)
    for ns in (2_000_000, 1_000_000):
        probe.publish(L.REFERENCE, joint_state_msg(NAMES, ns, Q0, Z, Z), LOCKSTEP_QOS)
    probe.publish(L.JOINT_STATES, _state(1_000_000), LOCKSTEP_QOS)
    (cmd,) = probe.wait_for_messages(L.EFFORT_COMMAND, Float64MultiArray, count=1, timeout=60.0,
                                     qos=LOCKSTEP_QOS)
    assert len(cmd.data) == 4 and all(math.isfinite(x) for x in cmd.data)
    probe.publish(L.REFERENCE, joint_state_msg(NAMES, 500_000, Q0, Z, Z), LOCKSTEP_QOS)
    node.wait_for_output("stamp_backwards", timeout=30.0)
    assert node.alive()


@pytest.mark.skipif(not hasattr(__import__("os"), "sched_setscheduler"), reason="Linux scheduling API")
def test_rt_priority_raises_every_thread_of_a_realtime_node_only(ros_env):
    """rt_priority: SCHED_FIFO on every thread of a realtime loop node (DDS and
    executor threads included), after start-up; lockstep ignores it."""
    import os

    rt = start(ros_env, "controller", mode="realtime", rt_priority=20)
    lock = start(ros_env, "fault_injector", rt_priority=20)
    line = rt.wait_for_output("rt_priority:", timeout=60.0)
    lock.wait_for_output("fault(s)", timeout=60.0)
    if "not permitted" in line:
        assert "CAP_SYS_NICE" in line and "normal priority" in line
        assert all(p != os.SCHED_FIFO for p, _ in thread_policies(rt.pid).values())
    else:
        pol = thread_policies(rt.pid)
        assert len(pol) >= 4 and all(p == (os.SCHED_FIFO, 20) for p in pol.values()), pol
    assert all(p != os.SCHED_FIFO for p, _ in thread_policies(lock.pid).values())
    assert "rt_priority" not in lock.output()
    assert rt.stop() == 0 and lock.stop() == 0


def test_realtime_planner_holds_the_start_until_torque_reaches_the_plant(ros_env):
    """The path starts at the first /dar/effort_applied, not at the controller's
    first command (the injector may join later; the plant stays braked till then)."""
    probe = ros_env.probe()
    probe.subscribe(L.REFERENCE, JointState, STATE_QOS)
    start(ros_env, "trajectory_planner", mode="realtime", rate_hz=200.0)
    probe.wait_for_subscribers(L.EFFORT_APPLIED, timeout=60.0)
    held = probe.wait_for_messages(L.REFERENCE, JointState, count=40, timeout=30.0)   # 0.2 s at 200 Hz
    assert max(np.abs(np.array(m.position) - Q0).max() for m in held) <= 1e-12

    def moved():      # published again until it arrives: the planner's reader may match late
        probe.publish(L.EFFORT_APPLIED, Float64MultiArray(data=[0.0] * 4), STATE_QOS)
        return any(np.abs(np.array(m.position) - Q0).max() > 1e-9 for m in probe.messages(L.REFERENCE))
    wait_until(moved, 30.0, "the path to move after the first applied torque")


@pytest.mark.realtime
@pytest.mark.slow
def test_realtime_session_tracks_phase_one(ros_env, tmp_path):
    """The realtime graph closes the loop like the offline run: no start race
    (path running while the plant is braked), no kernel-loading stall."""
    import json
    import subprocess

    out = tmp_path / "m.json"
    env = {k: v for k, v in ros_env.env.items() if k != "ROS_DOMAIN_ID"}
    before = cpu_times()
    p = subprocess.run([console_script("dar-sim"), "--mode", "realtime", "--duration", "2.5", "--record",
                        str(tmp_path / "bag"), "--metrics-json", str(out), "--no-progress"],
                       env=env, capture_output=True, text=True, timeout=300)
    steal = steal_fraction(before, cpu_times())
    assert p.returncode == 0, p.stdout + p.stderr
    assert "TruncatedRunWarning" not in p.stderr, p.stderr   # t = 0 late: every window shifted
    if steal > MAX_STEAL:
        pytest.skip(f"the hypervisor took {steal:.0%} of the CPU during the run: no realtime verdict")
    # a freeze is judged, not excused (issue 13): the loop is stall-safe now, and a
    # stall after the start (the 334 ms DDS one lost the arms) fails the run
    freeze = plant_freeze_s(tmp_path / "bag")
    m = json.loads(out.read_text())
    # offline: 0.07 deg; a start race or a stall gives 10-60 deg (loose for VM jitter)
    assert max(m["phases"]["phase1"]["max_error_deg"]) < 1.0, \
        f"{m['phases']['phase1']} (longest gap between the plant's states {freeze * 1e3:.0f} ms, steal {steal:.0%})"


@pytest.mark.parametrize("node, param, value", [("controller", "alpha", "1.5"),
                                                ("controller", "controller", "scheme3"),
                                                ("fault_injector", "kappa", "-2.0"),
                                                ("plant", "mode", "fast")])
def test_bad_parameter_stops_start_up(ros_env, node, param, value):
    p = start(ros_env, node, **{param: value})
    assert p.wait(timeout=60.0) == 2
    assert param in p.output()


@pytest.mark.slow
def test_session_records_and_reports(ros_env, tmp_path):
    """`dar-sim` (lockstep session): every node a process, the recording finalised,
    metrics from the bag equal to the offline run's."""
    import json
    import subprocess

    from dar_control.analysis.metrics import run_metrics
    from dar_control.recording.run_io import load_run

    bag, out = tmp_path / "bag", tmp_path / "m.json"
    env = {k: v for k, v in ros_env.env.items() if k != "ROS_DOMAIN_ID"}   # the session leases its own
    p = subprocess.run([console_script("dar-sim"), "--duration", "0.5", "--record", str(bag), "--metrics-json", str(out),
                        "--no-progress"], env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    m = json.loads(out.read_text())
    assert m["mode"] == "lockstep" and m["steps"] == 501
    run = load_run(bag)
    assert run_metrics(run)["peak_torque_nm"] == m["peak_torque_nm"]
    off = run_offline(build_scenario(RunOptions(duration=0.5)))
    assert np.abs(run.q[:500] - off.run.q).max() <= 1e-9


def console_script(name):
    import shutil
    import sys
    from pathlib import Path

    here = Path(sys.executable).parent / name
    return str(here) if here.exists() else shutil.which(name)


@pytest.mark.realtime
@pytest.mark.slow
def test_emulated_rig_session_runs_end_to_end_and_again_in_the_same_place(ros_env, tmp_path):
    """`dar-sim --plant myrio-emulator`: emulator behind a real pty, the bridge,
    the graph and the recorder; the bag has the link's status and a closed loop.
    Run twice into the same --record path (the first bag removed in between):
    the first run's emulator status file ("driven 0.5 s") used to end the
    second run before its nodes had started."""
    import json
    import shutil
    import subprocess

    from dar_control.recording.bag import read_topic_arrays

    env = {k: v for k, v in ros_env.env.items() if k != "ROS_DOMAIN_ID"}
    bag = tmp_path / "rig"
    for attempt in range(2):
        shutil.rmtree(bag, ignore_errors=True)
        p = subprocess.run([console_script("dar-sim"), "--plant", "myrio-emulator", "--duration", "0.5",
                            "--record", str(bag), "--metrics-json", str(tmp_path / "m.json"), "--no-progress"],
                           env=env, capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, f"run {attempt + 1}:\n{p.stdout}{p.stderr}"
        arrays = read_topic_arrays(bag)
        assert len(arrays[L.BRIDGE_STATUS]) >= 2
        assert len(arrays[L.EFFORT_APPLIED]) >= 100, f"run {attempt + 1}: the loop did not close"
        # the session reports what the machine gave the loop: steal and the link figures
        m = json.loads((tmp_path / "m.json").read_text())
        assert 0.0 <= m["hypervisor_steal"] <= 1.0 and m["link"]["state_rate_hz"] > 500, m.get("link")
        assert "link: " in p.stdout and "hypervisor steal during the run" in p.stdout



def _steady_gap(m: dict, ref: dict) -> float:
    """Largest |steady max |e| - offline's| over the joints of phase 1 and the hold [deg]."""
    return max(float(np.abs(np.array(m["phases"][ph]["steady_max_error_deg"])
                            - np.array(ref["phases"][ph]["steady_max_error_deg"])).max())
               for ph in ("phase1", "phase2"))


@pytest.mark.realtime
@pytest.mark.slow
def test_realtime_session_steady_figures_match_offline(ros_env, tmp_path):
    """Issue 12: a realtime session on the direct plant (ideal sensor, the
    paper's 10 s scenario) gives phase 1's and the hold's steady max |e| (over
    the last 1 s of each window) within 0.02 deg of the offline run's, every
    joint. Up to two runs, the first that meets it passes; only steal above
    MAX_STEAL excuses a run."""
    import json
    import subprocess

    from dar_control.analysis.metrics import run_metrics

    duration = 10.0
    env = {k: v for k, v in ros_env.env.items() if k != "ROS_DOMAIN_ID"}
    ref = run_metrics(run_offline(build_scenario(RunOptions(duration=duration))).run)
    tries = []
    for attempt in range(2):
        out, bag = tmp_path / f"m{attempt}.json", tmp_path / f"bag{attempt}"
        before = cpu_times()
        p = subprocess.run([console_script("dar-sim"), "--mode", "realtime", "--duration", str(duration), "--record",
                            str(bag), "--metrics-json", str(out), "--no-progress"],
                           env=env, capture_output=True, text=True, timeout=600)
        steal = steal_fraction(before, cpu_times())
        assert p.returncode == 0, p.stdout + p.stderr
        assert "TruncatedRunWarning" not in p.stderr, p.stderr   # t = 0 late: every window shifted
        freeze = plant_freeze_s(bag)
        if steal > MAX_STEAL:
            tries.append(f"no verdict: steal {steal:.0%}, longest state gap {freeze * 1e3:.0f} ms")
            continue
        m = json.loads(out.read_text())
        gap = _steady_gap(m, ref)
        figs = {ph: [round(x, 4) for x in m["phases"][ph]["steady_max_error_deg"]] for ph in ("phase1", "phase2")}
        print(f"realtime run {attempt + 1}: steady max |e| {figs}, {gap:.4f} deg off offline, steal {steal:.0%}, "
              f"longest state gap {freeze * 1e3:.0f} ms")
        if gap <= REALTIME_STEADY_TOL_DEG:
            return
        tries.append(f"steady max |e| {gap:.4f} deg off offline's ({figs}; steal {steal:.0%}, "
                     f"longest state gap {freeze * 1e3:.0f} ms)")
    if all(t.startswith("no verdict") for t in tries):
        pytest.skip("; ".join(tries))
    pytest.fail(f"no run met {REALTIME_STEADY_TOL_DEG} deg: " + "; ".join(tries))


@pytest.mark.realtime
@pytest.mark.slow
def test_emulated_rig_tracks_like_the_direct_plant(ros_env, tmp_path):
    """Issue 5: the session through bridge + emulator over a pty tracks with
    steady max |e| (last 1 s of each phase window) within two encoder counts
    (RIG_STEADY_TOL_DEG, 0.176 deg) of the direct plant's (the offline run of
    the same scenario, which the lockstep session equals to 1e-9 rad) in both
    phases, and the recorder loses nothing. With the loop's processes
    SCHED_FIFO and the recorder just below them (the session's default);
    at normal priority 0 of 3 runs here met it and 2 diverged
    (docs/hardware_bringup.md §4a). This 2-vCPU VM still stalls now and then:
    up to three runs, the first that meets it passes; only a run with more
    than MAX_STEAL steal gives no verdict (a freeze, or a message the recorder
    lost, counts as a failed run)."""
    import json
    import shutil
    import subprocess

    from dar_control.analysis.metrics import run_metrics
    from dar_control.recording.bag import read_topic_arrays

    duration = 6.0
    env = {k: v for k, v in ros_env.env.items() if k != "ROS_DOMAIN_ID"}
    ref = run_metrics(run_offline(build_scenario(RunOptions(duration=duration))).run)
    bag, out = tmp_path / "rig", tmp_path / "m.json"
    tries = []
    for _ in range(3):
        shutil.rmtree(bag, ignore_errors=True)
        p = subprocess.run([console_script("dar-sim"), "--plant", "myrio-emulator", "--duration", str(duration),
                            "--record", str(bag), "--metrics-json", str(out), "--no-progress"],
                           env=env, capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, p.stdout + p.stderr
        assert "TruncatedRunWarning" not in p.stderr, p.stderr   # t = 0 late: every window shifted
        assert "not matched" not in p.stderr, p.stderr      # the start-up gate passed, not timed out
        m = json.loads(out.read_text())
        arrays = read_topic_arrays(bag, [L.EFFORT_APPLIED, L.FAULT])
        if "not permitted" in "".join(f.read_text(errors="replace") for f in (tmp_path / ".rig.logs").glob("*.log")):
            pytest.skip("SCHED_FIFO is not permitted here: the emulated rig runs at normal priority")
        freeze = plant_freeze_s(bag)
        if m["hypervisor_steal"] > MAX_STEAL:      # only steal excuses a run; a freeze is judged (issue 13)
            tries.append(f"no verdict: steal {m['hypervisor_steal']:.0%} (limit {MAX_STEAL:.0%}), "
                         f"longest state gap {freeze * 1e3:.0f} ms")
            continue
        # the injector publishes both per command (and one more zero torque on exit): a
        # recorder that lost some fails the run, as a freeze does (the recorder runs just
        # below the loop's SCHED_FIFO processes; starved mid-run on a busy host it lost 4
        # /dar/fault samples of 5,649 in a CI rehearsal)
        gap = len(arrays[L.EFFORT_APPLIED]) - len(arrays[L.FAULT])
        if not 0 <= gap <= 1:
            tries.append(f"the recorder lost messages ({len(arrays[L.EFFORT_APPLIED])} /dar/effort_applied, "
                         f"{len(arrays[L.FAULT])} /dar/fault)")
            continue
        off = _steady_gap(m, ref)
        print(f"emulated rig: steady max |e| {off:.3f} deg off the direct plant's "
              f"(steal {m['hypervisor_steal']:.0%}, longest state gap {freeze * 1e3:.0f} ms)")
        if off <= RIG_STEADY_TOL_DEG:
            return
        tries.append(f"steady max |e| {off:.3f} deg off the direct plant's (steal {m['hypervisor_steal']:.0%}, "
                     f"longest state gap {freeze * 1e3:.0f} ms, link {m['link']})")
    if all(t.startswith("no verdict") for t in tries):
        pytest.skip("; ".join(tries))
    pytest.fail(f"no run met {RIG_STEADY_TOL_DEG:.3f} deg with nothing lost: " + "; ".join(tries))
