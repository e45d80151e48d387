"""Table-V metrics (Tuan & Ha 2024, Sec. 6.3): one implementation for the
offline simulator, the ROS session and the analysis tool.

Scalar metrics act on 1-D signals sampled at strictly increasing, possibly
non-uniform times; integrals and means are time-weighted (trapezoid), so a
run resampled at another rate gives the same answer up to discretisation.
:func:`run_metrics` applies them to a :class:`~.run.RunData` and returns the
JSON contract described in ``docs/metrics.md``. Internally everything is SI
(rad); only :func:`run_metrics` converts angles to degrees.

"Undefined" is ``None``, never NaN: a signal that never settles, a move too
small to have a direction, a fault onset after the data ends.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .. import validate as v
from ..errors import DimensionError, DomainError
from .run import RunData
# The windowed figures (steady error, residual oscillation, settling of e) live in
# windowed.py; re-exported so that callers find every metric here.
from .windowed import (ERROR_BAND, RESIDUAL_WINDOW_S, SETTLE_DWELL_S, STEADY_WINDOW_S,  # noqa: F401
                       error_settling_time, interval_max_abs, interval_peak_to_peak, interval_rms,
                       phase_end_figures, residual_peak_to_peak, tail_max_abs, tail_rms, window_max_abs,
                       window_peak_to_peak, window_rms)

#: Default absolute floor of the settling band [rad] (0.1 deg, about one
#: count of the rig's 4096-count encoders, 0.088 deg).
BAND_FLOOR = math.radians(0.1)
#: Default absolute floor of the recovery band [rad] (0.01 deg).
RECOVERY_FLOOR = math.radians(0.01)

PHASE_KEYS = ("settling_time_s", "overshoot_deg", "overshoot_pct", "peak_time_s",
              "steady_state_error_deg", "rms_error_deg", "max_error_deg",
              "iae_deg_s", "itae_deg_s2", "rise_time_s", "move_deg", "band_deg",
              # added with issue 12 (docs/metrics.md): figures of the settled error
              "steady_max_error_deg", "steady_rms_error_deg", "residual_p2p_deg",
              "settling_time_e_s", "error_settled",
              "settling_time_q_s", "settling_time_ref_s", "settling_lag_s")
#: Per-phase scalars beside the per-joint lists.
PHASE_SCALARS = ("window_s", "steady_window_s", "residual_window_s", "settle_from_s")
SCHEMA = "dar_aifo.run_metrics/1"


# --------------------------------------------------------------- helpers
def _signal(t, y, name: str = "y") -> tuple[np.ndarray, np.ndarray]:
    t = v.finite_array("t", t, (-1,))
    y = v.finite_array(name, y)
    if y.shape != t.shape:
        raise DimensionError(f"{name} has the wrong shape; expected {t.size} (like t), got "
                             f"{'x'.join(map(str, y.shape)) or 'scalar'}")
    if t.size < 2:
        raise DomainError(f"t must have at least 2 samples, got {t.size}")
    if np.any(np.diff(t) <= 0):
        raise DomainError("t must be strictly increasing")
    return t, y


def _trapz(t: np.ndarray, y: np.ndarray) -> float:
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def _abs_refined(t: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """|e| with the zero crossings of the linear interpolant inserted as samples,
    so the trapezoid rule integrates |e| of a piecewise-linear e exactly."""
    a = np.abs(e)
    k = np.nonzero(np.sign(e[:-1]) * np.sign(e[1:]) < 0)[0]
    if k.size == 0:
        return t, a
    tc = t[k] + (t[k + 1] - t[k]) * a[k] / (a[k] + a[k + 1])
    return np.insert(t, k + 1, tc), np.insert(a, k + 1, 0.0)


def _settle(t: np.ndarray, y: np.ndarray, target: float, band: float, t0: float) -> float | None:
    """Time after ``t0`` from which |y - target| <= band holds to the end.

    The last exit is located on the linear interpolant between the last
    sample outside the band and the next one. 0.0 if never outside, None if
    the last sample is outside (never settled).
    """
    d = y - target
    out = np.nonzero(np.abs(d) > band)[0]
    if out.size == 0:
        return 0.0
    k = int(out[-1])
    if k == y.size - 1:
        return None
    edge = target + math.copysign(band, d[k])
    frac = (y[k] - edge) / (y[k] - y[k + 1])
    return float(t[k] + frac * (t[k + 1] - t[k]) - t0)


def _first_crossing(t: np.ndarray, y: np.ndarray, level: float, sgn: float, start: int = 0) -> tuple[float, int] | None:
    """First time at or after sample ``start`` where sgn*(y - level) >= 0
    (interpolated), with the sample index; None if never."""
    hit = np.nonzero(sgn * (y[start:] - level) >= 0)[0]
    if hit.size == 0:
        return None
    k = int(hit[0]) + start
    if k == 0 or sgn * (y[k - 1] - level) >= 0:
        return float(t[k]), k
    frac = (level - y[k - 1]) / (y[k] - y[k - 1])
    return float(t[k - 1] + frac * (t[k] - t[k - 1])), k


# ----------------------------------------------------------- step metrics
@dataclass(frozen=True)
class StepMetrics:
    """Result of :func:`step_metrics`; times are relative to ``t0`` [s],
    amplitudes in the units of ``y``. None = undefined (see step_metrics)."""

    settling_time: float | None
    overshoot: float | None
    overshoot_pct: float | None
    steady_state_error: float
    rise_time: float | None
    peak_time: float | None
    band: float
    moved: bool

    def as_dict(self) -> dict:
        return asdict(self)


def step_metrics(t, y, y0: float, y_final: float, t0: float | None = None, *,
                 y_ref=None, band: float = 0.02, band_floor: float = BAND_FLOOR,
                 ss_fraction: float = 0.1, ss_window: float | None = None,
                 rise_limits: tuple[float, float] = (0.1, 0.9)) -> StepMetrics:
    """Step-response characteristics of ``y`` for a move ``y0 -> y_final``.

    Only samples with ``t >= t0`` (default ``t[0]``) are used; the caller
    chooses the window's end by slicing. With Δ = y_final - y0 and
    σ = sign(Δ):

    - band B = max(band·|Δ|, band_floor). ``moved`` is |Δ| > band_floor.
    - settling_time: time from t0 after which |y - y_final| <= B holds to the
      last sample (python-control ``step_info`` with SettlingTimeThreshold =
      band, but relative to the move, not to y_final, and the exit located
      by linear interpolation between samples instead of the next sample).
      0.0 if y is inside the band throughout; None if the last sample is
      outside (never settled).
    - overshoot = max(0, max σ·(y - y_final)) [units of y]; overshoot_pct =
      100·overshoot/|Δ|; peak_time = time of that maximum (None without
      overshoot). All three None when not ``moved``: a move smaller than
      the band floor has no meaningful direction.
    - rise_time: from the first crossing of y0 + r_lo·Δ to the first
      following crossing of y0 + r_hi·Δ (``rise_limits``, default 10-90 %),
      interpolated; None if not moved or the upper level is never reached.
    - steady_state_error = time-average of |y - y_ref| over the last
      ``ss_window`` seconds of the window (default ``ss_fraction`` = 10 % of
      its duration, t[-1] - t0); y_ref defaults to y_final. If the tail
      holds one sample, its |y - y_ref|.

    Raises DomainError / DimensionError for non-finite, mis-shaped or
    non-increasing input, band outside (0, 1), band_floor < 0, fewer than 2
    samples at or after t0.
    """
    t, y = _signal(t, y)
    ref = np.full_like(y, float(y_final)) if y_ref is None else _signal(t, y_ref, "y_ref")[1]
    y0 = v.in_range("y0", y0)
    y_final = v.in_range("y_final", y_final)
    band = v.in_range("band", band, 0.0, 1.0, lo_open=True, hi_open=True)
    band_floor = v.in_range("band_floor", band_floor, 0.0)
    ss_fraction = v.in_range("ss_fraction", ss_fraction, 0.0, 1.0, lo_open=True)
    r_lo = v.in_range("rise_limits[0]", rise_limits[0], 0.0, 1.0, lo_open=True, hi_open=True)
    r_hi = v.in_range("rise_limits[1]", rise_limits[1], r_lo, 1.0, lo_open=True)
    t0 = float(t[0]) if t0 is None else v.in_range("t0", t0)
    keep = t >= t0
    if np.count_nonzero(keep) < 2:
        raise DomainError(f"t0 = {t0} leaves {int(np.count_nonzero(keep))} sample(s); need >= 2 with t >= t0")
    t, y, ref = t[keep], y[keep], ref[keep]

    delta = y_final - y0
    sgn = math.copysign(1.0, delta)
    b = max(band * abs(delta), band_floor)
    moved = abs(delta) > band_floor and delta != 0.0
    settling = _settle(t, y, y_final, b, t0)

    overshoot = pct = peak = rise = None
    if moved:
        excess = sgn * (y - y_final)
        k = int(np.argmax(excess))
        overshoot = max(0.0, float(excess[k]))
        pct = 100.0 * overshoot / abs(delta)
        peak = float(t[k] - t0) if overshoot > 0 else None
        lo = _first_crossing(t, y, y0 + r_lo * delta, sgn)
        if lo is not None:
            hi = _first_crossing(t, y, y0 + r_hi * delta, sgn, lo[1])
            if hi is not None:
                rise = hi[0] - lo[0]

    span = float(t[-1] - t0)
    tail = span * ss_fraction if ss_window is None else v.positive("ss_window", ss_window)
    sel = t >= t[-1] - tail
    err = np.abs(y[sel] - ref[sel])
    ts = t[sel]
    sse = float(err[-1]) if ts.size < 2 else _trapz(ts, err) / float(ts[-1] - ts[0])
    return StepMetrics(settling, overshoot, pct, sse, rise, peak, b, moved)


# ---------------------------------------------------------- error metrics
def rms(t, e) -> float:
    """Time-weighted RMS: sqrt(∫ e² dt / (t[-1] - t[0])), trapezoid rule."""
    t, e = _signal(t, e, "e")
    return math.sqrt(_trapz(t, e * e) / float(t[-1] - t[0]))


def max_abs(e) -> float:
    """max_k |e[k]|."""
    e = v.finite_array("e", e, (-1,))
    if e.size == 0:
        raise DomainError("e must have at least 1 sample")
    return float(np.max(np.abs(e)))


def iae(t, e) -> float:
    """IAE = ∫ |e| dt over [t[0], t[-1]]; exact for the piecewise-linear
    interpolant of the samples (zero crossings are located, not smeared)."""
    t, e = _signal(t, e, "e")
    return _trapz(*_abs_refined(t, e))


def itae(t, e, t0: float | None = None) -> float:
    """ITAE = ∫ (t - t0) |e| dt over [t[0], t[-1]], t0 = window start by
    default; trapezoid rule on the zero-crossing-refined |e|."""
    t, e = _signal(t, e, "e")
    t0 = float(t[0]) if t0 is None else v.in_range("t0", t0)
    tt, a = _abs_refined(t, e)
    return _trapz(tt, (tt - t0) * a)


def total_variation(u) -> float:
    """TV = Σ_k |u[k+1] - u[k]| (chattering measure, units of u). Depends on
    the sample rate for chattering signals; compare runs at the same rate."""
    u = v.finite_array("u", u, (-1,))
    return float(np.sum(np.abs(np.diff(u))))


def peak_abs(u) -> float:
    """max_k |u[k]|."""
    return max_abs(u)


# ---------------------------------------------------------- fault metrics
def fault_deviation(t, e, onset: float) -> float | None:
    """max |e(t)| for t >= onset (to the end of the data); None if no sample
    is at or after the onset. An upper bound on the fault's effect: during
    phase 2 it also contains the motion's own tracking error."""
    t, e = _signal(t, e, "e")
    onset = v.in_range("onset", onset)
    sel = t >= onset
    return float(np.max(np.abs(e[sel]))) if np.any(sel) else None


