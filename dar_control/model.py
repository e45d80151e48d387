"""Rigid-body model of the planar dual-arm robot (eq. 12, 17; DESIGN §3).

Convention A: q1, q3 are absolute link-1 angles from +x (counter-clockwise),
q2, q4 relative elbow angles; x right, y up, gravity along -y. Arm 1 = joints
(q1, q2) = indexes (0, 1) from ``base1``; arm 2 = (q3, q4) = (2, 3) from
``base2``. Per arm, with links (1, 2) standing for (1, 2) or (3, 4)::

    A = I1 + I2 + m1 k1^2 + m2 (l1^2 + k2^2),  B = m2 l1 k2,  D = I2 + m2 k2^2
    M = [[A + 2B cos qb, D + B cos qb], [D + B cos qb, D]]
    C = B sin qb [[-qd_b, -(qd_a + qd_b)], [qd_a, 0]]
    G = g [(m1 k1 + m2 l1) cos qa + m2 k2 cos(qa + qb), m2 k2 cos(qa + qb)]

M, C, G are block-diagonal over the arms and Mdot - 2C is skew-symmetric.

Object (DESIGN §3, mass split): each gripper carries m/2 as a point mass at
the tip of link 2, which adds (m/2) J_i^T (J_i qdd + Jdot_i qd + g y_hat) to
the left-hand side, i.e. M += (m/2) J^T J, C += (m/2) J^T Jdot,
G += (m/2) g J^T y_hat. The blocks stay diagonal (gripper i moves with arm i
only) and Mdot - 2C stays skew.

Potential energy is measured from the world line y = 0 (the frame of
``base1``/``base2``; the bases sit at y = -3.5 mm), so V includes the base
heights; only its gradient G enters the dynamics.

Speed: the hot functions are ``numba.njit(cache=True)`` kernels over plain
float64 arrays and the packed parameter vector ``P = pack(robot)``; they write
into caller-provided ``out`` arrays. :class:`DualArmModel` is the validated,
allocating API for everything else. The kernels and the API over them stay
one module (past 500 lines): each API method is the kernel's checked twin.

Packed parameter layout (float64, length :data:`P_SIZE` = 22)::

    P[0:4]   m1..m4   link masses [kg]            (P_M)
    P[4:8]   l1..l4   link lengths [m]            (P_L)
    P[8:12]  I1..I4   inertias about the COM      (P_I)
    P[12:16] k1..k4   joint-to-COM distances [m]  (P_K)
    P[16]    g        gravity [m/s^2], along -y   (P_G)
    P[17:19] base1 x, y [m]                       (P_BASE1)
    P[19:21] base2 x, y [m]                       (P_BASE2)
    P[21]    object mass m [kg] (m/2 per gripper) (P_OBJ_MASS)
"""
from __future__ import annotations

from math import cos, sin
from typing import NamedTuple

import numba
import numpy as np

from . import validate as v
from .errors import DomainError
from .params import RobotParams

__all__ = [
    "P_M", "P_L", "P_I", "P_K", "P_G", "P_BASE1", "P_BASE2", "P_OBJ_MASS", "P_SIZE",
    "pack", "mass_matrix", "coriolis_matrix", "gravity", "dynamics_terms",
    "dynamics_terms_full", "add_object_terms", "mass_matrix_dot", "add_object_mass_matrix_dot",
    "kinetic_energy", "potential_energy", "object_energy", "mass_matrix_inverse",
    "forward_dynamics", "inverse_dynamics", "Energy", "DualArmModel",
]

P_M, P_L, P_I, P_K = 0, 4, 8, 12
P_G = 16
P_BASE1, P_BASE2 = 17, 19
P_OBJ_MASS = 21
P_SIZE = 22


