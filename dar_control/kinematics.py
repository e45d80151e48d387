"""Forward, differential and inverse kinematics of the two grippers (Remark 2).

Convention A (DESIGN §3). The gripper of arm ``a`` is the tip of its link 2::

    p_a = B_a + l1 [cos qa, sin qa] + l2 [cos(qa + qb), sin(qa + qb)]

with (qa, qb) = (q1, q2) for arm 1 and (q3, q4) for arm 2. ``J_a`` is the
2x2 Jacobian d p_a / d(qa, qb); the robot's 4x4 Jacobian is block-diagonal.
Its determinant is l1 l2 sin qb, so the arm is singular when the elbow is
straight or folded.

Inverse kinematics is closed form per arm, with the elbow branch
``sin qb = sigma |sin qb|``, sigma = +1 for arm 1 and -1 for arm 2
(:data:`ELBOW_SIGMA`; the only choice that reproduces q(0) =
[0, 5pi/6, pi, -5pi/6]). Each angle is then moved by a multiple of 2 pi to
the branch nearest a reference ``q_ref`` (default ``robot.q0``), which keeps
q3 near pi instead of jumping between +pi and -pi. Velocity and acceleration
IK: qd = J^-1 pd, qdd = J^-1 (pdd - Jdot qd).

A target farther than l1 + l2 or nearer than |l1 - l2| from its base is
unreachable; a configuration with |sin qb| < ``min_sin`` (default
:data:`SIN_QB_MIN` = 1e-2, i.e. the elbow within 0.57 deg of straight or
folded, where |J^-1| > 1 / (l1 l2 1e-2) ~ 5e3 rad/m) is refused as
near-singular. Both raise :class:`DomainError` naming the arm and the point.

Kernels (``numba.njit(cache=True)``, packed ``P`` of :func:`model.pack`,
caller-provided outputs) come first; :class:`DualArmKinematics` validates.
"""
from __future__ import annotations

from math import atan2, cos, floor, pi, sin, sqrt

import numba
import numpy as np

from . import validate as v
from .errors import DomainError
from .model import P_BASE1, P_L, _arm_jac, _arm_trig, _jac_t, joint_vector, pack
from .params import RobotParams

__all__ = [
    "ELBOW_SIGMA", "SIN_QB_MIN", "IK_OK", "IK_UNREACHABLE", "IK_SINGULAR",
    "forward_kinematics", "gripper_velocities", "jacobians", "jacobian_dots",
    "ik_arm", "ik_position", "ik_velocity", "ik_acceleration", "ik_full", "DualArmKinematics",
]

ELBOW_SIGMA = (1.0, -1.0)
SIN_QB_MIN = 1e-2
TWO_PI = 2.0 * pi
# Kernel status codes: 0 = ok, else 10 * (arm number 1|2) + reason.
IK_OK, IK_UNREACHABLE, IK_SINGULAR = 0, 1, 2


@numba.njit(cache=True)
def forward_kinematics(P, q, out):
    """Gripper positions into ``out`` (2, 2): row a = (x, y) of arm a [m]."""
    for a in range(2):
        i = 2 * a
        l1, l2 = P[P_L + i], P[P_L + i + 1]
        out[a, 0] = P[P_BASE1 + i] + l1 * cos(q[i]) + l2 * cos(q[i] + q[i + 1])
        out[a, 1] = P[P_BASE1 + i + 1] + l1 * sin(q[i]) + l2 * sin(q[i] + q[i + 1])
    return out


@numba.njit(cache=True)
def jacobians(P, q, out):
    """Per-arm Jacobians into ``out`` (2, 2, 2): out[a] = d p_a / d(qa, qb)."""
    for a in range(2):
        j = _arm_jac(P, a, q[2 * a], q[2 * a + 1], 0.0, 0.0)
        out[a, 0, 0], out[a, 0, 1], out[a, 1, 0], out[a, 1, 1] = j[0], j[1], j[2], j[3]
    return out


@numba.njit(cache=True)
def jacobian_dots(P, q, qd, out):
    """Per-arm dJ_a/dt into ``out`` (2, 2, 2)."""
    for a in range(2):
        j = _arm_jac(P, a, q[2 * a], q[2 * a + 1], qd[2 * a], qd[2 * a + 1])
        out[a, 0, 0], out[a, 0, 1], out[a, 1, 0], out[a, 1, 1] = j[4], j[5], j[6], j[7]
    return out


