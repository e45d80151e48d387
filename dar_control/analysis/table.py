"""Table-V-style tables of :func:`~.metrics.run_metrics` dicts.

Rows are phase x metric, columns the joints; one column group per run when
several runs are compared. The per-phase rows lead with the figures of the
settled error (max |e| and RMS over the last second of the window, the
peak-to-peak of e, the settling of e after the move) and then the
settling of q split into the reference's own settling and the lag the loop
adds (docs/metrics.md). Three renderings: aligned plain text for the
terminal, markdown, and long-form CSV (one line per phase, metric and run,
full precision). Undefined values (None: no move, not reported, cut off)
print as ``-`` in text and markdown and as an empty field in CSV; a settling
that never happens prints as ``never``.

With the paper's Table V beside a run, the rows it is paired with carry a
note mark ([a], [b], [c]) and the notes under the table say, for each, how
the paper's figure and ours are defined and whether they are comparable
(:data:`PAPER_NOTES`).
"""
from __future__ import annotations

import csv
import io
import textwrap
from typing import Mapping, Sequence

from ..errors import DomainError

FORMATS = ("text", "markdown", "csv")

PHASES = (("phase1", "First phase"), ("phase2", "Second phase"))
#: (JSON key, label with unit, text format) of the per-phase rows. Labels are
#: templates filled from the run's ``settings`` (:func:`row_label`).
PHASE_ROWS = (
    ("steady_max_error_deg", "Steady max |e|, last {steady:g} s (°)", "{:.3f}"),
    ("steady_rms_error_deg", "Steady RMS e, last {steady:g} s (°)", "{:.3f}"),
    ("residual_p2p_deg", "Residual e p-p, last {residual:g} s (°)", "{:.3f}"),
    ("settling_time_e_s", "Settling of e after the move, ±{band:g}° (s)", "{:.3f}"),
    ("settling_time_q_s", "Settling time of q (s)", "{:.3f}"),
    ("settling_time_ref_s", "Settling time of q_d alone (s)", "{:.3f}"),
    ("settling_lag_s", "Settling lag T_s(q) - T_s(q_d) (s)", "{:+.3f}"),
    ("overshoot_deg", "Overshoot of q (°)", "{:.3f}"),
    ("rms_error_deg", "RMS error over the window (°)", "{:.3f}"),
)
#: Optional whole-run rows (``whole_run=True``).
RUN_ROWS = (
    ("fault_deviation_deg", "Fault deviation (°)", "{:.3f}"),
    ("recovery_time_s", "Recovery time (s)", "{:.3f}"),
    ("final_max_error_deg", "Max |e|, last {steady:g} s of the run (°)", "{:.3f}"),
    ("residual_p2p_deg", "Residual e p-p, last {residual:g} s of the run (°)", "{:.3f}"),
    ("peak_torque_nm", "Peak torque (N m)", "{:.3f}"),
    ("torque_total_variation", "Torque TV (N m)", "{:.1f}"),
    ("rms_error_deg", "RMS error (°)", "{:.3f}"),
)
#: Label template fields and their run_metrics settings (defaults if a dict has none).
_LABEL_FIELDS = {"steady": ("steady_window_s", 1.0), "residual": ("residual_window_s", 2.0),
                 "band": ("error_band_deg", 0.05)}


def row_label(label: str, settings: Mapping | None = None) -> str:
    """A row label template filled from run_metrics ``settings``."""
    settings = settings or {}
    return label.format(**{k: settings.get(key, d) for k, (key, d) in _LABEL_FIELDS.items()})


def _never(m: Mapping, phase: str | None, key: str, j: int) -> bool:
    """True where a None settling value means "never settled", not "undefined"."""
    ph = m.get("phases", {}).get(phase, {}) if phase else {}
    if key == "settling_time_e_s":
        flags = ph.get("error_settled") or []
        return j < len(flags) and flags[j] is False
    if key in ("settling_time_q_s", "settling_time_ref_s", "settling_time_s"):
        moves = ph.get("move_deg") or []        # known final value -> step_metrics judged it
        return j < len(moves) and moves[j] is not None
    return False


