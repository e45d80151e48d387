"""Node processes and signals (issue 13, item 3): a killed session leaves no
node behind (and its controller's last word is zero torque); Ctrl-C during a
session's start-up, pressed twice, stops it as cleanly as during the run; a
second and third SIGINT/SIGTERM during a node's clean-up (what ``ros2
launch`` does: the terminal's Ctrl-C, then its own) neither cut it short
nor print a traceback, on every node, the recorder during its finalisation.
Every wait has a timeout."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from dar_control.recording import layout as L
from ros_harness import wait_until
from stall_harness import children, dar_sim_argv

pytestmark = pytest.mark.ros

#: issue 13: every node process ends within this of its session's death [s]
ORPHAN_LIMIT_S = 2.0
#: allowance for this loaded 2-core VM on top of it (polling, reaping) [s]
MARGIN_S = 1.0
SIGNALS_50MS = (signal.SIGINT, signal.SIGINT, signal.SIGTERM)     # 50 ms apart


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "Z"      # exited, not reaped yet
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return True


def _log(logs: Path, name: str) -> str:
    p = logs / f"{name}.log"
    return p.read_text(errors="replace") if p.exists() else ""


@pytest.mark.realtime
@pytest.mark.slow
def test_killed_session_leaves_no_node_and_the_last_command_is_zero(ros_env, tmp_path):
    """SIGKILL of ``dar-sim`` mid-run: every node process is gone within 2 s (+
    margin), and the controller sent zero torque on its way out."""
    from std_msgs.msg import Float64MultiArray

    from dar_control.nodes.topics import STATE_QOS

    probe = ros_env.probe()
    probe.subscribe(L.EFFORT_COMMAND, Float64MultiArray, STATE_QOS)
    bag = tmp_path / "bag"
    logs = tmp_path / ".bag.logs"
    sim = subprocess.Popen(dar_sim_argv(bag, 30.0), env=ros_env.env, stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT)    # on the probe's domain (a session keeps a given one)
    try:
        wait_until(lambda: "progress t =" in _log(logs, "plant") or sim.poll() is not None, 180.0,
                   "the realtime run to be under way")
        assert sim.poll() is None, sim.communicate()[0]
        probe.wait_for_messages(L.EFFORT_COMMAND, Float64MultiArray, count=10, timeout=30.0)
        nodes = children(sim.pid)
        assert len(nodes) == 5, nodes             # recorder, plant, fault injector, controller, planner
        sim.kill()
        t0 = time.monotonic()
        sim.wait(10.0)
        left = dict(nodes)
        try:
            wait_until(lambda: not [left.pop(p) for p in list(left) if _gone(p)] and not left,
                       ORPHAN_LIMIT_S + MARGIN_S, "every node process to end", interval=0.02)
        finally:
            for pid in left:                       # do not leave them running if the test fails
                os.kill(pid, signal.SIGKILL)
        took = time.monotonic() - t0
    finally:
        if sim.poll() is None:
            sim.kill()
            sim.wait()
    print(f"all {len(nodes)} node processes ended {took:.2f} s after the SIGKILL")
    last = probe.messages(L.EFFORT_COMMAND)[-1]
    assert list(last.data) == [0.0] * 4, "the controller's last command was not zero torque"
    for name in ("controller", "fault_injector", "plant", "trajectory_planner", "recorder"):
        assert "Traceback" not in _log(logs, name), _log(logs, name)[-2000:]
    assert "recorder: wrote" in _log(logs, "recorder")     # the bag finalised within the deadline


@pytest.mark.realtime
def test_ctrl_c_twice_during_start_up_stops_the_session_cleanly(ros_env, tmp_path):
    """Two SIGINTs 50 ms apart to ``dar-sim`` while its nodes are still importing
    (before the plant runs): exit 130 with the usual message, no traceback
    anywhere, no node left, the recorder's (empty) bag finalised."""
    env = {k: v for k, v in ros_env.env.items() if k != "ROS_DOMAIN_ID"}
    bag = tmp_path / "bag"
    logs = tmp_path / ".bag.logs"
    sim = subprocess.Popen(dar_sim_argv(bag, 5.0), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True)
    try:
        wait_until(lambda: (logs / "controller.log").exists() or sim.poll() is not None, 60.0,
                   "the session to start its nodes")
        nodes = children(sim.pid)
        assert nodes, "no node process to interrupt"
        for _ in range(2):
            sim.send_signal(signal.SIGINT)
            time.sleep(0.05)                       # the spacing of the two Ctrl-C (not a wait for a condition)
        out, err = sim.communicate(timeout=120.0)
    finally:
        if sim.poll() is None:
            sim.kill()
            sim.wait()
    assert sim.returncode == 130, out + err
    assert "interrupted; the nodes were stopped and the recording kept" in err
    assert not (logs / "plant.log").exists(), "the plant started"
    texts = {p.stem: p.read_text(errors="replace") for p in logs.glob("*.log")}
    for name, text in {"dar-sim": out + err, **texts}.items():
        assert "Traceback" not in text and "KeyboardInterrupt" not in text, f"{name}:\n{text[-2000:]}"
    assert all(_gone(p) for p in nodes), [nodes[p] for p in nodes if not _gone(p)]
    wait_until(lambda: (bag / "metadata.yaml").exists(), 5.0, "the bag's metadata")
    assert yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]["message_count"] >= 0


def _received_topics(log_text: str) -> set[str]:
    """Topics with messages in the recorder's last "received N messages (topic: n, ...)" report."""
    import re

    last = re.findall(r"received \d+ messages \((.*)\)", log_text)
    return {t for t, n in re.findall(r"(\S+): (\d+)", last[-1]) if int(n) > 0} if last else set()


