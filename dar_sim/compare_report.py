"""dar-compare's report: Table-V-style markdown, compare.json and overlay plots."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .compare import COST, METRICS, PAPER

DEG = 180.0 / math.pi


def _cell(st: dict) -> str:
    if st["mean"] is None:
        return "diverged" if st["diverged"] else ("never" if st["never"] else "n/a")
    s = f"{st['mean']:.3g}" + (f" ± {st['sd']:.2g}" if st["sd"] is not None else "")
    notes = [f"{st['never']} never" for _ in [0] if st["never"]] + [f"{st['diverged']} div." for _ in [0] if st["diverged"]]
    return s + (f" ({', '.join(notes)})" if notes else "")


def _label(c: str, untuned) -> str:
    return f"{c} (UNTUNED)" if c in untuned else c


def _table(agg: dict, controllers, untuned, which: str) -> list[str]:
    head = "| figure | unit | " + " | ".join(_label(c, untuned) for c in controllers) + " |"
    lines = [head, "|" + "---|" * (len(controllers) + 2)]
    for label, unit, _ in (*METRICS, (*COST, None)):
        lines.append(f"| {_md(label)} | {unit} | " + " | ".join(_cell(agg[c][which][label]) for c in controllers) + " |")
    return lines


def _md(text: str) -> str:
    return text.replace("|", "\\|")


def _score(st: dict) -> float:
    """A mean for ranking: diverged or never-settled scenarios rank last."""
    if st["diverged"] or st["never"] or st["mean"] is None:
        return math.inf
    return st["mean"]


def wins_losses(agg: dict, controllers, ref: str = PAPER) -> list[str]:
    if ref not in controllers:
        return [f"({ref} not compared)"]
    lines = [f"| figure | {ref} rank (of {len(controllers)}) | best | {ref} beats | {ref} loses to |", "|---|---|---|---|---|"]
    for label, _, _ in (*METRICS, (*COST, None)):
        sc = {c: _score(agg[c]["heldout"][label]) for c in controllers}
        order = sorted(controllers, key=lambda c: sc[c])
        mine = sc[ref]
        beats = [c for c in controllers if c != ref and mine < sc[c]]
        loses = [c for c in controllers if c != ref and sc[c] < mine]
        lines.append(f"| {_md(label)} | {1 + sum(1 for c in controllers if sc[c] < mine)} | {order[0]} | "
                     f"{', '.join(beats) or '-'} | {', '.join(loses) or '-'} |")
    return lines


def quoted_table_v() -> list[str]:
    from dar_control.analysis.table import PAPER_NOTES, PAPER_TABLE_V, row_label

    lines = ["| approach (QUOTED, not re-run) | phase | settling [s] q1..q4 | overshoot [deg] | steady error [deg] |",
             "|---|---|---|---|---|"]
    fmt = lambda v: "X" if v is None or v == "X" else ", ".join("X" if x is None else f"{x:g}" for x in v)  # noqa: E731
    for name, phases in PAPER_TABLE_V.items():
        for ph, row in phases.items():
            lines.append(f"| {name} | {ph} | {fmt(row.get('settling_time_s'))} | {fmt(row.get('overshoot_deg'))} | "
                         f"{fmt(row.get('steady_state_error_deg'))} |")
    lines += ["", "Quoted from Tuan & Ha (2024), Table V; the peer rows are the cited papers' numbers, not re-run by "
              "the authors, and their definitions are not stated. Against ours:"]
    lines += [f"- {row_label(v)}" for v in PAPER_NOTES.values()]      # the metrics' default windows
    return lines


def write_report(summary: dict, runs: dict, out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    ctl, untuned = summary["controllers"], summary["untuned"]
    files = {"compare.json": str(out / "compare.json"), "report.md": str(out / "report.md")}
    (out / "compare.json").write_text(json.dumps(_clean(summary), indent=1, allow_nan=False, default=_json))
    fair = summary["fair"] or {}
    st = fair.get("settings", {})
    held = [s for s in summary["scenarios"] if s["name"] != "paper"]
    lines = ["# Controller comparison (dar-compare)", "",
             f"Controllers: {', '.join(_label(c, untuned) for c in ctl)}. Every controller runs on the same plant "
             "(config/paper.yaml: friction, object, torque limit 5 N m), path, faults and sensor, each with the "
             "gains dar-tune found for it (best.yaml of its tune folder).", "",
             f"Tuning budget: {summary['budget_trials'] or 'none'} finished trials per controller (budget "
             f"{fair.get('budget_trials')}), seed {st.get('seed')}, training set = the paper's faults + "
             f"{st.get('n_random')} random fault scenarios of {fair.get('duration_s')} s, cost weights "
             f"{fair.get('weights')} (docs/tuning.md).", "",
             f"Held-out scenarios ({len(held)}, never in any training set): " + "; ".join(
                 f"**{s['name']}**: {s['summary']}" for s in held), "",
             "Each figure is the worst joint (max over q1..q4; torque TV: sum over joints) of one run; held-out "
             "cells are mean ± sd over the held-out scenarios. 'never': a joint never settled or recovered "
             "(counted apart, ranked last); 'div.': the run diverged. Lower is better everywhere.", ""]
    if untuned:
        lines += [f"**UNTUNED (default gains, not a fair comparison): {', '.join(untuned)}**", ""]
    if summary.get("tuning"):
        g = lambda x: "-" if x is None else f"{x:.4g}"  # noqa: E731
        lines += ["## What each tune bought (cost, lower is better)", "",
                  "| controller | complete | pruned | charged at the error limit | training: best (trial) | "
                  "training: default gains | held-out: tuned | held-out: default gains | flags |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for c in ctl:
            t = summary["tuning"].get(c)
            if t is not None:
                lines.append(f"| {c} | {t['complete']} | {t['pruned']} | {g(t['charged'])} | {g(t['best_cost'])} "
                             f"({t['best_trial']}) | {g(t['default_cost'])} | {g(t.get('heldout_tuned_cost'))} | "
                             f"{g(t.get('heldout_default_cost'))} | {'; '.join(t['flags']) or '-'} |")
        lines += ["", "'charged': trials with a training run stopped at the error limit, charged as if the error "
                  "stayed there (docs/tuning.md); held-out: mean cost over the tune's held-out scenarios, no error "
                  "limit (its report/heldout.md). A flagged controller's row below is not the verdict on it.", ""]
    for sensor in summary["sensors"]:
        agg = summary["aggregate"][sensor]
        lines += [f"## Sensor: {sensor}" + (" (4096-count encoders read through the bridge's observer)"
                                            if sensor == "encoder" else " (true state)"), "",
                  f"### Held-out fault scenarios (mean ± sd over {len(held)})", "", *_table(agg, ctl, untuned, "heldout"),
                  "", f"### Where {PAPER} (AIFO-FTSMC) wins and loses on the held-out scenarios", "",
                  *wins_losses(agg, ctl), "", "### The paper's scenario (its faults are in every training set)", "",
                  *_table(agg, ctl, untuned, "paper"), "",
                  f"Plots: errors_{sensor}.png, torques_{sensor}.png, uhat_{sensor}.png (the paper's scenario).", ""]
        plots(runs[sensor], out, sensor)
        for kind in ("errors", "torques", "uhat"):
            files[f"{kind}_{sensor}.png"] = str(out / f"{kind}_{sensor}.png")
    lines += ["## Table V of the paper, as quoted", "", *quoted_table_v(), ""]
    (out / "report.md").write_text("\n".join(lines))
    return files


def plots(runs: dict, out: Path, sensor: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    specs = (("errors", "tracking error e = q - q_d [deg]", lambda r: (r.q - r.q_ref) * DEG),
             ("torques", "commanded torque [N m]", lambda r: r.torque_cmd),
             ("uhat", "U_hat [N m] (controllers with an estimate)", lambda r: r.U_hat))
    for kind, ylabel, get in specs:
        fig, axes = plt.subplots(4, 1, figsize=(10, 9), sharex=True)
        for name, run in runs.items():
            y = get(run)
            if kind == "uhat" and (y is None or not np.any(np.nan_to_num(y))):
                continue
            for j, ax in enumerate(axes):
                ax.plot(run.t, y[:, j], lw=0.9, label=name)
        for j, ax in enumerate(axes):
            ax.set_ylabel(f"q{j + 1}")
            ax.grid(alpha=0.3)
            for run in list(runs.values())[:1]:
                for t0 in run.fault_onsets:
                    if t0 <= run.t[-1]:
                        ax.axvline(t0, color="k", lw=0.6, ls=":")
        axes[0].set_title(f"{ylabel}; paper scenario, sensor {sensor}; dotted: fault onsets")
        axes[-1].set_xlabel("t [s]")
        handles, labels = axes[0].get_legend_handles_labels()
        if handles:
            fig.legend(handles, labels, loc="lower center", ncol=min(5, len(labels)), fontsize=8)
        fig.tight_layout(rect=(0, 0.05, 1, 1))
        fig.savefig(out / f"{kind}_{sensor}.png", dpi=100)
        plt.close(fig)


def _clean(x):
    """inf (never settled / recovered) -> the string 'never' for JSON."""
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, float) and math.isinf(x):
        return "never"
    return x


def _json(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    raise TypeError(type(x).__name__)
