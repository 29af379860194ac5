"""``maxdt report RESULTS``: the Markdown results table of a suite's results.json."""

from __future__ import annotations

import sys
from pathlib import Path


def run(args) -> int:
    from ..experiments.report import results_table

    print(results_table(args.results))
    if args.plots:
        from ..experiments.plots import replot

        for path in replot(Path(args.results).parent):
            print(f"wrote {path}", file=sys.stderr)
    return 0


def register(sub) -> None:
    s = sub.add_parser("report", help="print the Markdown results table of a suite's results.json")
    s.add_argument("results", help="path to results.json")
    s.add_argument("--plots", action="store_true", help="also redraw the learning-curve PNGs from curves.csv")
    s.set_defaults(func=run)
