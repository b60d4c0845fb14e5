"""Paper-style figures, metrics.json and a summary table from recorded bags (no rclpy needed).

Usage: ``analyze_bag BAG [BAG ...] --out DIR [--namespace NS] [--no-figures]``

What is read from each bag, and the figures written, are described in :mod:`edcc_ros.api.bags`.
"""

from __future__ import annotations

import argparse
from pathlib import Path
import sys
import time
from typing import Sequence

from edcc_ros.api.bags import analyze
from edcc_ros.api.tables import table
from edcc_ros.core.validation import ParameterError


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='analyze_bag', description=__doc__.splitlines()[0])
    ap.add_argument('bags', nargs='+', type=Path, metavar='BAG', help='bag directories')
    ap.add_argument('--out', type=Path, required=True, help='output directory')
    ap.add_argument('--namespace', help='namespace of the graph in the bags (default: the '
                    'only one recorded)')
    ap.add_argument('--no-figures', action='store_true', help='write metrics.json only')
    args = ap.parse_args(argv)
    t0 = time.monotonic()
    try:
        doc, runs = analyze(bags=args.bags, out=args.out, namespace=args.namespace,
                            figures=not args.no_figures)
    except ParameterError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    for run in runs:
        print(run.describe())
    print(table(doc['scenarios']))
    print(f'\nwrote {args.out}/metrics.json and figures in {time.monotonic() - t0:.1f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