def recovery_band(t, e, onset: float, *, pre_window: float = 0.5, factor: float = 2.0,
                  floor: float = RECOVERY_FLOOR) -> float:
    """Band of :func:`recovery_time`: max(factor · max|e| over
    [onset - pre_window, onset), floor); just ``floor`` if no sample precedes
    the onset in that interval."""
    t, e = _signal(t, e, "e")
    onset = v.in_range("onset", onset)
    pre_window = v.positive("pre_window", pre_window)
    factor = v.positive("factor", factor)
    floor = v.positive("floor", floor)
    sel = (t >= onset - pre_window) & (t < onset)
    pre = float(np.max(np.abs(e[sel]))) if np.any(sel) else 0.0
    return max(factor * pre, floor)


def recovery_time(t, e, onset: float, *, pre_window: float = 0.5, factor: float = 2.0,
                  floor: float = RECOVERY_FLOOR) -> float | None:
    """Time after ``onset`` from which |e| <= :func:`recovery_band` holds to
    the end of the data (last exit interpolated). 0.0 if the fault never
    pushes |e| out of the band; None if |e| is outside at the last sample or
    no sample follows the onset."""
    band = recovery_band(t, e, onset, pre_window=pre_window, factor=factor, floor=floor)
    t, e = _signal(t, e, "e")
    sel = t >= onset
    if not np.any(sel):
        return None
    return _settle(t[sel], e[sel], 0.0, band, float(onset))


