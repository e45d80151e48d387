"""Parameter sweeps: one run per value, each recorded as a bag, then one comparison report.

    python -m dar_sim.sweep alpha=0.8,0.9,0.95 --out runs/alpha
    python -m dar_sim.sweep controller=scheme1-adaptive,scheme2-adaptive --out runs/schemes --duration 6

``run_sweep(param, values, base=..., out_dir=...)`` writes

- ``out_dir/bags/<param>=<value>/``: the bag of each run (:func:`~dar_control.recording.run_io.write_run`
  for offline runs, the session recorder for ``mode='lockstep'``/``'realtime'``);
- ``out_dir/report/``: :func:`dar_control.analysis.report.write_report` over the
  bags as loaded back (the same numbers ``dar-analyze out_dir/bags/*`` gives),
  plus, for offline runs, the simulation's true lumped uncertainty U (not
  recorded in bags) so that the U - Û figure can be drawn.

Offline runs go to a process pool (``workers``, default 2: both cores);
session runs are started one after the other (each is five processes).
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import multiprocessing
import re
import shlex
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from dar_control.adaptation import READINGS
from dar_control import registry
from dar_control.errors import ConfigError, DarError

from .scenario import RunOptions, build_scenario

MODES = ("offline", "lockstep", "realtime")


class SweepError(ConfigError):
    """A sweep specification that cannot be run."""


def _float(name: str, lo: float | None = None, hi: float | None = None,
           hi_closed: bool = False) -> Callable[[str], float]:
    """Converter to a finite float in (lo, hi) (or (lo, hi] with ``hi_closed``)."""
    def conv(text: str) -> float:
        try:
            x = float(text)
        except ValueError:
            raise SweepError(f"{name} value {text!r} is not a number") from None
        above = hi is not None and (x > hi if hi_closed else x >= hi)
        if not math.isfinite(x) or (lo is not None and x <= lo) or above:
            rng = f"({'-inf' if lo is None else lo}, {'inf' if hi is None else hi}{']' if hi_closed else ')'}"
            raise SweepError(f"{name} = {x!r} is out of range; allowed {rng}")
        return x
    return conv


def _choice(name: str, allowed: Sequence[str]) -> Callable[[str], str]:
    def conv(text: str) -> str:
        if text not in allowed:
            raise SweepError(f"{name} = {text!r} is not allowed; allowed {list(allowed)}")
        return text
    return conv


def _faults(text: str) -> str:
    if text in ("paper", "none") or Path(text).is_file():
        return text
    raise SweepError(f"faults = {text!r} is not allowed; allowed paper, none or an existing YAML file")


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise SweepError(f"seed value {text!r} is not an integer") from None


#: sweepable RunOptions field -> converter of one value (validates it).
PARAMS: dict[str, Callable[[str], Any]] = {
    "alpha": _float("alpha", 0.0, 1.0),
    "controller": _choice("controller", registry.controller_names()),
    "faults": _faults,
    "kappa": _float("kappa", None, None),
    "adaptation": _choice("adaptation", [r for r in READINGS if r != "none"]),
    "seed": _int,
    "arc_angle_deg": _float("arc_angle_deg", 0.0, 90.0, hi_closed=True),
    "duration": _float("duration", 0.0, None),
}
_ALIASES = {"arc_angle": "arc_angle_deg", "arc-angle": "arc_angle_deg", "fo": "alpha"}


def parse_sweep(spec: str) -> tuple[str, tuple[Any, ...]]:
    """``"alpha=0.8,0.9,0.95"`` -> ``("alpha", (0.8, 0.9, 0.95))``; SweepError naming
    the unknown parameter or the bad value and what is allowed."""
    if not isinstance(spec, str) or "=" not in spec:
        raise SweepError(f"sweep {spec!r} must look like PARAM=V1,V2,...; params {sorted(PARAMS)}")
    name, _, rest = spec.partition("=")
    name = _ALIASES.get(name.strip(), name.strip())
    if name not in PARAMS:
        raise SweepError(f"sweep parameter {name!r} is unknown; allowed {sorted(PARAMS)}")
    texts = [x.strip() for x in rest.split(",")]
    if not rest.strip() or any(not x for x in texts):
        raise SweepError(f"sweep {spec!r} has an empty value; give PARAM=V1,V2,...")
    values = tuple(PARAMS[name](x) for x in texts)
    if len(set(values)) != len(values):
        raise SweepError(f"sweep {spec!r} repeats a value")
    return name, values


def value_label(param: str, value: Any) -> str:
    """Run label and bag name of one sweep point: ``alpha=0.8``, ``scheme1-adaptive``."""
    if param == "controller":
        return str(value)
    if param == "faults" and value not in ("paper", "none"):
        value = Path(value).stem
    return f"{param}={value:g}" if isinstance(value, float) else f"{param}={value}"


def _dirname(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=+-]", "_", label)


@dataclass
class SweepResult:
    param: str
    values: tuple[Any, ...]
    bags: list[Path]
    report: Any          # dar_control.analysis.report.Report


def _simulate(options: RunOptions, bag: str, overwrite: bool) -> tuple[str, np.ndarray | None, float]:
    """One offline run, recorded (worker process); returns (bag, U_true, wall time)."""
    from dar_control.recording.run_io import write_run

    from .offline import run_offline

    res = run_offline(build_scenario(options))
    write_run(res.run, bag, config=res.run.meta | {"mode": "offline"}, overwrite=overwrite)   # as dar-sim --record
    return bag, None if res.run.U_true is None else np.asarray(res.run.U_true), res.wall_time_s


def _pool(workers: int) -> ProcessPoolExecutor:
    ctx = multiprocessing.get_context("fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn")
    return ProcessPoolExecutor(max_workers=workers, mp_context=ctx)


def run_sweep(param: str, values: Sequence[Any], *, base: RunOptions | None = None, out_dir: str | Path,
              workers: int = 2, mode: str = "offline", plant: str = "sim", overwrite: bool = False,
              progress: bool = True, paper: bool | str = True, command: str | None = None) -> SweepResult:
    """Run ``base`` with ``param`` set to each of ``values``; record each run; write the report.

    ``values`` may be strings (converted and checked like :func:`parse_sweep`)
    or already-typed values. Every scenario is built (validated) before the
    first run starts. Refuses an existing ``out_dir`` unless ``overwrite``.
    Returns the bag paths (in the order of ``values``) and the report.
    """
    from dar_control.analysis.report import LoadedRun, load_bag, write_report

    base = base or RunOptions()
    param = _ALIASES.get(param, param)
    if param not in PARAMS:
        raise SweepError(f"sweep parameter {param!r} is unknown; allowed {sorted(PARAMS)}")
    if mode not in MODES:
        raise SweepError(f"mode = {mode!r} is not allowed; allowed {list(MODES)}")
    if not values:
        raise SweepError("a sweep needs at least one value")
    values = tuple(PARAMS[param](v) if isinstance(v, str) else v for v in values)
    if int(workers) < 1:
        raise SweepError(f"workers = {workers!r} is out of range; allowed >= 1")
    out = Path(out_dir)
    if out.exists() and not overwrite:
        raise SweepError(f"{out} exists already, not overwriting (use --overwrite)")
    options = [dataclasses.replace(base, **{param: v}) for v in values]
    for opt in options:
        build_scenario(opt)                      # fail before any run starts
    labels = [value_label(param, v) for v in values]
    if len(set(labels)) != len(labels):
        raise SweepError(f"sweep values give duplicate labels {labels}")
    bag_dir = out / "bags"
    bag_dir.mkdir(parents=True, exist_ok=True)
    bags = [bag_dir / _dirname(lab) for lab in labels]
    u_true: dict[str, np.ndarray | None] = {}
    bar = _bar(progress, len(options), f"sweep {param}")
    try:
        if mode == "offline":
            with _pool(min(int(workers), len(options))) as pool:
                futs = [pool.submit(_simulate, opt, str(b), overwrite) for opt, b in zip(options, bags)]
                for fut in as_completed(futs):
                    bag, U, _ = fut.result()
                    u_true[bag] = U
                    if bar is not None:
                        bar.update(1)
        else:
            from .session import run_session
            for opt, b in zip(options, bags):
                if b.exists() and overwrite:
                    raise SweepError(f"{b} exists; a session does not overwrite a recording, remove it first")
                run_session(opt, mode, b, plant=plant, progress=False)
                if bar is not None:
                    bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    runs = []
    for lab, b in zip(labels, bags):
        run, warns = load_bag(b)
        U = u_true.get(str(b))
        if U is not None and U.shape == run.q.shape:
            run = dataclasses.replace(run, U_true=U)
        runs.append(LoadedRun(lab, run, str(b), tuple(warns)))
    shown = ", ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in values)
    rep = write_report(runs, out / "report", overwrite=overwrite, paper=paper, command=command,
                       title=f"Sweep {param} = {shown} ({mode})")
    return SweepResult(param, values, bags, rep)


def _bar(enabled: bool, total: int, desc: str):
    if not enabled:
        return None
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit="run")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m dar_sim.sweep", formatter_class=argparse.RawDescriptionHelpFormatter,
        description=__doc__, epilog="Every other option is a dar-sim option and sets the base run "
                                    "(e.g. --controller, --faults, --duration, --params); --mode and "
                                    "--plant too, but the mode defaults to offline here.")
    p.add_argument("sweep", metavar="PARAM=V1,V2,...", help=f"the parameter and its values; params {sorted(PARAMS)}")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (must not exist)")
    p.add_argument("--workers", type=int, default=2, help="parallel offline runs (default: %(default)s)")
    p.add_argument("--overwrite", action="store_true", help="write into an existing --out")
    p.add_argument("--no-paper", action="store_true", help="leave the paper's Table V out of the tables")
    return p


def main(argv: list[str] | None = None) -> int:
    from .cli import build_parser as sim_parser
    from .cli import options_from_args

    argv = list(sys.argv[1:] if argv is None else argv)
    a, rest = build_parser().parse_known_args(argv)
    try:
        sim = sim_parser().parse_args(rest)
    except SystemExit as exc:
        return int(exc.code or 0)
    given = {x.split("=")[0] for x in rest if x.startswith("--")}
    refused = sorted(given & {"--record", "--metrics-json"})
    if refused:
        print(f"sweep: error: {refused} do not apply: every run is recorded into --out/bags, its metrics "
              "into --out/report", file=sys.stderr)
        return 2
    mode = sim.mode if "--mode" in given else "offline"
    try:
        param, values = parse_sweep(a.sweep)
        res = run_sweep(param, values, base=options_from_args(sim), out_dir=a.out, workers=a.workers,
                        mode=mode, plant=sim.plant, overwrite=a.overwrite, progress=sys.stderr.isatty(),
                        paper=not a.no_paper,
                        command="python -m dar_sim.sweep " + " ".join(shlex.quote(x) for x in argv))
    except (DarError, OSError) as exc:
        print(f"sweep: error: {exc}", file=sys.stderr)
        return 2
    for w in res.report.warnings:
        print(f"sweep: warning: {w}", file=sys.stderr)
    print((res.report.out_dir / "metrics.md").read_text())
    print(f"{len(res.bags)} bag(s) in {Path(a.out) / 'bags'}; report: {res.report.out_dir / 'report.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
