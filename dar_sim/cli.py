"""``dar-sim``: run one simulation of the paper's scenario and print its metrics.

With no options: the ROS node graph in lockstep (every node its own process,
recorded to runs/<timestamp>/), scheme 2 adaptive, alpha = 0.95, the paper's
faults, the whole path. The metrics are computed from the recording, with the
same code and JSON as ``--mode offline``.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from dar_control import registry
from dar_control.controllers import DEFAULT_CONTROLLER, ORACLE_CONTROLLERS
from dar_control.errors import ConfigError, DarError
from dar_control.filters import FEEDBACK_FILTERS
from dar_control.realtime import DEFAULT_PRIORITY, MAX_PRIORITY
from dar_control.adaptation import READINGS

from .faults import torque_demand_warnings
from .scenario import RunOptions, build_scenario
from .sensor import SensorConfig, rig_encoder

MODES = ("lockstep", "realtime", "offline")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dar-sim", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--mode", choices=MODES, default="lockstep",
                   help="lockstep: the ROS graph on sim time, deterministic; realtime: wall-clock timers; "
                        "offline: a plain loop over the core objects, no ROS (default: %(default)s)")
    p.add_argument("--record", default=None, metavar="DIR",
                   help="bag directory (default: runs/<timestamp>/ for ROS modes; offline records only if given)")
    p.add_argument("--plant", choices=("sim", "myrio-emulator"), default="sim",
                   help="what sits behind effort_applied: the simulated plant, or the myRIO bridge + emulator")
    p.add_argument("--rt-priority", type=int, default=DEFAULT_PRIORITY, metavar="N",
                   help="realtime sessions: SCHED_FIFO priority of the loop's processes, 0 = the normal "
                        f"scheduler, 1-{MAX_PRIORITY} (needs CAP_SYS_NICE or an rtprio limit; default: %(default)s)")
    p.add_argument("--controller", choices=registry.controller_names() + ORACLE_CONTROLLERS, default=DEFAULT_CONTROLLER,
                   metavar="NAME", help="AIFO-FTSMC scheme 1 (eq. 22/52) or 2 (eq. 36/53), robust or adaptive, "
                   "or a baseline (--list-controllers), or (--mode offline only) scheme1-oracle / scheme2-oracle, "
                   "handed the true U (default: %(default)s)")
    p.add_argument("--list-controllers", action="store_true", help="print every controller name, one line each, "
                   "and exit")
    p.add_argument("--alpha", type=float, default=None, help="fractional order of the surface, (0, 1) (default: 0.95)")
    p.add_argument("--adaptation", choices=[r for r in READINGS if r != "none"], default=None,
                   help="reading of the adaptation law (54) (default: the scenario's, torque_space; "
                        "docs/paper_readings.md)")
    p.add_argument("--faults", default="paper", metavar="{paper,none,FILE}",
                   help="actuator faults: the paper's (eq. 63-64), none, or a YAML file (default: %(default)s)")
    p.add_argument("--kappa", type=float, default=None, help="scale of the paper's phi1 [N m] (default: 0.01)")
    p.add_argument("--duration", type=float, default=None, help="simulated time [s] (default: the whole path)")
    p.add_argument("--params", default=None, metavar="FILE", help="YAML merged over config/paper.yaml")
    p.add_argument("--arc-angle", type=float, default=None, metavar="DEG", help="phase-2 arc angle [deg] (default: 45)")
    p.add_argument("--seed", type=int, default=0, help="random seed (sensor noise) (default: %(default)s)")
    p.add_argument("--encoder", action="store_true",
                   help="measure through 4096-count encoders and the rig's feedback filter (--feedback-filter)")
    p.add_argument("--feedback-filter", choices=FEEDBACK_FILTERS, default="observer",
                   help="with --encoder: the myRIO bridge's filter, observer (its default: the nominal model "
                        "under the commanded torque, 20 ms memory) or tracking (6 ms), or lowpass (the paper's "
                        "Sec. 6.2 kind: 100 Hz Butterworth on q and its difference) (default: %(default)s)")
    p.add_argument("--metrics-json", default=None, metavar="PATH", help="write the metrics as JSON")
    p.add_argument("--sweep", default=None, metavar="PARAM=V1,V2,...",
                   help="run one session per value (alpha, controller, faults, kappa, ...) and write the "
                        "comparison report (plots, Table-V style tables) under --record (default runs/sweep-<time>)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def options_from_args(a: argparse.Namespace) -> RunOptions:
    sensor = rig_encoder(a.feedback_filter) if a.encoder else SensorConfig()
    return RunOptions(controller=a.controller, alpha=a.alpha, faults=a.faults, kappa=a.kappa,
                      duration=a.duration, params=a.params, seed=a.seed, adaptation=a.adaptation,
                      arc_angle_deg=a.arc_angle, sensor=sensor)


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    if a.list_controllers:
        print(registry.listing())
        return 0
    from dar_control.analysis.metrics import run_metrics
    from dar_control.analysis.table import format_text

    opts = options_from_args(a)
    if a.sweep:
        return _sweep(a, opts)
    try:
        if opts.controller in ORACLE_CONTROLLERS and a.mode != "offline":
            raise ConfigError(f"controller {opts.controller} is simulation-only (handed the true U); "
                              f"allowed with --mode offline, not {a.mode}")
        if a.encoder and a.mode != "offline":
            raise ConfigError(f"--encoder is simulated in --mode offline only, not {a.mode} (the plant node publishes "
                              "the true state; --plant myrio-emulator reads encoder counts through the bridge)")
        scn = build_scenario(opts)
        for line in torque_demand_warnings(scn.faults, scn.data.get("controller", {}).get("torque_limit", [5.0] * 4)):
            print(f"dar-sim: warning: {line}", file=sys.stderr)
        if a.mode == "offline":
            from .offline import run_offline

            res = run_offline(scn, progress=not a.no_progress and sys.stderr.isatty())
            run, wall, steps = res.run, res.wall_time_s, res.steps
            if a.record:
                from dar_control.recording.run_io import write_run

                write_run(run, a.record, config=scn.describe() | {"mode": "offline"})
        else:
            from dar_control.recording.run_io import load_run

            from .session import run_session

            out = run_session(opts, a.mode, a.record, plant=a.plant, progress=not a.no_progress,
                              rt_priority=a.rt_priority)
            run, wall = load_run(out["bag"]), out["wall_time_s"]
            timing = _session_timing(out)
            steps = run.n_samples
            a.record = str(out["bag"])
            a.mode = out["mode"]              # --plant myrio-emulator runs in realtime
    except DarError as exc:
        print(f"dar-sim: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("dar-sim: interrupted; the nodes were stopped and the recording kept", file=sys.stderr)
        return 130
    metrics = run_metrics(run)
    metrics.update(mode=a.mode, sim_time_s=scn.duration, wall_time_s=wall, steps=steps,
                   real_time_factor=scn.duration / wall if wall > 0 else None,
                   bag=a.record, config=scn.describe())
    if a.mode != "offline":
        metrics.update(timing)
    cc = scn.controller_config
    order = "" if cc.alpha is None else f", alpha = {cc.alpha}"
    print(format_text(metrics, title=f"{cc.name}{order}, faults = {a.faults}, mode = {a.mode}"))
    print(f"\n{steps} steps, {scn.duration:.2f} s simulated in {wall:.2f} s wall"
          + (f" (real-time factor {metrics['real_time_factor']:.1f})" if metrics["real_time_factor"] else ""))
    if a.mode == "realtime":
        _print_timing(metrics)
    if a.record:
        print(f"recording: {a.record}")
    if a.metrics_json:
        Path(a.metrics_json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.metrics_json).write_text(json.dumps(metrics, indent=2, allow_nan=False))
        print(f"metrics written to {a.metrics_json}")
    return 0


def _session_timing(out: dict) -> dict:
    """What the metrics of a realtime session need beside them: the
    hypervisor's share of the CPU and, through the bridge, the link figures."""
    timing = {"hypervisor_steal": out.get("steal")}
    if out.get("plant") == "myrio-emulator":
        from dar_control.analysis.link import health_dict, link_health

        timing["link"] = health_dict(link_health(out["bag"]))
    return timing


