"""The paper's reference: PathParams validation, segments, geometry, derivatives, IK round trip."""
import math

import numpy as np
import pytest

from dar_control.errors import ConfigError, DimensionError, DomainError
from dar_control.kinematics import DualArmKinematics
from dar_control.params import RobotParams, load_yaml
from dar_control.trajectory import PathParams, PaperTrajectory, reference_point

ROBOT = RobotParams.from_dict(load_yaml()["robot"])
RAW = load_yaml()["trajectory"]
PATH = PathParams.paper()
TRAJ = PaperTrajectory(ROBOT, PATH)
KIN = DualArmKinematics(ROBOT)
BOUNDS = [0.0, 2.0, 3.0, 5.0, 10.0]
DENSE = np.linspace(-0.5, 10.5, 22001)
RNG = np.random.default_rng(3)


def within(t, name):
    (start, end), = [(a, b) for n, a, b in TRAJ.phases if n == name]
    return (t >= start) & (t <= end)


# --- PathParams -----------------------------------------------------------------------------------

def test_paper_path_params():
    assert PATH.arc_angle_deg == 45.0
    assert (PATH.t_phase1, PATH.t_grasp, PATH.t_phase2, PATH.t_hold) == (2.0, 1.0, 2.0, 5.0)
    assert PATH.object_width == pytest.approx(0.010, abs=1e-15)
    np.testing.assert_array_equal(PATH.gripper_pick, [[-0.060, 0.150], [-0.050, 0.150]])
    no_angle = {k: val for k, val in RAW.items() if k != "arc_angle_deg"}
    assert PathParams.from_dict(no_angle).arc_angle_deg == 45.0


@pytest.mark.parametrize("change, msg", [
    ({"t_phase1": 0.0}, r"trajectory\.t_phase1 = 0\.0 is out of range"),
    ({"t_hold": -1.0}, r"trajectory\.t_hold"),
    ({"t_grasp": float("nan")}, r"trajectory\.t_grasp"),
    ({"arc_angle_deg": 0.0}, r"trajectory\.arc_angle_deg = 0\.0 is out of range; allowed \(0, 90\]"),
    ({"arc_angle_deg": 90.5}, r"trajectory\.arc_angle_deg"),
    ({"arc_angle_deg": 180.0}, r"trajectory\.arc_angle_deg"),
    ({"arc_radius": 0.06}, r"trajectory\.arc_radius = 0\.06 m does not match"),
    ({"gripper_pick": [[-0.060, 0.150], [-0.050, 0.151]]}, r"trajectory\.gripper_pick .* must be level"),
    ({"gripper_pick": [[-0.050, 0.150], [-0.060, 0.150]]}, r"gripper 1 left of gripper 2"),
    ({"gripper_start": [-0.08, 0.07]}, r"trajectory\.gripper_start has the wrong shape; expected 2x2"),
    ({"obstacle_centre": [0.0, np.nan]}, r"trajectory\.obstacle_centre must be finite"),
    ({"t_phase3": 1.0}, r"unknown key\(s\) \['t_phase3'\]"),
])
def test_bad_path_params_name_the_key(change, msg):
    with pytest.raises(DomainError, match=msg):
        PathParams.from_dict({**RAW, **change})


def test_missing_key_and_non_mapping():
    with pytest.raises(ConfigError, match=r"missing key\(s\) \['t_hold'\]"):
        PathParams.from_dict({k: val for k, val in RAW.items() if k != "t_hold"})
    with pytest.raises(ConfigError, match="must be a mapping"):
        PathParams.from_dict([1, 2])


def test_arc_of_90_degrees_is_accepted():
    assert PathParams.from_dict({**RAW, "arc_angle_deg": 90.0}).arc_angle_deg == 90.0