# ------------------------------------------------------------- run metrics
def _f(x) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _deg(x) -> float | None:
    return None if x is None else _f(math.degrees(x))


def _phase(run: RunData, name: str, tail_name: str, opts: dict, warn: list) -> dict:
    """Metrics of one phase over [phase.start, tail.end]; see run_metrics."""
    nj = len(run.joint_names)
    out: dict = {k: [None] * nj for k in PHASE_KEYS}
    out.update(dict.fromkeys(PHASE_SCALARS))
    seg, tail = run.segment(name), run.segment(tail_name)
    t_first, t_last = float(run.t[0]), float(run.t[-1])
    # A grid like arange(0, T, dt) stops one step short of T: not a truncation.
    tol = 1.5 * float(np.median(np.diff(run.t)))
    if seg is None:
        warn.append(f"segment {name!r} missing; {name} metrics undefined")
        return out
    if seg.t_start >= t_last:
        warn.append(f"{name} starts at {seg.t_start:g} s, after the data ends ({t_last:g} s); {name} metrics undefined")
        return out
    w_start, w_end = seg.t_start, seg.t_end
    if tail is None:
        warn.append(f"segment {tail_name!r} missing; {name} window ends at the end of {name} ({seg.t_end:g} s)")
    else:
        w_end = tail.t_end
    if w_start < t_first - tol:
        warn.append(f"data starts at {t_first:g} s, after the start of {name} ({w_start:g} s)")
    if w_end > t_last + tol:
        warn.append(f"data ends at {t_last:g} s, before the end of the {name} window ({w_end:g} s); "
                    f"{name} metrics over the partial window")
    w_nominal = w_end if w_end <= t_last + tol else t_last   # end-anchored windows: [w - 1 s, w]
    w_end = min(w_end, t_last)
    sel = (run.t >= w_start) & (run.t <= w_end)
    if np.count_nonzero(sel) < 2:
        warn.append(f"{name} window [{w_start:g}, {w_end:g}] s holds < 2 samples; {name} metrics undefined")
        return out
    final_known = seg.t_end <= t_last + tol
    if not final_known:
        warn.append(f"{name} reference move ends at {seg.t_end:g} s, after the data; "
                    f"{name} settling, overshoot, rise and steady-state error undefined")
    t = run.t[sel]
    out["window_s"] = [float(max(w_start, t_first)), float(w_end)]
    for j in range(nj):
        q, ref = run.q[sel, j], run.q_ref[sel, j]
        e = q - ref
        out["rms_error_deg"][j] = _deg(rms(t, e))
        out["max_error_deg"][j] = _deg(max_abs(e))
        out["iae_deg_s"][j] = _deg(iae(t, e))
        out["itae_deg_s2"][j] = _deg(itae(t, e, seg.t_start))
        if not final_known:
            continue
        y0 = float(np.interp(seg.t_start, run.t, run.q_ref[:, j]))
        yf = float(np.interp(seg.t_end, run.t, run.q_ref[:, j]))
        m = step_metrics(t, q, y0, yf, seg.t_start, y_ref=ref, band=opts["band"],
                         band_floor=math.radians(opts["band_floor_deg"]), ss_fraction=opts["ss_fraction"])
        out["settling_time_s"][j] = _f(m.settling_time)
        out["overshoot_deg"][j] = _deg(m.overshoot)
        out["overshoot_pct"][j] = _f(m.overshoot_pct)
        out["peak_time_s"][j] = _f(m.peak_time)
        out["steady_state_error_deg"][j] = _deg(m.steady_state_error)
        out["rise_time_s"][j] = _f(m.rise_time)
        out["move_deg"][j] = _deg(yf - y0)
        out["band_deg"][j] = _deg(m.band)
        # the reference's own settling, same band: T_s(q) - T_s(q_d) is what the loop adds
        mr = step_metrics(t, ref, y0, yf, seg.t_start, band=opts["band"],
                          band_floor=math.radians(opts["band_floor_deg"]))
        out["settling_time_q_s"][j] = out["settling_time_s"][j]
        out["settling_time_ref_s"][j] = _f(mr.settling_time)
        if m.settling_time is not None and mr.settling_time is not None:
            out["settling_lag_s"][j] = _f(m.settling_time - mr.settling_time)
    if final_known:
        _settled_error(run, name, seg.t_end, w_nominal, tol, opts, warn, out)
    return out


