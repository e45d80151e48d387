"""The paper's pick-and-carry reference (Sec. 6.1, Remark 2; DESIGN §3).

Segments, back to back from t = 0 (durations from ``config/paper.yaml``
``trajectory:``):

``phase1``  [0, T1]: each gripper moves on a straight line from its start
            FK(q0) to its pick point with the quintic time scaling
            s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 (zero velocity and
            acceleration at both ends).
``grasp``   [T1, T1 + Tg]: hold at the pick points. The object is attached
            at the start of grasp (:attr:`PaperTrajectory.grasp_time` = T1).
``phase2``  the object centre, initially the pick midpoint, moves clockwise
            along the circle of radius R around the obstacle by
            ``arc_angle_deg`` with the same quintic scaling (paper: from 180 deg
            over the top to 135 deg); the grippers keep the object width
            horizontally: gripper_1,2 = centre -/+ (d1/2, 0).
``hold``    hold the end point until :attr:`PaperTrajectory.duration`.

Outside [0, duration] the reference holds its end values: q0 with zero
velocity before 0, the final pose after. At t <= 0 the reference is exactly
``robot.q0`` (not IK(FK(q0)), which differs by rounding).

Joint references come from closed-form IK (:mod:`kinematics`) with the branch
nearest q0. The configured ``gripper_start`` must match FK(q0) within
:data:`START_TOL` (the paper's rounded (-80, 70) mm is 4.3 um from it); the
line starts at FK(q0) so that q_d(0) = q0.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from math import cos, pi, sin
from typing import Any, Mapping

import numba
import numpy as np

from . import validate as v
from .errors import ConfigError, DomainError
from .kinematics import SIN_QB_MIN, DualArmKinematics, _ik_error, forward_kinematics, ik_full
from .model import P_BASE1, pack
from .params import RobotParams, load_yaml

__all__ = ["PathParams", "PaperTrajectory", "PHASES", "START_TOL", "GEOM_TOL", "reference_point"]

PHASES = ("phase1", "grasp", "phase2", "hold")
START_TOL = 1e-4   # [m] |gripper_start - FK(q0)| allowed
GEOM_TOL = 1e-6    # [m] pick points level, their midpoint on the circle, spacing = object_width


def _points(name: str, value) -> np.ndarray:
    arr = np.array(v.finite_array(name, value, (2, 2)), dtype=float)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class PathParams:
    """The ``trajectory:`` section: path geometry [m] and segment durations [s]."""

    gripper_start: np.ndarray      # (2, 2): row a = start (x, y) of gripper a
    gripper_pick: np.ndarray       # (2, 2): pick points; gripper 1 left of gripper 2, level
    obstacle_centre: np.ndarray    # (2,)
    arc_radius: float              # R, = |pick midpoint - obstacle_centre|
    t_phase1: float
    t_grasp: float
    t_phase2: float
    t_hold: float
    arc_angle_deg: float = 45.0    # (0, 90]; see PaperTrajectory.obstacle_clearance

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "gripper_start", _points("trajectory.gripper_start", self.gripper_start))
        pick = _points("trajectory.gripper_pick", self.gripper_pick)
        set_(self, "gripper_pick", pick)
        centre = np.array(v.finite_array("trajectory.obstacle_centre", self.obstacle_centre, (2,)), dtype=float)
        centre.setflags(write=False)
        set_(self, "obstacle_centre", centre)
        for name in ("arc_radius", "t_phase1", "t_grasp", "t_phase2", "t_hold"):
            set_(self, name, v.positive(f"trajectory.{name}", getattr(self, name)))
        set_(self, "arc_angle_deg", v.in_range("trajectory.arc_angle_deg", self.arc_angle_deg, 0.0, 90.0,
                                               lo_open=True))
        if abs(pick[1, 1] - pick[0, 1]) > GEOM_TOL or pick[1, 0] <= pick[0, 0]:
            raise ConfigError(f"trajectory.gripper_pick = {pick.tolist()} must be level (equal y) with "
                              "gripper 1 left of gripper 2")
        r = float(np.hypot(*(pick.mean(axis=0) - centre)))
        if abs(r - self.arc_radius) > GEOM_TOL:
            raise ConfigError(f"trajectory.arc_radius = {self.arc_radius!r} m does not match the distance "
                              f"{r:.9f} m from the pick midpoint to trajectory.obstacle_centre")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "PathParams":
        if not isinstance(d, Mapping):
            raise ConfigError(f"trajectory must be a mapping, got {type(d).__name__}")
        fields = dataclasses.fields(cls)
        names = {f.name for f in fields}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ConfigError(f"trajectory has unknown key(s) {unknown}; allowed {sorted(names)}")
        missing = sorted(f.name for f in fields if f.default is dataclasses.MISSING and f.name not in d)
        if missing:
            raise ConfigError(f"trajectory is missing key(s) {missing}")
        return cls(**d)

    @classmethod
    def paper(cls) -> "PathParams":
        """The ``trajectory:`` section of ``config/paper.yaml``."""
        return cls.from_dict(load_yaml()["trajectory"])

    @property
    def object_width(self) -> float:
        """d1 = |pick2 - pick1| [m]."""
        return float(np.hypot(*(self.gripper_pick[1] - self.gripper_pick[0])))


def shift_reference(q_d, qdot_d, qddot_d, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A reference point moved by ``dt`` [s] (either sign) along its own
    Taylor expansion, q̈_d held: what a realtime controller uses when the
    latest reference is not stamped at the state's instant. The error is
    O(dt³ · q⃛_d): measured on the paper's path, ≤ 2.4e-7 rad for |dt| ≤ 5 ms and
    ≤ 1.9e-6 rad for |dt| ≤ 10 ms (test_trajectory)."""
    q_d, qdot_d, qddot_d = (np.asarray(x, dtype=float) for x in (q_d, qdot_d, qddot_d))
    return q_d + dt * (qdot_d + 0.5 * dt * qddot_d), qdot_d + dt * qddot_d, qddot_d


