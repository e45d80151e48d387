"""dar_control.recording: bags written here must read back in rosbags, mcap and rclpy,
and survive SIGINT/SIGTERM (finalised) and SIGKILL (recovered)."""
from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time
import uuid
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from rosbags.highlevel import AnyReader, AnyReaderError

from dar_control.errors import BagError, DomainError
from dar_control.recording import (BagWriter, TruncatedBagWarning, msgdefs, qos_profile,
                                   read_config, read_messages, read_topic_arrays, recover_bag)
from dar_control.recording import recover as recover_mod

REPO = Path(__file__).resolve().parents[1]
NAMES = ["q1", "q2", "q3", "q4"]
DIMS = [("quantity", ["e", "s", "u_hat", "sat"]), ("joint", NAMES)]
N = 1500  # messages per topic in the reference bag
CONFIG = {"controller": "aifo_ftsmc", "alpha": 0.95, "gains": np.array([1.5, 2.0]), "faults": {"t_f": [4.0, 4.5]},
          "seed": 7, "version": "0.1.0", "tags": ("a", "b")}


def _write_reference(path: Path, **kw) -> Path:
    js = msgdefs.JointStateEncoder(NAMES)
    cs = msgdefs.MultiArrayEncoder((4, 4), DIMS)
    with BagWriter(path, config=CONFIG, **kw) as bag:
        bag.add_topic("/dar/joint_states", msgdefs.JOINT_STATE)
        bag.add_topic("/dar/controller_state", msgdefs.FLOAT64_MULTI_ARRAY,
                      qos={"reliability": "best_effort", "depth": 1})
        bag.add_topic("/clock", msgdefs.CLOCK)
        for i in range(N):
            t = 1_000_000_000 + 1_000_000 * i
            bag.write("/clock", msgdefs.encode_clock(t), t)
            bag.write("/dar/joint_states", js.encode(t, np.arange(4) + i, -np.arange(4) - i, np.full(4, 0.5 * i)), t)
            bag.write("/dar/controller_state", cs.encode(np.arange(16).reshape(4, 4) + i), t + 10)
    return path


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    return _write_reference(tmp_path_factory.mktemp("ref") / "run1", chunk_size=64 * 1024)


