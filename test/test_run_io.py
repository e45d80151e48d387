"""dar_control.recording.run_io: an offline run -> bag -> RunData round trip, read back by
third-party readers, and the loader on truncated, recovered and live-like bags."""
from __future__ import annotations

import json
import math
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from dar_control.analysis.metrics import run_metrics
from dar_control.analysis.run import RunData
from dar_control.errors import BagError, DomainError
from dar_control.recording import BagWriter, TruncatedBagWarning, layout, msgdefs, read_config, recover_bag
from dar_control.recording.run_io import TruncatedRunWarning, fault_evolution, load_run, write_run
from dar_sim.faults import Fault
from dar_sim.offline import run_offline
from dar_sim.scenario import RunOptions, build_scenario

REPO = Path(__file__).resolve().parents[1]
FLOAT_FIELDS = ("t", "q", "q_ref", "torque_cmd", "qdot", "qdot_ref", "qddot_ref", "torque_applied", "fault",
                "U_hat", "s", "saturated")
ALL_TOPICS = sorted(t for t in layout.TOPIC_TYPES if t != layout.BRIDGE_STATUS)   # hardware only


@pytest.fixture(scope="module")
def offline():
    return run_offline(build_scenario(RunOptions(duration=2.0))).run


@pytest.fixture(scope="module")
def bag(offline, tmp_path_factory):
    return write_run(offline, tmp_path_factory.mktemp("run") / "offline", config=offline.meta)


def _json(x):
    return json.loads(json.dumps(x))


def test_round_trip_is_exact(offline, bag):
    with warnings.catch_warnings():
        warnings.simplefilter("error")   # a complete bag of a complete run loads without any warning
        run = load_run(bag)
    for name in FLOAT_FIELDS:
        np.testing.assert_array_equal(getattr(run, name), getattr(offline, name), err_msg=name)
    assert run.U_true is None                                   # not recorded
    assert run.segments == offline.segments and run.fault_onsets == offline.fault_onsets == (4.0, 4.5)
    assert run.joint_names == offline.joint_names
    assert run.meta == _json(offline.meta) == read_config(bag)
    assert run_metrics(run) == run_metrics(offline)


