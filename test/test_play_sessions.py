"""Bags of real sessions read and played in full (issue 15, item 6).

A realtime recorder writes the channel of a topic when its first message
arrives, after the chunks of the topics that started earlier; ``dar-play``
used to stop looking for channels at the first chunk and played 1 topic of 7.
Here every kind of bag the project makes -- lockstep, realtime, emulated-rig
sessions, a realtime session stopped with Ctrl-C, a recorder stopped with
SIGTERM after a late topic, a killed (truncated) bag and its recovery -- is
read by every reader of ours and compared with rosbags; the session bags are
played by ``dar-play`` to a subscriber per topic that must receive every
recorded message, bytes and order as in the bag.
"""
from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
import warnings
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Channel, Chunk
from mcap.stream_reader import StreamReader
from rosbags.highlevel import AnyReader

from dar_control.nodes.player import bag_topics
from dar_control.recording import TruncatedBagWarning, layout, msgdefs, read_messages, read_topic_arrays, recover_bag
from test_bag_channels import mcap_writer, rosbags_writer

pytestmark = [pytest.mark.ros, pytest.mark.realtime, pytest.mark.slow, pytest.mark.timeout(600)]


def _exe(name: str) -> str:
    here = Path(sys.executable).parent / name
    return str(here) if here.exists() else shutil.which(name)


def _session_env() -> dict[str, str]:
    """The session leases its own ROS_DOMAIN_ID."""
    env = {k: v for k, v in os.environ.items() if k != "ROS_DOMAIN_ID"}
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", AMENT_PREFIX_PATH=sys.prefix, PYTHONUNBUFFERED="1")
    env.pop("ROS_LOCALHOST_ONLY", None)
    return env


def _dar_sim(bag: Path, *args: str) -> Path:
    p = subprocess.run([_exe("dar-sim"), *args, "--record", str(bag), "--no-progress"], env=_session_env(),
                       capture_output=True, text=True, timeout=400)
    assert p.returncode == 0, p.stdout + p.stderr
    return bag


def _mcap(bag: Path) -> Path:
    return next(bag.glob("*.mcap"))


def late_channels(file: Path) -> list[str]:
    """Topics whose channel record stands after the first chunk of the data section."""
    seen_chunk, late = False, []
    with open(file, "rb") as f:
        try:
            for rec in StreamReader(f, emit_chunks=True).records:
                if isinstance(rec, Chunk):
                    seen_chunk = True
                elif isinstance(rec, Channel) and seen_chunk:
                    late.append(rec.topic)
                elif type(rec).__name__ == "DataEnd":
                    break
        except Exception:  # noqa: BLE001 - a truncated file ends somewhere in a record
            pass
    return late


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    """Bags made on demand, once per module: ``bags("realtime")``."""
    root = tmp_path_factory.mktemp("sessions")
    made: dict[str, Path] = {}

    def get(kind: str) -> Path:
        if kind not in made:
            made[kind] = MAKERS[kind](root / kind.replace(" ", "_"), get)
        return made[kind]
    return get


def _sigint_session(bag: Path, _get) -> Path:
    """A realtime session stopped with Ctrl-C (SIGINT to dar-sim) once the plant runs."""
    p = subprocess.Popen([_exe("dar-sim"), "--mode", "realtime", "--duration", "30", "--record", str(bag),
                          "--no-progress"], env=_session_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         text=True)
    plant_log = bag.parent / f".{bag.name}.logs" / "plant.log"

    def plant_ran() -> bool:       # its path under way (the session starts it once every link matched)
        got = re.findall(r"progress t = ([0-9.]+) s", plant_log.read_text(errors="replace")) if plant_log.is_file() else []
        return bool(got) and float(got[-1]) >= 0.5

    try:
        deadline = time.monotonic() + 300
        while not (bag.is_dir() and any(bag.glob("*.mcap")) and _mcap(bag).stat().st_size > 200_000
                   and plant_ran()):
            assert p.poll() is None and time.monotonic() < deadline, "the session did not start recording"
            time.sleep(0.1)
        p.send_signal(signal.SIGINT)
        out, _ = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    assert (bag / "metadata.yaml").is_file(), out
    return bag


