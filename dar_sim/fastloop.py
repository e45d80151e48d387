"""The offline loop as one compiled kernel per run (for tuning and comparisons).

:func:`run_fast` runs the tick of :mod:`dar_sim.offline` (sensor, controller,
fault injector, plant, in that order) inside one numba function that calls
the very kernels the objects call: ``dar_control.controllers._tick``,
``dar_sim.plant._plant_step`` and ``dar_sim.faults._apply`` on the objects'
own packed arrays. Python builds the objects (validation stays there) and
hands their arrays over; nothing is re-implemented except the encoder model
of :class:`~dar_sim.sensor.JointSensor` with the ``lowpass`` filter
(quantisation and the Butterworth low-pass of :mod:`dar_control.filters`, the
same float operations in the same order; its noise is drawn in advance from
the same generator stream); an encoder read through the observer or the
tracking filter runs in the Python loop.
test/test_fastloop.py checks the records equal run_offline's to 1e-9 rad.

A run may stop early: ``abort_error_rad`` ends it once any |e| exceeds it
(a diverging tuning trial), and a plant that diverges ends it with a status
instead of an exception. Controllers without a compiled adapter here
(:data:`ADAPTERS`) fall back to the Python loop of run_offline.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numba
import numpy as np

from dar_control.analysis.run import RunData
from dar_control.controllers import AifoFtsmc, _tick

try:                                              # the baselines of issue 14 (dar_control.baselines)
    from dar_control.baselines import AdaptiveGainSmc, Itsmc, PdCtc, RbfSmc, Smc, ctc, rbf
except ImportError:                               # a checkout without them: AIFO-FTSMC only
    ctc = rbf = None
from dar_control.params import N_JOINTS

from .faults import _apply
from .plant import _plant_step
from .scenario import Scenario

#: Status of a fast run.
OK, ABORTED, DIVERGED, BAD_INPUT = 0, 1, 2, 3
STATUS_NAMES = {OK: "ok", ABORTED: "aborted (|e| above the limit)", DIVERGED: "plant diverged",
                BAD_INPUT: "non-finite controller input"}
# rows of the record array (as run_offline's)
(R_Q, R_QD, R_TAU, R_APP, R_ADD, R_UHAT, R_S, R_SAT, R_QT, R_VT, R_ACC) = range(11)


@dataclass
class FastResult:
    status: int
    steps: int                 # ticks run (== the scenario's steps unless stopped early)
    wall_time_s: float         # the compiled loop only
    rec: np.ndarray            # (11, steps, 4) records, rows R_*
    run: RunData | None        # the sampled run (``make_run``), None if not asked for
    max_abs_error: float       # max |e| over the ticks run [rad]

    @property
    def ok(self) -> bool:
        return self.status == OK


# ----------------------------------------------------------------- kernels
@numba.njit(cache=True)
def _aifo_tick(c, q, qdot, q_d, qdot_d, qddot_d, dt, first):
    """Adapter: AifoFtsmc's tick on its packed arrays ``c``."""
    P, par, sc, st, mcg, Ye, Ee, Be, Yw, Ew, Bw = c
    return _tick(P, par, sc, st, mcg, q, qdot, q_d, qdot_d, qddot_d, Ye, Ee, Be, Yw, Ew, Bw, dt, first)


@numba.njit(cache=True)
def _ctc_tick(c, q, qdot, q_d, qdot_d, qddot_d, dt, first):
    """Adapter: the pd-ctc / smc / asmc kernel (baselines.ctc._tick) on its arrays."""
    P, par, st, aux, mcg = c
    return ctc._tick(P, par, st, aux, mcg, q, qdot, q_d, qdot_d, qddot_d, dt, first)


@numba.njit(cache=True)
def _rbf_tick(c, q, qdot, q_d, qdot_d, qddot_d, dt, first):
    """Adapter: the rbf-smc kernel (baselines.rbf._tick) on its arrays."""
    P, par, st, aux, mcg = c
    return rbf._tick(P, par, st, aux, mcg, q, qdot, q_d, qdot_d, qddot_d, dt, first)