@numba.njit(cache=True)
def gripper_velocities(P, q, qd, out):
    """Gripper velocities J_a qd_a into ``out`` (2, 2) [m/s]."""
    for a in range(2):
        i = 2 * a
        j = _arm_jac(P, a, q[i], q[i + 1], 0.0, 0.0)
        out[a, 0] = j[0] * qd[i] + j[1] * qd[i + 1]
        out[a, 1] = j[2] * qd[i] + j[3] * qd[i + 1]
    return out


@numba.njit(cache=True)
def _nearest(x, ref):
    """x + 2 pi k nearest to ref."""
    return x + TWO_PI * floor((ref - x) / TWO_PI + 0.5)


@numba.njit(cache=True)
def ik_arm(P, a, x, y, sigma, qa_ref, qb_ref, min_sin):
    """(status, qa, qb) placing gripper ``a`` at (x, y); status IK_OK/UNREACHABLE/SINGULAR."""
    i = 2 * a
    l1, l2 = P[P_L + i], P[P_L + i + 1]
    dx, dy = x - P[P_BASE1 + i], y - P[P_BASE1 + i + 1]
    c = (dx * dx + dy * dy - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    if not (abs(c) <= 1.0):
        return IK_UNREACHABLE, 0.0, 0.0
    s = sigma * sqrt(1.0 - c * c)
    if abs(s) < min_sin:
        return IK_SINGULAR, 0.0, 0.0
    qb = atan2(s, c)
    qa = atan2(dy, dx) - atan2(l2 * s, l1 + l2 * c)
    return IK_OK, _nearest(qa, qa_ref), _nearest(qb, qb_ref)


@numba.njit(cache=True)
def ik_position(P, p, q_ref, min_sin, q_out):
    """Joint angles for gripper positions ``p`` (2, 2) into ``q_out``; returns a status code."""
    for a in range(2):
        st, qa, qb = ik_arm(P, a, p[a, 0], p[a, 1], 1.0 if a == 0 else -1.0,
                            q_ref[2 * a], q_ref[2 * a + 1], min_sin)
        if st != IK_OK:
            return 10 * (a + 1) + st
        q_out[2 * a] = qa
        q_out[2 * a + 1] = qb
    return IK_OK


@numba.njit(cache=True)
def ik_velocity(P, q, pd, min_sin, qd_out):
    """qd = J^-1 pd per arm (pd (2, 2) gripper velocities); returns a status code."""
    for a in range(2):
        i = 2 * a
        l1, l2 = P[P_L + i], P[P_L + i + 1]
        sb = sin(q[i + 1])
        if abs(sb) < min_sin:
            return 10 * (a + 1) + IK_SINGULAR
        j11, j12, j21, j22, _, _, _, _ = _arm_jac(P, a, q[i], q[i + 1], 0.0, 0.0)
        det = l1 * l2 * sb
        qd_out[i] = (j22 * pd[a, 0] - j12 * pd[a, 1]) / det
        qd_out[i + 1] = (j11 * pd[a, 1] - j21 * pd[a, 0]) / det
    return IK_OK


@numba.njit(cache=True)
def ik_acceleration(P, q, qd, pdd, min_sin, qdd_out):
    """qdd = J^-1 (pdd - Jdot qd) per arm; returns a status code."""
    for a in range(2):
        i = 2 * a
        l1, l2 = P[P_L + i], P[P_L + i + 1]
        sb = sin(q[i + 1])
        if abs(sb) < min_sin:
            return 10 * (a + 1) + IK_SINGULAR
        j11, j12, j21, j22, d11, d12, d21, d22 = _arm_jac(P, a, q[i], q[i + 1], qd[i], qd[i + 1])
        rx = pdd[a, 0] - d11 * qd[i] - d12 * qd[i + 1]
        ry = pdd[a, 1] - d21 * qd[i] - d22 * qd[i + 1]
        det = l1 * l2 * sb
        qdd_out[i] = (j22 * rx - j12 * ry) / det
        qdd_out[i + 1] = (j11 * ry - j21 * rx) / det
    return IK_OK


@numba.njit(cache=True)
def ik_full(P, p, pd, pdd, q_ref, min_sin, q_out, qd_out, qdd_out):
    """Position, velocity and acceleration IK in one pass per arm; returns a status code."""
    for a in range(2):
        i = 2 * a
        st, qa, qb = ik_arm(P, a, p[a, 0], p[a, 1], 1.0 if a == 0 else -1.0, q_ref[i], q_ref[i + 1], min_sin)
        if st != IK_OK:
            return 10 * (a + 1) + st
        tr = _arm_trig(qa, qb)
        j11, j12, j21, j22, _, _, _, _ = _jac_t(P, a, tr, 0.0, 0.0)
        det = P[P_L + i] * P[P_L + i + 1] * tr[3]
        qda = (j22 * pd[a, 0] - j12 * pd[a, 1]) / det
        qdb = (j11 * pd[a, 1] - j21 * pd[a, 0]) / det
        _, _, _, _, d11, d12, d21, d22 = _jac_t(P, a, tr, qda, qdb)
        rx = pdd[a, 0] - d11 * qda - d12 * qdb
        ry = pdd[a, 1] - d21 * qda - d22 * qdb
        q_out[i], q_out[i + 1] = qa, qb
        qd_out[i], qd_out[i + 1] = qda, qdb
        qdd_out[i] = (j22 * rx - j12 * ry) / det
        qdd_out[i + 1] = (j11 * ry - j21 * rx) / det
    return IK_OK


def _ik_error(status: int, P: np.ndarray, point: np.ndarray, min_sin: float, what: str = "p") -> DomainError:
    arm, reason = divmod(int(status), 10)
    a = arm - 1
    x, y = (float(u) for u in point[a])
    l1, l2 = P[P_L + 2 * a], P[P_L + 2 * a + 1]
    base = P[P_BASE1 + 2 * a:P_BASE1 + 2 * a + 2]
    r = float(np.hypot(x - base[0], y - base[1]))
    where = f"{what} = ({x:.6f}, {y:.6f}) m"
    if reason == IK_UNREACHABLE:
        return DomainError(f"arm {arm} cannot reach {where}: distance {r:.6f} m from its base "
                           f"({base[0]:.5f}, {base[1]:.5f}) is outside [{abs(l1 - l2):.6f}, {l1 + l2:.6f}] m")
    return DomainError(f"arm {arm} is near-singular at {where}: |sin q{2 * arm}| < min_sin = {min_sin:g} "
                       f"(elbow almost straight or folded; distance {r:.6f} m from its base)")


class DualArmKinematics:
    """Validated kinematics of both grippers (see the module docstring).

    Joint vectors are finite (4,), gripper arrays finite (2, 2) with row a =
    (x, y) of arm a; a wrong shape or NaN raises naming the argument.
    """

    def __init__(self, robot: RobotParams, *, min_sin: float = SIN_QB_MIN) -> None:
        self.robot = robot
        self._P = pack(robot)
        self.min_sin = v.in_range("min_sin", min_sin, 0.0, 1.0, lo_open=True, hi_open=True)
        self.q0 = np.array(robot.q0, dtype=float)

    @property
    def P(self) -> np.ndarray:
        return self._P.copy()

    @staticmethod
    def _points(name: str, value) -> np.ndarray:
        return np.array(v.finite_array(name, value, (2, 2)), dtype=np.float64, order="C")

    def _ref(self, q_ref) -> np.ndarray:
        return self.q0.copy() if q_ref is None else joint_vector("q_ref", q_ref)

    def fk(self, q) -> np.ndarray:
        """Gripper positions (2, 2) [m]."""
        return forward_kinematics(self._P, joint_vector("q", q), np.empty((2, 2)))

    def gripper_velocities(self, q, qd) -> np.ndarray:
        return gripper_velocities(self._P, joint_vector("q", q), joint_vector("qd", qd), np.empty((2, 2)))

    def jacobians(self, q) -> np.ndarray:
        """Per-arm Jacobians (2, 2, 2)."""
        return jacobians(self._P, joint_vector("q", q), np.empty((2, 2, 2)))

    def jacobian_dots(self, q, qd) -> np.ndarray:
        return jacobian_dots(self._P, joint_vector("q", q), joint_vector("qd", qd), np.empty((2, 2, 2)))

    @staticmethod
    def block(per_arm: np.ndarray) -> np.ndarray:
        """The 4x4 block-diagonal matrix of two 2x2 blocks (maps qd to [pd1; pd2])."""
        out = np.zeros((4, 4))
        out[:2, :2], out[2:, 2:] = per_arm[0], per_arm[1]
        return out

    def jacobian(self, q) -> np.ndarray:
        return self.block(self.jacobians(q))

    def jacobian_dot(self, q, qd) -> np.ndarray:
        return self.block(self.jacobian_dots(q, qd))

    def ik(self, p, q_ref=None) -> np.ndarray:
        """Joint angles (4,) putting the grippers at ``p`` (2, 2), branch nearest ``q_ref``."""
        p = self._points("p", p)
        q = np.empty(4)
        st = ik_position(self._P, p, self._ref(q_ref), self.min_sin, q)
        if st:
            raise _ik_error(st, self._P, p, self.min_sin)
        return q

    def ik_velocity(self, q, pd) -> np.ndarray:
        q = joint_vector("q", q)
        qd = np.empty(4)
        st = ik_velocity(self._P, q, self._points("pd", pd), self.min_sin, qd)
        if st:
            raise _ik_error(st, self._P, self.fk(q), self.min_sin, "gripper")
        return qd

    def ik_acceleration(self, q, qd, pdd) -> np.ndarray:
        q = joint_vector("q", q)
        qdd = np.empty(4)
        st = ik_acceleration(self._P, q, joint_vector("qd", qd), self._points("pdd", pdd), self.min_sin, qdd)
        if st:
            raise _ik_error(st, self._P, self.fk(q), self.min_sin, "gripper")
        return qdd

    def ik_full(self, p, pd, pdd, q_ref=None):
        """(q, qd, qdd), each (4,), for gripper positions, velocities, accelerations."""
        p = self._points("p", p)
        q, qd, qdd = np.empty(4), np.empty(4), np.empty(4)
        st = ik_full(self._P, p, self._points("pd", pd), self._points("pdd", pdd), self._ref(q_ref),
                     self.min_sin, q, qd, qdd)
        if st:
            raise _ik_error(st, self._P, p, self.min_sin)
        return q, qd, qdd

    def ik_many(self, p, pd, pdd, q_ref=None):
        """Vectorised :meth:`ik_full` over N samples: p, pd, pdd (N, 2, 2) -> 3 x (N, 4).

        Plain numpy (an independent implementation of the kernels' formulas);
        every sample uses the same ``q_ref``. Raises on the first bad sample.
        """
        p = v.finite_array("p", p, (-1, 2, 2))
        pd = v.finite_array("pd", pd, (p.shape[0], 2, 2))
        pdd = v.finite_array("pdd", pdd, (p.shape[0], 2, 2))
        ref = self._ref(q_ref).reshape(2, 2)
        P = self._P
        l1 = P[[P_L, P_L + 2]]
        l2 = P[[P_L + 1, P_L + 3]]
        base = P[P_BASE1:P_BASE1 + 4].reshape(2, 2)
        d = p - base
        c = (d[..., 0] ** 2 + d[..., 1] ** 2 - l1 ** 2 - l2 ** 2) / (2.0 * l1 * l2)
        bad_reach = ~(np.abs(c) <= 1.0)
        s = np.asarray(ELBOW_SIGMA) * np.sqrt(np.clip(1.0 - c * c, 0.0, None))
        bad = bad_reach | (np.abs(s) < self.min_sin)
        if bad.any():
            n, a = np.argwhere(bad)[0]
            code = 10 * (a + 1) + (IK_UNREACHABLE if bad_reach[n, a] else IK_SINGULAR)
            raise _ik_error(code, P, p[n], self.min_sin, f"p[{n}]")
        qb = np.arctan2(s, c)
        qa = np.arctan2(d[..., 1], d[..., 0]) - np.arctan2(l2 * s, l1 + l2 * c)
        qa += TWO_PI * np.floor((ref[:, 0] - qa) / TWO_PI + 0.5)
        qb += TWO_PI * np.floor((ref[:, 1] - qb) / TWO_PI + 0.5)
        s1, c1 = np.sin(qa), np.cos(qa)
        s12, c12 = np.sin(qa + qb), np.cos(qa + qb)
        j11, j12 = -l1 * s1 - l2 * s12, -l2 * s12
        j21, j22 = l1 * c1 + l2 * c12, l2 * c12
        det = l1 * l2 * s
        qda = (j22 * pd[..., 0] - j12 * pd[..., 1]) / det
        qdb = (j11 * pd[..., 1] - j21 * pd[..., 0]) / det
        w12 = qda + qdb
        rx = pdd[..., 0] + l1 * c1 * qda * qda + l2 * c12 * w12 * w12
        ry = pdd[..., 1] + l1 * s1 * qda * qda + l2 * s12 * w12 * w12
        qdda = (j22 * rx - j12 * ry) / det
        qddb = (j11 * ry - j21 * rx) / det
        n = p.shape[0]
        return (np.stack((qa, qb), -1).reshape(n, 4), np.stack((qda, qdb), -1).reshape(n, 4),
                np.stack((qdda, qddb), -1).reshape(n, 4))