def _sigterm_recorder(bag: Path, _get) -> Path:
    """The recorder node alone: /dar/joint_states first, a chunk flushed, then the other topics, SIGTERM."""
    import tempfile

    from ros_harness import RosEnv, wait_until
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from dar_control.nodes import recorder
    env = RosEnv(Path(tempfile.mkdtemp(dir=bag.parent)))
    try:
        proc = env.start(recorder.recorder_argv(bag, flush_period_s=0.1, report_period_s=0.1), name="recorder")
        probe = env.probe()
        late = (layout.EFFORT_COMMAND, layout.EFFORT_APPLIED)
        pubs = {t: probe.publisher(t, JointState if t == layout.JOINT_STATES else Float64MultiArray)
                for t in (layout.JOINT_STATES, *late)}
        wait_until(lambda: recorder.matched_topics(proc.output()) >= set(pubs), 30, "the recorder to match")
        js = msgdefs.JointStateEncoder(layout.JOINT_NAMES)
        fa = msgdefs.MultiArrayEncoder((len(layout.JOINT_NAMES),), [layout.JOINT_DIM])
        for k in range(50):
            pubs[layout.JOINT_STATES].publish(js.encode(k * 10**6, [k] * 4, [0.0] * 4, [0.0] * 4))
        wait_until(lambda: any(bag.glob("*.mcap")) and _has_chunk(_mcap(bag)), 30, "a chunk in the file")
        for k in range(50, 100):
            pubs[layout.JOINT_STATES].publish(js.encode(k * 10**6, [k] * 4, [0.0] * 4, [0.0] * 4))
            for t in late:
                pubs[t].publish(fa.encode(np.full(4, float(k))))
        wait_until(lambda: recorder.received_count(proc.output()) == 200, 30, "200 messages received")
        assert proc.stop(first=signal.SIGTERM) == 0, proc.output()
    finally:
        env.close()
    return bag


def _has_chunk(file: Path) -> bool:
    with open(file, "rb") as f:
        try:
            return any(isinstance(r, Chunk) for r in StreamReader(f, emit_chunks=True).records)
        except Exception:  # noqa: BLE001 - being written
            return False


def _truncated(bag: Path, get) -> Path:
    """The realtime bag cut at 60 % of its file, as a SIGKILL mid-recording leaves it."""
    src = _mcap(get("realtime"))
    bag.mkdir()
    data = src.read_bytes()
    (bag / "killed_0.mcap").write_bytes(data[:int(len(data) * 0.6)])
    return bag


def _recovered(bag: Path, get) -> Path:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TruncatedBagWarning)
        return recover_bag(get("killed"), bag).dst


def _other_writer(write):
    """A bag of another writer (test_bag_channels): B's channel after data of A."""
    def make(bag: Path, _get) -> Path:
        bag.mkdir()
        write(bag / "other_0.mcap" if write is mcap_writer else bag / "rb")
        return bag if write is mcap_writer else bag / "rb"
    return make


MAKERS = {
    "lockstep": lambda bag, _: _dar_sim(bag, "--duration", "0.3"),
    "realtime": lambda bag, _: _dar_sim(bag, "--mode", "realtime", "--duration", "1.0"),
    "emulated rig": lambda bag, _: _dar_sim(bag, "--plant", "myrio-emulator", "--duration", "0.5"),
    "realtime, Ctrl-C": _sigint_session,
    "recorder, SIGTERM": _sigterm_recorder,
    "killed": _truncated,
    "recovered": _recovered,
    "mcap Writer": _other_writer(mcap_writer),
    "rosbags writer": _other_writer(rosbags_writer),
}