def _signals(procs, seq=SIGNALS_50MS, spacing_s=0.05) -> list[int]:
    """Send ``seq`` to every process, ``spacing_s`` apart; per process, how many
    of the later signals found it still running (received them)."""
    reached = [0] * len(procs)
    for k, sig in enumerate(seq):
        for i, p in enumerate(procs):
            if k and p.alive():
                reached[i] += 1
            p.send_signal(sig)
        time.sleep(spacing_s)                      # the spacing under test
    return reached


@pytest.mark.realtime
@pytest.mark.slow
def test_second_and_third_signal_do_not_cut_a_nodes_clean_up_short(ros_env, tmp_path):
    """Every loop node, the myRIO bridge (with the emulator) included, gets SIGINT,
    SIGINT, SIGTERM 50 ms apart while its clean-up is slowed down by a stopped
    reader (the recorder, SIGSTOPped: the nodes wait up to 1 s for its acks): each
    finishes it, notes the signals it ignored, exits 0, prints no traceback."""
    from dar_control.nodes.recorder import recorder_argv

    link = tmp_path / "myrio"
    status = tmp_path / "emu.json"
    emu = ros_env.start([sys.executable, "-m", "dar_sim.myrio.emulator", "--pty", "--link", str(link),
                         "--status-file", str(status)], name="emulator")
    emu.wait_for_output("serving", timeout=120.0)
    rt = ["-p", "mode:=realtime"]
    nodes = {
        "trajectory_planner": ros_env.start_script("trajectory_planner", "--ros-args", *rt, name="planner"),
        "controller": ros_env.start_script("controller", "--ros-args", *rt, name="controller"),
        "fault_injector": ros_env.start_script("fault_injector", "--ros-args", *rt, name="fault_injector"),
        "plant": ros_env.start_script("plant", "--ros-args", *rt, name="plant"),
        "myrio_bridge": ros_env.start_script("myrio_bridge", "--ros-args", "-p", f"port:={link}",
                                             "-p", "enabled:=true", name="bridge"),
    }
    # one topic each node writes: the recorder's reader is matched by every writer once it received from it
    topics = [L.JOINT_STATES, L.REFERENCE, L.BRIDGE_STATUS, L.EFFORT_COMMAND, L.EFFORT_APPLIED]
    rec = ros_env.start(recorder_argv(tmp_path / "bag", topics=topics, report_period_s=0.1), name="recorder")
    wait_until(lambda: set(topics) <= _received_topics(rec.output()) or not rec.alive(), 120.0,
               "the recorder to receive from every node")
    for name, p in nodes.items():
        assert p.alive(), f"{name}:\n{p.output()}"
    rec.send_signal(signal.SIGSTOP)
    try:
        reached = dict(zip(nodes, _signals(list(nodes.values()))))
        codes = {name: p.wait(30.0) for name, p in nodes.items()}
    finally:
        rec.send_signal(signal.SIGCONT)
    noted = {}
    for name, p in nodes.items():
        out = p.output()
        assert codes[name] == 0 and "Traceback" not in out and "KeyboardInterrupt" not in out, f"{name}:\n{out}"
        assert reached[name] >= 1, f"{name} had exited before the second signal: nothing tested"
        noted[name] = out.count("during the clean-up: ignored")
    print(f"later signals received {reached}, noted in the clean-up {noted}")
    assert sum(noted.values()) >= 1, "no later signal landed in a clean-up"
    assert rec.stop() == 0, rec.output()


def test_recorder_finishes_its_bag_through_a_second_and_third_signal(ros_env, tmp_path):
    """The recorder gets SIGINT, SIGINT, SIGTERM 50 ms apart while it finalises a
    bag whose metadata YAML takes a while to write (a large run configuration):
    exit 0, no traceback, the bag complete and readable."""
    from rosbags.highlevel import AnyReader

    from dar_control.nodes.recorder import matched_topics, received_count, recorder_argv
    from dar_sim.bench.recorder import pump_argv
    from dar_control.recording.run_io import read_config

    config = {f"key_{i:05d}": {"values": list(range(8)), "text": "x" * 20} for i in range(1500)}
    bag, go = tmp_path / "bag", tmp_path / "go"
    count = 500
    rec = ros_env.start(recorder_argv(bag, config=config, report_period_s=0.1), name="recorder")
    pump = ros_env.start(pump_argv(count, 1000.0, L.RUN_TOPICS, go_file=go), name="pump")
    wait_until(lambda: set(L.RUN_TOPICS) <= matched_topics(rec.output()) or not rec.alive(), 120.0,
               "the recorder to match the pump")
    go.touch()
    wait_until(lambda: received_count(rec.output()) == count * len(L.RUN_TOPICS) or not rec.alive(), 60.0,
               "every pumped message recorded")
    reached = _signals([rec])[0]
    assert rec.wait(30.0) == 0, rec.output()
    assert reached >= 1, "the recorder had exited before the second signal: nothing tested"
    out = rec.output()
    assert "Traceback" not in out and "KeyboardInterrupt" not in out, out
    assert f"recorder: wrote {bag}: {count * len(L.RUN_TOPICS)} messages" in out
    assert read_config(bag) == config
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == count * len(L.RUN_TOPICS)
    with AnyReader([bag]) as reader:
        assert sum(1 for _ in reader.messages()) == count * len(L.RUN_TOPICS)
    print("later signals noted:", out.count("during the clean-up: ignored"))
