"""A :class:`~dar_control.analysis.run.RunData` to and from a bag with the topics of
:mod:`.layout` (docs/topics.md): the offline simulator's recording, and the
loader the analysis uses for offline, lockstep and live recordings alike.

ROS-free (STYLE §1): bags are written and read with :mod:`dar_control.recording`.

:func:`write_run` -- sample k of the run becomes one message per topic, all
with ``log_time = publish_time = header stamp = t_k`` in integer ns
(``round(t_k * 1e9)``, so the run must start at t >= 0):

==========================  ============================================================
``/clock``                  t_k
``/dar/reference``          position q_ref, velocity qdot_ref, effort qddot_ref (empty if None)
``/dar/joint_states``       position q, velocity qdot (empty if None), effort = applied
                            torque (``torque_applied``, ``torque_cmd`` if None)
``/dar/effort_command``     torque_cmd
``/dar/effort_applied``     torque_applied (topic left out if None)
``/dar/controller_state``   rows stamp = t_k [s] (float64, as in the run), e = q - q_ref,
                            s, U_hat, saturated, torque = torque_cmd (NaN rows for None)
``/dar/fault``              rows stamp, added = ``fault``, eta (topic left out if ``fault``
                            is None)
==========================  ============================================================

``eta`` is eq. 16 evaluated at t_k from the fault list of the configuration
(``config['faults']``, else ``run.meta['faults']``: dicts with ``joint``
1-based, ``onset``, ``rate`` and ``until``, None meaning infinite, as
``Scenario.describe()`` writes them), the maximum over each joint's faults.
Without such a list it is 1.0 where ``added != 0`` and 0.0 elsewhere.

:func:`load_run` -- the sample grid is the JointState header stamps of
``/dar/joint_states`` (sorted, duplicates dropped); every other topic is put
onto it:

- ``/dar/reference`` by header stamp, ``/dar/controller_state`` and
  ``/dar/fault`` by their ``stamp`` row: the nearest grid sample within a
  quarter of the sample period;
- ``/dar/effort_command`` and ``/dar/effort_applied`` (no header) by log
  time: a message belongs to the joint state with the nearest log time at or
  before its own, if that is less than half a sample period (median spacing
  of the joint states' log times) earlier; of several, the first counts.
  Where no effort command matches, ``torque_cmd`` falls back to the
  controller's ``torque`` row for that sample.

``t`` is the controller_state ``stamp`` row where one answers the sample
(bit-exact the float time of the offline run), else the header stamp x 1e-9.
A sample without q_ref or torque_cmd is dropped (RunData requires both);
optional fields are NaN where no message matched, and None when their topic
(or, for controller_state rows, every value) is absent. ``U_true`` is always
None (not recorded); ``fault`` is the ``added`` row; the joint-state effort is
not read (a live plant reports the torque of the previous tick there, the
offline writer the current one). Segments come from ``config['segments']``
(``[[name, t0, t1], ...]``), fault onsets from ``config['faults']``
(``[{'onset': ...}, ...]``), ``meta`` is the configuration.

A truncated bag (no footer) loads as far as its complete chunks go, with the
reader's :class:`~.bag.TruncatedBagWarning`; a bag whose data end before the
configured ``duration_s`` (or the last segment), e.g. a recovered one, loads
with a :class:`TruncatedRunWarning`.
"""
from __future__ import annotations

import math
import os
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dar_control.analysis.run import RunData
from dar_control.errors import DimensionError, DomainError
from dar_control.recording import layout, msgdefs
from dar_control.recording.bag import BagWriter, TopicArrays, qos_profile, read_config, read_topic_arrays
from dar_control.trajectory import shift_reference

_NS = 1_000_000_000
# as the nodes publish (nodes/topics.py: CLOCK_PUB_QOS, STATE_QOS): reliable, volatile, keep-last 1 / 10
_QOS = {tp: qos_profile(depth=1 if tp == layout.CLOCK else 10) for tp in layout.TOPIC_TYPES}