def rosbags_view(bag: Path) -> tuple[dict[str, str], dict[str, int]]:
    """rosbags' topics (with types) and message counts (mcap's reader for a bag without
    metadata.yaml, which rosbags does not open)."""
    if not (bag / "metadata.yaml").is_file():
        with open(_mcap(bag), "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            types = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
            counts = Counter(c.topic for _, c, _ in reader.iter_messages())
        return types, {t: counts.get(t, 0) for t in types}
    with AnyReader([bag]) as r:
        types = {c.topic: c.msgtype for c in r.connections}
        counts = Counter(c.topic for c, _, _ in r.messages())
    return types, {t: counts.get(t, 0) for t in types}


def ours(bag: Path) -> dict[str, int]:
    return dict(Counter(t for t, _, _, _ in read_messages(bag, raw=True)))


@pytest.mark.parametrize("kind", ["lockstep", "realtime", "emulated rig", "realtime, Ctrl-C", "recorder, SIGTERM",
                                  "recovered"])
def test_every_reader_finds_every_topic_of_a_session_bag(bags, kind):
    bag = bags(kind)
    types, counts = rosbags_view(bag)
    late = late_channels(_mcap(bag))
    print(f"{kind}: {sum(counts.values())} messages, channels after the first chunk: {late}")
    if kind in ("realtime", "recorder, SIGTERM"):
        assert late, "no channel after the first chunk: this bag no longer tests what it is for"
    assert {t: i.msgtype for t, i in bag_topics(bag).items()} == types
    assert sum(counts.values()) > 0
    assert ours(bag) == {t: n for t, n in counts.items() if n}
    arrays = read_topic_arrays(bag)
    assert {t: len(a) for t, a in arrays.items()} == counts


def test_a_killed_realtime_bag_is_read_and_recovered_with_every_topic(bags):
    killed, full = bags("killed"), bags("realtime")
    assert late_channels(_mcap(killed)), "the cut removed every late channel"
    with pytest.warns(TruncatedBagWarning):
        partial = ours(killed)
    found = set(bag_topics(killed))
    assert set(partial) <= found <= set(bag_topics(full)) and len(partial) >= 3   # late topics among them
    assert rosbags_view(bags("recovered"))[1] == {t: partial.get(t, 0) for t in found}


def _counting_subscriptions(probe, topics):
    """One raw subscription per topic, deep reliable history, counting what arrives."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from dar_control.nodes.player import _msg_class
    got: dict[str, list[bytes]] = {t: [] for t in topics}
    for t, info in topics.items():
        probe.node.create_subscription(_msg_class(info.msgtype), t, got[t].append,
                                       QoSProfile(depth=20000, reliability=ReliabilityPolicy.RELIABLE), raw=True)
    return got


def _first_difference(got: list[bytes], want: list[bytes]) -> str:
    k = next((i for i, (a, b) in enumerate(zip(got, want)) if a != b), min(len(got), len(want)))
    return f"index {k} of {len(want)} recorded, {len(got)} received"


@pytest.mark.parametrize("kind", ["realtime", "realtime, Ctrl-C", "emulated rig"])
def test_load_run_reads_a_session_bag_with_every_topic(bags, kind):
    from dar_control.recording.run_io import load_run
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")                          # a Ctrl-C'd run is short of its duration
        run = load_run(bags(kind))
    assert run.n_samples > 100
    for name in ("q", "q_ref", "torque_cmd", "torque_applied", "fault"):   # from five different topics
        assert getattr(run, name) is not None and np.isfinite(getattr(run, name)).any(), name


@pytest.mark.parametrize("kind", ["realtime", "realtime, Ctrl-C", "emulated rig", "recorder, SIGTERM",
                                  "mcap Writer", "rosbags writer"])
def test_dar_play_publishes_every_message_of_every_topic(ros_env, bags, kind):
    """The must-show of issue 15: per topic, the subscriber receives as many messages as rosbags
    counts in the bag, with the recorded bytes in the recorded order."""
    from ros_harness import wait_until
    bag = bags(kind)
    types, counts = rosbags_view(bag)
    topics = bag_topics(bag)
    assert set(topics) == set(types)
    probe = ros_env.probe()
    got = _counting_subscriptions(probe, topics)
    p = ros_env.start_module("dar_control.nodes.player", str(bag), "--no-progress",
                             "--wait-for-subscribers", str(len(topics)), "--delay", "0.5")
    assert p.wait(180) == 0, p.output()
    assert f"playing {bag}: {sorted(topics)}" in p.output()
    total = sum(counts.values())
    wait_until(lambda: sum(map(len, got.values())) >= total, 30,
               f"{total} messages (got {({t: len(v) for t, v in got.items()})})")
    recorded: dict[str, list[bytes]] = {t: [] for t in topics}
    for t, _, _, data in read_messages(bag, raw=True):
        recorded[t].append(data)
    missing = {t: _first_difference(got[t], recorded[t]) for t in topics if got[t] != recorded[t]}
    assert {t: len(v) for t, v in got.items()} == counts, f"first differing message per topic: {missing}"
    assert not missing, missing
