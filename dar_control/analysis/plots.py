"""The figures of Tuan & Ha (2024, Sec. 6) from recorded or simulated runs.

Each function takes ``runs``, a sequence of ``(label, RunData)`` overlaid in
one figure (e.g. alpha = 0.8 / 0.9 / 0.95, as the paper overlays its
fractional orders), and returns a matplotlib Figure; :func:`save_all` writes
every figure as PNG. Angles are shown in degrees, torques in N m, times in s.
Segments (phase 1, grasp, phase 2, hold) are shaded and labelled, fault
onsets drawn as vertical dashed lines.

==========================  =========================================================
function                    paper
==========================  =========================================================
:func:`joint_rotation`      Figs. 3-6 (simulation), 10-13 (experiment): q_i and q_d,i
:func:`tracking_errors`     Figs. 7-8, 14-15: e_i = q_i - q_d,i
:func:`control_torques`     Figs. 16-17: control inputs T_i (commanded; applied dashed)
:func:`uncertainty`         Fig. 20: Û and, where U is known (simulation), U - Û
:func:`object_path`         Figs. 18-19: object path from FK(q), obstacle, planned arc
:func:`sliding_variables`   (not in the paper) the sliding variables s_i
:func:`link_status`         (not in the paper) the myRIO link's rates and round trip
==========================  =========================================================

Plain matplotlib with the Agg backend, no rclpy (STYLE §1). Figures are
created with :class:`matplotlib.figure.Figure` directly (no pyplot state), so
they are safe in worker processes and are garbage-collected. One module past
500 lines: the figures share the phase shading, fault marks and legends,
and the table above is the reader's map of it.
"""
from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import Any, Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.transforms import blended_transform_factory  # noqa: E402

from dar_control.kinematics import forward_kinematics  # noqa: E402
from dar_control.model import pack  # noqa: E402
from dar_control.params import RobotParams, deep_update, load_yaml  # noqa: E402
from dar_control.trajectory import PaperTrajectory, PathParams  # noqa: E402

from .run import RunData  # noqa: E402

Runs = Sequence[tuple[str, RunData]]

PHASE_COLOURS = {"phase1": "#dbe9f6", "grasp": "#eeeeee", "phase2": "#fde7cf", "hold": "#f6f6f6"}
PHASE_LABELS = {"phase1": "phase 1", "grasp": "grasp", "phase2": "phase 2", "hold": "hold"}
REF_STYLE = dict(color="black", linestyle="--", linewidth=1.2)
DPI = 120

#: File stems written by :func:`save_all`, in the order of the report.
FIGURES = ("rotation_q1", "rotation_q2", "rotation_q3", "rotation_q4", "tracking_errors",
           "control_torques", "uncertainty", "object_path", "sliding_variables")


class PlotWarning(UserWarning):
    """A figure drawn with less than it should show (e.g. no obstacle geometry)."""


# ------------------------------------------------------------------ helpers
def _colours(n: int) -> list:
    cmap = matplotlib.colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


def _first(runs: Runs) -> RunData:
    if not runs:
        raise ValueError("runs must hold at least one (label, RunData)")
    return runs[0][1]


def _fault_marks(runs: Runs) -> list[tuple[float, str]]:
    """(onset, text) of every fault onset of any run; the joint named from meta['faults']."""
    marks: dict[float, set[str]] = {}
    for _, run in runs:
        faults = run.meta.get("faults") if isinstance(run.meta, Mapping) else None
        named = False
        if isinstance(faults, list):
            for f in faults:
                if isinstance(f, Mapping) and "onset" in f and "joint" in f:
                    marks.setdefault(float(f["onset"]), set()).add(f"q{int(f['joint'])}")
                    named = True
        if not named:
            for t in run.fault_onsets:
                marks.setdefault(float(t), set())
    return [(t, "fault " + ", ".join(sorted(j)) if j else "fault") for t, j in sorted(marks.items())]