# --------------------------------------------------------------------------- third-party readers
def test_anyreader_reads_the_bag(bag):
    with AnyReader([bag]) as reader:
        counts = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
        assert counts == {"/dar/joint_states": (msgdefs.JOINT_STATE, N),
                          "/dar/controller_state": (msgdefs.FLOAT64_MULTI_ARRAY, N),
                          "/clock": (msgdefs.CLOCK, N)}
        conns = [c for c in reader.connections if c.topic == "/dar/joint_states"]
        msgs = [(t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages(connections=conns)]
        qos = next(c for c in reader.connections if c.topic == "/dar/controller_state").ext.offered_qos_profiles
    assert len(msgs) == N
    t, last = msgs[-1]
    assert last.name == NAMES
    np.testing.assert_array_equal(last.position, np.arange(4) + N - 1)
    np.testing.assert_array_equal(last.effort, np.full(4, 0.5 * (N - 1)))
    assert last.header.stamp.sec * 10**9 + last.header.stamp.nanosec == t == 10**9 + 10**6 * (N - 1)
    assert qos[0].depth == 1 and qos[0].reliability.name == "BEST_EFFORT"


def test_anyreader_reads_the_bare_mcap(bag):
    with AnyReader([bag / "run1_0.mcap"]) as reader:
        assert reader.message_count == 3 * N


def test_mcap_format(bag):
    with open(bag / "run1_0.mcap", "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == 3 * N
        assert len(summary.chunk_indexes) == summary.statistics.chunk_count > 1
        assert all(ci.message_index_offsets and ci.compression == "zstd" for ci in summary.chunk_indexes)
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {msgdefs.JOINT_STATE, msgdefs.FLOAT64_MULTI_ARRAY, msgdefs.CLOCK}
        assert {s.encoding for s in schemas.values()} == {"ros2msg"}
        text = schemas[msgdefs.JOINT_STATE].data.decode()
        assert text.startswith("std_msgs/Header header\n")
        assert "\n" + "=" * 80 + "\nMSG: std_msgs/Header\n" in text
        assert "\n" + "=" * 80 + "\nMSG: builtin_interfaces/Time\n" in text
        for ch in summary.channels.values():
            assert ch.message_encoding == "cdr"
            profiles = yaml.safe_load(ch.metadata["offered_qos_profiles"])
            assert profiles[0]["history"] == "keep_last"
            assert ch.metadata["topic_type_hash"].startswith("RIHS01_")
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        rosbag2 = yaml.safe_load(meta["rosbag2"]["serialized_metadata"])
        assert "rosbag2_bagfile_information" not in rosbag2 and rosbag2["message_count"] == 3 * N
        assert json.loads(meta["dar_aifo.config"]["alpha"]) == 0.95
        assert sum(1 for _ in reader.iter_messages(topics=["/clock"], log_time_order=True)) == N
    with open(bag / "run1_0.mcap", "rb") as f:  # every CRC checks out
        assert sum(1 for _ in StreamReader(f, validate_crcs=True).records) > 3 * N


def test_metadata_yaml(bag):
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap" and info["ros_distro"] == "jazzy"
    assert info["relative_file_paths"] == ["run1_0.mcap"] == [f["path"] for f in info["files"]]
    assert info["message_count"] == 3 * N == info["files"][0]["message_count"]
    assert info["starting_time"]["nanoseconds_since_epoch"] == 10**9
    assert info["duration"]["nanoseconds"] == 10**6 * (N - 1) + 10
    assert info["compression_format"] == "" and info["compression_mode"] == ""
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert {k: v["message_count"] for k, v in topics.items()} == dict.fromkeys(topics, N)
    md = topics["/dar/controller_state"]["topic_metadata"]
    assert md["type"] == msgdefs.FLOAT64_MULTI_ARRAY and md["serialization_format"] == "cdr"
    assert md["offered_qos_profiles"][0] == qos_profile(reliability="best_effort", depth=1)
    assert json.loads(info["custom_data"]["dar_aifo.config.controller"]) == "aifo_ftsmc"


def test_config_round_trip(bag):
    expected = json.loads(json.dumps({**CONFIG, "gains": CONFIG["gains"].tolist()}))
    assert read_config(bag) == expected
    assert read_config(bag / "run1_0.mcap") == expected


# --------------------------------------------------------------------------- our readers
def test_read_topic_arrays(bag):
    arrays = read_topic_arrays(bag)
    assert set(arrays) == {"/dar/joint_states", "/dar/controller_state", "/clock"}
    js = arrays["/dar/joint_states"]
    i = np.arange(N)
    assert js.names == tuple(NAMES) and len(js) == N
    np.testing.assert_array_equal(js.stamp, 10**9 + 10**6 * i)
    np.testing.assert_array_equal(js.log_time, js.stamp)
    np.testing.assert_array_equal(js["position"], np.arange(4) + i[:, None])
    np.testing.assert_array_equal(js["velocity"], -np.arange(4) - i[:, None])
    np.testing.assert_array_equal(js["effort"], 0.5 * i[:, None] * np.ones(4))
    cs = arrays["/dar/controller_state"]
    assert cs["data"].shape == (N, 4, 4)
    assert cs.axes == (("quantity", ("e", "s", "u_hat", "sat")), ("joint", tuple(NAMES)))
    np.testing.assert_array_equal(cs["data"][7], np.arange(16).reshape(4, 4) + 7)
    np.testing.assert_array_equal(cs.stamp, 10**9 + 10**6 * i + 10)
    np.testing.assert_array_equal(arrays["/clock"].stamp, 10**9 + 10**6 * i)
    only = read_topic_arrays(bag, ["/clock"])
    assert list(only) == ["/clock"]
    with pytest.raises(DomainError, match="not in"):
        read_topic_arrays(bag, ["/nope"])


def test_read_messages(bag):
    got = list(read_messages(bag, ["/dar/controller_state"]))
    assert len(got) == N
    topic, msgtype, t, msg = got[3]
    assert (topic, msgtype, t) == ("/dar/controller_state", msgdefs.FLOAT64_MULTI_ARRAY, 10**9 + 3 * 10**6 + 10)
    assert [d.label for d in msg.layout.dim] == ["quantity:e,s,u_hat,sat", "joint:q1,q2,q3,q4"]
    assert [(d.size, d.stride) for d in msg.layout.dim] == [(4, 16), (4, 4)]
    raw = next(read_messages(bag, ["/clock"], raw=True))
    assert raw[3] == msgdefs.encode_clock(10**9)
    assert sum(1 for _ in read_messages(bag)) == 3 * N


def test_arrays_ignore_padding_bytes_and_handle_layout_changes(tmp_path):
    """Raw DDS samples may carry garbage in CDR padding; names changing mid-topic are refused."""
    enc = msgdefs.JointStateEncoder(["j1"], frame_id="x")   # 'x\\0' is followed by two padding bytes
    data = bytearray(enc.encode(5, [1.0], [2.0], []))
    pad = 4 + 8 + 4 + 2                                      # after stamp, frame_id length and 'x\0'
    with BagWriter(tmp_path / "pad") as bag:
        bag.add_topic("/js", msgdefs.JOINT_STATE)
        for i in range(10):
            data[pad:pad + 2] = bytes([i, 255 - i])
            bag.write("/js", bytes(data), i)
    arr = read_topic_arrays(tmp_path / "pad")["/js"]
    assert arr.names == ("j1",) and arr["position"].shape == (10, 1) and arr["effort"].shape == (10, 0)
    with BagWriter(tmp_path / "change") as bag:
        bag.add_topic("/js", msgdefs.JOINT_STATE)
        bag.write("/js", enc.encode(1, [1.0], [2.0], []), 1)
        bag.write("/js", msgdefs.JointStateEncoder(["j2"]).encode(2, [1.0], [2.0], []), 2)
    with pytest.raises(DomainError, match="layout changes"):
        read_topic_arrays(tmp_path / "change")
    with BagWriter(tmp_path / "lengths") as bag:  # array lengths vary: message-by-message path
        bag.add_topic("/js", msgdefs.JOINT_STATE)
        for i in range(4):
            bag.write("/js", enc.encode(i, [1.0], [2.0], [3.0] * (i % 2)), i)
    with pytest.raises(DomainError, match="layout changes"):
        read_topic_arrays(tmp_path / "lengths")
    assert [len(m.effort) for _, _, _, m in read_messages(tmp_path / "lengths")] == [0, 1, 0, 1]


# --------------------------------------------------------------------------- writer contract
def test_overwrite_refused(tmp_path):
    path = _write_reference(tmp_path / "b")
    with pytest.raises(BagError, match="exists already, not overwriting"):
        BagWriter(path)
    with BagWriter(path, overwrite=True) as bag:
        bag.add_topic("/clock", msgdefs.CLOCK)
    assert len(read_topic_arrays(path)["/clock"]) == 0
    precious = tmp_path / "home"
    precious.mkdir()
    (precious / "thesis.tex").write_text("keep me")
    with pytest.raises(BagError, match="does not look like a bag"):
        BagWriter(precious, overwrite=True)
    assert (precious / "thesis.tex").exists()


def test_writer_errors(tmp_path):
    with pytest.raises(DomainError, match="chunk_size"):
        BagWriter(tmp_path / "a", chunk_size=0)
    with pytest.raises(DomainError, match="compression"):
        BagWriter(tmp_path / "b", compression="gzip")
    with pytest.raises(DomainError, match=r"config\['f'\]"):
        BagWriter(tmp_path / "c", config={"f": object()})
    bag = BagWriter(tmp_path / "d")
    with pytest.raises(DomainError, match="not added"):
        bag.write("/x", b"", 0)
    with pytest.raises(DomainError, match="pkg/msg/Type"):
        bag.add_topic("/x", "JointState")
    with pytest.raises(DomainError, match="not in the ROS 2 Jazzy typestore"):
        bag.add_topic("/x", "nope_msgs/msg/Nope")
    bag.add_topic("/clock", msgdefs.CLOCK)
    with pytest.raises(DomainError, match="times"):
        bag.write("/clock", msgdefs.encode_clock(0), -1)
    with pytest.raises(DomainError, match="carries"):
        bag.write_message("/clock", msgdefs.string("hi"), 0)
    bag.close()
    bag.close()  # idempotent
    with pytest.raises(BagError, match="closed"):
        bag.write("/clock", msgdefs.encode_clock(0), 0)


def test_flush_makes_messages_survive_a_crash(tmp_path):
    bag = BagWriter(tmp_path / "f")
    bag.add_topic("/clock", msgdefs.CLOCK)
    for i in range(10):
        bag.write("/clock", msgdefs.encode_clock(i), i)
    bag.flush()
    bag.write("/clock", msgdefs.encode_clock(10), 10)   # still in the open chunk
    with pytest.warns(TruncatedBagWarning):            # read while open = as after a crash
        stamps = read_topic_arrays(tmp_path / "f")["/clock"].stamp
    np.testing.assert_array_equal(stamps, np.arange(10))
    bag.close()
    assert len(read_topic_arrays(tmp_path / "f")["/clock"]) == 11


def test_torn_write_leaves_no_partial_record(tmp_path):
    """An exception inside write() (here a wrong data type, as a signal could) must not corrupt the bag."""
    with BagWriter(tmp_path / "t", chunk_size=512) as bag:
        bag.add_topic("/clock", msgdefs.CLOCK)
        for i in range(100):
            if i % 7 == 3:
                with pytest.raises(TypeError):
                    bag.write("/clock", "not bytes", i)  # type: ignore[arg-type]
            bag.write("/clock", msgdefs.encode_clock(i), i)
    np.testing.assert_array_equal(read_topic_arrays(tmp_path / "t")["/clock"].stamp, np.arange(100))
    with open(tmp_path / "t" / "t_0.mcap", "rb") as f:
        assert sum(1 for _ in StreamReader(f, validate_crcs=True).records) > 100


@pytest.mark.parametrize("lengths", [(4, 4, 4), (4, 4, 0), (0, 0, 0), (1, 0, 2), (3, 1, 0), (2, 0, 5)])
def test_fast_encoders_match_rosbags(lengths):
    rng = np.random.default_rng(sum(lengths))
    arrays = [rng.normal(size=n) for n in lengths]
    for names, frame in [(NAMES, ""), (["a", "bc", "def"], "base_link")]:
        fast = msgdefs.JointStateEncoder(names, frame).encode(-1_500_000_001, *arrays)
        assert fast == msgdefs.serialize(msgdefs.joint_state(-1_500_000_001, names, *arrays, frame_id=frame))
        lay = msgdefs.parse_joint_state(fast)
        assert lay.names == tuple(names) and lay.frame_id == frame and lay.end == len(fast)
    data = rng.normal(size=(4, 4))
    slow = msgdefs.serialize(msgdefs.float64_multiarray(data, DIMS))
    assert msgdefs.MultiArrayEncoder((4, 4), DIMS).encode(data) == slow
    assert msgdefs.encode_clock(123) == msgdefs.serialize(msgdefs.clock(123))


def test_core_imports_without_rclpy(tmp_path):
    code = ("import sys; sys.modules['rclpy'] = None\n"
            "import dar_control.recording as r, numpy as np\n"
            f"b = r.BagWriter({str(tmp_path / 'x')!r}); b.add_topic('/c', r.msgdefs.CLOCK)\n"
            "b.write('/c', r.msgdefs.encode_clock(1), 1); b.close()\n"
            "assert len(r.read_topic_arrays(b.path)['/c']) == 1\n"
            "assert sys.modules['rclpy'] is None\n")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO, timeout=60)


@pytest.mark.parametrize("writer", ["ours", "mcap"])
def test_the_writer_bench_writes_the_same_bag_through_either_writer(tmp_path, writer):
    """dar-bench compares BagWriter with mcap's Writer: on the same load, each
    file must hold every message, on its channel, with its stamp."""
    from dar_sim.bench import writer as wb

    data, names = wb._load(3)
    write, close = wb._open(writer, str(tmp_path), names, 4096)
    for i in range(300):
        write(i % 3, data, 1_000_000 * i)
    close()
    (path,) = tmp_path.rglob("*.mcap")
    with open(path, "rb") as f:
        got = [(ch.topic, m.log_time, m.data) for _, ch, m in make_reader(f).iter_messages()]
    assert got == [(names[i % 3], 1_000_000 * i, data) for i in range(300)]


# --------------------------------------------------------------------------- rclpy compatibility
@pytest.fixture(scope="module")
def rclpy_msgs():
    pytest.importorskip("rclpy")
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension
    return serialize_message, deserialize_message, JointState, Float64MultiArray, MultiArrayDimension


@pytest.mark.ros
@pytest.mark.parametrize("lengths", [(4, 4, 4), (1, 0, 2), (0, 1, 0), (0, 0, 0)])
def test_cdr_rosbags_to_rclpy_and_back(rclpy_msgs, lengths):
    serialize_message, deserialize_message, JointState, Float64MultiArray, MultiArrayDimension = rclpy_msgs
    rng = np.random.default_rng(1)
    arrays = [rng.normal(size=n) for n in lengths]
    names = NAMES[:max(lengths)]
    raw = msgdefs.JointStateEncoder(names, "x").encode(3_000_000_007, *arrays)
    m = deserialize_message(raw, JointState)
    assert list(m.name) == names and m.header.frame_id == "x"
    assert (m.header.stamp.sec, m.header.stamp.nanosec) == (3, 7)
    for got, want in zip((m.position, m.velocity, m.effort), arrays):
        np.testing.assert_array_equal(np.asarray(got), want)
    back = serialize_message(m)  # the rmw's estimated size: may be longer than the message
    r = msgdefs.deserialize(back, msgdefs.JOINT_STATE)
    assert r.name == names and r.header.frame_id == "x"
    np.testing.assert_array_equal(r.position, arrays[0])
    lay = msgdefs.parse_joint_state(back)
    assert lay.names == tuple(names) and [n for _, n in lay.arrays] == list(lengths)
    trimmed = msgdefs.trim_cdr(back, msgdefs.JOINT_STATE)  # padding bytes may differ (uninitialised)
    assert len(raw) - 3 <= len(trimmed) <= len(raw)
    strict = msgdefs.typestore().deserialize_cdr(trimmed, msgdefs.JOINT_STATE)
    np.testing.assert_array_equal(strict.effort, arrays[2])

    data = rng.normal(size=(4, 4))
    raw = msgdefs.MultiArrayEncoder((4, 4), DIMS).encode(data)
    f = deserialize_message(raw, Float64MultiArray)
    assert [d.label for d in f.layout.dim] == ["quantity:e,s,u_hat,sat", "joint:q1,q2,q3,q4"]
    np.testing.assert_array_equal(np.asarray(f.data), data.ravel())
    g = msgdefs.deserialize(serialize_message(f), msgdefs.FLOAT64_MULTI_ARRAY)
    np.testing.assert_array_equal(g.data, data.ravel())
    assert [(d.label, d.size, d.stride) for d in g.layout.dim] == [(d.label, d.size, d.stride) for d in f.layout.dim]


@pytest.mark.ros
def test_write_message_with_rclpy_messages(rclpy_msgs, tmp_path):
    """rclpy messages are trimmed to their true size so strict readers (rosbags) accept them."""
    _, _, JointState, _, _ = rclpy_msgs
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    with BagWriter(tmp_path / "r") as bag:
        bag.add_topic("/js", msgdefs.JOINT_STATE, qos=QoSProfile(depth=3, reliability=ReliabilityPolicy.BEST_EFFORT,
                                                                 deadline=Duration(seconds=1.5)))
        for i in range(5):
            m = JointState(name=["a"], position=[float(i)], effort=[2.0])
            m.header.frame_id = "x"
            bag.write_message("/js", m, i)
    with AnyReader([tmp_path / "r"]) as reader:
        got = [reader.deserialize(raw, c.msgtype).position[0] for c, _, raw in reader.messages()]
    assert got == [0.0, 1.0, 2.0, 3.0, 4.0]
    info = yaml.safe_load((tmp_path / "r" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    qos = info["topics_with_message_count"][0]["topic_metadata"]["offered_qos_profiles"][0]
    assert (qos["depth"], qos["reliability"], qos["history"]) == (3, "best_effort", "keep_last")
    assert qos["deadline"] == {"sec": 1, "nsec": 500_000_000}


@pytest.mark.ros
def test_raw_subscription_bytes_are_written_unchanged(rclpy_msgs, tmp_path, monkeypatch):
    """The recorder path: rclpy raw subscription -> BagWriter.write -> rosbags."""
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))
    import rclpy
    from rclpy.node import Node
    _, _, JointState, _, _ = rclpy_msgs
    received: list[bytes] = []
    rclpy.init()
    try:
        node = Node(f"rec_test_{uuid.uuid4().hex[:8]}")
        pub = node.create_publisher(JointState, "/dar/joint_states", 10)
        node.create_subscription(JointState, "/dar/joint_states", received.append, 10, raw=True)
        deadline = time.monotonic() + 20
        i = 0
        while len(received) < 5 and time.monotonic() < deadline:
            m = JointState(name=NAMES, position=[float(i)] * 4, velocity=[0.0] * 4, effort=[])
            pub.publish(m)
            i += 1
            rclpy.spin_once(node, timeout_sec=0.05)
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    assert len(received) >= 5, "no message came back through DDS within 20 s"
    with BagWriter(tmp_path / "raw") as bag:
        bag.add_topic("/dar/joint_states", msgdefs.JOINT_STATE)
        for k, data in enumerate(received):
            assert isinstance(data, bytes)
            bag.write("/dar/joint_states", data, k)
    with AnyReader([tmp_path / "raw"]) as reader:
        msgs = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()]
    assert [m.name for m in msgs] == [NAMES] * len(received)
    arr = read_topic_arrays(tmp_path / "raw")["/dar/joint_states"]
    np.testing.assert_array_equal(arr["position"][:, 0], [m.position[0] for m in msgs])
    assert arr["effort"].shape == (len(received), 0)