def test_third_party_readers_see_the_layout(offline, bag):
    n = offline.n_samples
    with AnyReader([bag]) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert sorted(conns) == ALL_TOPICS
        assert {t: (c.msgtype, c.msgcount) for t, c in conns.items()} == \
            {t: (layout.TOPIC_TYPES[t], n) for t in ALL_TOPICS}
        seen = {}
        for conn, stamp, raw in reader.messages():
            if conn.topic not in seen:
                seen[conn.topic] = (stamp, reader.deserialize(raw, conn.msgtype))
    k0 = seen[layout.JOINT_STATES][1]
    assert list(k0.name) == list(seen[layout.REFERENCE][1].name) == list(layout.JOINT_NAMES)
    np.testing.assert_array_equal(k0.position, offline.q[0])
    np.testing.assert_array_equal(k0.effort, offline.torque_applied[0])   # effort = applied torque
    np.testing.assert_array_equal(seen[layout.REFERENCE][1].effort, offline.qddot_ref[0])   # q̈_d
    assert all(stamp == 0 for stamp, _ in seen.values())        # log time = stamp = t_0 = 0
    cs = seen[layout.CONTROLLER_STATE][1]
    assert [(d.label, d.size, d.stride) for d in cs.layout.dim] == [
        ("field:stamp,e,s,U_hat,saturated,torque", 6, 24), ("joint:q1,q2,q3,q4", 4, 4)]
    fault = seen[layout.FAULT][1]
    assert [d.label for d in fault.layout.dim] == ["field:stamp,added,eta", "joint:q1,q2,q3,q4"]
    assert [d.label for d in seen[layout.EFFORT_COMMAND][1].layout.dim] == ["joint:q1,q2,q3,q4"]
    with open(next(bag.glob("*.mcap")), "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary.statistics.message_count == len(ALL_TOPICS) * n
    assert {ch.topic for ch in summary.channels.values()} == set(ALL_TOPICS)
    assert {s.name for s in summary.schemas.values()} == set(layout.TOPIC_TYPES.values())


def test_eta_row_follows_eq16():
    """eta from the configured faults (max per joint), checked against Fault.evolution."""
    faults = [Fault("bias", 1, 0.5, rate=3.0, bias=1.0), Fault("bias", 1, 0.8, bias=0.5, until=1.5),
              Fault("loss_of_effectiveness", 3, 1.0, rate=math.inf)]
    t = np.arange(2000) * 1e-3
    cfg = [{"joint": f.joint, "onset": f.onset, "rate": None if math.isinf(f.rate) else f.rate,
            "until": None if math.isinf(f.until) else f.until} for f in faults]
    eta = fault_evolution(cfg, t, 4)
    for j in range(4):
        expected = [max([f.evolution(x) for f in faults if f.joint == j + 1], default=0.0) for x in t]
        np.testing.assert_allclose(eta[:, j], expected, rtol=1e-12, atol=0)
    assert fault_evolution([{"onset": 1.0}], t, 4) is None and fault_evolution(None, t, 4) is None


def _small_run(n=400, **kw):
    t = np.arange(n) * 1e-3
    base = np.sin(np.outer(t, [1.0, 2.0, 3.0, 4.0]))
    fault = np.zeros((n, 4))
    fault[200:, 1] = 0.25
    return RunData.from_arrays(t=t, q=base, q_ref=base + 0.01, torque_cmd=base * 2, fault=fault,
                               torque_applied=base * 2 + fault, **kw)


def test_eta_fallback_and_defaults(tmp_path):
    run = _small_run(segments=[("phase1", 0.0, 0.399)], fault_onsets=[0.2])
    path = write_run(run, tmp_path / "r", config={"controller": "x"})
    cfg = read_config(path)
    assert cfg == {"controller": "x", "segments": [["phase1", 0.0, 0.399]], "faults": [{"onset": 0.2}]}
    from dar_control.recording import read_topic_arrays
    rows = read_topic_arrays(path, [layout.FAULT])[layout.FAULT]["data"]
    np.testing.assert_array_equal(rows[:, 2], (run.fault != 0).astype(float))   # no fault list: 0/1
    path2 = write_run(run, tmp_path / "r2", config={"faults": [{"joint": 2, "onset": 0.2, "rate": None}]})
    rows2 = read_topic_arrays(path2, [layout.FAULT])[layout.FAULT]["data"]
    np.testing.assert_array_equal(rows2[:, 2, 1], (run.t >= 0.2).astype(float))   # eq. 16, abrupt
    np.testing.assert_array_equal(rows2[:, 0, 0], run.t)                             # the stamp row
    back = load_run(path)
    assert back.segments == run.segments and back.fault_onsets == (0.2,)
    assert back.s is None and back.U_hat is None and back.saturated is None and back.qdot is None
    np.testing.assert_array_equal(back.torque_applied, run.torque_applied)


def test_write_refuses_overwrite_and_bad_input(tmp_path, offline):
    path = write_run(_small_run(), tmp_path / "r", config={})
    with pytest.raises(BagError, match="exists already"):
        write_run(_small_run(), path, config={})
    write_run(_small_run(), path, config={"again": 1}, overwrite=True)
    assert read_config(path)["again"] == 1
    with pytest.raises(DomainError, match="times >= 0"):
        write_run(RunData.from_arrays(t=[-1e-3, 0.0], q=np.zeros((2, 4)), q_ref=np.zeros((2, 4)),
                                      torque_cmd=np.zeros((2, 4))), tmp_path / "neg", config={})
    with pytest.raises(DomainError, match="config must be a mapping"):
        write_run(offline, tmp_path / "c", config=None)


def test_write_is_fast(tmp_path):
    """An 8-10 s run at 1 kHz is ~70 k messages: ~0.5 s here (BagWriter.write itself is
    ~0.45 s of it); best of two against 2 s so a loaded machine does not fail it."""
    run = _small_run(10_000)
    write_run(run, tmp_path / "warm", config={})        # typestore, zstd and templates warmed up
    best = math.inf
    for k in range(2):
        t0 = time.perf_counter()
        write_run(run, tmp_path / f"timed{k}", config={})
        best = min(best, time.perf_counter() - t0)
    assert best < 2.0


def _truncate(bag, tmp_path, fraction):
    src = next(bag.glob("*.mcap"))
    cut = tmp_path / "cut"
    cut.mkdir()
    data = src.read_bytes()
    (cut / "cut_0.mcap").write_bytes(data[:int(len(data) * fraction)])   # no footer, no metadata.yaml
    return cut


def test_truncated_and_recovered_bags_load_as_far_as_they_go(offline, tmp_path):
    small = write_run(offline, tmp_path / "small_chunks", config=offline.meta, chunk_size=16 * 1024)
    cut = _truncate(small, tmp_path, 0.6)
    with pytest.warns(TruncatedBagWarning), pytest.warns(TruncatedRunWarning):
        run = load_run(cut)
    n = run.n_samples
    assert 0.4 * offline.n_samples < n < 0.7 * offline.n_samples
    for name in FLOAT_FIELDS:   # an exact prefix
        np.testing.assert_array_equal(getattr(run, name), getattr(offline, name)[:n], err_msg=name)
    report = recover_bag(cut, tmp_path / "recovered")
    with pytest.warns(TruncatedRunWarning, match="ends at"):
        rec = load_run(report.dst)
    np.testing.assert_array_equal(rec.q, run.q)
    m = run_metrics(rec)
    assert m["warnings"]   # the metrics report the cut instead of failing


def test_live_like_bag_aligns_by_stamp_and_log_time(tmp_path):
    """Messages logged at receive times (jittered, out of order across topics, one effort
    command lost, one duplicate joint state) still line up with the right samples."""
    run = _small_run(200)
    n = run.n_samples
    rng = np.random.default_rng(1)
    t0_ns = 5_000_000_000
    stamp = t0_ns + np.round(run.t * 1e9).astype(np.int64)
    js = msgdefs.JointStateEncoder(layout.JOINT_NAMES)
    cmd = msgdefs.MultiArrayEncoder(4, [layout.JOINT_DIM])
    cs = msgdefs.MultiArrayEncoder((6, 4), layout.field_dims(layout.CONTROLLER_FIELDS))
    msgs = []
    z = np.zeros(4)
    for k in range(n):
        recv = int(stamp[k] + rng.integers(50_000, 150_000))            # receive jitter 50-150 µs
        msgs.append((recv, layout.JOINT_STATES, js.encode(int(stamp[k]), run.q[k], z, z)))
        if k == 10:
            msgs.append((recv + 1, layout.JOINT_STATES, js.encode(int(stamp[k]), run.q[k], z, z)))
        msgs.append((recv - 30_000, layout.REFERENCE, js.encode(int(stamp[k]), run.q_ref[k], z, z)))
        if k != 50:
            late = recv + int(rng.integers(100_000, 300_000))
            msgs.append((late, layout.EFFORT_COMMAND, cmd.encode(run.torque_cmd[k])))
        state = np.zeros((6, 4))
        state[0], state[5] = stamp[k] / 1e9, run.torque_cmd[k]
        state[2] = k
        msgs.append((recv + 350_000, layout.CONTROLLER_STATE, cs.encode(state)))
    msgs.sort(key=lambda m: m[0])
    with BagWriter(tmp_path / "live", config={"segments": []}) as bag:
        for topic in (layout.JOINT_STATES, layout.REFERENCE, layout.EFFORT_COMMAND, layout.CONTROLLER_STATE):
            bag.add_topic(topic, layout.TOPIC_TYPES[topic])
        for recv, topic, data in msgs:
            bag.write(topic, data, recv)
    back = load_run(tmp_path / "live")
    assert back.n_samples == n
    np.testing.assert_array_equal(back.t, stamp / 1e9)                 # the stamp rows: the duplicate is dropped
    np.testing.assert_array_equal(back.q, run.q)
    np.testing.assert_array_equal(back.q_ref, run.q_ref)
    np.testing.assert_array_equal(back.torque_cmd, run.torque_cmd)   # sample 50: the controller's torque row
    np.testing.assert_array_equal(back.s[:, 0], np.arange(n))
    assert back.torque_applied is None and back.fault is None and back.U_true is None


def test_run_io_imports_without_rclpy(tmp_path):
    code = ("import sys; sys.modules['rclpy'] = None\n"
            "import numpy as np\n"
            "from dar_control.analysis.run import RunData\n"
            "from dar_control.recording.run_io import load_run, write_run\n"
            "t = np.arange(3) * 1e-3; z = np.zeros((3, 4))\n"
            f"p = write_run(RunData(t=t, q=z, q_ref=z, torque_cmd=z), {str(tmp_path / 'r')!r}, config={{}})\n"
            "assert load_run(p).n_samples == 3\n")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO, timeout=60)


