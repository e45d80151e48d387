"""Analysis report of one or more runs: metrics, Table-V tables, figures.

:func:`analyze_bags` loads recordings (:func:`~dar_control.recording.run_io.load_run`)
and calls :func:`write_report`, which writes into ``out_dir``:

==================  ==========================================================
``metrics.json``    ``{"schema": SCHEMA, "runs": [entry, ...]}``, one entry per
                    run: the :func:`~.metrics.run_metrics` dict (the contract
                    of ``dar-sim --metrics-json``, docs/metrics.md) plus
                    ``label``, ``source`` (the bag path or None), ``config``
                    (the stored run configuration) and ``load_warnings``;
                    for a run recorded through the myRIO bridge also
                    ``link`` (:func:`~.link.link_health`: states/s,
                    commands/s, round trip)
``metrics.md``      the Table-V comparison (:func:`~.table.format_comparison`,
                    whole-run rows, optionally the paper's Table V as a column
                    group) and a table of IAE / ITAE / max error per phase
``metrics.csv``     the same rows in long form (phase, metric, run, q1..q4)
``*.png``           the figures of :mod:`.plots` (``link_status.png`` when
                    a run has the bridge's status)
``report.md``       the runs, warnings, tables and figures together
==================  ==========================================================

Every number comes from ``run_metrics``; nothing here computes a metric.
ROS-free (STYLE §1): no rclpy import on this path.
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

from dar_control.errors import BagError, DarError

from .link import health_dict, health_of, link_timeline
from .metrics import run_metrics
from .run import RunData
from .table import format_comparison

SCHEMA = "dar_aifo.analysis/1"
OUTPUTS = ("metrics.json", "metrics.md", "metrics.csv", "report.md")

#: Rows of the supplementary per-phase table (key, label, format); the values
#: are run_metrics' phase entries, which table.PHASE_ROWS does not show.
EXTRA_ROWS = (("iae_deg_s", "IAE (° s)", "{:.4f}"), ("itae_deg_s2", "ITAE (° s²)", "{:.4f}"),
              ("max_error_deg", "Max error (°)", "{:.3f}"),
              ("steady_state_error_deg", "Mean abs e, last 10 % of the window (the old 'steady error') (°)",
               "{:.3f}"))

#: What each figure reproduces, for report.md.
CAPTIONS = {
    "rotation": "Link {n} rotation and its reference, error below (paper Fig. {sim}; experiment Fig. {exp})",
    "tracking_errors": "Tracking errors e_i = q_i - q_d,i (paper Figs. 7-8, 14-15)",
    "control_torques": "Control torques, commanded and applied after the faults (paper Figs. 16-17)",
    "uncertainty": "Adaptive estimate Û and, for simulated runs, U - Û (paper Fig. 20)",
    "object_path": "Object path from forward kinematics of q, obstacle and planned arc (paper Figs. 18-19)",
    "sliding_variables": "Sliding variables s_i (not in the paper)",
    "link_status": "myRIO link: states and commands per second, command round trip (not in the paper)",
}


class ReportError(DarError, FileExistsError):
    """The output directory exists and ``overwrite`` was not given."""


@dataclass(frozen=True)
class LoadedRun:
    """A run with where it came from and what loading it warned about."""

    label: str
    run: RunData
    source: str | None = None
    warnings: tuple[str, ...] = ()


@dataclass
class Report:
    out_dir: Path
    runs: list[LoadedRun]
    metrics: list[dict]
    files: dict[str, Path] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)


# ------------------------------------------------------------------ labels
_LABEL_KEYS = ("controller", "alpha", "fault_spec", "adaptation", "seed", "mode", "plant")


def describe_config(config: Mapping[str, Any]) -> dict[str, Any]:
    """The label-worthy fields of a stored run configuration."""
    out = {k: config.get(k) for k in _LABEL_KEYS if config.get(k) is not None}
    if "fault_spec" not in out and "faults" in config:
        out["fault_spec"] = "none" if not config["faults"] else f"{len(config['faults'])} fault(s)"
    return out


def _fmt(key: str, value: Any) -> str:
    name = {"fault_spec": "faults"}.get(key, key)
    return str(value) if key == "controller" else f"{name}={value}"


def auto_labels(configs: Sequence[Mapping[str, Any]], fallbacks: Sequence[str]) -> list[str]:
    """Labels from the configuration fields that differ between runs (all of
    controller, alpha, faults if there is one run or nothing differs); a
    label that is still not unique gets its fallback (the bag name) appended."""
    described = [describe_config(c) for c in configs]
    keys = [k for k in _LABEL_KEYS if len({repr(d.get(k)) for d in described}) > 1]
    if not keys:
        keys = [k for k in ("controller", "alpha", "fault_spec") if any(k in d for d in described)]
    labels = [" ".join(_fmt(k, d[k]) for k in keys if k in d) or fb for d, fb in zip(described, fallbacks)]
    return [f"{lab} ({fb})" if labels.count(lab) > 1 else lab for lab, fb in zip(labels, fallbacks)]


# ----------------------------------------------------------------- loading
def load_bag(path: str | os.PathLike[str]) -> tuple[RunData, list[str]]:
    """:func:`load_run` with its warnings (truncated bag, recording shorter than
    the run, dropped samples) returned as text instead of printed."""
    from dar_control.recording.run_io import load_run
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        run = load_run(path)
    return run, [f"{w.category.__name__}: {w.message}" for w in caught]


def load_runs(bags: Sequence[str | os.PathLike[str]], labels: Sequence[str] | None = None) -> list[LoadedRun]:
    """Every bag as a :class:`LoadedRun`; labels from the stored configuration
    unless given (one per bag)."""
    if not bags:
        raise DarError("no bag given")
    if labels is not None and len(labels) != len(bags):
        raise DarError(f"{len(labels)} label(s) for {len(bags)} bag(s); give one label per bag")
    loaded = []
    for bag in bags:
        if not Path(bag).exists():
            raise BagError(f"{bag} does not exist")
        run, warns = load_bag(bag)
        loaded.append((str(bag), run, warns))
    names = [Path(b).name for b, _, _ in loaded]
    labels = list(labels) if labels is not None else auto_labels([r.meta for _, r, _ in loaded], names)
    if len(set(labels)) != len(labels):
        raise DarError(f"labels must be unique, got {labels}")
    return [LoadedRun(lab, run, src, tuple(w)) for lab, (src, run, w) in zip(labels, loaded)]


# ----------------------------------------------------------------- metrics
def metrics_entry(item: LoadedRun, **run_metrics_kw: Any) -> dict:
    """run_metrics(item.run) + label, source, config, load_warnings."""
    entry = run_metrics(item.run, **run_metrics_kw)
    entry.update(label=item.label, source=item.source, config=dict(item.run.meta),
                 load_warnings=list(item.warnings))
    return entry


def _cell(x: Any, spec: str) -> str:
    return "-" if x is None else spec.format(x)


def extra_table(metrics: Mapping[str, Mapping], fmt: str = "markdown") -> str:
    """IAE, ITAE, max error and the old mean steady error per phase, joint and run
    (markdown or csv rows)."""
    from .table import PHASES
    labels = list(metrics)
    joints = list(next(iter(metrics.values()))["joints"])
    if fmt == "csv":
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        for phase, _ in PHASES:
            for key, _, _ in EXTRA_ROWS:
                for r in labels:
                    vals = metrics[r]["phases"][phase][key]
                    w.writerow([phase, key, r, *("" if x is None else repr(float(x)) for x in vals)])
        return buf.getvalue()
    head = [f"{r} {j}" for r in labels for j in joints]
    out = ["| Metric | " + " | ".join(head) + " |", "|---|" + "---:|" * len(head)]
    for phase, section in PHASES:
        out.append(f"| **{section}** | " + " | ".join([""] * len(head)) + " |")
        for key, label, spec in EXTRA_ROWS:
            cells = [_cell(x, spec) for r in labels for x in metrics[r]["phases"][phase][key]]
            out.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def metrics_tables(metrics: Mapping[str, Mapping], paper: bool | str = True) -> tuple[str, str]:
    """(markdown, csv) of the comparison: Table-V rows, whole-run rows, extra rows."""
    md = ("## Table V metrics\n\n"
          + format_comparison(metrics, "markdown", paper=paper, whole_run=True)
          + "\n## Error integrals per phase, and the old mean steady error\n\n"
          + extra_table(metrics, "markdown"))
    csv_text = format_comparison(metrics, "csv", paper=paper, whole_run=True) + extra_table(metrics, "csv")
    return md, csv_text


# ------------------------------------------------------------------ output
def _check_out(out_dir: Path, overwrite: bool) -> None:
    if out_dir.exists() and not overwrite:
        raise ReportError(f"{out_dir} exists already, not overwriting (use --overwrite)")
    if out_dir.exists() and not out_dir.is_dir():
        raise ReportError(f"{out_dir} exists and is not a directory")


def _json_safe(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, Mapping):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    return x


def write_report(runs: Sequence[LoadedRun], out_dir: str | os.PathLike[str], *, overwrite: bool = False,
                 paper: bool | str = True, title: str | None = None, command: str | None = None,
                 figures: bool = True) -> Report:
    """Write metrics.json/.md/.csv, the figures and report.md (see the module docstring).

    Refuses an existing ``out_dir`` unless ``overwrite`` (then the files of the
    same names are replaced; nothing else in the directory is touched).
    ``paper``: add the paper's Table V (True = AIFO-FTSMC, FO = 0.95, or an
    approach name of :data:`~.table.PAPER_TABLE_V`); ``command`` is quoted in
    report.md.
    """
    out = Path(out_dir)
    _check_out(out, overwrite)
    if not runs:
        raise DarError("no run to report")
    labels = [r.label for r in runs]
    if len(set(labels)) != len(labels):
        raise DarError(f"labels must be unique, got {labels}")
    out.mkdir(parents=True, exist_ok=True)
    entries = [metrics_entry(r) for r in runs]
    links = _links(runs)
    for e in entries:
        if e["label"] in links:
            e["link"] = health_dict(health_of(links[e["label"]]))
    rep = Report(out, list(runs), entries)
    rep.warnings = [f"{r.label}: {w}" for r in runs for w in r.warnings] + \
                   [f"{e['label']}: metrics: {w}" for e in entries for w in e["warnings"]]
    doc = {"schema": SCHEMA, "runs": entries}
    (out / "metrics.json").write_text(json.dumps(_json_safe(doc), indent=2, allow_nan=False) + "\n")
    by_label = {e["label"]: e for e in entries}
    md, csv_text = metrics_tables(by_label, paper)
    (out / "metrics.md").write_text(md)
    (out / "metrics.csv").write_text(csv_text)
    rep.files.update({name: out / name for name in ("metrics.json", "metrics.md", "metrics.csv")})
    if figures:
        from . import plots
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", plots.PlotWarning)
            rep.files.update(plots.save_all([(r.label, r.run) for r in runs], out))
        rep.warnings += [f"plots: {w.message}" for w in caught if issubclass(w.category, plots.PlotWarning)]
        if links:
            fig = plots.link_status(list(links.items()))
            fig.savefig(out / "link_status.png", dpi=plots.DPI)
            rep.files["link_status"] = out / "link_status.png"
    (out / "report.md").write_text(_report_md(rep, md, title, command))
    rep.files["report.md"] = out / "report.md"
    return rep


def _report_md(rep: Report, tables: str, title: str | None, command: str | None) -> str:
    lines = [f"# {title or 'Run analysis'}", ""]
    if command:
        lines += ["```", command, "```", ""]
    lines += ["| run | source | controller | alpha | faults | duration (s) | samples |",
              "|---|---|---|---|---|---:|---:|"]
    for r, e in zip(rep.runs, rep.metrics):
        c = r.run.meta
        lines.append(f"| {r.label} | {r.source or '(in memory)'} | {c.get('controller', '-')} | "
                     f"{c.get('alpha', '-')} | {c.get('fault_spec', '-')} | {e['duration_s']:.3f} | {e['n_samples']} |")
    lines.append("")
    if rep.warnings:
        lines += ["## Warnings", ""] + [f"- {w}" for w in rep.warnings] + [""]
    lines += [tables, ""]
    linked = [e for e in rep.metrics if e.get("link")]
    if linked:
        lines += ["## myRIO link", "",
                  "Medians over the windows where the bridge drove the motors (`/dar/bridge_status`); "
                  "what they mean: docs/hardware_bringup.md §4a.", "",
                  "| run | states/s | commands/s | round trip p50 (µs) | p99 (µs) | active (s) |",
                  "|---|---:|---:|---:|---:|---:|"]
        for e in linked:
            k = e["link"]
            lines.append(f"| {e['label']} | {k['state_rate_hz']:.0f} | {k['command_rate_hz']:.0f} | "
                         f"{_num(k['rtt_us_p50'])} | {_num(k['rtt_us_p99'])} | {k['active_s']:.1f} |")
        lines.append("")
    lines += ["Table V (paper) numbers are the authors' AIFO-FTSMC (FO = 0.95) column where shown; "
              "definitions of every metric: docs/metrics.md.", ""]
    lines += ["## Figures", ""]
    for stem, path in rep.files.items():
        if not str(path).endswith(".png"):
            continue
        if stem.startswith("rotation_"):
            n = stem.split("_q")[-1]
            cap = CAPTIONS["rotation"].format(n=n, sim=2 + int(n), exp=9 + int(n))
        else:
            cap = CAPTIONS.get(stem, stem)
        lines += [f"### {cap}", "", f"![{cap}]({path.name})", ""]
    return "\n".join(lines)


def _links(runs: Sequence[LoadedRun]) -> dict[str, Any]:
    """label -> the bridge's status timeline, for runs recorded through the myRIO bridge."""
    from dar_control.recording.bag import TruncatedBagWarning

    out = {}
    for r in runs:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", TruncatedBagWarning)     # loading the run reported it
            tl = link_timeline(r.source) if r.source else None
        if tl is not None and len(tl.t_s):
            out[r.label] = tl
    return out


def _num(x: float | None) -> str:
    return "-" if x is None else f"{x:.0f}"


def analyze_bags(bags: Sequence[str | os.PathLike[str]], out_dir: str | os.PathLike[str], *,
                 labels: Sequence[str] | None = None, overwrite: bool = False, paper: bool | str = True,
                 command: str | None = None, figures: bool = True) -> Report:
    """Load ``bags`` and :func:`write_report` into ``out_dir`` (refused if it
    exists, unless ``overwrite``, before anything is loaded)."""
    _check_out(Path(out_dir), overwrite)
    runs = load_runs(bags, labels)
    return write_report(runs, out_dir, overwrite=overwrite, paper=paper, command=command, figures=figures,
                        title=f"Analysis of {len(runs)} run(s)")


__all__ = ["SCHEMA", "OUTPUTS", "LoadedRun", "Report", "ReportError", "analyze_bags", "auto_labels",
           "describe_config", "extra_table", "load_bag", "load_runs", "metrics_entry", "metrics_tables",
           "write_report"]
