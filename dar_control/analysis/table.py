"""Table-V-style tables of :func:`~.metrics.run_metrics` dicts.

Rows are phase x metric (settling time, overshoot, steady error, RMS error),
columns the joints; one column group per run when several runs are
compared. Three renderings: aligned plain text for the terminal, markdown,
and long-form CSV (one line per phase, metric and run, full precision).
Undefined values (None: never settled, no move, not reported) print as
``-`` in text and markdown and as an empty field in CSV.
"""
from __future__ import annotations

import csv
import io
from typing import Mapping, Sequence

from ..errors import DomainError

FORMATS = ("text", "markdown", "csv")

PHASES = (("phase1", "First phase"), ("phase2", "Second phase"))
#: (JSON key, label with unit, text format) of the per-phase rows.
PHASE_ROWS = (
    ("settling_time_s", "Settling time (s)", "{:.3f}"),
    ("overshoot_deg", "Overshoot (°)", "{:.3f}"),
    ("steady_state_error_deg", "Steady error (°)", "{:.3f}"),
    ("rms_error_deg", "RMS error (°)", "{:.3f}"),
)
#: Optional whole-run rows (``whole_run=True``).
RUN_ROWS = (
    ("fault_deviation_deg", "Fault deviation (°)", "{:.3f}"),
    ("recovery_time_s", "Recovery time (s)", "{:.3f}"),
    ("peak_torque_nm", "Peak torque (N m)", "{:.3f}"),
    ("torque_total_variation", "Torque TV (N m)", "{:.1f}"),
    ("rms_error_deg", "RMS error (°)", "{:.3f}"),
)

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


def paper_metrics(approach: str = PAPER_DEFAULT) -> dict:
    """One approach of the paper's Table V shaped like a run_metrics dict
    (values the paper does not give are None)."""
    if approach not in PAPER_TABLE_V:
        raise DomainError(f"approach {approach!r} is not in Table V; allowed {sorted(PAPER_TABLE_V)}")
    phases = {}
    for phase, _ in PHASES:
        src = PAPER_TABLE_V[approach][phase]
        phases[phase] = {key: [None if x is None else float(x) for x in src.get(key, [None] * 4)]
                         for key, _, _ in PHASE_ROWS}
    return {"joints": list(_JOINTS), "phases": phases}


def _values(m: Mapping, phase: str | None, key: str, n: int) -> list:
    src = m.get("phases", {}).get(phase, {}) if phase else m
    vals = src.get(key) if isinstance(src, Mapping) else None
    return list(vals) if vals is not None else [None] * n


def _grid(runs: Mapping[str, Mapping], whole_run: bool) -> tuple[list[str], list[tuple]]:
    """(joints, rows); a row is (phase key or None, section label, metric key,
    label, text format, {run label: [values]})."""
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
    rows = []
    for phase, section in PHASES:
        for key, label, spec in PHASE_ROWS:
            rows.append((phase, section, key, label, spec, {r: _values(m, phase, key, n) for r, m in runs.items()}))
    if whole_run:
        for key, label, spec in RUN_ROWS:
            rows.append((None, "Whole run", key, label, spec, {r: _values(m, None, key, n) for r, m in runs.items()}))
    return joints, rows


def _cell(x, spec: str) -> str:
    return "-" if x is None else spec.format(x)


def _render(runs: Mapping[str, Mapping], fmt: str, whole_run: bool, grouped: bool,
            paper_rows: str | None = None) -> str:
    if fmt not in FORMATS:
        raise DomainError(f"fmt = {fmt!r} is not a table format; allowed {list(FORMATS)}")
    joints, rows = _grid(runs, whole_run)
    labels = list(runs)
    paper = paper_metrics(paper_rows) if paper_rows else None
    if fmt == "csv":
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["phase", "metric", "run", *joints])
        for phase, _, key, _, _, vals in rows:
            for r in labels:
                w.writerow([phase or "run", key, r, *("" if x is None else repr(float(x)) for x in vals[r])])
            if paper and phase and key in PAPER_TABLE_V[paper_rows][phase]:
                w.writerow([phase, key, f"Table V {paper_rows}",
                            *("" if x is None else repr(x) for x in _values(paper, phase, key, len(joints)))])
        return buf.getvalue()

    # body: list of (kind, label, cells) with kind 'section' or 'row'
    body: list[tuple[str, str, list[str]]] = []
    section = None
    for phase, sec, key, label, spec, vals in rows:
        if sec != section:
            body.append(("section", sec, []))
            section = sec
        body.append(("row", label, [_cell(x, spec) for r in labels for x in vals[r]]))
        if paper and phase and key in PAPER_TABLE_V[paper_rows][phase]:
            body.append(("row", f"  Table V {paper_rows}",
                         [_cell(x, spec) for x in _values(paper, phase, key, len(joints))] * len(labels)))
    head = [f"{r} {j}" if grouped and fmt == "markdown" else j for r in labels for j in joints]

    if fmt == "markdown":
        out = ["| Metric | " + " | ".join(head) + " |", "|---|" + "---:|" * len(head)]
        for kind, label, cells in body:
            cells = cells if kind == "row" else [""] * len(head)
            name = f"**{label}**" if kind == "section" else label.strip()
            out.append(f"| {name} | " + " | ".join(cells) + " |")
        return "\n".join(out) + "\n"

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
    return "\n".join(out) + "\n"


def format_table(metrics: Mapping, fmt: str = "text", *, paper: bool | str = False,
                 whole_run: bool = False, label: str = "run") -> str:
    """One run's Table-V table. ``paper=True`` (or an approach name from
    :data:`PAPER_TABLE_V`) adds, under each settling/overshoot/steady-error
    row, the paper's numbers for comparison; ``whole_run`` adds the fault
    and torque rows. ``label`` names the run in CSV."""
    return _render({label: metrics}, fmt, whole_run, grouped=False, paper_rows=_paper_name(paper))


def format_comparison(runs: Mapping[str, Mapping] | Sequence[tuple[str, Mapping]], fmt: str = "text", *,
                      paper: bool | str = False, whole_run: bool = False) -> str:
    """Several runs side by side, one column group per run label (insertion
    order). ``paper`` appends a column group with the paper's Table V
    numbers of that approach (default AIFO-FTSMC)."""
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