def pack(robot: RobotParams, *, object_mass: float | None = None) -> np.ndarray:
    """The packed parameter vector of ``robot`` (layout in the module docstring).

    ``object_mass`` overrides ``robot.object_mass`` (e.g. an estimate m_hat).
    """
    if not isinstance(robot, RobotParams):
        raise TypeError(f"robot must be a RobotParams, got {type(robot).__name__}")
    mo = robot.object_mass if object_mass is None else v.in_range("object_mass", object_mass, 0.0, None)
    P = np.empty(P_SIZE)
    P[P_M:P_M + 4] = robot.m
    P[P_L:P_L + 4] = robot.l
    P[P_I:P_I + 4] = robot.I
    P[P_K:P_K + 4] = robot.k
    P[P_G] = robot.g
    P[P_BASE1:P_BASE1 + 2] = robot.base1
    P[P_BASE2:P_BASE2 + 2] = robot.base2
    P[P_OBJ_MASS] = mo
    return P


# --------------------------------------------------------------------------
# Per-arm scalar building blocks (tuples of floats: no allocation in kernels).
# --------------------------------------------------------------------------

@numba.njit(cache=True)
def _arm_trig(qa, qb):
    """(cos qa, sin qa, cos qb, sin qb, cos(qa+qb), sin(qa+qb)); four libm calls, not six."""
    ca, sa, cb, sb = cos(qa), sin(qa), cos(qb), sin(qb)
    return ca, sa, cb, sb, ca * cb - sa * sb, sa * cb + ca * sb


@numba.njit(cache=True)
def _rigid_t(P, a, tr, qda, qdb):
    """(m11, m12, m22, c11, c12, c21, c22, g1, g2) of arm ``a`` (0 or 1) from ``_arm_trig``."""
    i = 2 * a
    ca, _, cb, sb, c12, _ = tr
    m1, m2 = P[P_M + i], P[P_M + i + 1]
    l1 = P[P_L + i]
    k1, k2 = P[P_K + i], P[P_K + i + 1]
    A = P[P_I + i] + P[P_I + i + 1] + m1 * k1 * k1 + m2 * (l1 * l1 + k2 * k2)
    B = m2 * l1 * k2
    D = P[P_I + i + 1] + m2 * k2 * k2
    h = B * sb
    g2 = P[P_G] * m2 * k2 * c12
    g1 = P[P_G] * (m1 * k1 + m2 * l1) * ca + g2
    return (A + 2.0 * B * cb, D + B * cb, D,
            -h * qdb, -h * (qda + qdb), h * qda, 0.0,
            g1, g2)


@numba.njit(cache=True)
def _jac_t(P, a, tr, qda, qdb):
    """(J11, J12, J21, J22, Jd11, Jd12, Jd21, Jd22) of gripper ``a`` w.r.t. (qa, qb)."""
    l1, l2 = P[P_L + 2 * a], P[P_L + 2 * a + 1]
    c1, s1, _, _, c12, s12 = tr
    w1, w12 = qda, qda + qdb
    return (-l1 * s1 - l2 * s12, -l2 * s12, l1 * c1 + l2 * c12, l2 * c12,
            -l1 * c1 * w1 - l2 * c12 * w12, -l2 * c12 * w12,
            -l1 * s1 * w1 - l2 * s12 * w12, -l2 * s12 * w12)


@numba.njit(cache=True)
def _object_t(P, a, tr, qda, qdb):
    """Point mass m/2 at gripper ``a``: (M, C, G) increments as in ``_rigid_t``."""
    mo = 0.5 * P[P_OBJ_MASS]
    j11, j12, j21, j22, d11, d12, d21, d22 = _jac_t(P, a, tr, qda, qdb)
    mg = mo * P[P_G]
    return (mo * (j11 * j11 + j21 * j21), mo * (j11 * j12 + j21 * j22), mo * (j12 * j12 + j22 * j22),
            mo * (j11 * d11 + j21 * d21), mo * (j11 * d12 + j21 * d22),
            mo * (j12 * d11 + j22 * d21), mo * (j12 * d12 + j22 * d22),
            mg * j21, mg * j22)


@numba.njit(cache=True)
def _arm_rigid(P, a, qa, qb, qda, qdb):
    return _rigid_t(P, a, _arm_trig(qa, qb), qda, qdb)


@numba.njit(cache=True)
def _arm_jac(P, a, qa, qb, qda, qdb):
    return _jac_t(P, a, _arm_trig(qa, qb), qda, qdb)