@numba.njit(cache=True)
def _measure(sens, sst, k, qt, vt, noise, qm, vm):
    """JointSensor.measure: noise, quantisation, LowPass on the angle and on
    the backward-difference velocity (filters.LowPass/VelocityEstimator).

    sens = [res, dt, ideal_velocity, filtered, b0, b1, b2, a1, a2, has_noise];
    sst rows: 0-1 angle filter z1, z2; 2-3 velocity filter z1, z2; 4 previous y.
    """
    res, dt, ideal_vel, filt = sens[0], sens[1], sens[2], sens[3]
    b0, b1, b2, a1, a2 = sens[4], sens[5], sens[6], sens[7], sens[8]
    n = qt.shape[0]
    for i in range(n):
        y = qt[i]
        if sens[9] != 0.0:
            y = y + noise[k, i]
        if res != 0.0:
            y = np.rint(y / res) * res
        raw = 0.0 if k == 0 else (y - sst[4, i]) / dt
        sst[4, i] = y
        if filt != 0.0:
            if k == 0:                          # primed at steady state
                sst[0, i] = (b1 + b2 - (a1 + a2)) * y
                sst[1, i] = (b2 - a2) * y
                sst[2, i] = (b1 + b2 - (a1 + a2)) * raw
                sst[3, i] = (b2 - a2) * raw
            yo = b0 * y + sst[0, i]
            sst[0, i] = b1 * y - a1 * yo + sst[1, i]
            sst[1, i] = b2 * y - a2 * yo
            vo = b0 * raw + sst[2, i]
            sst[2, i] = b1 * raw - a1 * vo + sst[3, i]
            sst[3, i] = b2 * raw - a2 * vo
        else:
            yo, vo = y, raw
        qm[i] = yo
        vm[i] = vt[i] if ideal_vel != 0.0 else vo


@numba.njit(cache=True)
def _sense(k, x, ideal, sens, sst, noise, qm, vm):
    if ideal:
        return x[0], x[1]
    _measure(sens, sst, k, x[0], x[1], noise, qm, vm)
    return qm, vm


@numba.njit(cache=True)
def _after(k, bad, q, qdot, outs, pl, fl, ref, rec, work, emax):
    """Record tick k, apply the faults, step the plant. Returns (status or -1, max |e|)."""
    s, uhat, tau, sat = outs
    P, attach, fr, dt, x, Y, E, WA, WB, yp, pwork, max_iter, tol = pl
    table, held, first_onset = fl
    t, qr = ref[0], ref[1]
    applied, added = work[0], work[1]
    nj = q.shape[0]
    for i in range(nj):
        rec[0, k, i] = q[i]
        rec[1, k, i] = qdot[i]
        rec[8, k, i] = x[0, i]
        rec[9, k, i] = x[1, i]
    if bad >= 0:
        return 3, emax
    for i in range(nj):
        rec[2, k, i] = tau[i]
        rec[5, k, i] = uhat[i]
        rec[6, k, i] = s[i]
        rec[7, k, i] = sat[i]
        emax = max(emax, abs(x[0, i] - qr[k, i]))               # the arms' true error (RunData.q)
    if t[k] < first_onset:
        for i in range(nj):
            applied[i] = tau[i]
            added[i] = 0.0
    else:
        _apply(table, held, t[k], q, qdot, tau, applied, added)
    for i in range(nj):
        rec[3, k, i] = applied[i]
        rec[4, k, i] = added[i]
    tp = work[2, 0]                              # the plant's clock (accumulated, as DualArmPlant.t)
    it = _plant_step(P, tp >= attach - 1e-12, fr, tp, dt, applied, x, Y, E, WA, WB, yp, pwork, max_iter, tol)
    work[2, 0] = tp + dt
    for i in range(nj):
        rec[10, k, i] = pwork[0, i]
    if it < 0:
        return 2, emax
    return -1, emax


@numba.njit(cache=True)
def _loop_aifo(c, outs, pl, fl, sn, ref, rec, abort):
    """The whole run with AifoFtsmc; returns (status, ticks run, max |e| [rad])."""
    ideal, sens, sst, noise = sn
    t, qr, qdr, qddr = ref
    dt = pl[3]
    nj = qr.shape[1]
    work = np.zeros((3, nj))
    qm, vm = np.empty(nj), np.empty(nj)
    emax = 0.0
    for k in range(t.shape[0]):
        q, qdot = _sense(k, pl[4], ideal, sens, sst, noise, qm, vm)
        bad = _aifo_tick(c, q, qdot, qr[k], qdr[k], qddr[k], dt, k == 0)
        status, emax = _after(k, bad, q, qdot, outs, pl, fl, (t, qr), rec, work, emax)
        if status == 3:
            return 3, k, emax
        if status >= 0 or emax > abort:
            return (status if status >= 0 else 1), k + 1, emax
    return 0, t.shape[0], emax