# Packed path vector for the kernel (private layout).
_T1, _TG, _T2, _TH, _START, _PICK, _CENTRE, _R, _TH0, _ARC, _HALF = 0, 1, 2, 3, 4, 8, 12, 14, 15, 16, 17


@numba.njit(cache=True)
def _quintic(tau):
    """s, ds/dtau, d2s/dtau2 of 10 tau^3 - 15 tau^4 + 6 tau^5 with tau clipped to [0, 1]."""
    tau = min(max(tau, 0.0), 1.0)
    t2 = tau * tau
    return (t2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau)),
            30.0 * t2 * (1.0 - tau) * (1.0 - tau),
            60.0 * tau * (1.0 + tau * (-3.0 + 2.0 * tau)))


@numba.njit(cache=True)
def _path_point(PP, t, p, pd, pdd):
    t1 = PP[_T1]
    t2s = PP[_T1] + PP[_TG]
    if t < t2s:
        s, sd, sdd = _quintic(t / t1)
        for a in range(2):
            for j in range(2):
                d = PP[_PICK + 2 * a + j] - PP[_START + 2 * a + j]
                p[a, j] = PP[_START + 2 * a + j] + s * d
                pd[a, j] = sd / t1 * d
                pdd[a, j] = sdd / (t1 * t1) * d
        return
    T2 = PP[_T2]
    s, sd, sdd = _quintic((t - t2s) / T2)
    R, arc = PP[_R], PP[_ARC]
    th = PP[_TH0] - arc * s
    thd = -arc * sd / T2
    thdd = -arc * sdd / (T2 * T2)
    ct, st = cos(th), sin(th)
    for a in range(2):
        sign = -1.0 if a == 0 else 1.0
        p[a, 0] = PP[_CENTRE] + R * ct + sign * PP[_HALF]
        p[a, 1] = PP[_CENTRE + 1] + R * st
        pd[a, 0] = -R * thd * st
        pd[a, 1] = R * thd * ct
        pdd[a, 0] = -R * thdd * st - R * thd * thd * ct
        pdd[a, 1] = R * thdd * ct - R * thd * thd * st


@numba.njit(cache=True)
def reference_point(P, PP, q0, t, min_sin, q_out, qd_out, qdd_out):
    """Joint reference at time ``t`` into the out arrays; returns the IK status code (0 = ok).

    For compiled loops: ``P, PP, q0, min_sin = traj.kernel_args``. Equals
    :meth:`PaperTrajectory.sample` (a NaN ``t`` gives an "unreachable" status).
    """
    p, pd, pdd = np.empty((2, 2)), np.empty((2, 2)), np.empty((2, 2))
    _path_point(PP, t, p, pd, pdd)
    if t <= 0.0:
        q_out[:] = q0
        qd_out[:] = 0.0
        qdd_out[:] = 0.0
        return 0
    return ik_full(P, p, pd, pdd, q0, min_sin, q_out, qd_out, qdd_out)