# Tuan & Ha, Robotica 2024, Table V, copied from /work/shared/paper/tables.yaml
# (table_V). Peer numbers come from the cited papers, not re-run by the
# authors; "X" (not measurable from the figures of ref. [32]) is None here.
# The paper reports no RMS error. Joints q1..q4.
PAPER_TABLE_V: dict[str, dict[str, dict[str, list]]] = {
    "AIFO-FTSMC (FO=0.95)": {
        "phase1": {"settling_time_s": [0.97, 0.89, 1.09, 0.94], "overshoot_deg": [0, 0, 0, 0],
                   "steady_state_error_deg": [1.8, 2.04, 1.6, 2.7]},
        "phase2": {"settling_time_s": [1.04, 0.95, 0.43, 1.1], "overshoot_deg": [7, 7, 12, 6],
                   "steady_state_error_deg": [1.28, 2.78, 1.6, 1.9]},
    },
    "Fuzzy SMC [32]": {
        "phase1": {"settling_time_s": [1.2, 1.1, 0.95, 1.05], "overshoot_deg": [None] * 4,
                   "steady_state_error_deg": [None] * 4},
        "phase2": {"settling_time_s": [0.9, 1.1, 1.05, 1.05], "overshoot_deg": [None] * 4,
                   "steady_state_error_deg": [None] * 4},
    },
    "Neural SMC [20]": {
        "phase1": {"settling_time_s": [1.9, 1.8, 1.4, 1.9], "overshoot_deg": [0, 0, 0, 0],
                   "steady_state_error_deg": [0.84, 0.3, 1.7, 0.3]},
        "phase2": {"settling_time_s": [1.4, 1.4, 1.1, 1.6], "overshoot_deg": [0, 0, 0, 0],
                   "steady_state_error_deg": [1.02, 0.5, 0.1, 0.9]},
    },
    "MRAC-SMC [19]": {
        "phase1": {"settling_time_s": [2.1, 2.0, 1.7, 2.0], "overshoot_deg": [0, 0, 0, 0],
                   "steady_state_error_deg": [0.4, 0.2, 0.2, 0.6]},
        "phase2": {"settling_time_s": [1.7, 1.4, 1.6, 1.8], "overshoot_deg": [0, 0, 0, 0],
                   "steady_state_error_deg": [0.8, 0.6, 0.5, 0.2]},
    },
}
PAPER_DEFAULT = "AIFO-FTSMC (FO=0.95)"
_JOINTS = ("q1", "q2", "q3", "q4")

#: Our row key -> (Table V key, note mark): where the paper's figures are set.
PAPER_PAIRS = {"settling_time_q_s": ("settling_time_s", "a"), "overshoot_deg": ("overshoot_deg", "b"),
               "steady_max_error_deg": ("steady_state_error_deg", "c")}
#: What each paired figure is on either side, and the verdict; printed under the table.
PAPER_NOTES = {
    "a": "Settling time, NOT COMPARABLE. Table V: band, start and reference not stated (its 0.43-1.1 s are "
         "shorter than our 2 s reference move). Ours: T_s(q), from the phase start until |q - q_d(end)| stays "
         "<= max(2 % of the move, 0.1°); it contains the reference's own T_s(q_d) (next row), so the loop's "
         "share is the lag, and the error's own settling is 'Settling of e'.",
    "b": "Overshoot, COMPARABLE IN NAME ONLY. Table V: definition not stated. Ours: the largest excursion of q "
         "beyond its final reference in the direction of the move, over the phase window (phase 2 includes "
         "the faults).",
    "c": "Steady error, NOT COMPARABLE. Table V: statistic, window and source not stated; it lists 1.3-2.8° "
         "while Sec. 6.1 says the simulated steady errors approach zero (so probably the experiment). Ours: "
         "max |e| over the last {steady:g} s of the phase window of this run.",
}
_PEERS_NOTE = ("Peer columns of Table V (Fuzzy, Neural, MRAC SMC) are the cited papers' numbers, not re-run "
               "by the authors; 'X' (not measurable from the figures of ref. [32]) prints as -.")


