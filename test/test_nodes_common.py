"""Tests of the node infrastructure (dar_control/nodes/topics.py, messages.py, runtime.py, params.py) and
of the harness itself. Run as a script this module is also the tiny demo node
the process tests start: ``python test/test_nodes_common.py sentinel --ros-args ...``.
"""
from __future__ import annotations

import math
import signal
import sys

import numpy as np
import pytest

pytest.importorskip("rclpy")

import rclpy  # noqa: E402
from rclpy.exceptions import InvalidParameterValueException  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSCompatibility, QoSProfile, ReliabilityPolicy, qos_check_compatible  # noqa: E402
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from dar_control.errors import ConfigError, DimensionError, DomainError  # noqa: E402
from dar_control.nodes import common  # noqa: E402
from dar_control.nodes.messages import (  # noqa: E402
    JOINT_NAMES, MessageRejected, MonotonicStamp, Reason, RejectCounter, decode_float_array, float_array_msg,
    joint_state_msg, ns_to_stamp, reference_msg, stamp_to_ns, validate_float_array, validate_joint_state,
    validate_reference)
from dar_control.nodes.runtime import DomainLease
from dar_control.nodes.topics import CLOCK_PUB_QOS, CLOCK_SUB_QOS, STATE_QOS, TOPICS
from dar_control.nodes.params import ParamSpec, declare_parameters  # noqa: E402
from ros_harness import wait_until  # noqa: E402

pytestmark = pytest.mark.ros

HEARTBEAT = TOPICS["joint_states"]
EXIT_TOPIC = "/dar/test/exit"


# ================================================================ conversions
@pytest.mark.parametrize("ns", [0, 1, 999_999_999, 1_500_000_007, (2**31 - 1) * 10**9 + 999_999_999])
def test_stamp_round_trip(ns):
    st = ns_to_stamp(ns)
    assert 0 <= st.nanosec < 10**9
    assert stamp_to_ns(st) == ns


@pytest.mark.parametrize("ns", [-1, 2**31 * 10**9])
def test_stamp_out_of_range(ns):
    with pytest.raises(DomainError, match="stamp_ns"):
        ns_to_stamp(ns)


def test_joint_state_round_trip():
    q, qd, tau = np.array([0.0, 2.6, 3.1, -2.6]), np.array([0.1, -0.2, 0.3, -0.4]), np.arange(4.0)
    msg = joint_state_msg(JOINT_NAMES, 1_234_567_890, q, qd, tau)
    assert list(msg.name) == list(JOINT_NAMES)
    got = validate_joint_state(msg, required=("position", "velocity", "effort"))
    assert got.stamp_ns == 1_234_567_890
    np.testing.assert_array_equal(got.position, q)
    np.testing.assert_array_equal(got.velocity, qd)
    np.testing.assert_array_equal(got.effort, tau)


def test_joint_state_msg_checks_lengths():
    with pytest.raises(DimensionError, match="velocity has 3 elements; expected 4"):
        joint_state_msg(JOINT_NAMES, 0, np.zeros(4), np.zeros(3))


def test_reference_carries_acceleration_in_effort():
    msg = reference_msg(5, [1, 2, 3, 4], [5, 6, 7, 8], [9, 10, 11, 12])
    assert list(msg.effort) == [9, 10, 11, 12]
    ref = validate_reference(msg)
    np.testing.assert_array_equal(ref.position, [1, 2, 3, 4])
    np.testing.assert_array_equal(ref.velocity, [5, 6, 7, 8])
    np.testing.assert_array_equal(ref.effort, [9, 10, 11, 12])
    msg.effort = []
    with pytest.raises(MessageRejected) as ei:
        validate_reference(msg)
    assert ei.value.reason == Reason.WRONG_LENGTH


def test_float_array_round_trip_and_strides():
    labels = [("e", 4), ("s", 4), ("U", 4), ("sat", 4)]
    data = np.arange(16.0)
    msg = float_array_msg(data, labels)
    assert [(d.label, d.size, d.stride) for d in msg.layout.dim] == \
        [("e", 4, 16), ("s", 4, 12), ("U", 4, 8), ("sat", 4, 4)]
    assert msg.layout.data_offset == 0
    out = decode_float_array(msg, expected=labels)
    assert list(out) == ["e", "s", "U", "sat"]
    np.testing.assert_array_equal(np.concatenate(list(out.values())), data)
    one = float_array_msg([1.0, 2.0], [("effort", 2)])  # the conventional 1-D layout
    assert [(d.size, d.stride) for d in one.layout.dim] == [(2, 2)]
    empty = decode_float_array(float_array_msg([7.0], [("t", 1), ("none", 0)]))
    assert empty["none"].size == 0 and empty["t"][0] == 7.0