class PaperTrajectory:
    """Joint and Cartesian reference of the paper's task (module docstring).

    Times are finite floats [s]; a NaN raises :class:`DomainError` naming ``t``
    / ``times``. Construction checks the whole path: reachable, at least
    ``min_sin`` from singular, no joint farther than 0.9 pi from q0 (so the
    branch nearest q0 is continuous).
    """

    def __init__(self, robot: RobotParams, path: PathParams, *, min_sin: float = SIN_QB_MIN) -> None:
        if not isinstance(path, PathParams):
            raise TypeError(f"path must be a PathParams, got {type(path).__name__}")
        self.robot, self.path = robot, path
        self.kin = DualArmKinematics(robot, min_sin=min_sin)
        self._P = pack(robot)
        self._q0 = np.array(robot.q0, dtype=float)
        start = forward_kinematics(self._P, self._q0, np.empty((2, 2)))
        err = float(np.abs(start - path.gripper_start).max())
        if err > START_TOL:
            raise ConfigError(f"trajectory.gripper_start = {path.gripper_start.tolist()} is {err:.3g} m from "
                              f"FK(robot.q0) = {start.round(6).tolist()}; allowed {START_TOL:g} m")
        if abs(path.object_width - robot.object_width) > GEOM_TOL:
            raise ConfigError(f"the pick points are {path.object_width:.9f} m apart but robot.object_width = "
                              f"{robot.object_width!r} m")
        mid = path.gripper_pick.mean(axis=0)
        rel = mid - path.obstacle_centre
        PP = np.empty(18)
        PP[_T1:_TH + 1] = path.t_phase1, path.t_grasp, path.t_phase2, path.t_hold
        PP[_START:_START + 4] = start.ravel()
        PP[_PICK:_PICK + 4] = path.gripper_pick.ravel()
        PP[_CENTRE:_CENTRE + 2] = path.obstacle_centre
        PP[_R] = np.hypot(*rel)                  # exact through the midpoint: continuous at phase2
        PP[_TH0] = np.arctan2(rel[1], rel[0])
        PP[_ARC] = np.deg2rad(path.arc_angle_deg)
        PP[_HALF] = 0.5 * path.object_width
        self._PP = PP
        t1, tg, t2, th = path.t_phase1, path.t_grasp, path.t_phase2, path.t_hold
        self.phases = (("phase1", 0.0, t1), ("grasp", t1, t1 + tg),
                       ("phase2", t1 + tg, t1 + tg + t2), ("hold", t1 + tg + t2, t1 + tg + t2 + th))
        self.duration = t1 + tg + t2 + th
        self.grasp_time = t1
        self._check_path()

    def _check_path(self) -> None:
        times = np.linspace(0.0, self.duration, 4001)
        q, _, _ = self.sample_many(times)
        far = np.abs(q - self._q0).max(axis=0)
        if np.any(far > 0.9 * pi):
            j = int(np.argmax(far))
            raise DomainError(f"the path moves q{j + 1} {far[j]:.3f} rad from q0; allowed 0.9 pi")

    @property
    def kernel_args(self):
        """(P, PP, q0, min_sin) for :func:`reference_point`; copies."""
        return self._P.copy(), self._PP.copy(), self._q0.copy(), self.kin.min_sin

    @property
    def end_angle_deg(self) -> float:
        """Polar angle of the object centre about the obstacle at the end of phase 2 [deg]."""
        return float(np.rad2deg(self._PP[_TH0] - self._PP[_ARC]))

    def obstacle_clearance(self, times=None) -> np.ndarray:
        """Least distance [m] from the obstacle centre to each link over ``times``.

        Order: arm 1 link 1, arm 1 link 2, arm 2 link 1, arm 2 link 2; default
        times: 4001 points over [0, duration]. The paper gives no obstacle size;
        with its geometry arm 1's forearm clears the centre by 18 mm at 45 deg
        and crosses it from about 76 deg.
        """
        t = np.linspace(0.0, self.duration, 4001) if times is None else times
        q, _, _ = self.sample_many(t)
        o = self.path.obstacle_centre
        out = np.empty(4)
        for a in range(2):
            qa, qab = q[:, 2 * a], q[:, 2 * a] + q[:, 2 * a + 1]
            base = self._P[P_BASE1 + 2 * a:P_BASE1 + 2 * a + 2]
            elbow = base + self.robot.l[2 * a] * np.stack((np.cos(qa), np.sin(qa)), -1)
            tip = elbow + self.robot.l[2 * a + 1] * np.stack((np.cos(qab), np.sin(qab)), -1)
            out[2 * a] = _segment_distance(o, np.broadcast_to(base, elbow.shape), elbow).min()
            out[2 * a + 1] = _segment_distance(o, elbow, tip).min()
        return out

    def phase_at(self, t) -> str:
        """Segment name at ``t``; segments are [start, end), the last one closed; t is clamped."""
        t = v.in_range("t", t)
        for name, _, end in self.phases[:-1]:
            if t < end:
                return name
        return "hold"

    def sample(self, t):
        """(q_d, qd_d, qdd_d) at ``t`` [rad, rad/s, rad/s^2], each (4,)."""
        t = v.in_range("t", t)
        q, qd, qdd = np.empty(4), np.empty(4), np.empty(4)
        st = reference_point(self._P, self._PP, self._q0, t, self.kin.min_sin, q, qd, qdd)
        if st:
            raise _ik_error(st, self._P, self.grippers(t), self.kin.min_sin)
        return q, qd, qdd

    def cartesian_many(self, times):
        """Gripper positions, velocities, accelerations, each (N, 2, 2), vectorised."""
        t = np.asarray(v.finite_array("times", times, (-1,)))
        PP = self._PP
        t1, t2s, T2 = PP[_T1], PP[_T1] + PP[_TG], PP[_T2]
        s, sd, sdd = _quintic_many(t / t1)
        d = (PP[_PICK:_PICK + 4] - PP[_START:_START + 4]).reshape(1, 2, 2)
        start = PP[_START:_START + 4].reshape(1, 2, 2)
        line = (start + s[:, None, None] * d, (sd / t1)[:, None, None] * d, (sdd / t1 ** 2)[:, None, None] * d)
        s, sd, sdd = _quintic_many((t - t2s) / T2)
        R, arc = PP[_R], PP[_ARC]
        th = PP[_TH0] - arc * s
        thd, thdd = -arc * sd / T2, -arc * sdd / T2 ** 2
        ct, st = np.cos(th), np.sin(th)
        c = np.stack((PP[_CENTRE] + R * ct, PP[_CENTRE + 1] + R * st), -1)[:, None, :]
        cd = np.stack((-R * thd * st, R * thd * ct), -1)[:, None, :]
        cdd = np.stack((-R * thdd * st - R * thd ** 2 * ct, R * thdd * ct - R * thd ** 2 * st), -1)[:, None, :]
        offset = np.array([[[-PP[_HALF], 0.0], [PP[_HALF], 0.0]]])
        arc_ = (c + offset, np.broadcast_to(cd, line[1].shape), np.broadcast_to(cdd, line[2].shape))
        on_line = (t < t2s)[:, None, None]
        return tuple(np.where(on_line, x, y) for x, y in zip(line, arc_))

    def sample_many(self, times):
        """Vectorised :meth:`sample`: (q_d, qd_d, qdd_d), each (N, 4), for a 1-D ``times``."""
        t = np.asarray(v.finite_array("times", times, (-1,)))
        p, pd, pdd = self.cartesian_many(t)
        q, qd, qdd = self.kin.ik_many(p, pd, pdd, self._q0)
        before = t <= 0.0
        q[before], qd[before], qdd[before] = self._q0, 0.0, 0.0
        return q, qd, qdd

    def grippers(self, t) -> np.ndarray:
        """Cartesian gripper positions (2, 2) at ``t`` [m]."""
        return self.cartesian_many([v.in_range("t", t)])[0][0]

    def object_position(self, t) -> np.ndarray:
        """Object centre (2,) at ``t`` [m]: at rest on the pick midpoint until phase 2."""
        return self.object_positions([v.in_range("t", t)])[0]

    def object_positions(self, times) -> np.ndarray:
        """Vectorised :meth:`object_position`: (N, 2)."""
        t = np.asarray(v.finite_array("times", times, (-1,)))
        PP = self._PP
        s, _, _ = _quintic_many((t - PP[_T1] - PP[_TG]) / PP[_T2])
        th = PP[_TH0] - PP[_ARC] * s
        return np.stack((PP[_CENTRE] + PP[_R] * np.cos(th), PP[_CENTRE + 1] + PP[_R] * np.sin(th)), -1)


def _segment_distance(o, a, b):
    ab = b - a
    u = np.clip(np.einsum("nj,nj->n", o - a, ab) / np.einsum("nj,nj->n", ab, ab), 0.0, 1.0)
    return np.hypot(*(a + u[:, None] * ab - o).T)


def _quintic_many(tau):
    tau = np.clip(tau, 0.0, 1.0)
    t2 = tau * tau
    return (t2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau)),
            30.0 * t2 * (1.0 - tau) ** 2,
            60.0 * tau * (1.0 + tau * (-3.0 + 2.0 * tau)))