def paper_metrics(approach: str = PAPER_DEFAULT) -> dict:
    """One approach of the paper's Table V shaped like a run_metrics dict:
    its figures under our paired keys (:data:`PAPER_PAIRS`) and under its own
    names (``settling_time_s``, ``overshoot_deg``, ``steady_state_error_deg``);
    every other row None."""
    if approach not in PAPER_TABLE_V:
        raise DomainError(f"approach {approach!r} is not in Table V; allowed {sorted(PAPER_TABLE_V)}")
    phases = {}
    for phase, _ in PHASES:
        src = PAPER_TABLE_V[approach][phase]
        vals = {k: [None if x is None else float(x) for x in v] for k, v in src.items()}
        row = {key: [None] * 4 for key, _, _ in PHASE_ROWS}
        row.update(vals)
        row.update({ours: vals[theirs] for ours, (theirs, _) in PAPER_PAIRS.items()})
        phases[phase] = row
    return {"joints": list(_JOINTS), "phases": phases, "paper": approach}


def _values(m: Mapping, phase: str | None, key: str, n: int) -> list:
    src = m.get("phases", {}).get(phase, {}) if phase else m
    vals = src.get(key) if isinstance(src, Mapping) else None
    return list(vals) if vals is not None else [None] * n


def _grid(runs: Mapping[str, Mapping], whole_run: bool) -> tuple[list[str], list[tuple]]:
    """(joints, rows); a row is (phase key or None, section label, metric key,
    label, text format, {run label: [values]}, {run label: [never flags]})."""
    if not runs:
        raise DomainError("runs must hold at least one run_metrics dict")
    joints = None
    for label, m in runs.items():
        if not isinstance(m, Mapping):
            raise DomainError(f"run {label!r} must be a run_metrics dict, got {type(m).__name__}")
        js = list(m.get("joints", _JOINTS))
        if joints is None:
            joints = js
        elif js != joints:
            raise DomainError(f"run {label!r} has joints {js}; the first run has {joints}")
    n = len(joints)
    settings = next((m["settings"] for m in runs.values() if m.get("settings")), None)
    rows = []
    specs = [(phase, section, PHASE_ROWS) for phase, section in PHASES]
    if whole_run:
        specs.append((None, "Whole run", RUN_ROWS))
    for phase, section, table in specs:
        for key, label, spec in table:
            rows.append((phase, section, key, row_label(label, settings), spec,
                         {r: _values(m, phase, key, n) for r, m in runs.items()},
                         {r: [_never(m, phase, key, j) for j in range(n)] for r, m in runs.items()}))
    return joints, rows


def _cell(x, spec: str, never: bool = False) -> str:
    if x is None:
        return "never" if never else "-"
    return spec.format(x)


def _notes(approach: str, settings: Mapping | None, fmt: str) -> list[str]:
    """The note lines under a table that shows Table V."""
    head = f"Table V = Tuan & Ha (Robotica 2024), {approach}; our figures are defined in docs/metrics.md."
    items = [head] + [f"[{k}] {row_label(v, settings)}" for k, v in PAPER_NOTES.items()]
    if approach != PAPER_DEFAULT:
        items.append(_PEERS_NOTE)
    if fmt == "markdown":
        return [""] + [f"- {x}" for x in items]
    return [""] + [w for x in items for w in textwrap.wrap(x, 100, subsequent_indent="    ")]