def _decorate(axes: Sequence[Any], runs: Runs, *, label_top: bool = True) -> None:
    """Phase shading (labels on the first axis), fault-onset lines (labels on the first axis)."""
    run = _first(runs)
    t_end = max(float(r.t[-1]) for _, r in runs)
    for k, ax in enumerate(axes):
        trans = blended_transform_factory(ax.transData, ax.transAxes)
        for seg in run.segments:
            if seg.t_start >= t_end:
                continue
            ax.axvspan(seg.t_start, min(seg.t_end, t_end), color=PHASE_COLOURS.get(seg.name, "#f3f3f3"),
                       zorder=0, linewidth=0)
            if k == 0 and label_top:
                mid = 0.5 * (seg.t_start + min(seg.t_end, t_end))
                ax.text(mid, 0.98, PHASE_LABELS.get(seg.name, seg.name), transform=trans, ha="center",
                        va="top", fontsize=7, color="0.35")
        for onset, text in _fault_marks(runs):
            if onset > t_end:
                continue
            ax.axvline(onset, color="tab:red", linestyle=":", linewidth=1.0, zorder=1)
            if k == 0:
                ax.text(onset, 0.88, f"{text} ({onset:g} s)", transform=trans, fontsize=7, color="tab:red",
                        va="top", ha="right", rotation=90, zorder=5,
                        bbox=dict(facecolor="white", alpha=0.7, edgecolor="none", pad=0.8))
        ax.set_xlim(min(float(r.t[0]) for _, r in runs), t_end)
        ax.grid(True, linewidth=0.4, alpha=0.5)


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and bool(np.allclose(a, b, atol=1e-12, equal_nan=True))


def _joint_index(run: RunData, joint: int | str) -> int:
    if isinstance(joint, str):
        return run.joint_names.index(joint)
    if not 0 <= joint < len(run.joint_names):
        raise ValueError(f"joint = {joint} is out of range; allowed 0..{len(run.joint_names) - 1}")
    return int(joint)


def _legend(ax: Any, **kw: Any) -> None:
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(fontsize=7, loc=kw.pop("loc", "best"), framealpha=0.85, **kw)


def _top_legend(fig: Figure, axes: Sequence[Any], title: str, ncol: int = 4) -> None:
    """Suptitle, one figure-level legend (the handles of ``axes``) under it, outside
    the plots so that no curve is hidden, and tight_layout below both."""
    handles, labels = [], []
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    h = fig.get_figheight()
    fig.text(0.5, 1.0 - 0.08 / h, title, fontsize=11, ha="center", va="top")  # not a suptitle: tight_layout
    rows = max(1, math.ceil(len(labels) / ncol)) if handles else 0              # would reserve room for it twice
    top = 1.0 - (0.4 + 0.17 * rows) / h
    fig.tight_layout(rect=(0, 0, 1, top))
    if handles:
        fig.legend(handles, labels, loc="lower center", bbox_to_anchor=(0.5, top), ncol=ncol, fontsize=7,
                   frameon=False)


# ------------------------------------------------------------------ figures
def joint_rotation(runs: Runs, joint: int | str) -> Figure:
    """q_j of every run against its reference q_d,j [deg] (Figs. 3-6), and below
    it the error q_j - q_d,j [deg], which shows what the top panel's scale hides
    (the paper's "when zooming in")."""
    run0 = _first(runs)
    j = _joint_index(run0, joint)
    name = run0.joint_names[j]
    sym = f"{name[0]}_{{{name[1:]}}}"
    fig = Figure(figsize=(8, 5.6), dpi=DPI)
    ax, ax_e = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [2.3, 1]})
    _decorate([ax, ax_e], runs)
    refs: list[tuple[str, np.ndarray, np.ndarray]] = []
    for label, run in runs:
        if not any(_same(run.q_ref[:, j], r) for _, _, r in refs):
            refs.append((label, run.t, run.q_ref[:, j]))
    for k, (label, t, ref) in enumerate(refs):
        ax.plot(t, np.degrees(ref), **REF_STYLE, zorder=3,
                label=f"reference ${name[0]}_{{d,{name[1:]}}}$" + (f" ({label})" if len(refs) > 1 else ""))
    for (label, run), c in zip(runs, _colours(len(runs))):
        ax.plot(run.t, np.degrees(run.q[:, j]), color=c, linewidth=1.3, label=label, zorder=2)
        ax_e.plot(run.t, np.degrees(run.e[:, j]), color=c, linewidth=1.1)
    ax_e.axhline(0.0, color="black", linewidth=0.6)
    ax_e.set_xlabel("time t (s)")
    ax.set_ylabel(f"${sym}$ (deg)")
    ax_e.set_ylabel(f"${sym} - {name[0]}_{{d,{name[1:]}}}$ (deg)")
    ax.set_title(f"Link {j + 1} rotation ${sym}$ and its reference")
    _legend(ax, loc="center right")
    fig.tight_layout()
    return fig


