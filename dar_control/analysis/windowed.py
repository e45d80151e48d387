"""Windowed error figures: the steady error, the residual oscillation and the
settling of the error (docs/metrics.md, "Steady error, residual oscillation,
settling of e"). Small functions that the run metrics, the ablation and a
tuning cost can all call, so that there is one definition of each figure.

Every figure is of the **linear interpolant** of the samples over a closed
interval [t0, t1]: the values at t0 and t1 are interpolated and join the
samples strictly inside, so a window that does not fall on sample times is
neither widened nor narrowed by a sample. The interval is clipped to the
data [t[0], t[-1]] (a grid ``arange(0, T, dt)`` stops one step short of T);
an interval wholly outside the data raises DomainError. SI inside: a figure
of e in rad is in rad.

The RunData wrappers (``window_*``, ``residual_peak_to_peak``,
``tail_max_abs``) act on every joint of ``run.e`` (or on an (N, J) array
``x`` sampled at ``run.t``, e.g. ``run.U_true - run.U_hat``) and return an
array of shape (J,).
"""
from __future__ import annotations

import math

import numpy as np

from .. import validate as v
from ..errors import DimensionError, DomainError
from .run import RunData

#: Default width of the steady-error window at the end of a window [s].
STEADY_WINDOW_S = 1.0
#: Default width of the residual-oscillation window at the end of a window [s].
RESIDUAL_WINDOW_S = 2.0
#: Default absolute band of the error settling [rad] (0.05 deg: about half a
#: count of the rig's 4096-count encoder, 0.044 deg; see docs/metrics.md).
ERROR_BAND = math.radians(0.05)
#: Default time |e| must stay in the band before the window's end for the
#: error to count as settled [s].
SETTLE_DWELL_S = 0.5


def _series(t, y, name: str) -> tuple[np.ndarray, np.ndarray]:
    t = v.finite_array("t", t, (-1,))
    y = v.finite_array(name, y)
    if y.shape != t.shape:
        raise DimensionError(f"{name} has the wrong shape; expected {t.size} (like t), got "
                             f"{'x'.join(map(str, y.shape)) or 'scalar'}")
    if t.size < 1:
        raise DomainError("t must have at least 1 sample")
    if np.any(np.diff(t) <= 0):
        raise DomainError("t must be strictly increasing")
    return t, y


def interval(t, y, t0: float, t1: float, name: str = "e") -> tuple[np.ndarray, np.ndarray]:
    """(tw, yw): the interpolant of ``y`` on [t0, t1] ∩ [t[0], t[-1]] as
    samples: y(t0'), the samples strictly inside, y(t1'). One point if the
    clipped interval is a point. DomainError if t1 < t0 or the interval
    misses the data."""
    t, y = _series(t, y, name)
    t0 = v.in_range("t0", t0)
    t1 = v.in_range("t1", t1)
    if t1 < t0:
        raise DomainError(f"t1 = {t1:g} s is before t0 = {t0:g} s; need t0 <= t1")
    a, b = max(t0, float(t[0])), min(t1, float(t[-1]))
    if b < a:
        raise DomainError(f"window [{t0:g}, {t1:g}] s misses the data [{float(t[0]):g}, {float(t[-1]):g}] s")
    if a == b:
        return np.array([a]), np.array([float(np.interp(a, t, y))])
    inside = (t > a) & (t < b)
    tw = np.concatenate([[a], t[inside], [b]])
    yw = np.concatenate([[np.interp(a, t, y)], y[inside], [np.interp(b, t, y)]])
    return tw, yw


def interval_max_abs(t, e, t0: float, t1: float) -> float:
    """max |e| over [t0, t1] (the interpolant's maximum: a sample or an end)."""
    return float(np.max(np.abs(interval(t, e, t0, t1)[1])))


def interval_rms(t, e, t0: float, t1: float) -> float:
    """sqrt(∫ e² dt / (t1 - t0)) over [t0, t1], trapezoid rule on the samples
    and the interpolated ends; |e(t0)| if the interval is a point."""
    tw, ew = interval(t, e, t0, t1)
    if tw.size == 1:
        return float(abs(ew[0]))
    sq = ew * ew
    return math.sqrt(float(np.sum(0.5 * (sq[1:] + sq[:-1]) * np.diff(tw))) / float(tw[-1] - tw[0]))


def interval_peak_to_peak(t, e, t0: float, t1: float) -> float:
    """max e - min e over [t0, t1] (signed e: a constant offset gives 0, an
    oscillation of amplitude A about any offset gives 2A)."""
    ew = interval(t, e, t0, t1)[1]
    return float(np.max(ew) - np.min(ew))


def error_settling_time(t, e, t_from: float, band: float = ERROR_BAND, *, t_end: float | None = None,
                        dwell: float = SETTLE_DWELL_S) -> float | None:
    """Time after ``t_from`` from which |e| <= ``band`` holds up to ``t_end``
    (default the last sample), the last exit located on the interpolant.

    0.0 if |e| stays in the band over the whole interval. None ("never
    settled") if |e| is outside the band at ``t_end``, or if it has been
    inside for less than ``dwell`` seconds by then: a ringing error that
    happens to cross zero near the end of the data has not settled. If the
    interval itself is shorter than ``dwell``, None as well (too short to
    tell). band > 0, dwell >= 0.
    """
    band = v.positive("band", band)
    dwell = v.in_range("dwell", dwell, 0.0)
    t_arr = v.finite_array("t", t, (-1,))
    t_end = float(t_arr[-1]) if t_end is None else v.in_range("t_end", t_end)
    tw, ew = interval(t_arr, e, t_from, t_end)
    if float(tw[-1] - tw[0]) < dwell:
        return None
    a = np.abs(ew)
    out = np.nonzero(a > band)[0]
    if out.size == 0:
        return 0.0
    k = int(out[-1])
    if k == a.size - 1:
        return None
    edge = math.copysign(band, ew[k])              # the band edge e leaves through, on the signed interpolant
    t_in = float(tw[k] + (ew[k] - edge) / (ew[k] - ew[k + 1]) * (tw[k + 1] - tw[k]))
    if float(tw[-1]) - t_in < dwell:
        return None
    return t_in - float(t_from)