def test_inconsistent_robot_and_path_are_refused():
    with pytest.raises(ConfigError, match="gripper_start"):
        PaperTrajectory(ROBOT, PathParams.from_dict({**RAW, "gripper_start": [[-0.081, 0.07], [0.08, 0.07]]}))
    with pytest.raises(ConfigError, match="object_width"):
        PaperTrajectory(ROBOT.replace(object_width=0.012), PATH)
    far = {**RAW, "gripper_pick": [[-0.50, 0.15], [-0.49, 0.15]], "obstacle_centre": [-0.44, 0.15]}
    with pytest.raises(DomainError, match=r"^arm [12] cannot reach p\[\d+\] = \("):
        PaperTrajectory(ROBOT, PathParams.from_dict(far))
    with pytest.raises(TypeError, match="PathParams"):
        PaperTrajectory(ROBOT, RAW)


# --- segments -------------------------------------------------------------------------------------

def test_phases_duration_grasp_time():
    assert TRAJ.phases == (("phase1", 0.0, 2.0), ("grasp", 2.0, 3.0), ("phase2", 3.0, 5.0), ("hold", 5.0, 10.0))
    assert TRAJ.duration == 10.0 and TRAJ.grasp_time == 2.0


@pytest.mark.parametrize("t, name", [(-1.0, "phase1"), (0.0, "phase1"), (1.999, "phase1"), (2.0, "grasp"),
                                     (3.0, "phase2"), (4.99, "phase2"), (5.0, "hold"), (10.0, "hold"),
                                     (100.0, "hold")])
def test_phase_at(t, name):
    assert TRAJ.phase_at(t) == name


def test_starts_exactly_at_q0_at_rest():
    for q, qd, qdd in (TRAJ.sample(0.0), [x[0] for x in TRAJ.sample_many([0.0])], TRAJ.sample(-3.0)):
        np.testing.assert_array_equal(q, ROBOT.q0)
        np.testing.assert_array_equal(qd, 0.0)
        np.testing.assert_array_equal(qdd, 0.0)
    q, qd, qdd = TRAJ.sample(1e-6)          # quintic: q - q0 ~ t^3, qd ~ t^2, qdd ~ t
    assert np.abs(q - ROBOT.q0).max() < 1e-15 and np.abs(qd).max() < 1e-10 and np.abs(qdd).max() < 1e-4


def test_holds_end_values_after_duration():
    end = TRAJ.sample(TRAJ.duration)
    for got, want in zip(TRAJ.sample(TRAJ.duration + 10.0), end):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(end[1], 0.0)
    np.testing.assert_array_equal(end[2], 0.0)


@pytest.mark.parametrize("tb", BOUNDS)
def test_continuous_at_segment_boundaries(tb):
    e = 1e-9
    before, after = TRAJ.sample(tb - e), TRAJ.sample(tb + e)
    np.testing.assert_allclose(before[0], after[0], atol=1e-12)
    np.testing.assert_allclose(before[1], after[1], atol=1e-12)
    for x in before[1:] + after[1:]:          # the quintic rests at every boundary
        assert np.abs(x).max() < 1e-7
    np.testing.assert_allclose(TRAJ.grippers(tb - e), TRAJ.grippers(tb + e), atol=1e-12)


def test_derivatives_match_central_differences():
    h = 1e-4
    t = np.linspace(0.0, TRAJ.duration, 8001)
    t = t[np.all(np.abs(t[:, None] - np.array(BOUNDS)) > 2 * h, axis=1)]   # jerk jumps at the boundaries
    q_p, qd_p, _ = TRAJ.sample_many(t + h)
    q_m, qd_m, _ = TRAJ.sample_many(t - h)
    _, qd, qdd = TRAJ.sample_many(t)
    # Bound the truncation error h^2/6 max|f'''| with jerk and snap estimated on a coarse grid.
    # Snap jumps at the boundaries too, so its estimate skips them.
    dt = 0.01
    tc = np.arange(0.0, TRAJ.duration + dt / 2, dt)
    qdd_c = TRAJ.sample_many(tc)[2]
    jerk = np.abs(np.diff(qdd_c, axis=0)).max() / dt
    smooth = np.all(np.abs(tc[1:-1, None] - np.array(BOUNDS)) > 1.5 * dt, axis=1)
    snap = np.abs(np.diff(qdd_c, 2, axis=0)[smooth]).max() / dt ** 2
    tol_v = 10 * h ** 2 / 6 * jerk + 1e-15 * 10 / h     # + rounding of q ~ 10 rad * eps / h
    tol_a = 10 * h ** 2 / 6 * snap + 1e-15 * 10 / h
    assert tol_v < 1e-6 and tol_a < 1e-5                  # the checks below are meaningful
    np.testing.assert_allclose((q_p - q_m) / (2 * h), qd, rtol=0, atol=tol_v)
    np.testing.assert_allclose((qd_p - qd_m) / (2 * h), qdd, rtol=0, atol=tol_a)


