"""Reproduce the paper's Section III simulations: figures, metrics.json and a summary table.

Also runs the Section IV experiments on the simulated device (``pendulum``, ``prolonged``),
as Figs. 7-9 (:mod:`edcc_ros.api.paper`).

Usage: ``reproduce_paper --out DIR [--scenario NAME ...] [--method NAME ...]``
"""

from __future__ import annotations

import argparse
from pathlib import Path
import sys
import time
from typing import Sequence

from edcc_ros.api.paper import ALL_SCENARIOS, METHODS, reproduce
from edcc_ros.api.tables import table


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='reproduce_paper', description=__doc__.splitlines()[0])
    ap.add_argument('--out', type=Path, required=True, help='output directory')
    ap.add_argument('--scenario', action='append', choices=ALL_SCENARIOS,
                    help='scenario(s) to run (default: the five of Section III and, '
                    'simulated, the two of Section IV)')
    ap.add_argument('--method', action='append', choices=METHODS,
                    help='method(s) to compare (default: none, tdpa, edcc)')
    ap.add_argument('--no-figures', action='store_true', help='write metrics.json only')
    args = ap.parse_args(argv)
    t0 = time.monotonic()
    doc = reproduce(out=args.out, scenarios=args.scenario or ALL_SCENARIOS,
                    methods=args.method or METHODS, figures=not args.no_figures)
    print(table(doc['scenarios']))
    print(f'\nwrote {args.out}/metrics.json and figures in {time.monotonic() - t0:.1f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
