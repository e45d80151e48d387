"""dar-tune's report: the optimisation history and tuned vs default gains on held-out scenarios."""
from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import numpy as np

from ..fastloop import STATUS_NAMES

TERMS = ("cost", "iae", "fault", "final", "tv", "sat", "max_error_deg")
UNITS = {"cost": "-", "iae": "deg s", "ise": "deg^2 s", "fault": "deg", "final": "deg", "tv": "N m/s", "sat": "-",
         "max_error_deg": "deg"}


def write_report(cfg, study, space, override: dict, folder: Path) -> dict:
    folder.mkdir(parents=True, exist_ok=True)
    files = {"history.png": str(folder / "history.png")}
    history_plot(study, folder / "history.png", f"dar-tune {cfg.controller}: {len(study.trials)} trials")
    rows = heldout_rows(cfg, override)
    (folder / "heldout.json").write_text(json.dumps(rows, indent=2, allow_nan=False))
    (folder / "heldout.md").write_text(heldout_markdown(cfg, rows))
    files["heldout.md"] = str(folder / "heldout.md")
    files["heldout.json"] = str(folder / "heldout.json")
    return files


def history_plot(study, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import optuna

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")                       # optuna's ExperimentalWarning
        ax = optuna.visualization.matplotlib.plot_optimization_history(study)
    ax.set_yscale("log")
    ax.set_title(title)
    ax.set_ylabel("cost (mean over the training scenarios)")
    ax.figure.set_size_inches(8, 4.5)
    ax.figure.tight_layout()
    ax.figure.savefig(path, dpi=110)
    plt.close(ax.figure)


def heldout_rows(cfg, override: dict) -> list[dict]:
    """Per held-out scenario: the cost terms with the default and the tuned gains."""
    from .runner import build_evaluator

    ev, _ = build_evaluator(cfg, held_out=True)
    rows = []
    for fs in ev.fault_sets:
        row = {"scenario": fs.name, "faults": fs.summary()}
        for tag, ov in (("default", None), ("tuned", override)):
            out, res = ev.run(fs, ov, abort=False)
            row[tag] = ({"cost": out.cost, **out.terms} if out.cost is not None
                        else {"status": STATUS_NAMES[out.status], "at_s": res.steps * ev.base.dt})
        rows.append(row)
    return rows


def _fmt(vals: list[float]) -> str:
    if not vals:
        return "-"
    m = float(np.mean(vals))
    return f"{m:.4g} ± {float(np.std(vals, ddof=1)):.2g}" if len(vals) > 1 else f"{m:.4g}"


def heldout_markdown(cfg, rows: list[dict]) -> str:
    lines = [f"# dar-tune {cfg.controller}: tuned vs default gains on {len(rows)} held-out scenarios", "",
             "Held-out fault scenarios are drawn from a stream of the seed that the training set does not use "
             f"(seed {cfg.seed}); mean ± sd over the scenarios that did not diverge. Lower is better.", "",
             "| term | unit | default | tuned | tuned better on |", "|---|---|---|---|---|"]
    for term in TERMS:
        d = [r["default"][term] for r in rows if term in r["default"]]
        t = [r["tuned"][term] for r in rows if term in r["tuned"]]
        both = [(r["default"][term], r["tuned"][term]) for r in rows if term in r["default"] and term in r["tuned"]]
        wins = sum(1 for a, b in both if b < a)
        lines.append(f"| {term} | {UNITS[term]} | {_fmt(d)} | {_fmt(t)} | {wins} of {len(both)} |")
    div = {tag: sum(1 for r in rows if "status" in r[tag]) for tag in ("default", "tuned")}
    lines += ["", f"Diverged runs: default {div['default']}, tuned {div['tuned']}.", "",
              "| scenario | faults | default cost | tuned cost |", "|---|---|---|---|"]
    for r in rows:
        c = {tag: (f"{r[tag]['cost']:.4g}" if "cost" in r[tag] else r[tag]["status"]) for tag in ("default", "tuned")}
        lines.append(f"| {r['scenario']} | {r['faults']} | {c['default']} | {c['tuned']} |")
    return "\n".join(lines) + "\n"