def _per_joint(runs: Runs, title: str, ylabel: str, series, ncol: int = 4,
               proxies: Sequence[tuple[dict, str]] = ()) -> Figure:
    """One row per joint; ``series(run, j, label, colour)`` -> list of (y, style, label);
    ``proxies``: extra legend entries (style, label) without data."""
    run0 = _first(runs)
    nj = len(run0.joint_names)
    fig = Figure(figsize=(8, 2.0 * nj + 0.6), dpi=DPI)
    axes = fig.subplots(nj, 1, sharex=True, squeeze=False)[:, 0]
    _decorate(axes, runs)
    for j, ax in enumerate(axes):
        for (label, run), c in zip(runs, _colours(len(runs))):
            for y, style, lab in series(run, j, label, c):
                ax.plot(run.t, y, **style, label=lab)
        name = run0.joint_names[j]
        ax.set_ylabel(ylabel.replace("{i}", name[1:]))
    axes[-1].set_xlabel("time t (s)")
    for style, lab in proxies:
        axes[0].plot([], [], **style, label=lab)
    _top_legend(fig, axes, title, ncol)
    return fig


def _zoom_start(run: RunData) -> float:
    """Start of the tracking-error zoom: the end of the last reference move
    (phase 2), else the first fault onset, else the run's midpoint."""
    t0, t1 = float(run.t[0]), float(run.t[-1])
    seg = run.segment("phase2")
    if seg is not None and t0 < seg.t_end < t1:
        return seg.t_end
    onsets = [x for x in run.fault_onsets if t0 < x < t1]
    return onsets[0] if onsets else 0.5 * (t0 + t1)


def _steady_windows(run: RunData) -> list[tuple[float, float]]:
    """The steady windows of run_metrics (last 1 s of each phase window, from the move's end)."""
    from .windowed import end_windows
    out = []
    for name, tail in (("phase1", "grasp"), ("phase2", "hold")):
        seg, rest = run.segment(name), run.segment(tail)
        if seg is not None and rest is not None and seg.t_end < min(rest.t_end, float(run.t[-1])):
            out.append(end_windows(seg.t_end, min(rest.t_end, float(run.t[-1])))[0])
    return out