def _settled_error(run: RunData, name: str, move_end: float, w_end: float, tol: float, opts: dict,
                   warn: list, out: dict) -> None:
    """The windowed figures of one phase (windowed.phase_end_figures) into ``out``, in degrees."""
    rest = w_end - move_end
    if rest < tol:
        warn.append(f"{name} window has no constant-reference rest after the move (ends {move_end:g} s); "
                    f"{name} steady, residual and error-settling figures undefined")
        return
    f = phase_end_figures(run, move_end, w_end, steady_s=opts["steady_window_s"],
                          residual_s=opts["residual_window_s"], band=math.radians(opts["error_band_deg"]),
                          dwell=opts["settle_dwell_s"])
    if f["shortened"]:
        warn.append(f"{name}: the rest after the move is {rest:g} s, shorter than the steady window "
                    f"({opts['steady_window_s']:g} s); steady figures over {rest:g} s")
    t_last = float(run.t[-1])                       # the windows as evaluated (clipped to the data)
    out["steady_window_s"] = [float(min(x, t_last)) for x in f["steady_window"]]
    out["residual_window_s"] = [float(min(x, t_last)) for x in f["residual_window"]]
    out["settle_from_s"] = float(move_end)
    out["steady_max_error_deg"] = [_deg(x) for x in f["steady_max"]]
    out["steady_rms_error_deg"] = [_deg(x) for x in f["steady_rms"]]
    out["residual_p2p_deg"] = [_deg(x) for x in f["residual_p2p"]]
    if rest < opts["settle_dwell_s"]:
        warn.append(f"{name}: the rest after the move is {rest:g} s, shorter than the settling dwell "
                    f"({opts['settle_dwell_s']:g} s); {name} error settling undefined")
        return
    out["settling_time_e_s"] = [_f(x) for x in f["settling_e"]]
    out["error_settled"] = [x is not None for x in f["settling_e"]]


