"""The recorder node as a real process: what a probe or the 1 kHz publisher process sends
ends up, complete and unchanged, in a bag that rosbags and mcap read; SIGINT/SIGTERM
finalise it, SIGKILL leaves a bag that recover_bag restores; bad parameters exit 2."""
from __future__ import annotations

import signal
import warnings

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from dar_control.recording import TruncatedBagWarning, layout, read_config, read_topic_arrays, recover_bag
from dar_control.recording.run_io import load_run

pytestmark = [pytest.mark.ros, pytest.mark.timeout(120)]

MODULE = "dar_control.nodes.recorder"
PROBED = (layout.JOINT_STATES, layout.EFFORT_COMMAND, layout.CONTROLLER_STATE, layout.CLOCK)
ALL = tuple(layout.RUN_TOPICS)


@pytest.fixture(scope="module")
def ros():
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    from dar_control.nodes import recorder
    from dar_control.nodes.messages import joint_state_msg, ns_to_stamp
    return {"Clock": Clock, "JointState": JointState, "Float64MultiArray": Float64MultiArray,
            "Dim": MultiArrayDimension, "recorder": recorder, "joint_state_msg": joint_state_msg,
            "ns_to_stamp": ns_to_stamp}


def _start(ros_env, ros, output, **params):
    argv = ros["recorder"].recorder_argv(output, **params)
    return ros_env.start(argv, name="recorder")


def _wait_log(proc, predicate, what, timeout=20.0):
    """Until ``predicate(recorder output)``; fails at once if the recorder died."""
    from ros_harness import wait_until

    def check():
        out = proc.output()
        assert proc.alive() or predicate(out), f"recorder exited ({proc.returncode}):\n{out}"
        return predicate(out)
    wait_until(check, timeout, f"{what}; recorder output:\n{proc.output()[-1500:]}")


def _wait_matched(proc, ros, topics):
    _wait_log(proc, lambda out: ros["recorder"].matched_topics(out) >= set(topics),
              f"the recorder to match {sorted(topics)}")


def _wait_received(proc, ros, n):
    _wait_log(proc, lambda out: ros["recorder"].received_count(out) == n, f"the recorder to report {n} messages")


def _message(ros, topic, k):
    ns = 1_000_000 * k
    if topic == layout.CLOCK:
        return ros["Clock"](clock=ros["ns_to_stamp"](ns))
    if topic == layout.JOINT_STATES:
        return ros["joint_state_msg"](layout.JOINT_NAMES, ns, [k, k + 0.5, -k, 0.25], [0.0] * 4, [1.0] * 4)
    fields = {layout.CONTROLLER_STATE: layout.CONTROLLER_FIELDS}.get(topic)
    dims = ([("field", fields)] if fields else []) + [layout.JOINT_DIM]
    shape = [len(e) for _, e in dims]
    msg = ros["Float64MultiArray"]()
    stride = int(np.prod(shape))
    for (axis, entries), size in zip(dims, shape):
        msg.layout.dim.append(ros["Dim"](label=f"{axis}:{','.join(entries)}", size=size, stride=stride))
        stride //= size
    msg.data = [float(k)] * int(np.prod(shape))
    return msg