def tracking_errors(runs: Runs) -> Figure:
    """e_i = q_i - q_d,i [deg] per joint (Figs. 7-8), with a second column that
    zooms on the time after the last reference move on its own y-scale, where
    a residual ringing is too small to see at the move's scale. The steady
    windows of the metrics (last 1 s of each phase window) are hatched and,
    where the error comes near it, the ±0.05° error-settling band is drawn."""
    from .windowed import ERROR_BAND
    run0 = _first(runs)
    nj = len(run0.joint_names)
    fig = Figure(figsize=(11, 2.0 * nj + 0.6), dpi=DPI)
    axes = fig.subplots(nj, 2, sharex="col", squeeze=False, gridspec_kw={"width_ratios": [1.7, 1]})
    _decorate(axes[:, 0], runs)
    _decorate(axes[:, 1], runs, label_top=False)
    for txt in list(axes[0, 1].texts):      # fault labels sit before the zoom's start
        txt.remove()
    tz = _zoom_start(run0)
    t_end = max(float(r.t[-1]) for _, r in runs)
    band = math.degrees(ERROR_BAND)
    for j in range(nj):
        peak = 0.0
        for (label, run), c in zip(runs, _colours(len(runs))):
            e = np.degrees(run.e[:, j])
            for ax in axes[j]:
                ax.plot(run.t, e, color=c, linewidth=1.1, label=label if j == 0 and ax is axes[j, 0] else None)
            sel = run.t >= tz
            if np.any(sel):
                peak = max(peak, float(np.max(np.abs(e[sel]))))
        for ax in axes[j]:
            for a, b in _steady_windows(run0):
                ax.axvspan(a, b, facecolor="none", edgecolor="tab:green", hatch="///", linewidth=0, alpha=0.35,
                           zorder=0.5)
        lim = max(1.15 * peak, 1e-3)
        zax = axes[j, 1]
        zax.set_xlim(tz, t_end)
        zax.set_ylim(-lim, lim)
        if peak >= 0.3 * band:              # else the band lines would squash the curves
            for sgn in (1, -1):
                zax.axhline(sgn * band, color="0.35", linewidth=0.8, linestyle="--")
        zax.axhline(0.0, color="0.3", linewidth=0.5)
        axes[j, 0].set_ylabel(f"$e_{{{run0.joint_names[j][1:]}}}$ (deg)")
    axes[0, 1].set_title(f"zoom: t ≥ {tz:g} s, own scale", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time t (s)")
    axes[0, 0].fill_between([], [], facecolor="none", edgecolor="tab:green", hatch="///", linewidth=0,
                            label="steady window (last 1 s of a phase)")
    axes[0, 0].plot([], [], color="0.35", linewidth=0.8, linestyle="--", label=f"±{band:g}° settling band")
    _top_legend(fig, [axes[0, 0]], "Tracking errors $e_i = q_i - q_{d,i}$", ncol=len(runs) + 2)
    return fig


def control_torques(runs: Runs) -> Figure:
    """Commanded torque T_i [N m] per joint, applied torque dashed where faults change it (Figs. 16-17)."""
    def series(run: RunData, j: int, label: str, c: Any):
        out = [(run.torque_cmd[:, j], dict(color=c, linewidth=1.1), label)]
        app = run.torque_applied
        if app is not None and not np.allclose(app[:, j], run.torque_cmd[:, j], equal_nan=True):
            out.append((app[:, j], dict(color=c, linewidth=0.9, linestyle="--", alpha=0.8), None))
        return out
    return _per_joint(runs, "Control torques $T_i$ (solid: commanded; dashed: applied, after the faults)",
                      "$T_{i}$ (N m)", series, ncol=len(runs) + 2,
                      proxies=[(dict(color="0.2", linewidth=1.1), "commanded"),
                               (dict(color="0.2", linewidth=0.9, linestyle="--"), "applied (after the faults)")])


def uncertainty(runs: Runs) -> Figure:
    """Û_i [N m] per joint; with U_true also U_i (dotted) and a second column U_i - Û_i (Fig. 20).

    A bag does not record U (it exists in simulation only): then Û alone is
    drawn and the title says so.
    """
    run0 = _first(runs)
    nj = len(run0.joint_names)
    have_hat = [(lab, r) for lab, r in runs if r.U_hat is not None]
    have_true = any(r.U_true is not None for _, r in have_hat)
    ncol = 2 if have_true else 1
    fig = Figure(figsize=(8 if ncol == 1 else 12, 2.0 * nj + 0.8), dpi=DPI)
    axes = fig.subplots(nj, ncol, sharex=True, squeeze=False)
    for col in range(ncol):
        _decorate(axes[:, col], runs)
    colours = dict(zip([lab for lab, _ in runs], _colours(len(runs))))
    for j in range(nj):
        ax = axes[j, 0]
        name = run0.joint_names[j]
        for lab, run in have_hat:
            c = colours[lab]
            ax.plot(run.t, run.U_hat[:, j], color=c, linewidth=1.1, label=lab if j == 0 else None)
            if run.U_true is not None:
                ax.plot(run.t, run.U_true[:, j], color=c, linewidth=0.9, linestyle=":")
                axes[j, 1].plot(run.t, run.U_true[:, j] - run.U_hat[:, j], color=c, linewidth=1.1,
                                label=lab if j == 0 else None)
        ax.set_ylabel(f"$\\hat U_{{{name[1:]}}}$ (N m)")
        if ncol == 2:
            axes[j, 1].set_ylabel(f"$U_{{{name[1:]}}} - \\hat U_{{{name[1:]}}}$ (N m)")
            axes[j, 1].axhline(0.0, color="0.3", linewidth=0.6)
    for col in range(ncol):
        axes[-1, col].set_xlabel("time t (s)")
    if not have_hat:
        title = "Adaptive estimate $\\hat U$: not recorded in these runs"
    elif have_true:
        title = "Lumped uncertainty: estimate $\\hat U$ and true $U$ (left), estimation error $U - \\hat U$ (right)"
    else:
        title = "Adaptive estimate $\\hat U$ (the true $U$ is not recorded in bags: $\\hat U$ only)"
    if have_true:
        axes[0, 0].plot([], [], color="0.2", linewidth=1.1, label="$\\hat U$ (estimate)")
        axes[0, 0].plot([], [], color="0.2", linewidth=0.9, linestyle=":", label="$U$ (true, simulation)")
    _top_legend(fig, [axes[0, 0]], title, ncol=len(runs) + 2)
    return fig


def sliding_variables(runs: Runs) -> Figure:
    """The sliding variables s_i of the controller (eq. 19/33), per joint."""
    none = all(r.s is None for _, r in runs)
    gains = _first(runs).meta.get("gains")
    eps = gains.get("epsilon") if isinstance(gains, Mapping) else None

    def series(run: RunData, j: int, label: str, c: Any):
        return [] if run.s is None else [(run.s[:, j], dict(color=c, linewidth=1.1), label)]
    fig = _per_joint(runs, "Sliding variables $s_i$" + (": not recorded in these runs" if none else ""),
                     "$s_{i}$ (rad s$^{1-\\alpha}$)", series,
                     proxies=[(dict(color="0.4", linewidth=0.8, linestyle="--"),
                               f"boundary layer $\\pm\\varepsilon$ = ±{eps:g} (drawn where |s| comes near)")]
                     if isinstance(eps, (int, float)) else ())
    if isinstance(eps, (int, float)) and not none:
        for j, ax in enumerate(fig.axes[:len(_first(runs).joint_names)]):
            peak = max(float(np.nanmax(np.abs(r.s[:, j]))) for _, r in runs if r.s is not None)
            if peak >= 0.5 * eps:          # else the lines would squash the curves
                lim = ax.get_ylim()
                for sgn in (1, -1):
                    ax.axhline(sgn * eps, color="0.4", linewidth=0.8, linestyle="--")
                ax.set_ylim(min(lim[0], -1.1 * eps) if lim[0] < -0.5 * eps else lim[0],
                            max(lim[1], 1.1 * eps) if lim[1] > 0.5 * eps else lim[1])
    return fig


# ---------------------------------------------------------------- workspace
def scenario_geometry(meta: Mapping[str, Any]) -> tuple[RobotParams, PaperTrajectory]:
    """Robot and path of a run from its stored configuration.

    ``config/paper.yaml`` merged with ``meta['params_file']`` (if it can be
    read here), then ``meta['robot']`` / ``meta['trajectory']`` and
    ``meta['arc_angle_deg']`` where the configuration carries them. Raises
    DarError (ConfigError) if the result is not a valid scenario.
    """
    data = load_yaml()
    pf = meta.get("params_file")
    if pf:
        if Path(pf).is_file():
            data = deep_update(data, load_yaml(pf))
        else:
            warnings.warn(PlotWarning(f"params_file {pf!r} of the run is not readable here; "
                                      "workspace geometry from config/paper.yaml"), stacklevel=2)
    for key in ("robot", "trajectory"):
        if isinstance(meta.get(key), Mapping):
            data = deep_update(data, {key: dict(meta[key])})
    if isinstance(meta.get("arc_angle_deg"), (int, float)):
        data = deep_update(data, {"trajectory": {"arc_angle_deg": float(meta["arc_angle_deg"])}})
    robot = RobotParams.from_dict(data["robot"])
    return robot, PaperTrajectory(robot, PathParams.from_dict(data["trajectory"]))


def gripper_positions(robot: RobotParams, q: np.ndarray) -> np.ndarray:
    """FK of every sample (Remark 2): (N, 2, 2), [k, a] = (x, y) of gripper a [m]."""
    P = pack(robot)
    q = np.ascontiguousarray(q, dtype=np.float64)
    out = np.empty((q.shape[0], 2, 2))
    for k in range(q.shape[0]):
        forward_kinematics(P, q[k], out[k])
    return out


def _links(robot: RobotParams, q: np.ndarray) -> list[np.ndarray]:
    """Polyline base-elbow-tip of each arm at one configuration [m]."""
    out = []
    for a, base in enumerate((robot.base1, robot.base2)):
        qa, qb = q[2 * a], q[2 * a + 1]
        elbow = base + robot.l[2 * a] * np.array([math.cos(qa), math.sin(qa)])
        tip = elbow + robot.l[2 * a + 1] * np.array([math.cos(qa + qb), math.sin(qa + qb)])
        out.append(np.array([base, elbow, tip]))
    return out


def object_path(runs: Runs, geometry: tuple[RobotParams, PaperTrajectory] | None = None) -> Figure:
    """Object and gripper paths in the workspace [mm] from FK(q) (Figs. 18-19).

    Left: the whole workspace, the arms at the start and at the end, the
    gripper paths (thin) and the object centre, the midpoint of the grippers
    (thick, from the start of phase 2, when the arms carry it). Right, top: a
    zoom on the carried part. Right, bottom: the object's distance from its
    planned position |r - r_d| [mm], where r_d = midpoint of FK(q_d): the run
    differences the workspace scale hides. The obstacle centre and the arc
    come from the run's configuration (:func:`scenario_geometry`); the paper
    gives no obstacle size, so only its centre is marked.
    """
    run0 = _first(runs)
    if geometry is None:
        try:
            geometry = scenario_geometry(run0.meta)
        except Exception as exc:  # noqa: BLE001 - draw the paths without the obstacle
            warnings.warn(PlotWarning(f"no workspace geometry for the object path ({exc}); "
                                      "paper robot, no obstacle drawn"), stacklevel=2)
            geometry = None
    robot = geometry[0] if geometry else RobotParams.from_dict(load_yaml()["robot"])
    traj = geometry[1] if geometry else None
    fig = Figure(figsize=(11, 6.4), dpi=DPI)
    gs = fig.add_gridspec(2, 2, width_ratios=[1.3, 1], height_ratios=[1.6, 1])
    ax, zoom, ax_d = fig.add_subplot(gs[:, 0]), fig.add_subplot(gs[0, 1]), fig.add_subplot(gs[1, 1])
    seg2 = run0.segment("phase2")
    t_carry = seg2.t_start if seg2 is not None else float(run0.t[0])
    carried = t_carry < float(run0.t[-1]) - 1e-9 and np.count_nonzero(run0.t >= t_carry - 1e-9) >= 2
    if not carried:     # the data end before phase 2 (a short or truncated run): grippers only
        t_carry = float(run0.t[0])
    mm = 1e3
    for a_ in (ax, zoom):
        if traj is not None:
            c, R = traj.path.obstacle_centre * mm, traj.path.arc_radius * mm
            th = np.linspace(0, 2 * np.pi, 361)
            a_.plot(c[0] + R * np.cos(th), c[1] + R * np.sin(th), color="0.75", linewidth=0.7, linestyle=":")
            a_.plot(*c, marker="X", markersize=9, color="tab:red", linestyle="none",
                    label="obstacle centre (size not given)" if a_ is ax else None)
            t_arc = np.linspace(traj.phases[2][1], traj.phases[2][2], 200)
            arc = traj.object_positions(t_arc) * mm
            a_.plot(arc[:, 0], arc[:, 1], color="tab:red", linewidth=5, alpha=0.2, solid_capstyle="butt",
                    label=f"planned arc: R = {R:g} mm, {traj.path.arc_angle_deg:g}° clockwise" if a_ is ax else None)
    for when, q, shade in (("0", run0.q[0], "0.75"), (f"{run0.t[-1]:.1f} s", run0.q[-1], "0.45")):
        for k, arm in enumerate(_links(robot, q)):
            ax.plot(arm[:, 0] * mm, arm[:, 1] * mm, "o-", color=shade, linewidth=2, markersize=3, zorder=1,
                    label=f"arms at t = {when}" if k == 0 else None)
    ref = gripper_positions(robot, run0.q_ref) * mm
    ref_mid = ref.mean(axis=1)
    carry0 = run0.t >= t_carry - 1e-9
    for a_ in (ax, zoom):
        for g in range(2):
            a_.plot(ref[:, g, 0], ref[:, g, 1], **REF_STYLE,
                    label="reference: FK of $q_d$" if g == 0 and a_ is ax else None)
    for (label, run), c in zip(runs, _colours(len(runs))):
        p = gripper_positions(robot, run.q) * mm
        carry = run.t >= t_carry - 1e-9
        mid = p.mean(axis=1)
        for a_ in (ax, zoom):
            for g in range(2):
                a_.plot(p[:, g, 0], p[:, g, 1], color=c, linewidth=0.8, alpha=0.7)
            if carried:
                a_.plot(mid[carry, 0], mid[carry, 1], color=c, linewidth=1.8,
                        label=f"object, {label}" if a_ is ax else None)
            elif a_ is ax:
                a_.plot([], [], color=c, linewidth=1.8, label=f"grippers, {label}")
        rmid = gripper_positions(robot, run.q_ref).mean(axis=1) * mm
        ax_d.plot(run.t[carry], np.hypot(*(mid[carry] - rmid[carry]).T) * 1e3, color=c, linewidth=1.1)
    if traj is not None:
        pick = traj.path.gripper_pick.mean(axis=0) * mm
        end = traj.object_position(traj.phases[2][2]) * mm
    else:
        pick, end = (ref_mid[np.argmax(carry0)], ref_mid[-1]) if carried else (None, None)
    for a_ in (ax, zoom):
        lab = a_ is ax
        a_.plot(*ref[0].T, "s", color="0.2", markersize=4, label="start" if lab else None)
        if pick is not None:
            a_.plot(*pick, "o", color="0.2", markersize=5, label="pick" if lab else None)
            a_.plot(*end, "*", color="0.2", markersize=10, label="destination" if lab else None)
        a_.set_xlabel("x (mm)")
        a_.set_ylabel("y (mm)")
        a_.set_aspect("equal", adjustable="datalim" if lab else "box")
        a_.grid(True, linewidth=0.4, alpha=0.5)
    box = [ref_mid[carry0]] if carried else []
    if traj is not None:
        box.append(traj.object_positions(np.linspace(traj.phases[2][1], traj.phases[2][2], 50)) * mm)
    pm = np.concatenate(box) if box else ref.reshape(-1, 2)
    lo, hi = pm.min(axis=0), pm.max(axis=0)
    pad = 0.12 * float(np.max(hi - lo)) + 2.0
    zoom.set_xlim(lo[0] - pad, hi[0] + pad)
    zoom.set_ylim(lo[1] - pad, hi[1] + pad)
    zoom.set_title("zoom: phase 2, the carried object" if carried else
                   "zoom: planned arc (the data end before phase 2)", fontsize=9)
    ax.set_title("workspace: grippers (thin), object centre (thick)", fontsize=9)
    _decorate([ax_d], [(lab, r.window(t_carry, float(r.t[-1])) if carried else r) for lab, r in runs],
              label_top=False)
    ax_d.set_xlabel("time t (s)")
    ax_d.set_ylabel("$|r - r_d|$ (µm)")
    ax_d.set_title(("object" if carried else "gripper midpoint") +
                   " position error (midpoint of FK(q) vs of FK($q_d$))", fontsize=9)
    fig.suptitle("Object path from forward kinematics of q, with the obstacle", fontsize=11)
    handles, labels = ax.get_legend_handles_labels()
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=7, framealpha=0.85)
    return fig


