"""The offline simulation: a plain loop over the core objects, no ROS.

One tick k (t_k = k dt), in the order the ROS graph runs it in lockstep:

1. the sensor measures the plant state (q_k, q̇_k);
2. the controller computes T_k from it and the reference point at t_k;
3. the fault injector turns T_k into the applied torque;
4. the plant integrates over [t_k, t_k+1] with that torque held.

Every array of :class:`~dar_control.analysis.run.RunData` holds the values
at t_k (what the ROS topics carry with stamp t_k).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from dar_control.analysis.run import RunData
from dar_control.params import N_JOINTS

from .scenario import Scenario


@dataclass
class OfflineResult:
    run: RunData
    wall_time_s: float
    steps: int


def run_offline(scn: Scenario, *, progress: bool = False) -> OfflineResult:
    """Simulate ``scn`` for its duration; return the sampled run."""
    n = scn.steps
    dt = scn.dt
    t = np.arange(n) * dt
    q_ref, qd_ref, qdd_ref = scn.trajectory.sample_many(t)
    ctrl = scn.make_controller()
    plant = scn.make_plant()
    inj = scn.make_injector()
    sensor = scn.make_sensor()
    nominal = ctrl.model

    out = {k: np.zeros((n, N_JOINTS)) for k in
           ("q", "qdot", "torque_cmd", "torque_applied", "fault", "U_hat", "U_true", "s")}
    saturated = np.zeros((n, N_JOINTS), dtype=bool)
    bar = _progress(n, progress, scn.controller_config.name)
    t0 = time.perf_counter()
    for k in range(n):
        q, qdot = sensor.measure(plant.q, plant.qdot)
        tau = ctrl.step(q, qdot, q_ref[k], qd_ref[k], qdd_ref[k], dt)
        applied, added = inj.apply(t[k], q, qdot, tau)
        true_q, true_v = plant.q, plant.qdot
        plant.step(applied, dt)
        # U seen by the controller's nominal model: M q̈ + C q̇ + G − T (eq. 17),
        # with q̈ the mean acceleration over the step.
        acc = (plant.qdot - true_v) / dt
        M, C, G = nominal.terms(true_q, true_v)
        out["U_true"][k] = M @ acc + C @ true_v + G - tau
        out["q"][k] = q
        out["qdot"][k] = qdot
        out["torque_cmd"][k] = tau
        out["torque_applied"][k] = applied
        out["fault"][k] = added
        last = ctrl.last
        out["U_hat"][k] = last.U_hat
        out["s"][k] = last.s
        saturated[k] = last.saturated
        if bar is not None and k % 500 == 0:
            bar.update(min(500, n - k))
    wall = time.perf_counter() - t0
    if bar is not None:
        bar.close()
    run = RunData(t=t, q=out["q"], qdot=out["qdot"], q_ref=q_ref, qdot_ref=qd_ref, qddot_ref=qdd_ref,
                  torque_cmd=out["torque_cmd"], torque_applied=out["torque_applied"], fault=out["fault"],
                  U_hat=out["U_hat"], U_true=out["U_true"], s=out["s"], saturated=saturated,
                  segments=tuple(tuple(p) for p in scn.trajectory.phases),
                  fault_onsets=tuple(sorted({f.onset for f in scn.faults})),
                  meta=scn.describe())
    return OfflineResult(run=run, wall_time_s=wall, steps=n)


def _progress(total: int, enabled: bool, label: str):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=f"offline {label}", unit="step", leave=False)
