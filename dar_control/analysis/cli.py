"""``dar-analyze``: metrics, Table-V tables and the paper's figures from recorded runs.

    dar-analyze runs/a runs/b --out report/ [--labels A B] [--overwrite] [--no-paper]

Each BAG is a bag directory (or .mcap file) written by ``dar-sim --record``,
the session recorder or :func:`dar_control.recording.run_io.write_run`.
A truncated or recovered bag is analysed as far as it goes, with a warning.
Writes metrics.json, metrics.md, metrics.csv, the PNG figures and report.md
into --out (docs/analysis.md). No ROS needed.
"""
from __future__ import annotations

import argparse
import shlex
import sys

from dar_control.errors import DarError

from .table import PAPER_TABLE_V


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dar-analyze", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bags", nargs="+", metavar="BAG", help="bag directory or .mcap file")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (must not exist)")
    p.add_argument("--labels", nargs="+", default=None, metavar="LABEL",
                   help="one label per bag (default: from the stored configuration: controller, alpha, faults)")
    p.add_argument("--overwrite", action="store_true", help="write into an existing --out, replacing its files")
    p.add_argument("--no-paper", action="store_true", help="leave the paper's Table V out of the tables")
    p.add_argument("--no-figures", action="store_true", help="tables only (no PNG figures)")
    p.add_argument("--paper-approach", default=None, choices=sorted(PAPER_TABLE_V),
                   help="which approach of Table V to show (default: AIFO-FTSMC (FO=0.95))")
    return p


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    from .report import analyze_bags

    paper: bool | str = False if a.no_paper else (a.paper_approach or True)
    command = "dar-analyze " + " ".join(shlex.quote(x) for x in (sys.argv[1:] if argv is None else argv))
    try:
        rep = analyze_bags(a.bags, a.out, labels=a.labels, overwrite=a.overwrite, paper=paper, command=command,
                           figures=not a.no_figures)
    except (DarError, OSError) as exc:
        print(f"dar-analyze: error: {exc}", file=sys.stderr)
        return 2
    for w in rep.warnings:
        print(f"dar-analyze: warning: {w}", file=sys.stderr)
    print(f"{len(rep.runs)} run(s): {', '.join(r.label for r in rep.runs)}")
    print(f"report written to {rep.out_dir / 'report.md'} ({len(rep.files)} files)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