# --------------------------------------------------------------------------- signals and recovery
_CHILD = r"""
import sys, time, numpy as np
from dar_control.recording import BagWriter, SignalInterrupt, msgdefs, raise_on_signals
path, chunk, mode = sys.argv[1], int(sys.argv[2]), sys.argv[3]
enc = msgdefs.JointStateEncoder(["q1", "q2", "q3", "q4"])
t_start = time.perf_counter()
def run(bag):
    bag.add_topic("/dar/joint_states", msgdefs.JOINT_STATE)
    bag.add_topic("/clock", msgdefs.CLOCK)
    for i in range(400_000):                       # at 10 kHz: 40 s at most, then exit unclosed
        t = 1_000_000 * i
        bag.write("/clock", msgdefs.encode_clock(t), t)
        bag.write("/dar/joint_states", enc.encode(t, np.full(4, float(i)), np.zeros(4), np.zeros(4)), t)
        if i % 10 == 9:
            print(i + 1, flush=True)               # JointStates written so far
        while time.perf_counter() - t_start < 1e-4 * i:
            pass                                   # steady pace
if mode == "kill":
    run(BagWriter(path, config={"run": "killed"}, chunk_size=chunk))
else:
    with raise_on_signals():
        try:
            with BagWriter(path, config={"run": "stopped"}, chunk_size=chunk) as bag:
                run(bag)
        except SignalInterrupt as exc:
            print("closed", bag.message_count, flush=True)
            sys.exit(exc.exit_code)
"""