@numba.njit(cache=True)
def _loop_ctc(c, outs, pl, fl, sn, ref, rec, abort):
    """The whole run with a baseline of the ctc family (dar_control.baselines); returns (status, ticks run, max |e| [rad])."""
    ideal, sens, sst, noise = sn
    t, qr, qdr, qddr = ref
    dt = pl[3]
    nj = qr.shape[1]
    work = np.zeros((3, nj))
    qm, vm = np.empty(nj), np.empty(nj)
    emax = 0.0
    for k in range(t.shape[0]):
        q, qdot = _sense(k, pl[4], ideal, sens, sst, noise, qm, vm)
        bad = _ctc_tick(c, q, qdot, qr[k], qdr[k], qddr[k], dt, k == 0)
        status, emax = _after(k, bad, q, qdot, outs, pl, fl, (t, qr), rec, work, emax)
        if status == 3:
            return 3, k, emax
        if status >= 0 or emax > abort:
            return (status if status >= 0 else 1), k + 1, emax
    return 0, t.shape[0], emax


@numba.njit(cache=True)
def _loop_rbf(c, outs, pl, fl, sn, ref, rec, abort):
    """The whole run with a baseline of the rbf family (dar_control.baselines); returns (status, ticks run, max |e| [rad])."""
    ideal, sens, sst, noise = sn
    t, qr, qdr, qddr = ref
    dt = pl[3]
    nj = qr.shape[1]
    work = np.zeros((3, nj))
    qm, vm = np.empty(nj), np.empty(nj)
    emax = 0.0
    for k in range(t.shape[0]):
        q, qdot = _sense(k, pl[4], ideal, sens, sst, noise, qm, vm)
        bad = _rbf_tick(c, q, qdot, qr[k], qdr[k], qddr[k], dt, k == 0)
        status, emax = _after(k, bad, q, qdot, outs, pl, fl, (t, qr), rec, work, emax)
        if status == 3:
            return 3, k, emax
        if status >= 0 or emax > abort:
            return (status if status >= 0 else 1), k + 1, emax
    return 0, t.shape[0], emax


# ----------------------------------------------------------------- adapters
def _aifo_arrays(ctrl: AifoFtsmc, dt: float):
    """(tick, packed arrays, output views) of a fresh AifoFtsmc for step dt."""
    if ctrl.config.adaptation == "literal_integral":
        return None                              # its I^{2-alpha} bank runs in Python
    if dt != ctrl.config.dt:
        return None
    ke = ctrl._bank_e.kernel_arrays(dt, True)    # reset: the nominal factors serve every tick
    kw = ctrl._bank_w.kernel_arrays(dt, True)
    c = (ctrl._P, ctrl._par, ctrl._sc, ctrl._st, ctrl._mcg, ke[0], ke[1], ke[2], kw[0], kw[1], kw[2])
    ctrl._first = False                          # the object is consumed by the compiled run
    return _loop_aifo, c, (ctrl.s, ctrl.U_hat, ctrl._tau, ctrl._sat_row)


def _baseline_arrays(loop):
    def pack(ctrl, dt: float):
        ctrl._first = False                      # the object is consumed by the compiled run
        return loop, (ctrl._P, ctrl._par, ctrl._st, ctrl._aux, ctrl._mcg), (ctrl.s, ctrl.U_hat, ctrl._tau,
                                                                          ctrl._sat_row)
    return pack


#: controller class -> function(controller, dt) -> (run kernel, arrays, (s, U_hat, tau, sat)) or None
ADAPTERS = {AifoFtsmc: _aifo_arrays}
if ctc is not None:
    ADAPTERS.update({Itsmc: _aifo_arrays, PdCtc: _baseline_arrays(_loop_ctc), Smc: _baseline_arrays(_loop_ctc),
                     AdaptiveGainSmc: _baseline_arrays(_loop_ctc), RbfSmc: _baseline_arrays(_loop_rbf)})


def _sensor_arrays(sensor, n: int):
    cfg = sensor.config
    lp, vel = sensor._filter._lp, sensor._filter._vel
    filt = lp._b is not None
    b = lp._b if filt else (0.0, 0.0, 0.0)
    a = lp._a if filt else (0.0, 0.0)
    if vel._lp._b != lp._b:
        raise AssertionError("position and velocity filters differ")
    sens = np.array([sensor._res, vel.dt, float(cfg.ideal_velocity), float(filt), *b, *a,
                     float(cfg.noise_std != 0.0)])
    noise = (sensor._rng.normal(0.0, cfg.noise_std, (n, N_JOINTS)) if cfg.noise_std
             else np.zeros((1, N_JOINTS)))
    return sens, np.zeros((5, N_JOINTS)), noise


