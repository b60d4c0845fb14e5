"""``make demo``: the paper's simulations, then TDPA and EDCC through the ROS graph.

1. ``reproduce_paper`` into ``OUT/paper`` (Figs. 1-9, metrics.json);
2. the simulated graph (three processes, lockstep, recorder running) on ``--scenario`` with
   TDPA and with EDCC, into ``OUT/graph/<method>`` (bag, metrics.json, logs);
3. ``analyze_bag`` on the two bags just recorded: comparison figures, metrics.json and a
   table in ``OUT/graph``.
"""

from __future__ import annotations

import argparse
from pathlib import Path
import sys
from typing import Sequence

from edcc_ros.core.scenarios import SCENARIOS

METHODS = ('tdpa', 'edcc')


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='demo', description=__doc__.splitlines()[0])
    ap.add_argument('--out', type=Path, default=Path('out'))
    ap.add_argument('--scenario', default='wall_800', choices=tuple(SCENARIOS))
    args = ap.parse_args(argv)
    from edcc_ros.api import bags, experiment, paper
    from edcc_ros.api.experiment_args import parse
    from edcc_ros.api.tables import table

    print('== 1/3 reproduce_paper', flush=True)
    doc = paper.reproduce(out=args.out / 'paper')
    print(table(doc['scenarios']))
    runs = []
    for method in METHODS:
        print(f'== 2/3 graph: {args.scenario} with {method} (lockstep, one process per node, '
              f'recorded)', flush=True)
        run_dir = args.out / 'graph' / method
        if run_dir.exists():
            # A bag is never overwritten: a new demo replaces the old run as a whole.
            import shutil
            shutil.rmtree(run_dir)
        try:
            doc, interrupted = experiment.run(parse(['--scenario', args.scenario, '--method',
                                                     method, '--out', str(run_dir), '--quiet']))
        except Exception as exc:
            code = experiment.exit_code(exc)
            if code is None:
                raise
            print(f'demo: error: {exc}', file=sys.stderr)
            return code
        print(table(doc['scenarios']))
        if interrupted:
            print(f'demo: interrupted by {interrupted}', file=sys.stderr)
            return experiment.EXIT_INTERRUPTED
        runs.append(run_dir / 'bag')
    print('== 3/3 analyze_bag on the bags just recorded', flush=True)
    doc, _ = bags.analyze(bags=runs, out=args.out / 'graph')
    print(table(doc['scenarios']))
    print(f'\nfigures: {args.out}/paper/*.png (the paper), {args.out}/graph/*.png '
          f'(the graph, from its bags)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