def test_realtime_reference_is_the_last_received_moved_to_each_state():
    """Realtime bags: a 250 Hz reference against 1 kHz states. Each state gets the
    point received last before it, moved to its stamp (what the controller used);
    on a constant-acceleration path that is exact."""
    from dar_control.recording.run_io import _reference_at_states

    def path(t):
        return 0.3 + 0.8 * t + 0.5 * 2.0 * t**2, 0.8 + 2.0 * t, np.full_like(t, 2.0)

    ms = 1_000_000
    stamp = np.arange(100, 1100) * ms                       # states at 1 kHz
    log = stamp + 300_000                                   # received 0.3 ms after sampling
    ref_stamp = np.arange(0, 1100, 4) * ms                  # 250 Hz
    ref_log = ref_stamp + 150_000
    cols = [np.repeat(a[:, None], 4, axis=1) for a in path(ref_stamp * 1e-9)]
    (states, rows), (q, qd, qdd) = _reference_at_states(stamp, log, ref_stamp, ref_log, *cols)
    assert len(states) == len(stamp)
    want = path(stamp[states] * 1e-9)
    np.testing.assert_allclose(q[rows, 0], want[0], atol=1e-12)
    np.testing.assert_allclose(qd[rows, 0], want[1], atol=1e-12)
    # without the move the error would be up to 4 ms of motion
    assert np.abs(cols[0][np.searchsorted(ref_log, log, side="right") - 1, 0] - want[0]).max() > 3e-3