@numba.njit(cache=True)
def _arm_object(P, a, qa, qb, qda, qdb):
    return _object_t(P, a, _arm_trig(qa, qb), qda, qdb)


@numba.njit(cache=True)
def _plus(t, o):
    return (t[0] + o[0], t[1] + o[1], t[2] + o[2], t[3] + o[3], t[4] + o[4],
            t[5] + o[5], t[6] + o[6], t[7] + o[7], t[8] + o[8])


# The kernels below spell out "trig, rigid, (+ object)" per arm instead of calling
# one per-arm helper with a branch: LLVM does not inline such a helper across the
# cached modules and the call costs ~2.5x the whole kernel (measured, 110 vs 280 ns).


@numba.njit(cache=True)
def _zero_off_blocks(out):
    for r in range(2):
        for c in range(2, 4):
            out[r, c] = 0.0
            out[c, r] = 0.0


@numba.njit(cache=True)
def _put(out, i, x11, x12, x21, x22):
    out[i, i] = x11
    out[i, i + 1] = x12
    out[i + 1, i] = x21
    out[i + 1, i + 1] = x22


# --------------------------------------------------------------------------
# Public kernels. q, qd: float64 (4,); matrices (4, 4); vectors (4,).
# --------------------------------------------------------------------------

@numba.njit(cache=True)
def dynamics_terms_full(P, q, qd, attached, M_out, C_out, G_out):
    """M, C, G into the out arrays; with the object's point masses when ``attached``."""
    _zero_off_blocks(M_out)
    _zero_off_blocks(C_out)
    for a in range(2):
        i = 2 * a
        tr = _arm_trig(q[i], q[i + 1])
        t = _rigid_t(P, a, tr, qd[i], qd[i + 1])
        if attached:
            t = _plus(t, _object_t(P, a, tr, qd[i], qd[i + 1]))
        m11, m12, m22, c11, c12, c21, c22, g1, g2 = t
        _put(M_out, i, m11, m12, m12, m22)
        _put(C_out, i, c11, c12, c21, c22)
        G_out[i] = g1
        G_out[i + 1] = g2


@numba.njit(cache=True)
def dynamics_terms(P, q, qd, M_out, C_out, G_out):
    """Rigid-body M(q), C(q, qd), G(q) (eq. 17) into the out arrays, fused."""
    _zero_off_blocks(M_out)
    _zero_off_blocks(C_out)
    for a in range(2):
        i = 2 * a
        m11, m12, m22, c11, c12, c21, c22, g1, g2 = _arm_rigid(P, a, q[i], q[i + 1], qd[i], qd[i + 1])
        _put(M_out, i, m11, m12, m12, m22)
        _put(C_out, i, c11, c12, c21, c22)
        G_out[i] = g1
        G_out[i + 1] = g2


@numba.njit(cache=True)
def add_object_terms(P, q, qd, M, C, G):
    """Add the object's (m/2) J^T J, (m/2) J^T Jdot, (m/2) g J^T y_hat in place."""
    for a in range(2):
        i = 2 * a
        m11, m12, m22, c11, c12, c21, c22, g1, g2 = _arm_object(P, a, q[i], q[i + 1], qd[i], qd[i + 1])
        M[i, i] += m11
        M[i, i + 1] += m12
        M[i + 1, i] += m12
        M[i + 1, i + 1] += m22
        C[i, i] += c11
        C[i, i + 1] += c12
        C[i + 1, i] += c21
        C[i + 1, i + 1] += c22
        G[i] += g1
        G[i + 1] += g2


@numba.njit(cache=True)
def mass_matrix(P, q, out):
    """Rigid-body M(q) into ``out`` (4, 4); returns ``out``."""
    _zero_off_blocks(out)
    for a in range(2):
        i = 2 * a
        m11, m12, m22, _, _, _, _, _, _ = _arm_rigid(P, a, q[i], q[i + 1], 0.0, 0.0)
        _put(out, i, m11, m12, m12, m22)
    return out


