"""``dar-bench``: speed and memory figures (printed as a table, ``--json`` to a file).

Figures (all measured in the same run, on this machine):

controller_step_us_p50 / _p99
    one AifoFtsmc.step (scheme 2 adaptive, alpha 0.95) on a moving
    reference, wall time per call [us].
controller_step_growth_ratio
    median tick time of the last 10k-tick block over the first, across
    ``--ticks`` ticks (default 1e6): 1.0 means flat cost (bounded memory).
full_memory_gl_step_us_at_1e5
    a plain full-memory Grünwald–Letnikov derivative (4 channels) per tick
    once it holds 1e5 samples: what a naive controller would cost after
    100 s at 1 kHz.
offline_real_time_factor
    simulated time / wall time of the default offline scenario.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np


def _controller():
    from .scenario import RunOptions, build_scenario

    scn = build_scenario(RunOptions())
    return scn, scn.make_controller()


def bench_controller(ticks: int = 1_000_000, block: int = 10_000, progress: bool = True) -> dict:
    """Per-tick cost of the default controller over ``ticks`` ticks."""
    scn, ctrl = _controller()
    dt = scn.dt
    period = scn.trajectory.duration
    # a reference that keeps moving for the whole benchmark: the paper's path
    # replayed periodically, tracked by a plant-free "measured" state with a
    # small error so every term of the law is exercised.
    grid = np.arange(int(round(period / dt))) * dt
    qd, qdd, qddd = scn.trajectory.sample_many(grid)
    n_ref = len(grid)
    times = np.empty(ticks)
    rng = np.random.default_rng(0)
    noise = rng.normal(0.0, 1e-4, (n_ref, 4))
    perf = time.perf_counter
    step = ctrl.step
    report = max(ticks // 20, 1)
    for k in range(ticks):
        i = k % n_ref
        t0 = perf()
        step(qd[i] + noise[i], qdd[i], qd[i], qdd[i], qddd[i], dt)
        times[k] = perf() - t0
        if progress and k % report == 0 and k:
            print(f"  controller: {k}/{ticks} ticks", file=sys.stderr)
    us = times * 1e6
    first = np.median(us[:block])
    last = np.median(us[-block:])
    return {
        "controller_step_us_p50": float(np.percentile(us, 50)),
        "controller_step_us_p99": float(np.percentile(us, 99)),
        "controller_step_growth_ratio": float(last / first),
        "controller_ticks": ticks,
    }


def bench_full_memory_gl(n: int = 100_000, probe: int = 200) -> dict:
    """Tick cost of the full-memory GL reference once it holds ``n`` samples."""
    from dar_control.fractional import FullMemoryGL

    gl = FullMemoryGL(np.full(4, 0.95), 1e-3, capacity=n + probe)
    x = np.zeros(4)
    for k in range(n):
        x[:] = math.sin(k * 1e-3)
        gl.step(x)
    t0 = time.perf_counter()
    for k in range(probe):
        x[:] = math.sin((n + k) * 1e-3)
        gl.step(x)
    per = (time.perf_counter() - t0) / probe
    return {"full_memory_gl_step_us_at_1e5": per * 1e6, "full_memory_gl_bytes_at_1e5": int(gl.memory_bytes)}


def bench_offline() -> dict:
    from .offline import run_offline
    from .scenario import RunOptions, build_scenario

    scn = build_scenario(RunOptions())
    run_offline(build_scenario(RunOptions(duration=0.05)))  # JIT warm-up
    res = run_offline(scn)
    return {"offline_real_time_factor": scn.duration / res.wall_time_s, "offline_wall_time_s": res.wall_time_s,
            "offline_sim_time_s": scn.duration}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="dar-bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ticks", type=int, default=1_000_000, help="controller ticks (default: %(default)s)")
    p.add_argument("--json", default=None, metavar="PATH", help="write the figures as JSON")
    a = p.parse_args(argv)
    figures: dict = {}
    for name, fn in (("offline", bench_offline), ("full-memory GL", bench_full_memory_gl),
                     ("controller", lambda: bench_controller(a.ticks))):
        print(f"measuring {name} ...", file=sys.stderr)
        figures.update(fn())
    width = max(map(len, figures))
    for k, val in figures.items():
        print(f"{k:<{width}}  {val:.4g}" if isinstance(val, float) else f"{k:<{width}}  {val}")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(figures, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