# ------------------------------------------------------------ RunData wrappers
def _columns(run: RunData, x) -> np.ndarray:
    if x is None:
        return run.e
    x = np.asarray(x, dtype=float)
    if x.ndim != 2 or x.shape[0] != run.n_samples:
        raise DimensionError(f"x has the wrong shape; expected {run.n_samples}xJ (one row per sample of run.t), "
                             f"got {'x'.join(map(str, x.shape)) or 'scalar'}")
    return x


def _per_column(fn, run: RunData, t0: float, t1: float, x) -> np.ndarray:
    cols = _columns(run, x)
    return np.array([fn(run.t, cols[:, j], t0, t1) for j in range(cols.shape[1])])


def window_max_abs(run: RunData, t0: float, t1: float, x=None) -> np.ndarray:
    """Per joint max |e| over [t0, t1] [rad] (:func:`interval_max_abs`)."""
    return _per_column(interval_max_abs, run, t0, t1, x)


def window_rms(run: RunData, t0: float, t1: float, x=None) -> np.ndarray:
    """Per joint RMS of e over [t0, t1] [rad] (:func:`interval_rms`)."""
    return _per_column(interval_rms, run, t0, t1, x)


def window_peak_to_peak(run: RunData, t0: float, t1: float, x=None) -> np.ndarray:
    """Per joint max e - min e over [t0, t1] [rad] (:func:`interval_peak_to_peak`)."""
    return _per_column(interval_peak_to_peak, run, t0, t1, x)


def _last(run: RunData, last_s: float) -> tuple[float, float]:
    last_s = v.positive("last_s", last_s)
    t1 = float(run.t[-1])
    return max(t1 - last_s, float(run.t[0])), t1


def residual_peak_to_peak(run: RunData, last_s: float = RESIDUAL_WINDOW_S, x=None) -> np.ndarray:
    """Residual oscillation: per joint max e - min e over the last ``last_s``
    seconds of the data, [t[-1] - last_s, t[-1]] [rad]."""
    return window_peak_to_peak(run, *_last(run, last_s), x)


def tail_max_abs(run: RunData, last_s: float = STEADY_WINDOW_S, x=None) -> np.ndarray:
    """Per joint max |e| over the last ``last_s`` seconds of the data [rad]."""
    return window_max_abs(run, *_last(run, last_s), x)


def tail_rms(run: RunData, last_s: float = STEADY_WINDOW_S, x=None) -> np.ndarray:
    """Per joint RMS of e over the last ``last_s`` seconds of the data [rad]."""
    return window_rms(run, *_last(run, last_s), x)


def end_windows(move_end: float, w_end: float, steady_s: float = STEADY_WINDOW_S,
                residual_s: float = RESIDUAL_WINDOW_S) -> tuple[tuple[float, float], tuple[float, float], bool]:
    """The steady and residual windows at the end of a phase window that ends
    at ``w_end`` after a reference move that ends at ``move_end``:
    [w_end - steady_s, w_end] and [w_end - residual_s, w_end], each starting
    no earlier than ``move_end`` (a figure of the settled error, not of the
    tracking during the move). Also whether the steady window had to be
    shortened so (the constant-reference rest is shorter than steady_s)."""
    steady_s = v.positive("steady_s", steady_s)
    residual_s = v.positive("residual_s", residual_s)
    if w_end <= move_end:
        raise DomainError(f"window end {w_end:g} s is not after the move end {move_end:g} s")
    s0, r0 = w_end - steady_s, w_end - residual_s
    return (max(s0, move_end), w_end), (max(r0, move_end), w_end), s0 < move_end


def phase_end_figures(run: RunData, move_end: float, w_end: float, *, steady_s: float = STEADY_WINDOW_S,
                      residual_s: float = RESIDUAL_WINDOW_S, band: float = ERROR_BAND,
                      dwell: float = SETTLE_DWELL_S) -> dict:
    """Per joint, in rad / s: steady max |e| and RMS e over the steady window,
    peak-to-peak of e over the residual window (:func:`end_windows`), and the
    settling of e from ``move_end`` to ``w_end`` (:func:`error_settling_time`;
    None = never settled). Keys: steady_max, steady_rms, residual_p2p,
    settling_e, steady_window, residual_window, shortened."""
    sw, rw, short = end_windows(move_end, w_end, steady_s, residual_s)
    e = run.e
    return {"steady_max": window_max_abs(run, *sw), "steady_rms": window_rms(run, *sw),
            "residual_p2p": window_peak_to_peak(run, *rw),
            "settling_e": [error_settling_time(run.t, e[:, j], move_end, band, t_end=w_end, dwell=dwell)
                           for j in range(e.shape[1])],
            "steady_window": sw, "residual_window": rw, "shortened": short}


__all__ = ["end_windows", "phase_end_figures", "ERROR_BAND", "RESIDUAL_WINDOW_S", "SETTLE_DWELL_S", "STEADY_WINDOW_S", "error_settling_time",
           "interval", "interval_max_abs", "interval_peak_to_peak", "interval_rms", "residual_peak_to_peak",
           "tail_max_abs", "tail_rms", "window_max_abs", "window_peak_to_peak", "window_rms"]