class TruncatedRunWarning(UserWarning):
    """The recording ends before the run it was configured for."""


# --------------------------------------------------------------------------- eta (eq. 16)
def _inf(x: Any) -> float:
    return math.inf if x is None else float(x)


def fault_evolution(faults: Any, t: np.ndarray, n_joints: int) -> np.ndarray | None:
    """eta of eq. 16 per joint, ``(N, n_joints)``: max over the joint's faults of
    ``1 - exp(-rate (t - onset))`` on ``[onset, until)`` (1 for an infinite rate).

    None if ``faults`` is not a list of dicts with ``joint`` and ``onset``.
    """
    if not isinstance(faults, Sequence) or isinstance(faults, str) or not faults:
        return None
    eta = np.zeros((len(t), n_joints))
    for f in faults:
        if not isinstance(f, Mapping) or "joint" not in f or "onset" not in f:
            return None
        j = int(f["joint"]) - 1
        if not 0 <= j < n_joints:
            raise DomainError(f"fault joint = {f['joint']!r} is out of range; allowed 1..{n_joints}")
        onset, rate, until = float(f["onset"]), _inf(f.get("rate")), _inf(f.get("until"))
        on = (t >= onset) & (t < until)
        with np.errstate(over="ignore", invalid="ignore"):
            e = np.ones(len(t)) if math.isinf(rate) else -np.expm1(-rate * (t - onset))
        eta[:, j] = np.maximum(eta[:, j], np.where(on, e, 0.0))
    return eta


# --------------------------------------------------------------------------- writing
def _tiled(template: bytes, n: int) -> np.ndarray:
    return np.tile(np.frombuffer(template, dtype=np.uint8), (n, 1))


def _put(rows: np.ndarray, off: int, values: np.ndarray) -> None:
    v = np.ascontiguousarray(values, dtype="<f8").reshape(len(rows), -1)
    rows[:, off:off + 8 * v.shape[1]] = v.view(np.uint8)


def _put_stamps(rows: np.ndarray, ns: np.ndarray) -> None:
    sec, nsec = np.divmod(ns, _NS)
    rows[:, 4:8] = sec.astype("<i4").reshape(-1, 1).view(np.uint8)
    rows[:, 8:12] = nsec.astype("<u4").reshape(-1, 1).view(np.uint8)


def _joint_states(names: Sequence[str], ns: np.ndarray, *arrays: np.ndarray | None) -> np.ndarray:
    """Serialized JointStates, one row each, built on one template (same bytes as JointStateEncoder)."""
    filled = [np.zeros((len(ns), 0)) if a is None else a for a in arrays]
    template = msgdefs.JointStateEncoder(names).encode(0, *(np.zeros(a.shape[1]) for a in filled))
    rows = _tiled(template, len(ns))
    _put_stamps(rows, ns)
    for (off, n), a in zip(msgdefs.parse_joint_state(template).arrays, filled):
        if n:
            _put(rows, off, a)
    return rows


def _multiarrays(values: np.ndarray, dims: Sequence[Any]) -> np.ndarray:
    """Serialized Float64MultiArrays of shape ``values.shape[1:]``, one row per sample."""
    enc = msgdefs.MultiArrayEncoder(values.shape[1:], dims)
    rows = _tiled(enc.encode(np.zeros(enc.shape)), len(values))
    _put(rows, enc.layout.data[0], values)
    return rows


def _stamp_ns(t: np.ndarray) -> np.ndarray:
    if t[0] < 0:
        raise DomainError(f"run.t starts at {t[0]} s; a bag needs times >= 0 (log times are unsigned ns)")
    if t[-1] * _NS >= 2**31 * _NS:
        raise DomainError(f"run.t ends at {t[-1]} s, beyond builtin_interfaces/Time (int32 seconds)")
    return np.round(t * _NS).astype(np.int64)