def _packed(scn: Scenario, ctrl):
    """(loop, controller arrays, outputs) of ``ctrl`` on ``scn``, or None where
    the run is not compiled: no adapter, a plant step other than the tick, or
    an encoder read through a filter other than the lowpass."""
    ad = ADAPTERS.get(type(ctrl))
    if ad is None or scn.plant_config.dt != scn.dt or scn.options.sensor.filter != "lowpass":
        return None
    return ad(ctrl, scn.dt)


def supports(scn: Scenario) -> bool:
    """True if ``scn`` runs compiled (else run_fast falls back to run_offline)."""
    return _packed(scn, scn.make_controller()) is not None


def run_fast(scn: Scenario, *, make_run: bool = True, abort_error_rad: float = math.inf,
             reference=None, controller=None) -> FastResult:
    """Simulate ``scn`` like run_offline, in one compiled kernel.

    ``reference``: the (q_d, q̇_d, q̈_d) samples at t_k if already computed
    (tuning reuses them across trials); ``controller``: a fresh controller
    to use instead of ``scn.make_controller()``. With ``make_run`` the
    records become a :class:`RunData` (with U_true), else only ``rec``.
    """
    n, dt = scn.steps, scn.dt
    t = np.arange(n) * dt
    q_ref, qd_ref, qdd_ref = scn.trajectory.sample_many(t) if reference is None else reference
    ctrl = scn.make_controller() if controller is None else controller
    packed = _packed(scn, ctrl)
    if packed is None:
        return _fallback(scn, make_run)
    loop, c, outs = packed
    plant, inj, sensor = scn.make_plant(), scn.make_injector(), scn.make_sensor()
    Y, E, WA, WB, yp = plant._k
    sens, sst, noise = _sensor_arrays(sensor, n)
    attach = math.inf if plant.config.attach_time is None else plant.config.attach_time
    first_onset = inj._first_onset if inj.enabled else math.inf
    rec = np.zeros((11, n, N_JOINTS))
    t0 = time.perf_counter()
    pl = (plant._P, attach, plant._fr, dt, plant._x, Y, E, WA, WB, yp, plant._work, plant.MAX_ITER, plant.TOL)
    status, k, emax = loop(c, outs, pl, (inj._table, inj._held, first_onset), (sensor.config.ideal, sens, sst, noise),
                           (t, q_ref, qd_ref, qdd_ref), rec, float(abort_error_rad))
    wall = time.perf_counter() - t0
    rec = rec[:, :k]
    run = _make_run(scn, ctrl, rec, t[:k], q_ref[:k], qd_ref[:k], qdd_ref[:k]) if make_run and k >= 2 else None
    return FastResult(status, k, wall, rec, run, emax)


def _make_run(scn, ctrl, rec, t, q_ref, qd_ref, qdd_ref) -> RunData:
    from .offline import _lumped_uncertainty

    U_true = _lumped_uncertainty(ctrl.model.P, rec[R_QT], rec[R_VT], rec[R_ACC], rec[R_TAU])
    ideal = scn.options.sensor.ideal
    return RunData(t=t, q=rec[R_QT], qdot=rec[R_VT], q_ref=q_ref, qdot_ref=qd_ref, qddot_ref=qdd_ref,
                   torque_cmd=rec[R_TAU], torque_applied=rec[R_APP], fault=rec[R_ADD],
                   U_hat=rec[R_UHAT], U_true=U_true, s=rec[R_S], saturated=rec[R_SAT],
                   segments=tuple(tuple(p) for p in scn.trajectory.phases),
                   fault_onsets=tuple(sorted({f.onset for f in scn.faults})),
                   meta=scn.describe(), q_measured=None if ideal else rec[R_Q],
                   qdot_measured=None if ideal else rec[R_QD])


def _fallback(scn: Scenario, make_run: bool) -> FastResult:
    """The Python loop (controllers without a compiled adapter)."""
    from dar_control.errors import DomainError

    from .offline import run_offline

    try:
        res = run_offline(scn)
    except DomainError:
        return FastResult(DIVERGED, 0, 0.0, np.zeros((11, 0, N_JOINTS)), None, math.inf)
    r = res.run
    qm = r.q if r.q_measured is None else r.q_measured
    vm = r.qdot if r.qdot_measured is None else r.qdot_measured
    rec = np.stack([qm, vm, r.torque_cmd, r.torque_applied, r.fault, r.U_hat, r.s, r.saturated,
                    r.q, r.qdot, np.zeros_like(r.q)])
    return FastResult(OK, res.steps, res.wall_time_s, rec, r if make_run else None,
                      float(np.max(np.abs(r.q - r.q_ref))))


