"""How much the encoder run's hold figure moves when the adaptation's gains or
the observer's memory move by a percent (docs/paper_readings.md, "The encoder").

    python test/encoder_sensitivity.py [--g 4000] [--c 1.0] [--memory-ms 20]

Runs scheme 2 (alpha 0.95, paper faults, 10 s) offline through the 4096-count
encoders and the bridge's observer at g and memory scaled by 0.99, 0.995, 1,
1.005 and 1.01 (c fixed), and prints the max over the joints of the steady
max |e| (phase 1 and the hold) for each, with their spread.
"""
from __future__ import annotations

import argparse
import dataclasses
import tempfile
from pathlib import Path

import numpy as np
import yaml

from dar_control.analysis.metrics import run_metrics
from dar_sim.offline import run_offline
from dar_sim.scenario import RunOptions, build_scenario
from dar_sim.sensor import rig_encoder

SCALES = (0.99, 0.995, 1.0, 1.005, 1.01)


def steady_per_joint(m: dict) -> list[float]:
    """Per joint, the larger steady max |e| of phase 1 and of the hold [deg] (run_metrics' ``m``)."""
    return [max(a, b) for a, b in zip(m["phases"]["phase1"]["steady_max_error_deg"],
                                      m["phases"]["phase2"]["steady_max_error_deg"])]


def steady_max_deg(g: float, c: float, memory_ms: float, folder: Path) -> float:
    params = folder / "gains.yaml"
    params.write_text(yaml.safe_dump({"controller": {"adaptation_gain": g, "torque_integral_gain": c}}))
    sensor = dataclasses.replace(rig_encoder(), time_constant_ms=memory_ms)
    return max(steady_per_joint(run_metrics(run_offline(build_scenario(RunOptions(params=str(params),
                                                                                  sensor=sensor))).run)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--g", type=float, default=4000.0, help="adaptation_gain [1/s^2] (default: 4000)")
    ap.add_argument("--c", type=float, default=1.0, help="torque_integral_gain [-] (default: 1)")
    ap.add_argument("--memory-ms", type=float, default=20.0, help="observer memory [ms] (default: 20)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        figs = []
        for fg in SCALES:
            row = [steady_max_deg(a.g * fg, a.c, a.memory_ms * fm, Path(tmp)) for fm in SCALES]
            figs += row
            print(f"g x {fg:<5}: " + "  ".join(f"{v:.3f}" for v in row) + "  deg (memory x " +
                  ", ".join(f"{fm:g}" for fm in SCALES) + ")", flush=True)
    print(f"steady max |e|: min {min(figs):.3f}, median {float(np.median(figs)):.3f}, max {max(figs):.3f} deg "
          f"over {len(figs)} runs")


if __name__ == "__main__":
    main()
