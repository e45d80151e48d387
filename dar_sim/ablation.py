"""``dar-ablation``: every reading of the adaptation law (54) × scheme, offline.

Prints a markdown table (stable or not, steady-state errors, fault deviation,
peak torque) and, with ``--out``, writes it to a file (docs/ablation.md is
made by ``dar-ablation --out docs/ablation.md``). Runs use both cores.
"""
from __future__ import annotations

import argparse
import itertools
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from dar_control.adaptation import READINGS

#: a run counts as unstable if any joint's error exceeds this [deg] or the
#: torque sits on its limit for more than 5 % of the run.
UNSTABLE_ERROR_DEG = 5.0


def _one(args: tuple[str, str, float, str]) -> dict:
    from dar_control.analysis.metrics import run_metrics

    from .offline import run_offline
    from .scenario import RunOptions, build_scenario

    scheme, reading, alpha, faults = args
    robust = reading == "none"
    controller = f"{scheme}-{'robust' if robust else 'adaptive'}"
    scn = build_scenario(RunOptions(controller=controller, alpha=alpha, faults=faults,
                                    adaptation=None if robust else reading))
    try:
        res = run_offline(scn)
    except Exception as exc:  # noqa: BLE001 - a diverged plant is a result here
        return {"scheme": scheme, "reading": reading, "alpha": alpha, "faults": faults,
                "stable": False, "note": str(exc)}
    m = run_metrics(res.run)
    err = np.abs(np.degrees(res.run.e))
    sat = float(np.mean(res.run.saturated)) if res.run.saturated is not None else 0.0
    stable = bool(err.max() < UNSTABLE_ERROR_DEG and sat < 0.05)
    return {"scheme": scheme, "reading": reading, "alpha": alpha, "faults": faults, "stable": stable,
            "max_error_deg": float(err.max()),
            "ss1": m["phases"]["phase1"]["steady_state_error_deg"],
            "ss2": m["phases"]["phase2"]["steady_state_error_deg"],
            "fault_dev": m["fault_deviation_deg"], "peak_torque": m["peak_torque_nm"],
            "saturated_fraction": sat, "note": ""}


def _fmt(xs) -> str:
    if xs is None:
        return "-"
    return " / ".join("-" if x is None else f"{x:.3f}" for x in xs)


def ablation(alphas=(0.95,), faults=("paper",), workers: int = 2) -> list[dict]:
    jobs = list(itertools.product(("scheme1", "scheme2"), READINGS, alphas, faults))
    with ProcessPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(_one, jobs))


def to_markdown(rows: list[dict]) -> str:
    head = ("| scheme | adaptation | α | faults | stable | max \\|e\\| (°) | steady error phase 1 (°) q1/q2/q3/q4 "
            "| steady error phase 2 (°) | fault deviation (°) | peak torque (N·m) |\n"
            "|---|---|---|---|---|---|---|---|---|---|\n")
    lines = []
    for r in rows:
        if "max_error_deg" not in r:
            lines.append(f"| {r['scheme']} | {r['reading']} | {r['alpha']} | {r['faults']} | diverged | - | - | - | - | - |")
            continue
        lines.append(f"| {r['scheme']} | {r['reading']} | {r['alpha']} | {r['faults']} | "
                     f"{'yes' if r['stable'] else '**no**'} | {r['max_error_deg']:.3f} | {_fmt(r['ss1'])} | "
                     f"{_fmt(r['ss2'])} | {_fmt(r['fault_dev'])} | {_fmt(r['peak_torque'])} |")
    return head + "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="dar-ablation", description=__doc__)
    p.add_argument("--alpha", type=float, action="append", help="fractional order(s) (default: 0.95)")
    p.add_argument("--faults", action="append", help="fault spec(s): paper, none, FILE (default: paper)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", default=None, help="write the markdown table here")
    a = p.parse_args(argv)
    rows = ablation(tuple(a.alpha or (0.95,)), tuple(a.faults or ("paper",)), a.workers)
    md = to_markdown(rows)
    print(md)
    if a.out:
        Path(a.out).write_text(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