def test_sample_many_equals_sample():
    times = np.concatenate([[-1.0, 0.0, 10.0, 11.0], BOUNDS, RNG.uniform(-0.5, 10.5, 200)])
    many = TRAJ.sample_many(times)
    for n, t in enumerate(times):
        for a, b in zip(TRAJ.sample(t), many):
            np.testing.assert_allclose(b[n], a, rtol=0, atol=1e-12)


def test_kernel_equals_sample():
    P, PP, q0, min_sin = TRAJ.kernel_args
    out = np.empty((3, 4))
    for t in (0.0, 0.7, 2.5, 3.9, 6.0):
        assert reference_point(P, PP, q0, t, min_sin, out[0], out[1], out[2]) == 0
        np.testing.assert_array_equal(out, np.stack(TRAJ.sample(t)))
    assert reference_point(P, PP, q0, float("nan"), min_sin, out[0], out[1], out[2]) != 0


# --- geometry -------------------------------------------------------------------------------------

def test_fk_of_reference_reproduces_cartesian_path():
    q, qd, qdd = TRAJ.sample_many(DENSE)
    p, pd, pdd = TRAJ.cartesian_many(DENSE)
    base, l = np.stack([ROBOT.base1, ROBOT.base2]), ROBOT.l.reshape(2, 2)
    qa, qab = q[:, [0, 2]], q[:, [0, 2]] + q[:, [1, 3]]
    fk = base + l[:, 0, None] * np.stack((np.cos(qa), np.sin(qa)), -1) \
        + l[:, 1, None] * np.stack((np.cos(qab), np.sin(qab)), -1)
    np.testing.assert_allclose(fk, p, rtol=0, atol=1e-9)
    for n in range(0, len(DENSE), 97):
        np.testing.assert_allclose(KIN.fk(q[n]), p[n], rtol=0, atol=1e-9)
        np.testing.assert_allclose(KIN.gripper_velocities(q[n], qd[n]), pd[n], rtol=0, atol=1e-12)
        acc = KIN.jacobian(q[n]) @ qdd[n] + KIN.jacobian_dot(q[n], qd[n]) @ qd[n]
        np.testing.assert_allclose(acc.reshape(2, 2), pdd[n], rtol=0, atol=1e-12)
    assert np.abs(np.diff(q, axis=0)).max() < 2e-3        # one continuous branch, no 2 pi jumps


def test_phase1_straight_lines_from_q0_to_pick():
    t = np.linspace(0.0, 2.0, 401)
    p = TRAJ.cartesian_many(t)[0]
    start, pick = KIN.fk(ROBOT.q0), PATH.gripper_pick
    for a in range(2):
        u = (pick[a] - start[a]) / np.linalg.norm(pick[a] - start[a])
        rel = p[:, a] - start[a]
        np.testing.assert_allclose(rel[:, 0] * u[1] - rel[:, 1] * u[0], 0.0, atol=1e-15)   # on the line
        assert np.all(np.diff(rel @ u) >= 0)                                                 # monotone
    np.testing.assert_allclose(p[-1], pick, atol=1e-15)