def test_float_array_msg_refuses_bad_labels():
    with pytest.raises(DimensionError):
        float_array_msg(np.zeros(4), [("a", 2), ("a", 2)])
    with pytest.raises(DimensionError, match="data has 3 elements; expected 4"):
        float_array_msg(np.zeros(3), [("a", 2), ("b", 2)])


def test_decode_float_array_checks_layout():
    msg = float_array_msg(np.arange(8.0), [("a", 4), ("b", 4)])
    msg.layout.dim[1].stride = 8
    with pytest.raises(MessageRejected) as ei:
        decode_float_array(msg)
    assert ei.value.reason == Reason.BAD_LAYOUT
    msg = float_array_msg(np.arange(8.0), [("a", 4), ("b", 4)])
    msg.data = msg.data[:7]
    with pytest.raises(MessageRejected) as ei:
        decode_float_array(msg)
    assert ei.value.reason == Reason.WRONG_LENGTH
    with pytest.raises(MessageRejected, match="expected"):
        decode_float_array(float_array_msg(np.arange(8.0), [("a", 4), ("b", 4)]), expected=[("a", 8)])
    with pytest.raises(MessageRejected, match="no labelled"):
        decode_float_array(Float64MultiArray(data=[1.0]))


# ================================================================= validation
def _js(names, position, velocity=(), effort=()):
    msg = JointState(name=list(names), position=[float(v) for v in position],
                     velocity=[float(v) for v in velocity], effort=[float(v) for v in effort])
    msg.header.stamp = ns_to_stamp(10)
    return msg


@pytest.mark.parametrize("msg, required, reason, text", [
    (_js(JOINT_NAMES, [0, math.nan, 0, 0]), (), Reason.NON_FINITE, "position has non-finite values at indices [1]"),
    (_js(JOINT_NAMES, [0] * 4, [0, 0, math.inf, 0]), (), Reason.NON_FINITE, "velocity"),
    (_js(JOINT_NAMES, [0] * 4, [0, 0, 0]), (), Reason.WRONG_LENGTH, "velocity has 3 values for 4 names"),
    (_js(JOINT_NAMES, [0] * 3), (), Reason.WRONG_LENGTH, "position has 3 values"),
    (_js(JOINT_NAMES[:3], [0] * 3), (), Reason.MISSING_NAME, "['q4'] missing"),
    (_js([*JOINT_NAMES, "q5"], [0] * 5), (), Reason.UNEXPECTED_NAME, "['q5']"),
    (_js(["q1", "q2", "q3", "q5"], [0] * 4), (), Reason.UNEXPECTED_NAME, "['q5']"),
    (_js(["q1", "q2", "q2", "q4"], [0] * 4), (), Reason.DUPLICATE_NAME, "['q2']"),
    (_js(JOINT_NAMES, [0] * 4), ("position", "velocity"), Reason.WRONG_LENGTH, "velocity has 0 values"),
], ids=["nan", "inf", "short-velocity", "short-position", "missing", "extra", "wrong", "duplicate",
        "required-empty"])
def test_validate_joint_state_rejects(msg, required, reason, text):
    with pytest.raises(MessageRejected) as ei:
        validate_joint_state(msg, required=("position", *required))
    assert ei.value.reason == reason
    assert text in str(ei.value)
    assert isinstance(ei.value, DomainError) and isinstance(ei.value, ValueError)


def test_validate_joint_state_reorders_and_allows_empty():
    msg = _js(["q3", "q1", "q4", "q2"], [3, 1, 4, 2], [30, 10, 40, 20])
    got = validate_joint_state(msg, required=("position", "velocity"))
    np.testing.assert_array_equal(got.position, [1, 2, 3, 4])
    np.testing.assert_array_equal(got.velocity, [10, 20, 30, 40])
    assert got.effort is None


def test_validate_float_array():
    np.testing.assert_array_equal(validate_float_array(Float64MultiArray(data=[1.0, 2, 3, 4]), 4), [1, 2, 3, 4])
    for data, reason in [([1.0, 2, 3], Reason.WRONG_LENGTH), ([1.0, 2, math.nan, 4], Reason.NON_FINITE)]:
        with pytest.raises(MessageRejected) as ei:
            validate_float_array(Float64MultiArray(data=data), 4, "effort_command")
        assert ei.value.reason == reason and "effort_command" in str(ei.value)