@numba.njit(cache=True)
def coriolis_matrix(P, q, qd, out):
    """Rigid-body C(q, qd) into ``out`` (4, 4); returns ``out``."""
    _zero_off_blocks(out)
    for a in range(2):
        i = 2 * a
        _, _, _, c11, c12, c21, c22, _, _ = _arm_rigid(P, a, q[i], q[i + 1], qd[i], qd[i + 1])
        _put(out, i, c11, c12, c21, c22)
    return out


@numba.njit(cache=True)
def gravity(P, q, out):
    """Rigid-body G(q) = dV/dq into ``out`` (4,); returns ``out``."""
    for a in range(2):
        i = 2 * a
        t = _arm_rigid(P, a, q[i], q[i + 1], 0.0, 0.0)
        out[i] = t[7]
        out[i + 1] = t[8]
    return out


@numba.njit(cache=True)
def mass_matrix_dot(P, q, qd, out):
    """Analytic dM/dt of the rigid body: -B sin qb qd_b [[2, 1], [1, 0]] per arm."""
    _zero_off_blocks(out)
    for a in range(2):
        i = 2 * a
        m2, l1, k2 = P[P_M + i + 1], P[P_L + i], P[P_K + i + 1]
        h = -m2 * l1 * k2 * sin(q[i + 1]) * qd[i + 1]
        _put(out, i, 2.0 * h, h, h, 0.0)
    return out


@numba.njit(cache=True)
def add_object_mass_matrix_dot(P, q, qd, out):
    """Add the object's d/dt[(m/2) J^T J] = C_obj + C_obj^T to ``out`` in place."""
    for a in range(2):
        i = 2 * a
        _, _, _, c11, c12, c21, c22, _, _ = _arm_object(P, a, q[i], q[i + 1], qd[i], qd[i + 1])
        out[i, i] += 2.0 * c11
        out[i, i + 1] += c12 + c21
        out[i + 1, i] += c12 + c21
        out[i + 1, i + 1] += 2.0 * c22
    return out


@numba.njit(cache=True)
def kinetic_energy(P, q, qd):
    """Rigid-body kinetic energy 1/2 qd^T M(q) qd [J]."""
    e = 0.0
    for a in range(2):
        i = 2 * a
        m11, m12, m22, _, _, _, _, _, _ = _arm_rigid(P, a, q[i], q[i + 1], 0.0, 0.0)
        x, y = qd[i], qd[i + 1]
        e += 0.5 * (m11 * x * x + 2.0 * m12 * x * y + m22 * y * y)
    return e


@numba.njit(cache=True)
def potential_energy(P, q):
    """Rigid-body potential energy [J], zero at world y = 0 (base heights included)."""
    e = 0.0
    for a in range(2):
        i = 2 * a
        m1, m2 = P[P_M + i], P[P_M + i + 1]
        l1, k1, k2 = P[P_L + i], P[P_K + i], P[P_K + i + 1]
        by = P[P_BASE1 + 2 * a + 1]
        e += P[P_G] * ((m1 + m2) * by + (m1 * k1 + m2 * l1) * sin(q[i]) + m2 * k2 * sin(q[i] + q[i + 1]))
    return e


@numba.njit(cache=True)
def object_energy(P, q, qd):
    """(kinetic, potential) of the two m/2 point masses at the grippers [J]."""
    mo = 0.5 * P[P_OBJ_MASS]
    ke = 0.0
    pe = 0.0
    for a in range(2):
        i = 2 * a
        j11, j12, j21, j22, _, _, _, _ = _arm_jac(P, a, q[i], q[i + 1], qd[i], qd[i + 1])
        vx = j11 * qd[i] + j12 * qd[i + 1]
        vy = j21 * qd[i] + j22 * qd[i + 1]
        ke += 0.5 * mo * (vx * vx + vy * vy)
        y = (P[P_BASE1 + 2 * a + 1] + P[P_L + i] * sin(q[i]) + P[P_L + i + 1] * sin(q[i] + q[i + 1]))
        pe += mo * P[P_G] * y
    return ke, pe