def test_gripper_spacing_and_object_from_grasp_on():
    t = DENSE[DENSE >= TRAJ.grasp_time]
    p = TRAJ.cartesian_many(t)[0]
    np.testing.assert_allclose(p[:, 1] - p[:, 0], np.broadcast_to([0.010, 0.0], (len(t), 2)), atol=1e-12)
    np.testing.assert_allclose(TRAJ.object_positions(t), p.mean(axis=1), atol=1e-12)
    np.testing.assert_allclose(TRAJ.object_position(0.5), [-0.055, 0.150], atol=1e-15)   # at rest until phase 2


def test_object_on_circle_clockwise_over_the_top():
    t = DENSE[within(DENSE, "phase2")]
    rel = TRAJ.object_positions(t) - PATH.obstacle_centre
    np.testing.assert_allclose(np.hypot(*rel.T), 0.055, rtol=0, atol=1e-12)
    ang = np.degrees(np.arctan2(rel[:, 1], rel[:, 0]))
    assert ang[0] == pytest.approx(180.0, abs=1e-9) and np.all(np.diff(ang) <= 0) and np.all(rel[:, 1] >= 0)
    assert ang[-1] == pytest.approx(135.0, abs=1e-9)
    assert TRAJ.end_angle_deg == pytest.approx(135.0, abs=1e-12)


@pytest.mark.parametrize("angle", [10.0, 30.0, 60.0])
def test_arc_angle_is_a_parameter(angle):
    tr = PaperTrajectory(ROBOT, PathParams.from_dict({**RAW, "arc_angle_deg": angle}))
    rel = tr.object_position(tr.duration) - PATH.obstacle_centre
    assert math.degrees(math.atan2(rel[1], rel[0])) == pytest.approx(180.0 - angle, abs=1e-9)


def test_obstacle_clearance():
    c = TRAJ.obstacle_clearance()
    assert c.shape == (4,) and c.min() == pytest.approx(0.01824, abs=1e-4)   # arm 1 forearm, 18 mm
    tr = PaperTrajectory(ROBOT, PathParams.from_dict({**RAW, "arc_angle_deg": 80.0}))
    assert tr.obstacle_clearance()[1] < 1e-4                                   # crosses from ~76 deg


# --- bad inputs -----------------------------------------------------------------------------------

@pytest.mark.parametrize("call, err, msg", [
    (lambda: TRAJ.sample(float("nan")), DomainError, "^t = nan"),
    (lambda: TRAJ.sample("soon"), DomainError, "^t must be a number"),
    (lambda: TRAJ.grippers(float("inf")), DomainError, "^t = inf"),
    (lambda: TRAJ.phase_at(float("nan")), DomainError, "^t = nan"),
    (lambda: TRAJ.sample_many([[0.0, 1.0]]), DimensionError, "^times has the wrong shape; expected N"),
    (lambda: TRAJ.sample_many([0.0, np.nan]), DomainError, "^times must be finite"),
])
def test_bad_times_name_the_argument(call, err, msg):
    with pytest.raises(err, match=msg):
        call()


def test_shift_reference_follows_the_path():
    """The realtime controller moves the latest reference to the state's stamp."""
    from dar_control.trajectory import shift_reference
    tr = TRAJ
    for dt in (-0.01, -0.005, 0.005, 0.01):
        worst = max(np.abs(shift_reference(*tr.sample(t), dt)[0] - tr.sample(t + dt)[0]).max()
                    for t in np.arange(0.02, tr.duration - 0.02, 0.0037))
        assert worst <= (2.4e-7 if abs(dt) <= 0.005 else 1.9e-6), (dt, worst)
    q, qd, qdd = shift_reference(np.ones(4), np.full(4, 2.0), np.full(4, 4.0), -0.5)
    np.testing.assert_allclose(q, 1.0 - 1.0 + 0.5)
    np.testing.assert_allclose(qd, 0.0)
    np.testing.assert_allclose(qdd, 4.0)