def _spawn(path: Path, chunk: int, mode: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", _CHILD, str(path), str(chunk), mode], cwd=REPO,
                            stdout=subprocess.PIPE, text=True, bufsize=1)


def _wait_for_progress(proc: subprocess.Popen, n: int, timeout: float = 60.0) -> int:
    """Block until the child reports >= n JointStates written (never a bare sleep)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        ready, _, _ = select.select([proc.stdout], [], [], max(0.0, deadline - time.monotonic()))
        if ready:
            line = proc.stdout.readline()
            if not line:
                break
            if int(line) >= n:
                return int(line)
    proc.kill()
    raise AssertionError(f"child did not report {n} messages within {timeout} s (rc={proc.poll()})")


def test_sigkill_recovery(tmp_path):
    src, dst = tmp_path / "killed", tmp_path / "recovered"
    proc = _spawn(src, 2048, "kill")   # 2 KiB chunks: ~8 JointStates + 8 Clocks each
    try:
        _wait_for_progress(proc, 4000)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        tail = [int(x) for x in proc.stdout.read().split()]
    finally:
        proc.kill()
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    written = max(tail, default=4000) + 9             # upper bound: progress is printed every 10
    assert not (src / "metadata.yaml").exists()
    with pytest.raises(AnyReaderError, match="magic"):  # standard readers refuse the file
        AnyReader([src / "killed_0.mcap"]).open()
    with pytest.warns(TruncatedBagWarning):
        partial = read_topic_arrays(src)["/dar/joint_states"]
    with pytest.warns(TruncatedBagWarning):
        assert sum(1 for m in read_messages(src) if m[0] == "/dar/joint_states") == len(partial)

    report = recover_bag(src, dst)
    recovered = report.topics["/dar/joint_states"]
    assert not report.was_complete and report.corrupt_chunks == 0
    assert recovered >= 0.99 * written, (recovered, written)
    clocks = report.topics["/clock"]                  # a Clock precedes each JointState: one more at most
    assert recovered == len(partial) and clocks - recovered in (0, 1)
    assert report.last_log_time_ns == 1_000_000 * (clocks - 1)
    with AnyReader([dst]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts["/dar/joint_states"] == recovered
        assert {c.msgtype for c in reader.connections} == {msgdefs.JOINT_STATE, msgdefs.CLOCK}
    arr = read_topic_arrays(dst)["/dar/joint_states"]  # an exact prefix of what was written
    np.testing.assert_array_equal(arr["position"][:, 0], np.arange(recovered))
    assert arr.names == tuple(NAMES)
    assert read_config(dst) == {"run": "killed"}
    with pytest.raises(BagError, match="exists already"):
        recover_bag(src, dst)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_signal_finalises_the_bag(tmp_path, signum):
    path = tmp_path / "stopped"
    proc = _spawn(path, 4096, "signal")
    try:
        _wait_for_progress(proc, 500)
        proc.send_signal(signum)
        out, _ = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 128 + signum
    count = int(out.split("closed")[1].split()[0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")               # a finalised bag reads without truncation warnings
        arrays = read_topic_arrays(path)
    with AnyReader([path]) as reader:
        assert reader.message_count == count == len(arrays["/clock"]) + len(arrays["/dar/joint_states"])
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == count and read_config(path) == {"run": "stopped"}


def test_recover_cli(tmp_path, capsys):
    src = _write_reference(tmp_path / "ok", chunk_size=4096)
    data = (src / "ok_0.mcap").read_bytes()
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(data[:len(data) // 2])         # cut through the middle of a chunk
    assert recover_mod.main([str(broken), str(tmp_path / "fixed")]) == 0
    out = capsys.readouterr().out
    assert "truncated (no footer)" in out and "/dar/joint_states" in out
    fixed = read_topic_arrays(tmp_path / "fixed")
    n = len(fixed["/dar/joint_states"])
    assert 0.4 * N < n < 0.6 * N
    np.testing.assert_array_equal(fixed["/dar/joint_states"]["position"][:, 1], np.arange(n) + 1)
    assert read_config(tmp_path / "fixed")["controller"] == "aifo_ftsmc"
    assert recover_mod.main([str(broken), str(tmp_path / "fixed")]) == 1
    assert "exists already" in capsys.readouterr().err


def test_foreign_bags_and_irregular_order(tmp_path):
    """A bag from rosbags' own writer (schemas inside chunks) and messages in irregular topic order."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    store = msgdefs.typestore()
    enc = msgdefs.JointStateEncoder(NAMES)
    with Writer(tmp_path / "foreign", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = [w.add_connection(t, msgdefs.JOINT_STATE, typestore=store) for t in ("/a", "/b")]
        for i in range(300):
            w.write(conns[i % 2], i, enc.encode(i, np.full(4, float(i)), [], []))
    arrays = read_topic_arrays(tmp_path / "foreign")
    np.testing.assert_array_equal(arrays["/b"]["position"][:, 0], np.arange(1, 300, 2))
    assert read_config(tmp_path / "foreign") == {}
    assert sum(1 for _ in read_messages(tmp_path / "foreign")) == 300
    rng = np.random.default_rng(0)
    with BagWriter(tmp_path / "irregular", chunk_size=8192) as bag:
        for t in ("/a", "/b"):
            bag.add_topic(t, msgdefs.JOINT_STATE)
        for i in range(1000):
            bag.write("/a" if rng.random() < 0.5 else "/b", enc.encode(i, np.full(4, float(i)), [], []), i)
    arrays = read_topic_arrays(tmp_path / "irregular")
    got = np.sort(np.concatenate([arrays["/a"]["position"][:, 0], arrays["/b"]["position"][:, 0]]))
    np.testing.assert_array_equal(got, np.arange(1000))
    report = recover_bag(tmp_path / "foreign", tmp_path / "foreign_copy")
    assert report.was_complete and report.topics == {"/a": 150, "/b": 150}
