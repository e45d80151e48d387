"""``dar-ablation``: every reading of the adaptation law (54) × scheme × α, offline.

Each configuration is simulated once for ``--duration`` (30 s by default);
the 10 s figures are those of the same run cut at 10 s (the loop is causal,
so the first 10 s of a 30 s run are the 10 s run, tick for tick). Figures
are the max-based ones of docs/metrics.md, worst joint: steady max |e| over
the last 1 s of phase 1's window and of the hold, the fault deviation, the
residual peak-to-peak of e over the last 2 s of the run, peak torque,
torque total variation summed over the joints, the share of saturated
samples. Beside the readings: the ``smooth`` switching function (rows
``+smooth``) and the simulation-only oracle (Û = the true U, one tick late).

``dar-ablation --out docs/ablation.md`` writes the table with its header.
``--workers 2`` uses both cores (the machine may be shared: 1 by default).
"""
from __future__ import annotations

import argparse
import dataclasses
import itertools
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from dar_control.adaptation import READINGS

#: a run counts as unstable if any joint's error exceeds this [deg] or the
#: torque sits on its limit for more than 5 % of the run.
UNSTABLE_ERROR_DEG = 5.0
#: the shorter run length reported beside the full one [s]
SHORT_S = 10.0
ALPHAS = (0.8, 0.9, 0.95)
#: (reading, switching) pairs beyond the readings with the scenario's switching
EXTRA = (("torque_space", "smooth"), ("derivative_integral", "smooth"), ("oracle", None))


def _cut(run, t_end: float):
    """The run's samples with t < t_end, as a RunData (every figure of the shorter run)."""
    from dar_control.analysis.run import RunData

    k = int(np.searchsorted(run.t, t_end - 1e-9))
    arrays = {f.name: getattr(run, f.name) for f in dataclasses.fields(RunData)}
    for name, val in arrays.items():
        if isinstance(val, np.ndarray) and val.ndim >= 1 and val.shape[0] == run.t.shape[0]:
            arrays[name] = val[:k]
    return RunData.from_arrays(**arrays)


def _figures(run) -> dict:
    from dar_control.analysis.metrics import run_metrics

    m = run_metrics(run)
    err = np.abs(np.degrees(run.e))
    sat = float(np.mean(run.saturated)) if run.saturated is not None else 0.0

    def worst(xs):
        xs = [x for x in (xs or []) if x is not None]
        return max(xs) if xs else None

    return {"stable": bool(err.max() < UNSTABLE_ERROR_DEG and sat < 0.05), "max_error_deg": float(err.max()),
            "steady_phase1_deg": worst(m["phases"]["phase1"]["steady_max_error_deg"]),
            "steady_hold_deg": worst(m["phases"]["phase2"]["steady_max_error_deg"]),
            "fault_dev_deg": worst(m["fault_deviation_deg"]), "residual_deg": worst(m["residual_p2p_deg"]),
            "peak_torque_nm": worst(m["peak_torque_nm"]), "torque_tv_nm": float(sum(m["torque_total_variation"])),
            "saturated_pct": 100.0 * sat}


def _one(args: tuple) -> list[dict]:
    from .offline import run_offline
    from .scenario import RunOptions, build_scenario

    scheme, reading, switching, alpha, faults, duration = args
    kind = {"none": "robust", "oracle": "oracle"}.get(reading, "adaptive")
    base = {"scheme": scheme, "reading": reading + (f" +{switching}" if switching else ""), "alpha": alpha,
            "faults": faults}
    scn = build_scenario(RunOptions(controller=f"{scheme}-{kind}", alpha=alpha, faults=faults,
                                    adaptation=reading if kind == "adaptive" else None, duration=duration))
    if switching:
        scn = dataclasses.replace(scn, controller_config=dataclasses.replace(scn.controller_config,
                                                                             switching=switching))
    try:
        run = run_offline(scn).run
    except Exception as exc:  # noqa: BLE001 - a diverged plant is a result here
        return [base | {"duration": d, "stable": False, "note": str(exc)} for d in (SHORT_S, duration)]
    rows = [base | {"duration": duration} | _figures(run)]
    if duration > SHORT_S:
        rows.insert(0, base | {"duration": SHORT_S} | _figures(_cut(run, SHORT_S)))
    return rows


def jobs(alphas=ALPHAS, faults=("paper", "none"), duration: float = 30.0) -> list[tuple]:
    out = [(s, r, None, a, f, duration) for s, r, a, f in itertools.product(("scheme1", "scheme2"), READINGS,
                                                                          alphas, faults)]
    out += [(s, r, sw, a, "paper", duration) for s, (r, sw), a in itertools.product(("scheme1", "scheme2"), EXTRA,
                                                                                    alphas)]
    return out


def ablation(alphas=ALPHAS, faults=("paper", "none"), workers: int = 1, duration: float = 30.0) -> list[dict]:
    todo = jobs(alphas, faults, duration)
    if workers <= 1:
        return [row for j in todo for row in _one(j)]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        return [row for rows in pool.map(_one, todo) for row in rows]


def _f(x, fmt="{:.3f}") -> str:
    return "-" if x is None else fmt.format(x)


def to_markdown(rows: list[dict]) -> str:
    head = ("| scheme | adaptation | α | faults | run (s) | stable | max \\|e\\| (°) | steady phase 1 (°) "
            "| steady hold (°) | fault deviation (°) | residual p-p (°) | peak torque (N·m) | torque TV (N·m) "
            "| saturated (%) |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n")
    lines = []
    for r in rows:
        lead = f"| {r['scheme']} | {r['reading']} | {r['alpha']} | {r['faults']} | {r['duration']:g} |"
        if "max_error_deg" not in r:
            lines.append(lead + " diverged | - | - | - | - | - | - | - | - |")
            continue
        lines.append(lead + f" {'yes' if r['stable'] else '**no**'} | {_f(r['max_error_deg'])} | "
                     f"{_f(r['steady_phase1_deg'], '{:.4f}')} | {_f(r['steady_hold_deg'], '{:.4f}')} | "
                     f"{_f(r['fault_dev_deg'])} | {_f(r['residual_deg'], '{:.4f}')} | {_f(r['peak_torque_nm'])} | "
                     f"{_f(r['torque_tv_nm'])} | {_f(r['saturated_pct'], '{:.2f}')} |")
    return head + "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="dar-ablation", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--alpha", type=float, action="append", help=f"fractional order(s) (default: {list(ALPHAS)})")
    p.add_argument("--faults", action="append", help="fault spec(s): paper, none, FILE (default: paper and none)")
    p.add_argument("--duration", type=float, default=30.0, help="run length [s]; 10 s figures come from the "
                   "same runs (default: %(default)s)")
    p.add_argument("--workers", type=int, default=1, help="processes (default: %(default)s)")
    p.add_argument("--out", default=None, help="write the markdown table here (with docs/ablation.md's header "
                   "if the file has one: the text above the table is kept)")
    a = p.parse_args(argv)
    t0 = time.perf_counter()
    rows = ablation(tuple(a.alpha or ALPHAS), tuple(a.faults or ("paper", "none")), a.workers, a.duration)
    md = to_markdown(rows)
    print(md)
    print(f"{len(rows)} rows in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    if a.out:
        out = Path(a.out)
        keep = ""
        if out.is_file():
            text = out.read_text()
            keep = text[:text.index("| scheme |")] if "| scheme |" in text else text + "\n"
        out.write_text(keep + md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
