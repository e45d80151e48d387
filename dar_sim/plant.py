"""The fractional-order dual-arm plant, eq. 12-21 of Tuan & Ha (2024).

    M(q) q̈ + C(q, q̇) q̇ + G(q) = T_applied + D(t) − B(D^η q) D^η q + J^T F

* friction (eq. 13-15): B(z) z = b |z|^μ z with z = D^η q (Caputo), the
  viscoelastic term computed as z = I^{1−η} q̇;
* the gripped object (mass m, held from ``attach_time``: the start of phase 2,
  i.e. the end of the grasp hold, 3 s in the paper scenario): each gripper
  carries m/2 as a point mass, J^T F = −(m/2) J_i^T (p̈_i + g ŷ) — exact for
  that model and energy-consistent (DESIGN §3);
* a bounded disturbance D(t) = A sin(2π f t) per joint;
* actuator faults enter through ``T_applied`` (:mod:`dar_sim.faults`);
* plant parameters may differ from the controller's nominal ones.

Integrator: implicit trapezoid rule on (q, q̇) with the fractional term by
the product-trapezoid rule (Garrappa's FDE_PI2_Im, SOE history), i.e. one
implicit system per step solved by fixed-point iteration (contraction factor
~h·|∂a/∂q̇|/2 ≈ 1e-3 at h = 1 ms; iterations stop at a relative change of
1e-13 or after 8). Order 2 in h; the applied torque is held constant over
the step (zero-order hold, as from a digital controller). Energy drift with
no friction and no torque: docs/plant.md.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numba
import numpy as np

from dar_control import validate as v
from dar_control.errors import ConfigError, DomainError
from dar_control.fractional import FractionalIntegralBank
from dar_control._soe import integral_affine, integral_tick
from dar_control.model import DualArmModel, forward_dynamics
from dar_control.params import N_JOINTS, FrictionParams, RobotParams, deep_update


@dataclass(frozen=True)
class Disturbance:
    """D(t) = amplitude sin(2π frequency t), per joint [N m, Hz]."""

    amplitude: np.ndarray = field(default_factory=lambda: np.zeros(N_JOINTS))
    frequency: np.ndarray = field(default_factory=lambda: np.ones(N_JOINTS))

    def __post_init__(self) -> None:
        object.__setattr__(self, "amplitude", v.finite_array("disturbance.amplitude", self.amplitude, (N_JOINTS,)))
        object.__setattr__(self, "frequency", v.finite_array("disturbance.frequency", self.frequency, (N_JOINTS,)))
        if np.any(self.frequency < 0):
            raise ConfigError("disturbance.frequency must be >= 0 Hz")

    def __call__(self, t: float) -> np.ndarray:
        return self.amplitude * np.sin(2.0 * math.pi * self.frequency * t)


@dataclass(frozen=True)
class PlantConfig:
    """Everything the plant knows and the controller does not."""

    robot: RobotParams
    friction: FrictionParams
    disturbance: Disturbance = field(default_factory=Disturbance)
    attach_time: float | None = None     # object held from this time [s]; None: never
    dt: float = 1e-3
    horizon: float = 1e5

    @classmethod
    def from_scenario(cls, scenario: Mapping[str, Any], attach_time: float | None,
                      dt: float | None = None) -> "PlantConfig":
        """The plant of a scenario. A ``plant:`` mapping overrides robot /
        friction values for the plant only (parametric uncertainty)."""
        plant = scenario.get("plant", {}) or {}
        unknown = sorted(set(plant) - {"robot", "friction"})
        if unknown:
            raise ConfigError(f"plant has unknown key(s) {unknown}; allowed ['friction', 'robot']")
        robot = RobotParams.from_dict(deep_update(scenario["robot"], plant.get("robot", {})))
        friction = FrictionParams.from_dict(deep_update(scenario["friction"], plant.get("friction", {})))
        dist = scenario.get("disturbance") or {}
        return cls(robot=robot, friction=friction,
                   disturbance=Disturbance(**dist) if dist else Disturbance(),
                   attach_time=attach_time,
                   dt=scenario.get("sim", {}).get("dt", 1e-3) if dt is None else dt)


class DualArmPlant:
    """Simulated robot. ``step(torque, dt)`` advances the state by ``dt``.

    The state (q, q̇, z = D^η q, t) is explicit; ``step`` is the only mutator,
    one compiled kernel (:func:`_plant_step`) per call.
    """

    MAX_ITER = 8
    TOL = 1e-13

    def __init__(self, config: PlantConfig):
        self.config = config
        self.model = DualArmModel(config.robot)
        fr = config.friction
        self._P = self.model.P
        self._b = np.array(fr.b, dtype=float)
        self._mu = np.array(fr.mu, dtype=float)
        self._amp = np.array(config.disturbance.amplitude, dtype=float)
        self._w = 2.0 * math.pi * np.array(config.disturbance.frequency, dtype=float)
        self._fr = np.vstack([self._b, self._mu, self._amp, self._w])   # rows b, mu, D amplitude, D rad/s
        self._x = np.zeros((4, N_JOINTS))                               # rows q, qdot, z, qddot
        self._z_op = FractionalIntegralBank(np.full(N_JOINTS, 1.0 - fr.eta), config.dt, horizon=config.horizon)
        self._work = np.zeros((8, N_JOINTS))
        self.reset()

    def reset(self, q0=None, qdot0=None) -> None:
        self.t = 0.0
        x = self._x
        x.fill(0.0)
        x[0] = self.config.robot.q0 if q0 is None else v.finite_array("q0", q0, (N_JOINTS,))
        if qdot0 is not None:
            x[1] = v.finite_array("qdot0", qdot0, (N_JOINTS,))
        # views: the kernel updates them in place
        self.q, self.qdot, self.z, self.qddot = x[0], x[1], x[2], x[3]   # z = D^η q (Caputo: 0 at t = 0)
        self._k = self._z_op.kernel_arrays(self.config.dt, True)
        self._k[-1][:] = self.qdot
        self._dt_k = self.config.dt
        self.qddot_start = self._work[0]           # acceleration at the start of the last step
        self._work.fill(0.0)
        self.iterations = 0                        # fixed-point iterations of the last step

    @property
    def holding(self) -> bool:
        at = self.config.attach_time
        return at is not None and self.t >= at - 1e-12

    def friction(self, z: np.ndarray) -> np.ndarray:
        """B(z) z of eq. 15 [N m]."""
        return self._b * np.abs(z) ** self._mu * z

    def disturbance(self, t: float) -> np.ndarray:
        return self._amp * np.sin(self._w * t)

    def step(self, torque, dt: float | None = None) -> None:
        """Advance by ``dt`` [s] with ``torque`` (4,) [N m] held constant."""
        dt = self.config.dt if dt is None else float(dt)
        if dt != self._dt_k:
            if not dt > 0.0 or not math.isfinite(dt):
                raise DomainError(f"dt = {dt!r} is out of range; allowed (0, inf) s")
            self._k = self._z_op.kernel_arrays(dt, False)   # decay factors follow the step size
            self._dt_k = dt
        if not (type(torque) is np.ndarray and torque.shape == (N_JOINTS,) and torque.dtype == np.float64):
            torque = v.finite_array("torque", torque, (N_JOINTS,))
        at = self.config.attach_time
        holding = at is not None and self.t >= at - 1e-12
        Y, E, WA, WB, yp = self._k
        it = _plant_step(self._P, holding, self._fr, self.t, dt, torque, self._x, Y, E, WA, WB, yp,
                         self._work, self.MAX_ITER, self.TOL)
        if it == -2:
            v.finite_array("torque", torque, (N_JOINTS,))
        self.t += dt
        self.iterations = it
        if it < 0:
            raise DomainError(f"plant state diverged at t = {self.t:.3f} s (q = {self.q.tolist()})")

    def warm_up(self) -> None:
        """Load (or compile) the step kernels on a throw-away twin (both the
        nominal and a changed step size); this plant's state is untouched."""
        twin = DualArmPlant(self.config)
        for dt in (self.config.dt, 0.9 * self.config.dt):
            twin.step(np.zeros(N_JOINTS), dt)

    def energy(self) -> float:
        """Kinetic + potential energy [J] (object included while held)."""
        return float(self.model.energy(self.q, self.qdot, with_object=self.holding))