def warm_up(scn: Scenario | None = None) -> None:
    """Load (or compile, ~30 s once per machine) the run kernel."""
    from .scenario import RunOptions, build_scenario

    scn = scn or build_scenario(RunOptions(duration=0.01))
    run_fast(scn, make_run=False)


# ----------------------------------------------------------------- overhead of the loop
@numba.njit(cache=True)
def _replay_aifo(c, rec, qdr, qddr, qr, dt):
    for k in range(rec.shape[1]):
        _aifo_tick(c, rec[0, k], rec[1, k], qr[k], qdr[k], qddr[k], dt, k == 0)


@numba.njit(cache=True)
def _replay_plant(pl, rec):
    P, attach, fr, dt, x, Y, E, WA, WB, yp, pwork, max_iter, tol = pl
    tp = 0.0
    for k in range(rec.shape[1]):
        _plant_step(P, tp >= attach - 1e-12, fr, tp, dt, rec[3, k], x, Y, E, WA, WB, yp, pwork, max_iter, tol)
        tp += dt


@numba.njit(cache=True)
def _replay_faults(fl, t, rec, applied, added):
    table, held, first_onset = fl
    for k in range(rec.shape[1]):
        if t[k] >= first_onset:
            _apply(table, held, t[k], rec[0, k], rec[1, k], rec[2, k], applied, added)


@numba.njit(cache=True)
def _replay_sensor(sn, rec, qm, vm):
    ideal, sens, sst, noise = sn
    for k in range(rec.shape[1]):
        _measure(sens, sst, k, rec[8, k], rec[9, k], noise, qm, vm)


def loop_overhead(scn: Scenario, repeats: int = 3) -> dict:
    """Time the compiled run of ``scn`` and, in the same call, each of its
    kernels alone replaying the run's recorded inputs (controller ticks on the
    recorded measurements, plant steps on the recorded applied torques, fault
    kernel on the recorded commands, encoder model on the true states), each
    in a bare compiled loop. Best of ``repeats`` for every figure [s], after
    one pass that is not counted (it compiles the replay kernels).

    ``offline_loop_overhead_ratio`` = run time / sum of the kernels' times.
    """
    if not supports(scn):
        raise ValueError(f"{scn.controller_config.name}: no compiled loop for this scenario")
    n, dt = scn.steps, scn.dt
    t = np.arange(n) * dt
    ref = scn.trajectory.sample_many(t)
    warm_up(scn)
    best = dict(run=math.inf, controller=math.inf, plant=math.inf, faults=math.inf, sensor=math.inf)
    for k in range(repeats + 1):       # pass 0 compiles the replay kernels (a cold numba cache): not counted
        res = run_fast(scn, make_run=False, reference=ref)
        rec = res.rec
        _, c, _ = _aifo_arrays(scn.make_controller(), dt)
        times = {"run": res.wall_time_s, "controller": _timed(_replay_aifo, c, rec, ref[1], ref[2], ref[0], dt)}
        plant = scn.make_plant()
        pl = (plant._P, math.inf if plant.config.attach_time is None else plant.config.attach_time, plant._fr, dt,
              plant._x, *plant._k, plant._work, plant.MAX_ITER, plant.TOL)
        times["plant"] = _timed(_replay_plant, pl, rec)
        inj = scn.make_injector()
        times["faults"] = _timed(_replay_faults, (inj._table, inj._held, inj._first_onset), t, rec,
                                 np.zeros(N_JOINTS), np.zeros(N_JOINTS))
        if not scn.options.sensor.ideal:
            sens, sst, noise = _sensor_arrays(scn.make_sensor(), n)
            times["sensor"] = _timed(_replay_sensor, (False, sens, sst, noise), rec, np.empty(N_JOINTS),
                                     np.empty(N_JOINTS))
        if k > 0:
            best = {key: min(best[key], times.get(key, 0.0)) for key in best}
    kernels = best["controller"] + best["plant"] + best["faults"] + best["sensor"]
    return {"offline_loop_overhead_ratio": best["run"] / kernels,
            "fast_run_wall_s": best["run"], "fast_real_time_factor": scn.duration / best["run"],
            "kernel_controller_s": best["controller"], "kernel_plant_s": best["plant"],
            "kernel_faults_s": best["faults"], "kernel_sensor_s": best["sensor"], "fast_run_sim_s": scn.duration}


def _timed(fn, *args) -> float:
    t0 = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t0