def test_realtime_time_starts_at_the_first_applied_torque(tmp_path):
    """Realtime bags: t = 0 where the first torque reached the plant (the planner's
    path start), not at the controller's first command to the braked plant; the
    samples before the graph answered are dropped without a warning."""
    import warnings

    run = _small_run()
    applied = run.torque_applied.copy()
    applied[:120] = np.nan                        # commanded, nothing applied yet (injector joining)
    run = RunData.from_arrays(t=run.t + 5.0, q=run.q, q_ref=run.q_ref, torque_cmd=run.torque_cmd,
                              torque_applied=applied)
    path = write_run(run, tmp_path / "rt", config={"mode": "realtime"})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        back = load_run(path)
    assert len(back.t) == 400
    assert back.t[120] == pytest.approx(0.0, abs=1e-9)
    assert back.t[0] == pytest.approx(-0.120, abs=1e-9)


def test_realtime_states_after_the_last_answered_one_are_no_loss(tmp_path):
    """The plant (or the emulated rig) streams on after the controller stopped:
    those states are dropped without a warning; a hole in between is counted."""
    import warnings

    js = msgdefs.JointStateEncoder(layout.JOINT_NAMES)
    cmd = msgdefs.MultiArrayEncoder(4, [layout.JOINT_DIM])
    z, n = np.zeros(4), 300

    def bag(name, unanswered):
        with BagWriter(tmp_path / name, config={"mode": "realtime", "segments": []}) as b:
            for topic in (layout.JOINT_STATES, layout.REFERENCE, layout.EFFORT_COMMAND):
                b.add_topic(topic, layout.TOPIC_TYPES[topic])
            for k in range(n):
                ns = 5_000_000_000 + k * 1_000_000
                b.write(layout.REFERENCE, js.encode(ns, z + k, z, z), ns - 30_000)
                b.write(layout.JOINT_STATES, js.encode(ns, z + k, z, z), ns)
                if k not in unanswered:
                    b.write(layout.EFFORT_COMMAND, cmd.encode(z + k), ns + 100_000)
        return tmp_path / name

    tail = set(range(n - 50, n))                 # the controller is gone, the plant streams on
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert len(load_run(bag("tail", tail)).t) == n - 50
    with pytest.warns(UserWarning, match=f"1 of {n - 50} joint-state samples"):
        assert len(load_run(bag("hole", tail | {200})).t) == n - 51


@pytest.mark.parametrize("late_ms, short", [(2, False), (50, True)])
def test_realtime_run_late_by_more_than_a_few_ticks_is_short(tmp_path, late_ms, short):
    """A realtime t = 0 is found to a tick or two (runs end 1-2 ms before their
    duration by it: no warning); a recording that starts tens of ms late (the
    recorder joined after the loop closed) is short of its run, and says so."""
    import warnings

    base = _small_run()
    applied = base.torque_applied.copy()
    applied[:late_ms] = np.nan
    run = RunData.from_arrays(t=base.t + 5.0, q=base.q, q_ref=base.q_ref, torque_cmd=base.torque_cmd,
                              torque_applied=applied)
    path = write_run(run, tmp_path / "rt", config={"mode": "realtime", "duration_s": 0.4})
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        load_run(path)
    assert any(issubclass(w.category, TruncatedRunWarning) for w in seen) == short, [str(w.message) for w in seen]