@numba.njit(cache=True)
def _accel(P, attached, fr, t, tau, q, v, z, u, out):
    for i in range(q.shape[0]):
        zi = z[i]
        u[i] = tau[i] + fr[2, i] * math.sin(fr[3, i] * t) - fr[0, i] * abs(zi) ** fr[1, i] * zi
    forward_dynamics(P, q, v, u, attached, out)


@numba.njit(cache=True)
def _plant_step(P, attached, fr, t0, dt, tau, x, Y, E, WA, WB, yp, work, max_iter, tol):
    """One implicit-trapezoid step; updates x = (q, v, z, qdd), Y, yp in place.

    Returns the number of fixed-point iterations, -1 if the state is not
    finite, -2 (nothing changed) if the torque is not finite.
    """
    q, v, z, qdd = x[0], x[1], x[2], x[3]
    n = q.shape[0]
    for i in range(n):
        if not math.isfinite(tau[i]):
            return -2
    a0, a1, q1, v1, z1, hist, gain, u = work[0], work[1], work[2], work[3], work[4], work[5], work[6], work[7]
    _accel(P, attached, fr, t0, tau, q, v, z, u, a0)
    integral_affine(Y, E, WA, WB, yp, hist, gain)       # z1 = hist + gain * v1 (product trapezoid)
    for i in range(n):
        v1[i] = v[i] + dt * a0[i]
    t1 = t0 + dt
    it = 0
    while it < max_iter:
        it += 1
        for i in range(n):
            q1[i] = q[i] + 0.5 * dt * (v[i] + v1[i])
            z1[i] = hist[i] + gain[i] * v1[i]
        _accel(P, attached, fr, t1, tau, q1, v1, z1, u, a1)
        change = 0.0
        scale = 1.0
        for i in range(n):
            vn = v[i] + 0.5 * dt * (a0[i] + a1[i])
            change = max(change, abs(vn - v1[i]))
            scale = max(scale, abs(vn))
            v1[i] = vn
        if change <= tol * scale:
            break
    for i in range(n):
        q[i] = q[i] + 0.5 * dt * (v[i] + v1[i])
        v[i] = v1[i]
        qdd[i] = a1[i]
    integral_tick(Y, E, WA, WB, v1, yp, z)
    for i in range(n):
        yp[i] = v1[i]
        if not (math.isfinite(q[i]) and math.isfinite(v[i])):
            return -1
    return it