@numba.njit(cache=True)
def mass_matrix_inverse(P, q, attached, out):
    """M(q)^-1 (block-wise 2x2 closed form) into ``out`` (4, 4); returns ``out``."""
    _zero_off_blocks(out)
    for a in range(2):
        i = 2 * a
        tr = _arm_trig(q[i], q[i + 1])
        t = _rigid_t(P, a, tr, 0.0, 0.0)
        if attached:
            t = _plus(t, _object_t(P, a, tr, 0.0, 0.0))
        m11, m12, m22 = t[0], t[1], t[2]
        det = m11 * m22 - m12 * m12
        _put(out, i, m22 / det, -m12 / det, -m12 / det, m11 / det)
    return out


@numba.njit(cache=True)
def forward_dynamics(P, q, qd, tau, attached, qdd_out):
    """qdd = M^-1 (tau - C qd - G) (eq. 21 with U folded into ``tau``); returns ``qdd_out``."""
    for a in range(2):
        i = 2 * a
        tr = _arm_trig(q[i], q[i + 1])
        t = _rigid_t(P, a, tr, qd[i], qd[i + 1])
        if attached:
            t = _plus(t, _object_t(P, a, tr, qd[i], qd[i + 1]))
        m11, m12, m22, c11, c12, c21, c22, g1, g2 = t
        r1 = tau[i] - c11 * qd[i] - c12 * qd[i + 1] - g1
        r2 = tau[i + 1] - c21 * qd[i] - c22 * qd[i + 1] - g2
        det = m11 * m22 - m12 * m12
        qdd_out[i] = (m22 * r1 - m12 * r2) / det
        qdd_out[i + 1] = (m11 * r2 - m12 * r1) / det
    return qdd_out


@numba.njit(cache=True)
def inverse_dynamics(P, q, qd, qdd, attached, tau_out):
    """tau = M qdd + C qd + G (eq. 17 with U = 0); returns ``tau_out``."""
    for a in range(2):
        i = 2 * a
        tr = _arm_trig(q[i], q[i + 1])
        t = _rigid_t(P, a, tr, qd[i], qd[i + 1])
        if attached:
            t = _plus(t, _object_t(P, a, tr, qd[i], qd[i + 1]))
        m11, m12, m22, c11, c12, c21, c22, g1, g2 = t
        tau_out[i] = m11 * qdd[i] + m12 * qdd[i + 1] + c11 * qd[i] + c12 * qd[i + 1] + g1
        tau_out[i + 1] = m12 * qdd[i] + m22 * qdd[i + 1] + c21 * qd[i] + c22 * qd[i + 1] + g2
    return tau_out


# --------------------------------------------------------------------------
# Validated Python API.
# --------------------------------------------------------------------------

class Energy(NamedTuple):
    kinetic: float     # [J]
    potential: float   # [J], zero at world y = 0

    @property
    def total(self) -> float:
        return self.kinetic + self.potential

    def __float__(self) -> float:
        """``float(energy)`` is the total [J]."""
        return self.total


def joint_vector(name: str, value) -> np.ndarray:
    """A fresh, writable, C-contiguous float64 (4,) copy of a finite joint vector."""
    return np.array(v.finite_array(name, value, (4,)), dtype=np.float64, order="C")


_F64 = np.dtype(np.float64)


def _ready(x) -> bool:
    """Already what the kernels take (float64, (4,), C-contiguous, writable): no copy needed."""
    return (type(x) is np.ndarray and x.dtype is _F64 and x.shape == (4,)
            and x.flags.c_contiguous and x.flags.writeable)


@numba.njit(cache=True)
def _finite4(x):
    return (np.isfinite(x[0]) and np.isfinite(x[1]) and np.isfinite(x[2]) and np.isfinite(x[3]))


@numba.njit(cache=True)
def _terms_checked(P, q, qd, attached, M_out, C_out, G_out):
    if not (_finite4(q) and _finite4(qd)):
        return False
    dynamics_terms_full(P, q, qd, attached, M_out, C_out, G_out)
    return True


@numba.njit(cache=True)
def _forward_checked(P, q, qd, tau, attached, qdd_out):
    if not (_finite4(q) and _finite4(qd) and _finite4(tau)):
        return False
    forward_dynamics(P, q, qd, tau, attached, qdd_out)
    return True