def run_metrics(run: RunData, *, band: float = 0.02, band_floor_deg: float = 0.1,
                ss_fraction: float = 0.1, recovery_factor: float = 2.0,
                recovery_floor_deg: float = 0.01, pre_fault_window: float = 0.5,
                steady_window: float = STEADY_WINDOW_S, residual_window: float = RESIDUAL_WINDOW_S,
                error_band_deg: float = math.degrees(ERROR_BAND), settle_dwell: float = SETTLE_DWELL_S) -> dict:
    """The Table-V metrics of a run as a JSON-safe dict (degrees, s, N m).

    Phases: 'phase1' over [phase1.start, grasp.end] for the move
    q_ref(phase1.start) -> q_ref(phase1.end); 'phase2' over
    [phase2.start, hold.end] for q_ref(phase2.start) -> q_ref(phase2.end).
    Settling, rise and peak times count from the phase start; settling and
    overshoot are of q, steady-state error of q - q_ref (see step_metrics).
    The figures of the settled error (steady max |e| and RMS over the last
    ``steady_window`` s of the window, peak-to-peak of e over the last
    ``residual_window`` s, both from the move's end at the earliest; the
    settling of e from the move's end in an absolute band of
    ``error_band_deg``, held ``settle_dwell`` s) and the reference's own
    settling are described in docs/metrics.md; the whole run adds max |e|
    over the last ``steady_window`` s and the peak-to-peak of e over the last
    ``residual_window`` s of the data (a run may go on after the hold).
    Fault metrics use the first fault onset for every joint; torque metrics
    use ``torque_cmd`` over the whole run. A missing segment or data that
    stop early give None where a value cannot be computed and a line in
    ``warnings``; nothing raises for a truncated run. The layout is
    documented in docs/metrics.md.
    """
    opts = {"band": v.in_range("band", band, 0.0, 1.0, lo_open=True, hi_open=True),
            "band_floor_deg": v.in_range("band_floor_deg", band_floor_deg, 0.0),
            "ss_fraction": v.in_range("ss_fraction", ss_fraction, 0.0, 1.0, lo_open=True),
            "recovery_factor": v.positive("recovery_factor", recovery_factor),
            "recovery_floor_deg": v.positive("recovery_floor_deg", recovery_floor_deg),
            "pre_fault_window_s": v.positive("pre_fault_window", pre_fault_window),
            "steady_window_s": v.positive("steady_window", steady_window),
            "residual_window_s": v.positive("residual_window", residual_window),
            "error_band_deg": v.positive("error_band_deg", error_band_deg),
            "settle_dwell_s": v.in_range("settle_dwell", settle_dwell, 0.0)}
    warn: list[str] = []
    nj = len(run.joint_names)
    t, e = run.t, run.e
    phases = {"phase1": _phase(run, "phase1", "grasp", opts, warn),
              "phase2": _phase(run, "phase2", "hold", opts, warn)}

    dev, rec, rband = [None] * nj, [None] * nj, [None] * nj
    onset = run.fault_onsets[0] if run.fault_onsets else None
    if onset is not None and onset > t[-1]:
        warn.append(f"first fault onset {onset:g} s is after the data ends ({float(t[-1]):g} s); "
                    "fault metrics undefined")
    elif onset is not None:
        kw = dict(pre_window=opts["pre_fault_window_s"], factor=opts["recovery_factor"],
                  floor=math.radians(opts["recovery_floor_deg"]))
        for j in range(nj):
            dev[j] = _deg(fault_deviation(t, e[:, j], onset))
            rec[j] = _f(recovery_time(t, e[:, j], onset, **kw))
            rband[j] = _deg(recovery_band(t, e[:, j], onset, **kw))

    u = run.torque_cmd
    return {
        "schema": SCHEMA,
        "joints": list(run.joint_names),
        "phases": phases,
        "fault_onsets_s": [float(x) for x in run.fault_onsets],
        "fault_deviation_deg": dev,
        "recovery_time_s": rec,
        "recovery_band_deg": rband,
        "peak_torque_nm": [_f(peak_abs(u[:, j])) for j in range(nj)],
        "torque_total_variation": [_f(total_variation(u[:, j])) for j in range(nj)],
        "rms_error_deg": [_deg(rms(t, e[:, j])) for j in range(nj)],
        "max_error_deg": [_deg(max_abs(e[:, j])) for j in range(nj)],
        "final_max_error_deg": [_deg(x) for x in tail_max_abs(run, opts["steady_window_s"])],
        "final_window_s": [max(float(t[-1]) - opts["steady_window_s"], float(t[0])), float(t[-1])],
        "residual_p2p_deg": [_deg(x) for x in residual_peak_to_peak(run, opts["residual_window_s"])],
        "residual_window_s": [max(float(t[-1]) - opts["residual_window_s"], float(t[0])), float(t[-1])],
        "duration_s": float(t[-1] - t[0]),
        "n_samples": int(t.size),
        "settings": opts,
        "warnings": warn,
    }
