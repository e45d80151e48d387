"""The offline simulation: a plain loop over the core objects, no ROS.

One tick k (t_k = k dt), in the order the ROS graph runs it in lockstep:

1. the sensor measures the plant state (q_k, q̇_k) (its feedback filter given
   the torque commanded over the last step);
2. the controller computes T_k from it and the reference point at t_k;
3. the fault injector turns T_k into the applied torque;
4. the plant integrates over [t_k, t_k+1] with that torque held.

Every array of :class:`~dar_control.analysis.run.RunData` holds the values
at t_k (what the ROS topics carry with stamp t_k); ``q`` / ``qdot`` are the
arms' true state, so the metrics judge the arms, and with a simulated
encoder what the controller was given is ``q_measured`` / ``qdot_measured``.

The oracle controllers (``scheme{1,2}-oracle``, simulation only) are handed
the true lumped uncertainty one tick late: Û_k = U_{k−1} = M q̈_{k−1} +
C q̇_{k−1} + G − T_{k−1} (nominal model, the plant's true state and
acceleration; Û_0 = 0). U_k itself depends on q̈_k and so on T_k (the object's
inertia, a loss of effectiveness scales T_k): handing in U_k would be an
algebraic loop. One step late (1 ms) it is the upper bound an estimator
could reach; for a fault whose U is −ρ T the iteration T_k = T* + ρ T_{k−1}
converges only for ρ < 1 (a stuck or fully lost motor cannot be helped).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numba
import numpy as np

from dar_control.analysis.run import RunData
from dar_control.adaptation import ORACLE
from dar_control.model import inverse_dynamics
from dar_control.params import N_JOINTS

from .scenario import Scenario


@dataclass
class OfflineResult:
    run: RunData
    wall_time_s: float
    steps: int


def run_offline(scn: Scenario, *, progress: bool = False) -> OfflineResult:
    """Simulate ``scn`` for its duration; return the sampled run.

    ``U_true`` is the lumped uncertainty as the controller's nominal model
    sees it (eq. 17): M q̈ + C q̇ + G − T at each t_k, with the plant's true
    state and acceleration.
    """
    n = scn.steps
    dt = scn.dt
    t = np.arange(n) * dt
    q_ref, qd_ref, qdd_ref = scn.trajectory.sample_many(t)
    ctrl = scn.make_controller()
    plant = scn.make_plant()
    inj = scn.make_injector()
    sensor = scn.make_sensor()

    rec = np.zeros((11, n, N_JOINTS))
    (q_rec, qd_rec, tau_rec, app_rec, add_rec, uhat_rec, s_rec, sat_rec,
     qtrue_rec, vtrue_rec, acc_rec) = rec
    last = ctrl.last
    warm_up(scn)
    bar = _progress(n, progress, scn.controller_config.name)
    t0 = time.perf_counter()
    ideal = sensor.config.ideal
    oracle = scn.controller_config.adaptation == ORACLE
    P = ctrl.model.P
    u_prev, q_k, v_k = np.zeros(N_JOINTS), np.zeros(N_JOINTS), np.zeros(N_JOINTS)
    for k in range(n):
        qt, vt = plant.q, plant.qdot
        q, qdot = (qt, vt) if ideal else sensor.measure(qt, vt, torque=tau_rec[k - 1] if k else None)
        q_rec[k] = q
        qd_rec[k] = qdot
        if not ideal:                  # else the true state is what was recorded (copied once below)
            qtrue_rec[k] = qt
            vtrue_rec[k] = vt
        tau = ctrl.step(q, qdot, q_ref[k], qd_ref[k], qdd_ref[k], dt)
        tau_rec[k] = tau
        uhat_rec[k] = last.U_hat
        s_rec[k] = last.s
        sat_rec[k] = last.saturated
        applied, added = inj.apply(t[k], q, qdot, tau)
        app_rec[k] = applied
        add_rec[k] = added
        if oracle:
            q_k[:], v_k[:] = qt, vt
        plant.step(applied, dt)
        acc_rec[k] = plant.qddot_start
        if oracle:                     # U_k, handed in for tick k + 1 (see the module docstring)
            inverse_dynamics(P, q_k, v_k, plant.qddot_start, False, u_prev)
            u_prev -= tau
            ctrl.set_estimate(u_prev)
        if bar is not None and k % 500 == 0:
            bar.update(min(500, n - k))
    wall = time.perf_counter() - t0
    if bar is not None:
        bar.close()
    if ideal:
        qtrue_rec[:], vtrue_rec[:] = q_rec, qd_rec
    U_true = _lumped_uncertainty(P, qtrue_rec, vtrue_rec, acc_rec, tau_rec)
    run = RunData(t=t, q=qtrue_rec, qdot=vtrue_rec, q_ref=q_ref, qdot_ref=qd_ref, qddot_ref=qdd_ref,
                  torque_cmd=tau_rec, torque_applied=app_rec, fault=add_rec,
                  U_hat=uhat_rec, U_true=U_true, s=s_rec, saturated=sat_rec,
                  segments=tuple(tuple(p) for p in scn.trajectory.phases),
                  fault_onsets=tuple(sorted({f.onset for f in scn.faults})),
                  meta=scn.describe(), q_measured=None if ideal else q_rec, qdot_measured=None if ideal else qd_rec)
    return OfflineResult(run=run, wall_time_s=wall, steps=n)


def warm_up(scn: Scenario) -> None:
    """Load (or compile) every kernel of a tick on throw-away objects, so the
    timed loop measures simulation, not numba's cache."""
    for core in (scn.make_controller(), scn.make_plant(), scn.make_injector()):
        core.warm_up()


@numba.njit(cache=True)
def _lumped_uncertainty(P, q, qd, qdd, tau):
    out = np.empty_like(q)
    for k in range(q.shape[0]):
        inverse_dynamics(P, q[k], qd[k], qdd[k], False, out[k])
        for i in range(q.shape[1]):
            out[k, i] -= tau[k, i]
    return out


def _progress(total: int, enabled: bool, label: str):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=f"offline {label}", unit="step", leave=False)