def link_status(timelines: Sequence[tuple[str, Any]]) -> Figure:
    """The myRIO link over a run (not in the paper): states and commands per
    second, and the command round trip, per ``(label, analysis.link.LinkTimeline)``;
    windows where the link was not ACTIVE (not driving) are shaded. While
    ACTIVE, a command rate below the state rate is efforts merged by the
    bridge's newest-only reader; how to read it: docs/hardware_bringup.md §4a."""
    fig = Figure(figsize=(8, 5.6), dpi=DPI)
    ax_r, ax_t = fig.subplots(2, 1, sharex=True)
    for (label, tl), c in zip(timelines, _colours(len(timelines))):
        ax_r.plot(tl.t_s, tl.state_rate_hz, color=c, linewidth=1.1, label=label)
        ax_r.plot(tl.t_s, tl.command_rate_hz, color=c, linewidth=1.0, linestyle="--")
        ax_t.plot(tl.t_s, tl.rtt_us_p50 * 1e-3, color=c, linewidth=1.1)
        ax_t.plot(tl.t_s, tl.rtt_us_p99 * 1e-3, color=c, linewidth=0.9, linestyle=":")
        if len(timelines) == 1 and (~tl.active).any():
            ax_r.fill_between(tl.t_s, 0, 1, where=~tl.active, step="pre", color="#dddddd", alpha=0.7,
                              transform=ax_r.get_xaxis_transform(), linewidth=0)
    ax_r.set_ylabel("frames per second (1/s)")
    ax_r.set_ylim(bottom=0)
    ax_t.set_ylabel("command round trip (ms)")
    ax_t.set_yscale("log")
    ax_t.set_xlabel("time since the first status t (s)")
    for style, text in ((dict(color="grey"), "states/s; round trip p50"),
                        (dict(color="grey", linestyle="--"), "commands/s"),
                        (dict(color="grey", linestyle=":"), "round trip p99")):
        ax_r.plot([], [], **style, label=text)
    handles, labels = ax_r.get_legend_handles_labels()
    title = "myRIO link over the run" + (" (grey: not driving)" if len(timelines) == 1 else "")
    fig.suptitle(title, fontsize=11)
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    fig.legend(handles, labels, loc="lower center", ncol=2, fontsize=7, framealpha=0.85)
    return fig


# ------------------------------------------------------------------- output
def make_figures(runs: Runs, geometry: tuple[RobotParams, PaperTrajectory] | None = None) -> dict[str, Figure]:
    """Every figure of :data:`FIGURES`, keyed by file stem."""
    run0 = _first(runs)
    figs = {f"rotation_{n}": joint_rotation(runs, j) for j, n in enumerate(run0.joint_names)}
    figs["tracking_errors"] = tracking_errors(runs)
    figs["control_torques"] = control_torques(runs)
    figs["uncertainty"] = uncertainty(runs)
    figs["object_path"] = object_path(runs, geometry)
    figs["sliding_variables"] = sliding_variables(runs)
    return figs


def save_all(runs: Runs, out_dir: str | Path, geometry: tuple[RobotParams, PaperTrajectory] | None = None,
             ) -> dict[str, Path]:
    """Write :func:`make_figures` as ``out_dir/<stem>.png``; returns stem -> path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {}
    for stem, fig in make_figures(runs, geometry).items():
        path = out_dir / f"{stem}.png"
        fig.savefig(path, dpi=DPI)
        paths[stem] = path
    return paths
