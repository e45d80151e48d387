"""One sampled run as a frozen, validated container (STYLE §3, §4).

The offline simulator, the ROS session (from its MCAP recording) and the
analysis tool all build a :class:`RunData` and hand it to
:func:`dar_control.analysis.metrics.run_metrics`; nothing else is needed to
compute the Table-V metrics.

Degenerate inputs, in one place:

- ``t`` must be 1-D, finite, strictly increasing, with at least 2 samples.
- Every per-joint array must be ``(N, J)`` with ``J = len(joint_names)``
  (default 4). A wrong shape raises :class:`~dar_control.errors.DimensionError`
  naming the field, the expected and the given shape.
- Required arrays (``t, q, q_ref, torque_cmd``) must be finite. Optional arrays
  may be ``None`` (not recorded) and may hold NaN for samples where the
  quantity was not recorded (e.g. ``U_hat`` before the controller's first
  state message), but never +-Inf.
- ``segments`` are ``(name, t_start, t_end)`` with unique names, finite
  times, ``t_end > t_start``, sorted by start and non-overlapping. They may
  extend beyond the data (a truncated run): the metrics warn, the container
  does not refuse.
- ``fault_onsets`` are finite times, stored sorted.

Arrays are copied and made read-only, so a RunData never aliases the
caller's buffers.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Mapping, NamedTuple

import numpy as np

from ..errors import DimensionError, DomainError
from ..params import JOINT_NAMES

#: Per-joint array fields that must be present and finite.
REQUIRED_ARRAYS = ("q", "q_ref", "torque_cmd")
#: Per-joint array fields that may be None, or NaN where not recorded.
OPTIONAL_ARRAYS = ("qdot", "qdot_ref", "qddot_ref", "torque_applied", "fault",
             "U_hat", "U_true", "s", "saturated", "q_measured", "qdot_measured")


_T_TOL = 1e-9  # [s] rounding allowance of window bounds


class Segment(NamedTuple):
    """A named time interval of the run [s]; a plain 3-tuple as well."""

    name: str
    t_start: float
    t_end: float


def _readonly(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr


def _joint_array(name: str, value, n: int, j: int, *, allow_nan: bool) -> np.ndarray:
    arr = np.array(value, dtype=float, copy=True)
    if arr.shape != (n, j):
        got = "x".join(map(str, arr.shape)) or "scalar"
        raise DimensionError(f"{name} has the wrong shape; expected {n}x{j} (N samples x joints), got {got}")
    bad = np.isinf(arr) if allow_nan else ~np.isfinite(arr)
    if np.any(bad):
        what = "+-Inf" if allow_nan else "NaN/Inf"
        raise DomainError(f"{name} must be finite; it has {int(np.count_nonzero(bad))} {what} value(s)")
    return _readonly(arr)


def _segments(value) -> tuple[Segment, ...]:
    if isinstance(value, Mapping):
        value = [(k, *v) for k, v in value.items()]
    segs = []
    for item in value:
        try:
            name, t0, t1 = item
            seg = Segment(str(name), float(t0), float(t1))
        except (TypeError, ValueError):
            raise DomainError(f"segments entry {item!r} must be (name, t_start, t_end)") from None
        if not (math.isfinite(seg.t_start) and math.isfinite(seg.t_end)) or seg.t_end <= seg.t_start:
            raise DomainError(f"segment {seg.name!r} = [{seg.t_start}, {seg.t_end}] must be finite "
                              "with t_end > t_start")
        segs.append(seg)
    names = [s.name for s in segs]
    if len(set(names)) != len(names):
        raise DomainError(f"segment names must be unique, got {names}")
    for a, b in zip(segs, segs[1:]):
        if b.t_start < a.t_end:
            raise DomainError(f"segments must be sorted and non-overlapping; {b.name!r} starts at {b.t_start} "
                              f"before {a.name!r} ends at {a.t_end}")
    return tuple(segs)


@dataclass(frozen=True, eq=False)
class RunData:
    """A sampled run: N samples of J joints (SI units, angles in rad).

    Attributes
    ----------
    t : (N,) time [s], strictly increasing.
    q, q_ref : (N, J) joint angle and its reference [rad].
    torque_cmd : (N, J) controller output [N m].
    qdot, qdot_ref, qddot_ref : (N, J) [rad/s, rad/s, rad/s^2] or None.
    torque_applied : (N, J) torque reaching the plant after faults [N m] or None.
    fault : (N, J) what the fault injector added, applied - commanded [N m] or None.
    U_hat, U_true : (N, J) adaptive estimate / true lumped uncertainty [N m] or None
        (U_true exists in simulation only).
    s : (N, J) sliding variables or None.
    saturated : (N, J) 1.0 where the boundary-layer switch saturated (bool or
        fraction, stored as float) or None.
    segments : ((name, t_start, t_end), ...), e.g. phase1, grasp, phase2, hold.
    fault_onsets : fault start times [s], sorted.
    joint_names : default ('q1', 'q2', 'q3', 'q4').
    meta : free-form description (controller, alpha, ...); not validated.
    q_measured, qdot_measured : (N, J) what the controller was given where a
        simulated sensor made it differ from ``q`` / ``qdot``, the arms' true
        state (``--encoder``) [rad, rad/s], or None.
    """

    t: np.ndarray
    q: np.ndarray
    q_ref: np.ndarray
    torque_cmd: np.ndarray
    qdot: np.ndarray | None = None
    qdot_ref: np.ndarray | None = None
    qddot_ref: np.ndarray | None = None
    torque_applied: np.ndarray | None = None
    fault: np.ndarray | None = None
    U_hat: np.ndarray | None = None
    U_true: np.ndarray | None = None
    s: np.ndarray | None = None
    saturated: np.ndarray | None = None
    segments: tuple[Segment, ...] = ()
    fault_onsets: tuple[float, ...] = ()
    joint_names: tuple[str, ...] = JOINT_NAMES
    meta: dict[str, Any] = field(default_factory=dict)
    q_measured: np.ndarray | None = None
    qdot_measured: np.ndarray | None = None

    def __post_init__(self) -> None:
        put = object.__setattr__
        t = np.array(self.t, dtype=float, copy=True)
        if t.ndim != 1:
            got = "x".join(map(str, t.shape)) or "scalar"
            raise DimensionError(f"t has the wrong shape; expected N (1-D), got {got}")
        if t.size < 2:
            raise DomainError(f"t must have at least 2 samples, got {t.size}")
        if not np.all(np.isfinite(t)):
            raise DomainError(f"t must be finite; it has {int(np.count_nonzero(~np.isfinite(t)))} NaN/Inf value(s)")
        steps = np.diff(t)
        if np.any(steps <= 0):
            k = int(np.argmax(steps <= 0))
            raise DomainError(f"t must be strictly increasing; t[{k + 1}] = {t[k + 1]!r} <= t[{k}] = {t[k]!r}")
        put(self, "t", _readonly(t))
        names = tuple(str(n) for n in self.joint_names)
        if not names or len(set(names)) != len(names):
            raise DomainError(f"joint_names must be non-empty and unique, got {names}")
        put(self, "joint_names", names)
        n, j = t.size, len(names)
        for name in REQUIRED_ARRAYS:
            put(self, name, _joint_array(name, getattr(self, name), n, j, allow_nan=False))
        for name in OPTIONAL_ARRAYS:
            value = getattr(self, name)
            if value is not None:
                put(self, name, _joint_array(name, value, n, j, allow_nan=True))
        put(self, "segments", _segments(self.segments))
        onsets = []
        for x in self.fault_onsets:
            try:
                onsets.append(float(x))
            except (TypeError, ValueError):
                raise DomainError(f"fault_onsets entry {x!r} must be a number") from None
        if not all(math.isfinite(x) for x in onsets):
            raise DomainError(f"fault_onsets must be finite, got {onsets}")
        put(self, "fault_onsets", tuple(sorted(onsets)))
        if not isinstance(self.meta, Mapping):
            raise DomainError(f"meta must be a mapping, got {type(self.meta).__name__}")
        put(self, "meta", dict(self.meta))

    # ------------------------------------------------------------------ views
    @classmethod
    def from_arrays(cls, **kwargs) -> "RunData":
        """Build a RunData; optional arrays not given are None.

        Accepts every field name of the dataclass and nothing else; an
        unknown keyword raises ``TypeError`` listing the allowed ones.
        ``segments`` may also be a mapping ``{name: (t_start, t_end)}``.
        """
        allowed = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(kwargs) - allowed)
        if unknown:
            raise TypeError(f"RunData.from_arrays got unknown field(s) {unknown}; allowed {sorted(allowed)}")
        missing = [k for k in ("t", *REQUIRED_ARRAYS) if k not in kwargs]
        if missing:
            raise TypeError(f"RunData.from_arrays is missing required field(s) {missing}")
        for name in OPTIONAL_ARRAYS:
            kwargs.setdefault(name, None)
        return cls(**kwargs)

    @property
    def e(self) -> np.ndarray:
        """Tracking error e = q - q_ref [rad], (N, J)."""
        return self.q - self.q_ref

    @property
    def n_samples(self) -> int:
        return int(self.t.size)

    def segment(self, name: str) -> Segment | None:
        """The segment called ``name``, or None if the run has none."""
        for seg in self.segments:
            if seg.name == name:
                return seg
        return None

    def window(self, t_start: float, t_end: float) -> "RunData":
        """The samples with t_start <= t <= t_end as a new RunData.

        The bounds are inclusive up to 1 ns, so that sample times computed
        as ``k * dt`` are not lost to rounding (0.7000000000000001 > 0.7).

        The schedule (``segments``, ``fault_onsets``) is kept as it is: it
        describes the run, not the data, so metrics of a window that cuts a
        phase report the cut (warnings) instead of a shortened phase. Raises
        DomainError if the window holds fewer than 2 samples.
        """
        t_start, t_end = float(t_start), float(t_end)
        mask = (self.t >= t_start - _T_TOL) & (self.t <= t_end + _T_TOL)
        if np.count_nonzero(mask) < 2:
            raise DomainError(f"window [{t_start}, {t_end}] s holds {int(np.count_nonzero(mask))} sample(s); "
                              f"need >= 2 within the data [{self.t[0]}, {self.t[-1]}] s")
        arrays = {name: (None if getattr(self, name) is None else getattr(self, name)[mask])
                  for name in ("t", *REQUIRED_ARRAYS, *OPTIONAL_ARRAYS)}
        return RunData(**arrays, segments=self.segments, fault_onsets=self.fault_onsets,
                       joint_names=self.joint_names, meta=self.meta)

    def segment_window(self, name: str) -> "RunData":
        """:meth:`window` over the segment ``name``; DomainError if it is absent."""
        seg = self.segment(name)
        if seg is None:
            raise DomainError(f"run has no segment {name!r}; it has {[s.name for s in self.segments]}")
        return self.window(seg.t_start, seg.t_end)