def _render(runs: Mapping[str, Mapping], fmt: str, whole_run: bool, grouped: bool,
            paper_rows: str | None = None) -> str:
    if fmt not in FORMATS:
        raise DomainError(f"fmt = {fmt!r} is not a table format; allowed {list(FORMATS)}")
    joints, rows = _grid(runs, whole_run)
    labels = list(runs)
    paper = paper_metrics(paper_rows) if paper_rows else None
    shown = paper_rows or next((m["paper"] for m in runs.values() if m.get("paper")), None)
    settings = next((m["settings"] for m in runs.values() if m.get("settings")), None)
    if fmt == "csv":
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["phase", "metric", "run", *joints])
        for phase, _, key, _, _, vals, _ in rows:
            for r in labels:
                w.writerow([phase or "run", key, r, *("" if x is None else repr(float(x)) for x in vals[r])])
            if paper and phase and key in PAPER_PAIRS:
                w.writerow([phase, key, f"Table V {paper_rows}",
                            *("" if x is None else repr(x) for x in _values(paper, phase, key, len(joints)))])
        return buf.getvalue()

    # body: list of (kind, label, cells) with kind 'section' or 'row'
    body: list[tuple[str, str, list[str]]] = []
    section = None
    for phase, sec, key, label, spec, vals, never in rows:
        if sec != section:
            body.append(("section", sec, []))
            section = sec
        mark = f" [{PAPER_PAIRS[key][1]}]" if shown and phase and key in PAPER_PAIRS else ""
        body.append(("row", label + mark, [_cell(x, spec, nv) for r in labels
                                           for x, nv in zip(vals[r], never[r])]))
        if paper and phase and key in PAPER_PAIRS:
            body.append(("row", f"  Table V{mark}",
                         [_cell(x, spec) for x in _values(paper, phase, key, len(joints))] * len(labels)))
    notes = _notes(shown, settings, fmt) if shown else []
    head = [f"{r} {j}" if grouped and fmt == "markdown" else j for r in labels for j in joints]

    if fmt == "markdown":
        out = ["| Metric | " + " | ".join(head) + " |", "|---|" + "---:|" * len(head)]
        for kind, label, cells in body:
            cells = cells if kind == "row" else [""] * len(head)
            name = f"**{label}**" if kind == "section" else label.strip().replace("|", "\\|")
            out.append(f"| {name} | " + " | ".join(cells) + " |")
        return "\n".join(out + notes) + "\n"

    width0 = max(len(b[1]) + (2 if b[0] == "row" else 0) for b in body)
    width = max([len(h) for h in head] + [len(c) for b in body for c in b[2]] + [6])
    gap, nj = "  ", len(joints)
    group_w = nj * width + (nj - 1) * len(gap)
    out = []
    if grouped:
        out.append(" " * width0 + " | " + " | ".join(r[:group_w].ljust(group_w) for r in labels).rstrip())

    def line(first: str, cells: list[str]) -> str:
        groups = [gap.join(c.rjust(width) for c in cells[i * nj:(i + 1) * nj]) for i in range(len(labels))]
        return (first.ljust(width0) + " | " + " | ".join(groups)).rstrip()
    out.append(line("", head))
    out.append("-" * len(out[-1]))
    for kind, label, cells in body:
        out.append(label if kind == "section" else line("  " + label, cells))
    return "\n".join(out + notes) + "\n"


def format_table(metrics: Mapping, fmt: str = "text", *, paper: bool | str = False,
                 whole_run: bool = False, label: str = "run") -> str:
    """One run's table. ``paper=True`` (or an approach name from
    :data:`PAPER_TABLE_V`) adds, under each row paired with a Table V figure
    (:data:`PAPER_PAIRS`), the paper's numbers, and under the table the notes
    saying how each side is defined and whether they compare; ``whole_run``
    adds the fault, residual and torque rows. ``label`` names the run in CSV."""
    return _render({label: metrics}, fmt, whole_run, grouped=False, paper_rows=_paper_name(paper))


def format_comparison(runs: Mapping[str, Mapping] | Sequence[tuple[str, Mapping]], fmt: str = "text", *,
                      paper: bool | str = False, whole_run: bool = False) -> str:
    """Several runs side by side, one column group per run label (insertion
    order). ``paper`` appends a column group with the paper's Table V
    numbers of that approach (default AIFO-FTSMC) in the paired rows, marked,
    with the notes under the table."""
    runs = dict(runs)
    name = _paper_name(paper)
    if name:
        key = f"Table V {name}"
        if key in runs:
            raise DomainError(f"run label {key!r} is reserved for the paper's column group")
        runs[key] = paper_metrics(name)
    return _render(runs, fmt, whole_run, grouped=True)


def _paper_name(paper: bool | str) -> str | None:
    if paper is True:
        return PAPER_DEFAULT
    if not paper:
        return None
    if paper not in PAPER_TABLE_V:
        raise DomainError(f"paper = {paper!r} is not in Table V; allowed {sorted(PAPER_TABLE_V)}")
    return str(paper)


def format_text(metrics: Mapping, *, title: str | None = None, paper: bool | str = False,
                whole_run: bool = True) -> str:
    """Terminal rendering of one run (whole-run rows on by default), with an
    optional title line above the table."""
    body = format_table(metrics, "text", paper=paper, whole_run=whole_run)
    return body if not title else f"{title}\n{body}"


def format_markdown(metrics: Mapping, **kw) -> str:
    """``format_table(metrics, "markdown", **kw)``."""
    return format_table(metrics, "markdown", **kw)


def format_csv(metrics: Mapping, **kw) -> str:
    """``format_table(metrics, "csv", **kw)``."""
    return format_table(metrics, "csv", **kw)
