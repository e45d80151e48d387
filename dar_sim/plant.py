"""The fractional-order dual-arm plant, eq. 12-21 of Tuan & Ha (2024).

    M(q) q̈ + C(q, q̇) q̇ + G(q) = T_applied + D(t) − B(D^η q) D^η q + J^T F

* friction (eq. 13-15): B(z) z = b |z|^μ z with z = D^η q (Caputo), the
  viscoelastic term computed as z = I^{1−η} q̇;
* the gripped object (mass m, held from the end of phase 1): each gripper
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

import numpy as np

from dar_control import validate as v
from dar_control.errors import ConfigError, DomainError
from dar_control.fractional import FractionalIntegralBank
from dar_control.model import DualArmModel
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
    """Simulated robot. ``step(torque, dt)`` advances the state by ``dt``."""

    MAX_ITER = 8
    TOL = 1e-13

    def __init__(self, config: PlantConfig):
        self.config = config
        self.model = DualArmModel(config.robot)
        fr = config.friction
        self._b = np.array(fr.b)
        self._mu = np.array(fr.mu)
        self._z_op = FractionalIntegralBank(np.full(N_JOINTS, 1.0 - fr.eta), config.dt, horizon=config.horizon)
        self.reset()

    def reset(self, q0=None, qdot0=None) -> None:
        self.t = 0.0
        self.q = np.array(self.config.robot.q0 if q0 is None else v.finite_array("q0", q0, (N_JOINTS,)))
        self.qdot = np.zeros(N_JOINTS) if qdot0 is None else v.finite_array("qdot0", qdot0, (N_JOINTS,))
        self._z_op.reset()
        self.z = self._z_op.step(self.qdot)        # D^η q at t = 0 (= 0)
        self.qddot = np.zeros(N_JOINTS)            # acceleration at the end of the last step

    @property
    def holding(self) -> bool:
        at = self.config.attach_time
        return at is not None and self.t >= at - 1e-12

    def friction(self, z: np.ndarray) -> np.ndarray:
        """B(z) z of eq. 15 [N m]."""
        return self._b * np.abs(z) ** self._mu * z

    def _accel(self, q, qd, z, tau, t, holding):
        M, C, G = self.model.terms(q, qd, with_object=holding)
        u = self.config.disturbance(t) - self.friction(z)
        return np.linalg.solve(M, tau + u - C @ qd - G)

    def step(self, torque, dt: float | None = None) -> None:
        """Advance by ``dt`` [s] with ``torque`` (4,) [N m] held constant."""
        dt = self.config.dt if dt is None else float(dt)
        if not dt > 0.0 or not math.isfinite(dt):
            raise DomainError(f"dt = {dt!r} is out of range; allowed (0, inf) s")
        tau = v.finite_array("torque", torque, (N_JOINTS,))
        holding = self.holding
        q0, v0, t0 = self.q, self.qdot, self.t
        t1 = t0 + dt
        a0 = self._accel(q0, v0, self.z, tau, t0, holding)
        # z1 = z_hist + c v1 : the product-trapezoid rule is affine in v1.
        z_hist = self._z_op.peek(np.zeros(N_JOINTS), dt=dt)
        c = self._z_op.peek(np.ones(N_JOINTS), dt=dt) - z_hist
        v1 = v0 + dt * a0
        for _ in range(self.MAX_ITER):
            q1 = q0 + 0.5 * dt * (v0 + v1)
            a1 = self._accel(q1, v1, z_hist + c * v1, tau, t1, holding)
            v_new = v0 + 0.5 * dt * (a0 + a1)
            done = np.max(np.abs(v_new - v1)) <= self.TOL * (1.0 + np.max(np.abs(v_new)))
            v1 = v_new
            if done:
                break
        self.q = q0 + 0.5 * dt * (v0 + v1)
        self.qdot = v1
        self.z = self._z_op.step(v1, dt=dt)
        self.qddot = a1
        self.t = t1
        if not np.all(np.isfinite(self.q)):
            raise DomainError(f"plant state diverged at t = {t1:.3f} s (q = {self.q.tolist()})")

    def energy(self) -> float:
        """Kinetic + potential energy [J] (object included while held)."""
        return float(self.model.energy(self.q, self.qdot, with_object=self.holding))