def _or_nan(a: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray:
    return np.full(shape, np.nan) if a is None else np.asarray(a, dtype=np.float64)


def write_run(run: RunData, path: str | os.PathLike[str], *, config: Mapping[str, Any],
              overwrite: bool = False, chunk_size: int = 1 << 20) -> Path:
    """Write ``run`` as a bag directory at ``path`` (see the module docstring); returns the path.

    ``config`` (JSON-able) is stored in the bag; ``segments`` and ``faults``
    are added from the run (``[[name, t0, t1], ...]``, ``[{'onset': t}, ...]``)
    when the configuration lacks them, so :func:`load_run` gets them back.
    Refuses an existing ``path`` unless ``overwrite``. ~0.5 s for 10 k samples
    (70 k messages), most of it in ``BagWriter.write``.
    """
    if not isinstance(run, RunData):
        raise DomainError(f"run must be a RunData, got {type(run).__name__}")
    if not isinstance(config, Mapping):
        raise DomainError(f"config must be a mapping, got {type(config).__name__}")
    stored = dict(config)
    stored.setdefault("segments", [list(s) for s in run.segments])
    if "faults" not in stored and run.fault_onsets:
        stored["faults"] = [{"onset": t} for t in run.fault_onsets]
    names = run.joint_names
    t = run.t
    n, j = run.q.shape
    ns = _stamp_ns(t)
    applied = run.torque_cmd if run.torque_applied is None else run.torque_applied
    joint_dim = [("joint", names)]
    rows: dict[str, np.ndarray] = {
        layout.CLOCK: _tiled(msgdefs.encode_clock(0), n),
        layout.REFERENCE: _joint_states(names, ns, run.q_ref, run.qdot_ref, run.qddot_ref),
        layout.JOINT_STATES: _joint_states(names, ns, run.q, run.qdot, applied),
        layout.EFFORT_COMMAND: _multiarrays(run.torque_cmd, joint_dim),
    }
    _put_stamps(rows[layout.CLOCK], ns)
    state = np.stack([np.repeat(t[:, None], j, axis=1), run.e, _or_nan(run.s, (n, j)),
                      _or_nan(run.U_hat, (n, j)), _or_nan(run.saturated, (n, j)), run.torque_cmd], axis=1)
    rows[layout.CONTROLLER_STATE] = _multiarrays(state, [("field", layout.CONTROLLER_FIELDS), ("joint", names)])
    if run.torque_applied is not None:
        rows[layout.EFFORT_APPLIED] = _multiarrays(run.torque_applied, joint_dim)
    if run.fault is not None:
        eta = fault_evolution(stored.get("faults"), t, j)
        if eta is None:
            eta = fault_evolution(run.meta.get("faults"), t, j)
        if eta is None:
            eta = (np.nan_to_num(run.fault) != 0).astype(np.float64)
        fault = np.stack([np.repeat(t[:, None], j, axis=1), run.fault, eta], axis=1)
        rows[layout.FAULT] = _multiarrays(fault, [("field", layout.FAULT_FIELDS), ("joint", names)])
    order = [tp for tp in (layout.CLOCK, layout.REFERENCE, layout.JOINT_STATES, layout.EFFORT_COMMAND,
                           layout.CONTROLLER_STATE, layout.EFFORT_APPLIED, layout.FAULT) if tp in rows]
    blobs = [(tp, rows[tp].tobytes(), rows[tp].shape[1]) for tp in order]
    with BagWriter(path, config=stored, overwrite=overwrite, chunk_size=chunk_size) as bag:
        for tp in order:
            bag.add_topic(tp, layout.TOPIC_TYPES[tp], _QOS[tp])
        write = bag.write
        for k, stamp in enumerate(ns.tolist()):
            for tp, blob, size in blobs:
                write(tp, blob[k * size:(k + 1) * size], stamp)
    return Path(path)


# --------------------------------------------------------------------------- loading
def _reorder(topic: str, have: Sequence[str] | None, names: tuple[str, ...]) -> np.ndarray | None:
    """Column permutation taking ``have`` to ``names`` (None: already in order or unlabelled)."""
    if have is None or tuple(have) == names:
        return None
    if sorted(have) != sorted(names):
        raise DomainError(f"{topic} names joints {list(have)}; /dar/joint_states has {list(names)}")
    return np.array([list(have).index(x) for x in names])


def _joint_cols(arr: TopicArrays, field: str, names: tuple[str, ...]) -> np.ndarray | None:
    v = arr[field]
    if v.shape[1] == 0:
        return None
    if v.shape[1] != len(names):
        raise DimensionError(f"{arr.topic} {field} has {v.shape[1]} values per message; expected {len(names)}")
    perm = _reorder(arr.topic, arr.names, names)
    return v if perm is None else v[:, perm]


def _rows_of(arr: TopicArrays, fields: tuple[str, ...], names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Named rows of a labelled (fields x joints) Float64MultiArray topic, each (M, J)."""
    data = arr["data"]
    axes = arr.axes
    if len(data) == 0:
        return {}
    if data.ndim != 3 or len(axes) != 2 or axes[0][1] is None:
        raise DimensionError(f"{arr.topic}: expected a labelled (field x joint) array, got shape "
                             f"{data.shape[1:]} with labels {list(arr.labels)}")
    have = axes[0][1]
    missing = [f for f in fields if f not in have]
    if missing:
        raise DomainError(f"{arr.topic} lacks rows {missing}; it has {list(have)}")
    if data.shape[2] != len(names):
        raise DimensionError(f"{arr.topic} has {data.shape[2]} joint columns; expected {len(names)}")
    perm = _reorder(arr.topic, axes[1][1], names)
    out = {f: data[:, have.index(f), :] for f in fields}
    return out if perm is None else {f: v[:, perm] for f, v in out.items()}


def _vector(arr: TopicArrays, names: tuple[str, ...]) -> np.ndarray:
    data = arr["data"]
    if len(data) == 0:
        return np.zeros((0, len(names)))
    if data.ndim != 2 or data.shape[1] != len(names):
        raise DimensionError(f"{arr.topic}: expected {len(names)} values per message, got shape {data.shape[1:]}")
    axes = arr.axes
    perm = _reorder(arr.topic, axes[0][1] if len(axes) == 1 else None, names)
    return data if perm is None else data[:, perm]


def _match_nearest(grid: np.ndarray, keys: np.ndarray, tol: int) -> tuple[np.ndarray, np.ndarray]:
    """(grid index, source index) pairs: each key [ns] to the nearest grid value within ``tol``;
    of several keys for one sample the first wins."""
    if len(keys) == 0:
        return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
    i = np.clip(np.searchsorted(grid, keys), 1, len(grid) - 1)
    i = np.where(np.abs(keys - grid[i - 1]) <= np.abs(keys - grid[i]), i - 1, i)
    ok = np.abs(keys - grid[i]) <= tol
    return _first(i[ok], np.flatnonzero(ok))


def _first(gi: np.ndarray, si: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    _, first = np.unique(gi, return_index=True)   # the first occurrence per grid sample
    return gi[first], si[first]


def _match_preceding(grid_log: np.ndarray, logs: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    """Each log time to the grid sample with the nearest log time at or before it, if < ``window`` earlier."""
    i = np.searchsorted(grid_log, logs, side="right") - 1
    ok = i >= 0
    ok[ok] = (logs[ok] - grid_log[i[ok]]) < window
    return _first(i[ok], np.flatnonzero(ok))


def _reference_at_states(stamp: np.ndarray, log: np.ndarray, ref_stamp: np.ndarray, ref_log: np.ndarray,
                         q: np.ndarray, qd: np.ndarray | None, qdd: np.ndarray | None) -> tuple[Any, tuple]:
    """Realtime runs: what the controller used at each joint state (stamps and
    log times [ns]): the reference received last before it (the planner's
    timer stamps its own points, at its own rate), moved to the state's stamp
    along its derivatives (controller node, trajectory.shift_reference).
    Returns (pairs of (state index, row)), (q, q̇, q̈) rows."""
    j = np.searchsorted(ref_log, log, side="right") - 1
    ok = j >= 0
    ok[ok] = log[ok] - ref_log[j[ok]] < int(np.median(np.diff(log))) * 50
    states, j = np.flatnonzero(ok), j[ok]
    rows = tuple(None if a is None else a[j] for a in (q, qd, qdd))
    if rows[1] is not None and rows[2] is not None:
        rows = shift_reference(*rows, ((stamp[states] - ref_stamp[j]) * 1e-9)[:, None])
    return (states, np.arange(len(states))), rows


def _place(shape: tuple[int, int], pairs: tuple[np.ndarray, np.ndarray], values: np.ndarray) -> np.ndarray:
    out = np.full(shape, np.nan)
    out[pairs[0]] = values[pairs[1]]
    return out


def _stamp_row_ns(rows: dict[str, np.ndarray]) -> np.ndarray:
    return np.round(rows["stamp"][:, 0] * _NS).astype(np.int64)


def _none_if_empty(a: np.ndarray | None) -> np.ndarray | None:
    return None if a is None or np.isnan(a).all() else a


def load_run(path: str | os.PathLike[str]) -> RunData:
    """A :class:`RunData` from a bag written by :func:`write_run`, by the recorder node, or
    recovered/truncated (see the module docstring for the alignment rules)."""
    config = read_config(path)
    arrays = read_topic_arrays(path)
    js, ref = arrays.get(layout.JOINT_STATES), arrays.get(layout.REFERENCE)
    for topic, arr in ((layout.JOINT_STATES, js), (layout.REFERENCE, ref)):
        if arr is None or len(arr) < 2:
            raise DomainError(f"{path}: {topic} has {0 if arr is None else len(arr)} messages; a run needs "
                              f"at least 2 (topics with arrays: {sorted(arrays)})")
    names = js.names
    stamp, first = np.unique(js.stamp, return_index=True)   # sorted, duplicates dropped
    log = js.log_time[first]
    shape = (len(stamp), len(names))
    q = _joint_cols(js, "position", names)
    if q is None:
        raise DomainError(f"{path}: {layout.JOINT_STATES} carries no positions")
    qd = _joint_cols(js, "velocity", names)
    fields: dict[str, Any] = {"q": q[first], "qdot": None if qd is None else qd[first]}
    period = int(np.median(np.diff(stamp)))                  # [ns], like stamp and log
    tol = period // 4
    log_window = max(1, int(np.median(np.diff(log)))) // 2

    r_q, r_qd, r_qdd = (_joint_cols(ref, f, names) for f in ("position", "velocity", "effort"))
    if config.get("mode") == "realtime":
        pairs, (r_q, r_qd, r_qdd) = _reference_at_states(stamp, log, ref.stamp, ref.log_time, r_q, r_qd, r_qdd)
    else:
        pairs = _match_nearest(stamp, ref.stamp, tol)
    fields["q_ref"] = _place(shape, pairs, r_q)
    fields["qdot_ref"] = None if r_qd is None else _place(shape, pairs, r_qd)
    fields["qddot_ref"] = None if r_qdd is None else _place(shape, pairs, r_qdd)

    t = stamp / _NS
    torque_row = np.full(shape, np.nan)
    cs = arrays.get(layout.CONTROLLER_STATE)
    if cs is not None and len(cs):
        rows = _rows_of(cs, layout.CONTROLLER_FIELDS, names)
        pairs = _match_nearest(stamp, _stamp_row_ns(rows), tol)
        t[pairs[0]] = rows["stamp"][pairs[1], 0]           # the float time the controller used
        for key in ("s", "U_hat", "saturated"):
            fields[key] = _none_if_empty(_place(shape, pairs, rows[key]))
        torque_row = _place(shape, pairs, rows["torque"])

    def by_log(topic: str) -> np.ndarray | None:
        arr = arrays.get(topic)
        if arr is None or len(arr) == 0:
            return None
        return _place(shape, _match_preceding(log, arr.log_time, log_window), _vector(arr, names))

    cmd = by_log(layout.EFFORT_COMMAND)
    fields["torque_cmd"] = torque_row if cmd is None else np.where(np.isnan(cmd), torque_row, cmd)
    fields["torque_applied"] = by_log(layout.EFFORT_APPLIED)
    fa = arrays.get(layout.FAULT)
    if fa is not None and len(fa):
        rows = _rows_of(fa, layout.FAULT_FIELDS, names)
        fields["fault"] = _place(shape, _match_nearest(stamp, _stamp_row_ns(rows), tol), rows["added"])

    keep = np.all([np.isfinite(fields[k]).all(axis=1) for k in ("q", "q_ref", "torque_cmd")], axis=0)
    if config.get("mode") == "realtime" and keep.any():
        # wall-clock stamps: t = 0 is the first sample with a torque reaching the
        # plant (/dar/effort_applied), where the planner starts the path and the
        # fault injector its clock; the controller commands a braked plant
        # before that (a few hundred ms while the injector joins)
        applied = fields["torque_applied"]
        live = keep if applied is None else keep & np.isfinite(applied).all(axis=1)
        t = t - t[live if live.any() else keep][0]
    # realtime: the plant streams before the rest of the graph is up and after
    # it stopped (an emulated-rig session: ~1.5 s of states after the last
    # command); samples before the first answered one and after the last are
    # expected, not a loss worth a warning
    lead, tail = 0, len(keep)
    if config.get("mode") == "realtime" and keep.any():
        answered = np.flatnonzero(keep)
        lead, tail = int(answered[0]), int(answered[-1]) + 1
    lost = int(np.count_nonzero(~keep[lead:tail]))
    if lost:
        warnings.warn(f"{path}: {lost} of {tail - lead} joint-state samples have no matching reference or "
                      f"torque command (or non-finite values) and were dropped", stacklevel=2)
    if np.count_nonzero(keep) < 2:
        raise DomainError(f"{path}: fewer than 2 joint-state samples have a matching reference and torque "
                          f"command (topics: {sorted(arrays)})")
    faults = config.get("faults")
    onsets = sorted({float(f["onset"]) for f in faults if isinstance(f, Mapping) and "onset" in f}) \
        if isinstance(faults, list) else []
    run = RunData(t=t[keep], **{k: (None if v is None else v[keep]) for k, v in fields.items()},
                  segments=[tuple(s) for s in config.get("segments") or ()], fault_onsets=tuple(onsets),
                  joint_names=names, meta=config)
    _warn_if_short(path, run, config, period / _NS)
    return run


#: realtime: how far before its configured end a recording may stop without a warning [s]
REALTIME_END_SLACK_S = 0.01


def _warn_if_short(path: Any, run: RunData, config: Mapping[str, Any], period: float) -> None:
    """TruncatedRunWarning if the data end before the configured duration (else the last segment)."""
    duration = config.get("duration_s")
    if isinstance(duration, (int, float)) and not isinstance(duration, bool) and math.isfinite(duration):
        end, what = float(duration) - period, f"duration {duration} s"   # last sample of the run: duration - dt
    elif run.segments:
        end, what = max(s.t_end for s in run.segments), f"last segment end {max(s.t_end for s in run.segments)} s"
    else:
        return
    # realtime: t = 0 is the first state answered with an applied torque, found to a
    # tick or two (the first command's way through the injector; runs end 1-2 ms
    # short by it): short means more than that, e.g. a recorder that joined late
    slack = max(0.5 * period, REALTIME_END_SLACK_S) if config.get("mode") == "realtime" else 0.5 * period
    if run.t[-1] < end - slack:
        warnings.warn(TruncatedRunWarning(
            f"{path}: the recording ends at t = {run.t[-1]:.6g} s, before the configured run ({what}); "
            f"loaded {run.n_samples} samples"), stacklevel=3)