def _flag(name: str, value) -> bool:
    if value is True or value is False:
        return value
    if not isinstance(value, (bool, np.bool_)):
        raise DomainError(f"{name} must be True or False, got {value!r}")
    return bool(value)


class DualArmModel:
    """Validated M, C, G, energies and dynamics of the dual-arm robot.

    Every vector argument must be finite with shape (4,) (joint order q1..q4);
    otherwise a :class:`DimensionError` / :class:`DomainError` names it.
    ``with_object=True`` adds the object's two m/2 point masses at the
    grippers. Each call allocates its result; hot loops should call the
    kernels with :attr:`P` and preallocated arrays instead.
    """

    def __init__(self, robot: RobotParams, *, object_mass: float | None = None) -> None:
        self.robot = robot
        self._P = pack(robot, object_mass=object_mass)

    @property
    def P(self) -> np.ndarray:
        """A copy of the packed parameter vector, for the kernels."""
        return self._P.copy()

    def terms(self, q, qd, with_object: bool = False):
        """(M (4,4), C (4,4), G (4,)) at (q, qd).

        Fast path (~2.5 us instead of ~15): float64 (4,) writable arrays are
        used without a copy and checked finite inside the kernel.
        """
        attached = _flag("with_object", with_object)
        if not (_ready(q) and _ready(qd)):
            q, qd = joint_vector("q", q), joint_vector("qd", qd)
        M, C, G = np.empty((4, 4)), np.empty((4, 4)), np.empty(4)
        if not _terms_checked(self._P, q, qd, attached, M, C, G):
            joint_vector("q", q), joint_vector("qd", qd)     # raises, naming the argument
        return M, C, G

    def mass_matrix(self, q, with_object: bool = False) -> np.ndarray:
        return self.terms(q, np.zeros(4), with_object)[0]

    def coriolis(self, q, qd, with_object: bool = False) -> np.ndarray:
        return self.terms(q, qd, with_object)[1]

    def gravity(self, q, with_object: bool = False) -> np.ndarray:
        return self.terms(q, np.zeros(4), with_object)[2]

    def mass_matrix_dot(self, q, qd, with_object: bool = False) -> np.ndarray:
        q, qd = joint_vector("q", q), joint_vector("qd", qd)
        out = mass_matrix_dot(self._P, q, qd, np.empty((4, 4)))
        if _flag("with_object", with_object):
            add_object_mass_matrix_dot(self._P, q, qd, out)
        return out

    def mass_matrix_inverse(self, q, with_object: bool = False) -> np.ndarray:
        return mass_matrix_inverse(self._P, joint_vector("q", q), _flag("with_object", with_object),
                                   np.empty((4, 4)))

    def energy(self, q, qd, with_object: bool = False) -> Energy:
        q, qd = joint_vector("q", q), joint_vector("qd", qd)
        ke, pe = kinetic_energy(self._P, q, qd), potential_energy(self._P, q)
        if _flag("with_object", with_object):
            ok, op = object_energy(self._P, q, qd)
            ke, pe = ke + ok, pe + op
        return Energy(float(ke), float(pe))

    def forward_dynamics(self, q, qd, tau, with_object: bool = False) -> np.ndarray:
        """qdd of M qdd + C qd + G = tau (tau: every generalised force, U included).

        Same fast path as :meth:`terms`.
        """
        attached = _flag("with_object", with_object)
        if not (_ready(q) and _ready(qd) and _ready(tau)):
            q, qd, tau = joint_vector("q", q), joint_vector("qd", qd), joint_vector("tau", tau)
        out = np.empty(4)
        if not _forward_checked(self._P, q, qd, tau, attached, out):
            joint_vector("q", q), joint_vector("qd", qd), joint_vector("tau", tau)
        return out

    def inverse_dynamics(self, q, qd, qdd, with_object: bool = False) -> np.ndarray:
        return inverse_dynamics(self._P, joint_vector("q", q), joint_vector("qd", qd),
                                joint_vector("qdd", qdd), _flag("with_object", with_object), np.empty(4))