# ================================================================= raw reads
_REJECTS = [  # (message, reason) for both raw readers' slow path
    (_js(JOINT_NAMES, [0, math.nan, 0, 0], [0] * 4, [0] * 4), Reason.NON_FINITE),
    (_js(JOINT_NAMES, [0] * 4, [0, 0, 0]), Reason.WRONG_LENGTH),
    (_js(["q1", "q2", "q3", "q5"], [0] * 4, [0] * 4), Reason.UNEXPECTED_NAME),
    (_js(JOINT_NAMES, [0] * 4), Reason.WRONG_LENGTH),              # velocity required, empty
]


def test_raw_joint_state_reader_equals_the_message_path():
    """The fixed-offset read gives what rclpy's deserializer + read_joint_state give,
    whatever the serializer left in the CDR padding, and sends anything of another
    shape (reordered names, a frame_id, empty effort) down the full path."""
    from rclpy.serialization import serialize_message

    from dar_control.nodes.messages import JointStateMessage, RawJointStateReader, read_joint_state

    reader = RawJointStateReader()
    rng = np.random.default_rng(3)
    for k in range(50):
        q, v, e = rng.normal(size=(3, 4)) * 10.0 ** rng.integers(-6, 6)
        ns = int(rng.integers(0, 2**31 - 1)) * 10**9 + int(rng.integers(0, 10**9))
        raw = bytearray(serialize_message(JointStateMessage().make(ns, q, v, e)))
        for pad in (17, 18, 19, 31, 39, 47, 55, 96, 97, 136):   # CDR padding bytes of this layout
            raw[pad] = int(rng.integers(0, 256))
        got = reader.read(bytes(raw))
        assert got.stamp_ns == ns and all(a.flags.writeable for a in (got.position, got.velocity, got.effort))
        for a, b in zip((got.position, got.velocity, got.effort), (q, v, e)):
            np.testing.assert_array_equal(a, b)
    others = [_js(["q3", "q1", "q4", "q2"], [3, 1, 4, 2], [30, 10, 40, 20]), _js(JOINT_NAMES, [1] * 4, [2] * 4)]
    others[1].header.frame_id = "base"
    for msg in others:
        want, got = read_joint_state(msg), reader.read(serialize_message(msg))
        assert got.stamp_ns == want.stamp_ns
        np.testing.assert_array_equal(got.position, want.position)
        np.testing.assert_array_equal(got.velocity, want.velocity)
        assert got.effort is None and want.effort is None


@pytest.mark.parametrize("msg, reason", _REJECTS, ids=["nan", "short", "name", "empty"])
def test_raw_joint_state_reader_rejects_like_the_message_path(msg, reason):
    from rclpy.serialization import serialize_message

    from dar_control.nodes.messages import RawJointStateReader

    with pytest.raises(MessageRejected) as ei:
        RawJointStateReader().read(serialize_message(msg))
    assert ei.value.reason == reason
    with pytest.raises(MessageRejected) as ei:
        RawJointStateReader().read(b"\x00\x01\x00\x00\x07")        # not a JointState at all
    assert ei.value.reason == Reason.UNDECODABLE