def _print_timing(metrics: dict) -> None:
    """A realtime loop's metrics come with what the machine gave it: the
    hypervisor's share of the CPU and, through the bridge, the link figures
    (docs/hardware_bringup.md, section 4a)."""
    steal, link = metrics.get("hypervisor_steal"), metrics.get("link")
    if steal is not None:
        print(f"hypervisor steal during the run: {steal:.0%}")
    if link is not None:
        print(f"link: {link['state_rate_hz']:.0f} states/s, {link['command_rate_hz']:.0f} commands/s, round trip "
              f"p50 {link['rtt_us_p50'] or math.nan:.0f} us / p99 {link['rtt_us_p99'] or math.nan:.0f} us")


def _sweep(a: argparse.Namespace, opts: RunOptions) -> int:
    import time

    from .sweep import parse_sweep, run_sweep

    try:
        param, values = parse_sweep(a.sweep)
        out = Path(a.record or f"runs/sweep-{time.strftime('%Y%m%d-%H%M%S')}")
        res = run_sweep(param, values, base=opts, out_dir=out, mode=a.mode, plant=a.plant)
    except DarError as exc:
        print(f"dar-sim: error: {exc}", file=sys.stderr)
        return 2
    from dar_control.analysis.table import format_comparison

    print(format_comparison({e["label"]: e for e in res.report.metrics}, "text", whole_run=True))
    print(f"{len(res.bags)} runs; report: {res.report.files.get('report.md', out / 'report')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