# --------------------------------------------------------------------------- probe -> bag, signals
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_probe_messages_recorded_and_bag_finalised(ros_env, ros, sig):
    n = 100
    out = ros_env.tmp_path / "bag"
    config = {"controller": "scheme2-adaptive", "alpha": 0.95, "note": "it's \"quoted\""}
    proc = _start(ros_env, ros, out, config=config, report_period_s=0.1)
    probe = ros_env.probe()
    pubs = {t: probe.publisher(t, type(_message(ros, t, 0)), ros["recorder"].PUB_QOS[t]) for t in PROBED}
    _wait_matched(proc, ros, PROBED)
    for k in range(n):
        for topic, pub in pubs.items():
            pub.publish(_message(ros, topic, k))
    _wait_received(proc, ros, n * len(PROBED))
    assert proc.stop(first=sig) == 0, proc.output()
    assert proc.stopped_by == signal.Signals(sig).name
    assert f"recorder: wrote {out}: {n * len(PROBED)} messages" in proc.output()

    expected = {t: (layout.TOPIC_TYPES[t], n if t in PROBED else 0) for t in ALL}
    with AnyReader([out]) as reader:   # every subscribed topic is listed, the unused ones empty
        assert {c.topic: (c.msgtype, c.msgcount) for c in reader.connections} == expected
        msgs = {t: [] for t in PROBED}
        for conn, log_time, raw in reader.messages():
            msgs[conn.topic].append((log_time, reader.deserialize(raw, conn.msgtype)))
    js = [m for _, m in msgs[layout.JOINT_STATES]]
    assert all(list(m.name) == list(layout.JOINT_NAMES) for m in js)
    np.testing.assert_array_equal([m.position[0] for m in js], np.arange(n))
    assert [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in js] == [10**6 * k for k in range(n)]
    cs = msgs[layout.CONTROLLER_STATE][-1][1]
    assert [d.label for d in cs.layout.dim] == ["field:" + ",".join(layout.CONTROLLER_FIELDS), "joint:q1,q2,q3,q4"]
    assert [m.clock.nanosec for _, m in msgs[layout.CLOCK]] == [10**6 * k for k in range(n)]
    logs = [t for t, _ in msgs[layout.JOINT_STATES]]
    assert logs == sorted(logs) and logs[0] > 1_600_000_000 * 10**9   # receive times, system clock

    with open(out / "bag_0.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary.statistics.message_count == n * len(PROBED)
    by_id = {ch.id: ch.topic for ch in summary.channels.values()}
    assert {by_id[c]: k for c, k in summary.statistics.channel_message_counts.items() if k} == \
        dict.fromkeys(PROBED, n)
    qos = yaml.safe_load(next(ch for ch in summary.channels.values()
                              if ch.topic == layout.JOINT_STATES).metadata["offered_qos_profiles"])
    assert qos[0]["reliability"] == "reliable"   # the probe publisher's offered QoS
    info = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == n * len(PROBED)
    assert read_config(out) == config


def test_sim_time_log_times_and_overwrite(ros_env, ros):
    """use_sim_time: log time = the last /clock; overwrite:=true replaces an existing (empty) bag dir."""
    out = ros_env.tmp_path / "sim"
    out.mkdir()
    proc = _start(ros_env, ros, out, use_sim_time=True, overwrite=True, report_period_s=0.05,
                  topics=[layout.CLOCK, layout.JOINT_STATES])
    probe = ros_env.probe()
    clock = probe.publisher(layout.CLOCK, ros["Clock"], ros["recorder"].PUB_QOS[layout.CLOCK])
    js = probe.publisher(layout.JOINT_STATES, ros["JointState"], ros["recorder"].PUB_QOS[layout.JOINT_STATES])
    _wait_matched(proc, ros, [layout.CLOCK, layout.JOINT_STATES])
    for k in range(3):   # the node's TimeSource has seen 7.5 s before the joint state is sent
        clock.publish(_message(ros, layout.CLOCK, 7500))
    _wait_received(proc, ros, 3)
    js.publish(_message(ros, layout.JOINT_STATES, 7500))
    _wait_received(proc, ros, 4)
    assert proc.stop() == 0, proc.output()
    arr = read_topic_arrays(out)
    assert arr[layout.JOINT_STATES].log_time.tolist() == [7_500_000_000]
    assert arr[layout.CLOCK].log_time.max() <= 7_500_000_000


def test_records_malformed_messages_as_sent_and_survives_them(ros_env, ros):
    """A recorder records the wire: NaN, wrong lengths, wrong names and bytes that
    decode as nothing are written unchanged and counted; nothing of it stops the
    node or its sim clock (a /clock that does not decode reaches rclpy's TimeSource too)."""
    out = ros_env.tmp_path / "bag"
    topics = [layout.CLOCK, layout.JOINT_STATES, layout.EFFORT_COMMAND]
    proc = _start(ros_env, ros, out, use_sim_time=True, report_period_s=0.05, topics=topics)
    probe = ros_env.probe()
    pubs = {t: probe.publisher(t, type(_message(ros, t, 0)), ros["recorder"].PUB_QOS[t]) for t in topics}
    _wait_matched(proc, ros, topics)
    js = ros["joint_state_msg"]
    sent = {layout.CLOCK: [b"\x00\x01\x00\x00\x07"],                                       # 1 byte of a Time
            layout.JOINT_STATES: [js(("q1", "q2"), 5, [float("nan")] * 2), js(("q1", "q1", "q3", "q4"), 4, [0] * 4),
                                  b"\x00\x01\x00\x00garbage"],
            layout.EFFORT_COMMAND: [ros["Float64MultiArray"](data=[float("inf")]), b"\x00\x01"]}
    from rclpy.serialization import deserialize_message
    for t, ms in sent.items():
        for m in ms:
            pubs[t].publish(m)
    n = sum(map(len, sent.values()))
    _wait_received(proc, ros, n)
    pubs[layout.CLOCK].publish(_message(ros, layout.CLOCK, 2000))     # the clock still moves the log time
    pubs[layout.JOINT_STATES].publish(_message(ros, layout.JOINT_STATES, 2000))
    _wait_received(proc, ros, n + 2)
    assert proc.stop() == 0, proc.output()
    with open(out / "bag_0.mcap", "rb") as f:
        got: dict = {}
        for _, ch, msg in make_reader(f).iter_messages():
            got.setdefault(ch.topic, []).append((msg.log_time, msg.data))
    for t in topics:
        assert len(got[t]) == len(sent[t]) + (t != layout.EFFORT_COMMAND), t
        for (_, d), m in zip(got[t], sent[t]):
            if isinstance(m, bytes):       # unchanged, up to the zero padding DDS adds to a multiple of 4
                assert d[:len(m)] == m and len(d) - len(m) < 4 and not any(d[len(m):]), (t, d, m)
                continue
            back = deserialize_message(d, type(m))
            for field in ("name", "position", "data"):
                if hasattr(m, field):
                    np.testing.assert_array_equal(list(getattr(back, field)), list(getattr(m, field)), err_msg=t)
    assert got[layout.JOINT_STATES][-1][0] == 2_000_000_000


# --------------------------------------------------------------------------- 1 kHz publisher process
def _pump(ros_env, ros, count, **params):
    out, go = ros_env.tmp_path / "bag", ros_env.tmp_path / "go"
    rec = _start(ros_env, ros, out, report_period_s=0.1, **params)
    from dar_sim.bench.recorder import pump_argv

    pump = ros_env.start(pump_argv(count, 1000.0, ALL, go_file=go), name="pump")
    _wait_matched(rec, ros, ALL)   # both sides matched: nothing is sent into the void
    go.touch()
    pump.wait_for_output("sent ", timeout=30.0)
    _wait_received(rec, ros, count * len(ALL))
    return out, rec, pump


def _sequence(arr):
    if arr.msgtype == layout.CLOCK_TYPE:
        return arr.stamp // 1_000_000
    if arr.msgtype == layout.JOINT_STATE_TYPE:
        return arr["position"][:, 0].astype(np.int64)
    return arr["data"].reshape(len(arr), -1)[:, -1].astype(np.int64)


def test_keeps_up_with_1khz_on_all_topics(ros_env, ros):
    """The burst test: 7 topics x 1 kHz x 2 s from another process, nothing lost, nothing reordered."""
    count = 2000
    out, rec, pump = _pump(ros_env, ros, count)
    assert pump.wait(30.0) == 0, pump.output()
    assert rec.stop() == 0, rec.output()
    arrays = read_topic_arrays(out)
    for topic in ALL:
        np.testing.assert_array_equal(_sequence(arrays[topic]), np.arange(count), err_msg=topic)
    run = load_run(out)   # the analysis loader lines a live recording up by stamps and log times
    assert run.n_samples == count
    np.testing.assert_array_equal(run.q[:, 0], np.arange(count))
    np.testing.assert_array_equal(run.torque_cmd, run.q)
    np.testing.assert_array_equal(run.t, np.arange(count) * 1e-3)


def test_sigkill_mid_recording_recovers_99_percent(ros_env, ros):
    """No timed flush and 16 KiB chunks: what a SIGKILL loses is the open chunk only
    (~100 of these messages), so >= 99 % of the 14000 received survive."""
    count = 2000
    out, rec, pump = _pump(ros_env, ros, count, chunk_size_kib=16, flush_period_s=0.0)
    assert pump.wait(30.0) == 0, pump.output()
    received = count * len(ALL)
    assert rec.stop(first=signal.SIGKILL) == -signal.SIGKILL
    assert not (out / "metadata.yaml").exists()
    with pytest.warns(TruncatedBagWarning):
        partial = read_topic_arrays(out)
    report = recover_bag(out, ros_env.tmp_path / "recovered")
    assert not report.was_complete and report.corrupt_chunks == 0
    assert 0.99 * received <= report.messages <= received, (report.messages, received)
    print(f"SIGKILL after {received} received: {report.messages} recovered ({received - report.messages} lost)")
    assert report.messages == sum(len(a) for a in partial.values())
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        arrays = read_topic_arrays(report.dst)
    for topic in ALL:   # every topic an exact prefix of what was sent
        seq = _sequence(arrays[topic])
        np.testing.assert_array_equal(seq, np.arange(len(seq)), err_msg=topic)
    with AnyReader([report.dst]) as reader:
        assert reader.message_count == report.messages
        assert {c.topic for c in reader.connections} == set(ALL)


# --------------------------------------------------------------------------- start-up errors
def test_ros_param_quotes_for_the_yaml_command_line(ros):
    p = ros["recorder"].ros_param
    assert p("config_json", '{"a": "it\'s"}') == "config_json:='{\"a\": \"it\'\'s\"}'"
    assert p("overwrite", True) == "overwrite:=true" and p("chunk_size_kib", 16) == "chunk_size_kib:=16"
    assert p("topics", ["/clock", "/dar/fault"]) == "topics:=['/clock','/dar/fault']"
    assert p("output", "") == "output:=''"



def test_bad_parameters_exit_2_naming_the_parameter(ros_env, ros):
    exists = ros_env.tmp_path / "exists"
    exists.mkdir()
    cases = {
        "output": ([exists], {}, "parameter 'output'", "exists already"),
        "missing output": ([""], {}, "parameter 'output' is required", ""),
        "config_json": ([ros_env.tmp_path / "c"], {"config_json": "not json"}, "parameter 'config_json'", ""),
        "topics": ([ros_env.tmp_path / "t"], {"topics": ["/dar/nope"]}, "parameter 'topics'", "/dar/nope"),
        "range": ([ros_env.tmp_path / "r"], {"chunk_size_kib": 0}, "parameter 'chunk_size_kib'", "range"),
    }
    procs = {name: ros_env.start(ros["recorder"].recorder_argv(*args, **params), name=name.replace(" ", "_"))
             for name, (args, params, _, _) in cases.items()}   # started together: one start-up time
    for name, (_, _, names, detail) in cases.items():
        proc = procs[name]
        assert proc.wait(30.0) == 2, (name, proc.output())
        lines = [ln for ln in proc.output().splitlines() if "start-up error" in ln]
        assert len(lines) == 1 and names in lines[0] and detail in lines[0], (name, proc.output())
        assert "Traceback" not in proc.output()
    assert list(exists.iterdir()) == []                       # the existing directory is untouched
    assert not (ros_env.tmp_path / "c").exists() and not (ros_env.tmp_path / "t").exists()