def test_serialized_builders_equal_rclpy_serialization():
    """What the nodes publish (template bytes) deserializes to what make() builds."""
    from rclpy.serialization import deserialize_message

    from dar_control.nodes.messages import ArrayMessage, JointStateMessage

    rng = np.random.default_rng(5)
    js, cmd, rows = JointStateMessage(), ArrayMessage(), ArrayMessage(("stamp", "e", "s"))
    for _ in range(20):
        q, v, e = rng.normal(size=(3, 4))
        ns = int(rng.integers(0, 2**31 - 1)) * 10**9 + int(rng.integers(0, 10**9))
        back = deserialize_message(js.serialized(ns, q, v, e), JointState)
        want = js.make(ns, q, v, e)
        assert list(back.name) == list(want.name) and back.header == want.header
        for f in ("position", "velocity", "effort"):
            np.testing.assert_array_equal(getattr(back, f), getattr(want, f))
        x = rng.normal(size=(3, 4))
        for builder, values in ((cmd, q), (rows, x)):
            back = deserialize_message(builder.serialized(values), Float64MultiArray)
            assert back.layout == builder.make(values).layout
            np.testing.assert_array_equal(back.data, np.ravel(values))
    with pytest.raises(ValueError, match="3 values"):
        cmd.serialized([1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="names"):
        js.serialized(0, q, v, [])


def test_raw_array_reader():
    from rclpy.serialization import serialize_message

    from dar_control.nodes.messages import ArrayMessage, RawArrayReader

    reader = RawArrayReader(4, "effort_command")
    tau = np.array([0.5, -1.25, 3.0, 1e-9])
    got = reader.read(serialize_message(ArrayMessage().make(tau)))
    np.testing.assert_array_equal(got, tau)
    assert got.flags.writeable          # a read-only view makes numba compile a second kernel signature
    np.testing.assert_array_equal(reader.read(serialize_message(Float64MultiArray(data=list(tau)))), tau)
    for data, reason in [([1.0, 2, 3], Reason.WRONG_LENGTH), ([1.0, 2, math.nan, 4], Reason.NON_FINITE)]:
        for msg in (Float64MultiArray(data=data), ArrayMessage().make(data) if len(data) == 4 else None):
            if msg is None:
                continue
            with pytest.raises(MessageRejected) as ei:
                reader.read(serialize_message(msg))
            assert ei.value.reason == reason and "effort_command" in str(ei.value)


def test_raw_clock_reader():
    from builtin_interfaces.msg import Time
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock

    from dar_control.nodes.messages import RawClockReader
    from dar_control.recording.msgdefs import encode_clock

    reader = RawClockReader()
    for ns in (0, 1, 999_999_999, 7_000_000_001, (2**31 - 1) * 10**9 + 999_999_999):
        assert reader.read(encode_clock(ns)) == ns
        assert reader.read(serialize_message(Clock(clock=Time(sec=ns // 10**9, nanosec=ns % 10**9)))) == ns
    with pytest.raises(MessageRejected) as ei:
        reader.read(b"\x00\x01\x00\x00\x07")                     # 1 byte of a Time
    assert ei.value.reason == Reason.UNDECODABLE


def test_monotonic_stamp():
    m = MonotonicStamp()
    assert m.check(ns_to_stamp(100)) == 100
    assert m.check(100) == 100  # equal allowed by default
    with pytest.raises(MessageRejected) as ei:
        m.check(99)
    assert ei.value.reason == Reason.STAMP_BACKWARDS and "99" in str(ei.value)
    assert m.last_ns == 100  # a rejected stamp does not move the tracker
    strict = MonotonicStamp(allow_equal=False)
    strict.check(5)
    with pytest.raises(MessageRejected):
        strict.check(5)
    strict.reset()
    assert strict.check(1) == 1


class _Logger:
    def __init__(self, fail=False):
        self.lines, self.fail = [], fail

    def warning(self, text):
        if self.fail:
            raise RuntimeError("logger broken")
        self.lines.append(text)


def test_reject_counter_throttles_per_reason():
    now = [0.0]
    log = _Logger()
    rc = RejectCounter(log, what="joint_states", period_s=1.0, clock=lambda: now[0])
    for _ in range(5):
        rc.reject("non_finite", "position[1] is nan")
        now[0] += 0.1
    rc.reject("wrong_length", "3 values")
    assert rc.counts == {"non_finite": 5, "wrong_length": 1} and rc.total == 6
    assert len(log.lines) == 2  # one per reason within the first second
    assert "non_finite" in log.lines[0] and "[1 so far" in log.lines[0]
    now[0] = 1.05
    rc.reject("non_finite", "again")
    assert len(log.lines) == 3 and "[6 so far, 5 since last report]" in log.lines[2]
    rc.reject("non_finite", "again")
    assert len(log.lines) == 3


def test_reject_counter_never_raises_and_wraps_validators():
    rc = RejectCounter(_Logger(fail=True))
    rc.reject("x")
    assert rc.counts == {"x": 1}
    assert rc.call(validate_float_array, Float64MultiArray(data=[1.0]), 4) is None
    assert rc.counts[Reason.WRONG_LENGTH] == 1
    np.testing.assert_array_equal(rc.call(validate_float_array, Float64MultiArray(data=[1.0]), 1), [1.0])


def test_qos_choices():
    assert STATE_QOS.reliability == ReliabilityPolicy.RELIABLE and STATE_QOS.depth == 10
    # rclpy's TimeSource subscribes /clock best effort, depth 1: a reliable publisher reaches it.
    # (WARNING, not OK: both leave liveliness at system_default, which the check cannot judge)
    assert qos_check_compatible(CLOCK_PUB_QOS, CLOCK_SUB_QOS)[0] != QoSCompatibility.ERROR
    best_effort = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
    assert qos_check_compatible(best_effort, STATE_QOS)[0] == QoSCompatibility.ERROR
    assert set(TOPICS) >= {"reference", "joint_states", "effort_command", "effort_applied",
                           "controller_state", "fault", "clock"}
    assert all(t.startswith("/dar/") for k, t in TOPICS.items() if k != "clock")


def test_make_executor_refuses_multithreaded():
    with pytest.raises(ConfigError, match="rclpy#1452"):
        common.executor_kind("multi")


# ============================================================ environment
def test_domain_leases_are_exclusive(tmp_path):
    a = DomainLease(lock_dir=str(tmp_path))
    b = DomainLease(lock_dir=str(tmp_path))
    assert a.domain_id != b.domain_id and 1 <= a.domain_id <= 101
    with pytest.raises(RuntimeError, match="no free ROS_DOMAIN_ID"):
        DomainLease(lo=a.domain_id, hi=a.domain_id, lock_dir=str(tmp_path))
    a.release()
    with DomainLease(lo=a.domain_id, hi=a.domain_id, lock_dir=str(tmp_path)) as c:
        assert c.domain_id == a.domain_id
    b.release()


def test_a_chosen_domain_is_claimed_against_leases(tmp_path):
    """A session on the user's ROS_DOMAIN_ID holds it: no lease hands it out, a second claim is refused."""
    mine = DomainLease.claim(7, lock_dir=str(tmp_path))
    assert mine is not None and mine.domain_id == 7
    assert DomainLease.claim(7, lock_dir=str(tmp_path)) is None
    with pytest.raises(RuntimeError, match="no free ROS_DOMAIN_ID"):
        DomainLease(lo=7, hi=7, lock_dir=str(tmp_path))
    mine.release()
    again = DomainLease.claim(7, lock_dir=str(tmp_path))
    assert again is not None
    again.release()


def test_ros_env_applies_environment(ros_env):
    import os
    assert os.environ["ROS_DOMAIN_ID"] == str(ros_env.domain_id) == ros_env.env["ROS_DOMAIN_ID"]
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert os.environ["AMENT_PREFIX_PATH"].split(os.pathsep)[0] == sys.prefix
    assert "ROS_LOCALHOST_ONLY" not in ros_env.env


def test_node_process_escalates_to_sigkill(ros_env):
    code = ("import signal, time\n"
            "signal.signal(signal.SIGINT, signal.SIG_IGN)\n"
            "signal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
            "print('stubborn', flush=True)\n"
            "while True: time.sleep(1)\n")
    proc = ros_env.start([sys.executable, "-c", code], name="stubborn")
    proc.wait_for_output("stubborn", timeout=20.0)
    rc = proc.stop(sigint_timeout=0.5, sigterm_timeout=0.5)
    assert rc == -signal.SIGKILL and proc.stopped_by == "SIGKILL"


# ================================================================ parameters
SPECS = [
    ParamSpec("gain", 1.0, "a gain", range=(0.0, 10.0)),
    ParamSpec("limits", [-1.0, 1.0], "lower/upper limit", range=(-5.0, 5.0), length=2),
    ParamSpec("mode", "lockstep", "run mode", choices=("offline", "lockstep", "realtime")),
    ParamSpec("steps", 10, "steps", range=(1, 100)),
    ParamSpec("rate_hz", 100.0, "fixed rate", range=(1.0, 1000.0), read_only=True),
]


def _limits_ordered(values):
    lo, hi = values["limits"]
    return None if lo < hi else f"limits must be increasing, got {list(values['limits'])}"


@pytest.fixture
def make_node(ros_env):
    ctx = ros_env.context()
    made = []

    def make(overrides=(), specs=SPECS, **kw):
        node = rclpy.create_node(f"param_test_{len(made)}", context=ctx,
                                 parameter_overrides=[Parameter(k, value=v) for k, v in dict(overrides).items()])
        made.append(node)
        applied = []
        table = declare_parameters(node, specs, check=kw.pop("check", _limits_ordered),
                                   apply=kw.pop("apply", applied.append))
        return node, table, applied
    yield make
    for n in made:
        n.destroy_node()


def test_params_defaults_and_descriptors(make_node):
    node, table, _ = make_node()
    assert table["gain"] == 1.0 and table["mode"] == "lockstep" and table["steps"] == 10
    np.testing.assert_array_equal(table["limits"], [-1.0, 1.0])
    with pytest.raises(ValueError):
        table["limits"][0] = 3.0  # values are read-only arrays
    d = node.describe_parameter("gain")
    assert d.description == "a gain" and d.floating_point_range[0].to_value == 10.0
    assert node.describe_parameter("steps").integer_range[0].from_value == 1
    assert "one of ['offline', 'lockstep', 'realtime']" in node.describe_parameter("mode").additional_constraints
    assert node.get_parameter("gain").type_ == Parameter.Type.DOUBLE


@pytest.mark.parametrize("overrides, text", [
    ({"gain": -1.0}, "parameter 'gain' = -1.0 is outside the allowed range [0.0, 10.0]"),
    ({"gain": math.nan}, "parameter 'gain' = nan is not finite"),
    ({"gain": "high"}, "parameter 'gain' = 'high' has type str, expected double"),
    ({"limits": [-1.0, 1.0, 2.0]}, "parameter 'limits' = [-1.0, 1.0, 2.0] has 3 elements; expected exactly 2"),
    ({"limits": [-1.0, 9.0]}, "parameter 'limits'[1] = 9.0 is outside the allowed range [-5.0, 5.0]"),
    ({"mode": "turbo"}, "parameter 'mode' = 'turbo' is not one of ['offline', 'lockstep', 'realtime']"),
    ({"steps": 0}, "parameter 'steps' = 0 is outside the allowed range [1, 100]"),
    ({"limits": [1.0, -1.0]}, "limits must be increasing"),
])
def test_params_bad_startup_value_raises_naming_it(make_node, overrides, text):
    with pytest.raises(ConfigError) as ei:
        make_node(overrides)
    assert text in str(ei.value)


def test_params_int_override_for_double_is_accepted(make_node):
    node, table, _ = make_node({"gain": 2, "limits": [-2, 2]})
    assert table["gain"] == 2.0 and isinstance(table["gain"], float)
    assert node.get_parameter("gain").type_ == Parameter.Type.DOUBLE
    assert table["limits"].dtype == np.float64


def test_params_runtime_out_of_range_refused_old_value_kept(make_node):
    node, table, applied = make_node()
    res = node.set_parameters([Parameter("gain", value=50.0)])[0]
    assert not res.successful and "out of range" in res.reason  # rclpy's own range check
    res = node.set_parameters([Parameter("limits", value=[-1.0, 7.0])])[0]
    assert not res.successful and "'limits'[1] = 7.0 is outside the allowed range [-5.0, 5.0]" in res.reason
    res = node.set_parameters([Parameter("limits", value=[0.5, 0.0])])[0]
    assert not res.successful and "limits must be increasing" in res.reason
    res = node.set_parameters([Parameter("mode", value="turbo")])[0]
    assert not res.successful and "is not one of" in res.reason
    res = node.set_parameters([Parameter("rate_hz", value=200.0)])[0]
    assert not res.successful and "read-only" in res.reason
    assert table["gain"] == 1.0 and node.get_parameter("gain").value == 1.0
    np.testing.assert_array_equal(table["limits"], [-1.0, 1.0])
    assert table["mode"] == "lockstep" and table["rate_hz"] == 100.0
    assert applied == []


def test_params_runtime_valid_set_is_applied(make_node):
    node, table, applied = make_node()
    assert node.set_parameters([Parameter("gain", value=2.5)])[0].successful
    assert node.set_parameters([Parameter("gain", value=3)])[0].successful  # int for a double
    assert node.set_parameters([Parameter("limits", value=[-4.0, 4.0])])[0].successful
    assert [list(a) for a in applied] == [["gain"], ["gain"], ["limits"]]
    assert applied[1]["gain"] == 3.0 and table["gain"] == 3.0
    np.testing.assert_array_equal(table["limits"], [-4.0, 4.0])
    assert node.get_parameter("gain").value == 3.0


def test_params_apply_can_refuse(make_node):
    def apply(changed):
        if changed.get("steps") == 13:
            raise DomainError("steps = 13 is unlucky")
    node, table, _ = make_node(apply=apply)
    res = node.set_parameters([Parameter("steps", value=13)])[0]
    assert not res.successful and "steps = 13 is unlucky" in res.reason and table["steps"] == 10
    assert node.set_parameters([Parameter("steps", value=12)])[0].successful and table["steps"] == 12


def test_rclpy_own_descriptor_range_behaviour(ros_env):
    """What rclpy 7.1.6 does with a FloatingPointRange on its own (why params.py exists)."""
    ctx = ros_env.context()
    rng = [FloatingPointRange(from_value=0.0, to_value=10.0, step=0.0)]
    # declare time: an out-of-range override raises rclpy's exception, not a ConfigError
    node = rclpy.create_node("raw_a", context=ctx, parameter_overrides=[Parameter("g", value=20.0)])
    with pytest.raises(InvalidParameterValueException):
        node.declare_parameter("g", 1.0, ParameterDescriptor(floating_point_range=rng))
    node.destroy_node()
    node = rclpy.create_node("raw_b", context=ctx)
    node.declare_parameter("g", 1.0, ParameterDescriptor(floating_point_range=rng))
    node.declare_parameter("v", [1.0], ParameterDescriptor(floating_point_range=rng))
    called = []
    node.add_on_set_parameters_callback(lambda ps: called.append(ps) or SetParametersResult(successful=True))
    # set time: refused with a reason before any on-set callback runs; NaN too
    for bad in (20.0, math.nan):
        res = node.set_parameters([Parameter("g", value=bad)])[0]
        assert not res.successful and "out of range" in res.reason
    assert called == []
    # bounds have a relative tolerance of 1e-6; array elements are not range-checked
    assert node.set_parameters([Parameter("g", value=10.0 * (1 + 1e-7))])[0].successful
    assert node.set_parameters([Parameter("v", value=[1e9])])[0].successful
    # an int for a double is a type error, not a coercion
    assert "Wrong parameter type" in node.set_parameters([Parameter("g", value=3)])[0].reason
    node.destroy_node()


# ============================================================ node processes
def _sentinel(ros_env, *ros_args, executor="events"):
    argv = [sys.executable, __file__, "sentinel", "--ros-args", *ros_args]
    return ros_env.start(argv, name=f"sentinel-{executor}", extra_env={"DAR_ROS_EXECUTOR": executor})


def _wait_exit_matched(probe):
    """Until the sentinel's exit publisher matched the probe (its heartbeat effort
    carries the count): seeing the publisher from our side is not enough."""
    probe.wait_for_messages(HEARTBEAT, JointState, count=1, timeout=20.0,
                            predicate=lambda m: len(m.effort) and m.effort[0] >= 1)


@pytest.mark.parametrize("executor", ["events", "single"])
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_run_node_signal_runs_on_exit(ros_env, sig, executor):
    probe = ros_env.probe()
    probe.subscribe(HEARTBEAT, JointState)
    probe.subscribe(EXIT_TOPIC, Float64MultiArray)
    proc = _sentinel(ros_env, "-p", "rate_hz:=50.0", executor=executor)
    probe.wait_for_messages(HEARTBEAT, JointState, count=3, timeout=20.0)
    _wait_exit_matched(probe)
    rc = proc.stop(first=sig, sigint_timeout=10.0)
    assert rc == 0, proc.output()
    assert proc.stopped_by == signal.Signals(sig).name
    final = probe.wait_for_messages(EXIT_TOPIC, Float64MultiArray, count=1, timeout=5.0)[0]
    decoded = decode_float_array(final, expected=[("heartbeats", 1), ("context_down", 1)])
    assert decoded["heartbeats"][0] >= 3
    assert decoded["context_down"][0] == 0  # the signal stopped the spin, not the rclpy context
    assert "on_exit" in proc.output()


def test_run_node_startup_parameter_error_exits_2(ros_env):
    proc = _sentinel(ros_env, "-p", "rate_hz:=-5.0")
    assert proc.wait(30.0) == 2
    lines = [ln for ln in proc.output().splitlines() if "start-up error" in ln]
    assert len(lines) == 1 and "parameter 'rate_hz' = -5.0 is outside the allowed range [1.0, 1000.0]" in lines[0]
    assert "Traceback" not in proc.output()


def test_run_node_request_stop_ends_cleanly(ros_env):
    probe = ros_env.probe()
    probe.subscribe(EXIT_TOPIC, Float64MultiArray)
    proc = _sentinel(ros_env, "-p", "rate_hz:=100.0", "-p", "stop_after:=5")
    assert proc.wait(30.0) == 0, proc.output()
    final = probe.wait_for_messages(EXIT_TOPIC, Float64MultiArray, count=1, timeout=5.0)[0]
    assert decode_float_array(final)["heartbeats"][0] >= 5


def test_two_process_smoke_joint_states(ros_env):
    """A subprocess publisher; the probe waits for N valid messages with a timeout."""
    probe = ros_env.probe()
    proc = _sentinel(ros_env, "-p", "rate_hz:=100.0", "-p", "amplitude:=0.25")
    probe.wait_for_publishers(HEARTBEAT, timeout=20.0)
    msgs = probe.wait_for_messages(HEARTBEAT, JointState, count=10, timeout=20.0)
    tracker = MonotonicStamp(allow_equal=False)
    for m in msgs:
        arrays = validate_joint_state(m, required=("position", "velocity"))
        np.testing.assert_array_equal(arrays.position, [0.25] * 4)
        tracker.check(m.header.stamp)
    assert proc.stop() == 0


def test_runtime_parameter_set_through_service(ros_env):
    probe = ros_env.probe()
    _sentinel(ros_env, "-p", "rate_hz:=50.0")
    probe.wait_for_messages(HEARTBEAT, JointState, count=1, timeout=20.0)
    res = probe.set_parameters("/sentinel", {"amplitude": 50.0})[0]
    assert not res.successful and "out of range" in res.reason
    res = probe.set_parameters("/sentinel", {"amplitude": 2})[0]  # an int, as `ros2 param set` sends
    assert res.successful, res.reason
    assert probe.get_parameters("/sentinel", ["amplitude"]) == [2.0]
    probe.wait_for_messages(HEARTBEAT, JointState, count=1, timeout=10.0,
                            predicate=lambda m: list(m.position) == [2.0] * 4)


@pytest.mark.parametrize("executor", ["events", "single"])
def test_sim_time_timers_follow_clock(ros_env, executor):
    """use_sim_time: the node's 10 Hz timer fires once per 0.1 s of /clock and stamps sim time."""
    probe = ros_env.probe()
    probe.subscribe(HEARTBEAT, JointState)
    _sentinel(ros_env, "-p", "rate_hz:=10.0", "-p", "use_sim_time:=true", executor=executor)
    probe.wait_for_subscribers(TOPICS["clock"], timeout=20.0)
    probe.wait_for_publishers(HEARTBEAT, timeout=20.0)
    assert probe.messages(HEARTBEAT) == []  # sim time is 0 until a Clock arrives
    seen = []
    for k in range(10, 16):  # 1.0 s ... 1.5 s in 0.1 s steps
        t_ns = k * 100_000_000
        clock = Clock(clock=ns_to_stamp(t_ns))

        def arrived():
            probe.publish(TOPICS["clock"], clock, qos=CLOCK_PUB_QOS)
            return any(stamp_to_ns(m.header.stamp) == t_ns for m in probe.messages(HEARTBEAT))
        # /clock is best effort at the subscriber: republish until the tick is seen
        wait_until(arrived, 10.0, f"a heartbeat stamped {t_ns} ns", interval=0.05)
        seen.append(t_ns)
    stamps = [stamp_to_ns(m.header.stamp) for m in probe.messages(HEARTBEAT)]
    assert set(seen) <= set(stamps) and max(stamps) == seen[-1]
    assert all(s % 100_000_000 == 0 for s in stamps), stamps


# ============================================================== demo node
def _sentinel_main(args):
    from rclpy.node import Node
    from dar_control.nodes.runtime import request_stop, run_node
    from dar_control.nodes.topics import COMMAND_QOS

    class Sentinel(Node):
        """Publishes JointState heartbeats; on exit publishes how many it sent."""

        def __init__(self):
            super().__init__("sentinel")
            self.params = declare_parameters(self, [
                ParamSpec("rate_hz", 20.0, "heartbeat rate", range=(1.0, 1000.0), read_only=True),
                ParamSpec("amplitude", 0.0, "heartbeat position value", range=(-10.0, 10.0)),
                ParamSpec("stop_after", 0, "request_stop after this many heartbeats, once the exit "
                          "topic has a subscriber (0: never)",
                          range=(0, 1_000_000)),
            ])
            self.count = 0
            self.pub = self.create_publisher(JointState, HEARTBEAT, STATE_QOS)
            self.exit_pub = self.create_publisher(Float64MultiArray, EXIT_TOPIC, COMMAND_QOS)
            self.create_timer(1.0 / self.params["rate_hz"], self.tick)

        def tick(self):
            self.count += 1
            a = self.params["amplitude"]
            # effort = how many subscriptions the exit publisher matched, so a test
            # can wait until the on-exit message has somewhere to go
            listeners = float(self.exit_pub.get_subscription_count())
            self.pub.publish(joint_state_msg(JOINT_NAMES, self.get_clock().now().nanoseconds,
                                             [a] * 4, [float(self.count)] * 4, [listeners] * 4))
            if 0 < self.params["stop_after"] <= self.count and listeners > 0:
                request_stop()

        def on_exit(self):
            print(f"on_exit after {self.count} heartbeats", flush=True)
            self.exit_pub.publish(float_array_msg([self.count, 0.0 if rclpy.ok() else 1.0],
                                                  [("heartbeats", 1), ("context_down", 1)]))

    return run_node(Sentinel, args)


if __name__ == "__main__" and len(sys.argv) > 1 and sys.argv[1] == "sentinel":
    sys.exit(_sentinel_main(sys.argv[1:]))
